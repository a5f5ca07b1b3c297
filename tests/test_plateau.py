"""The plateau rule: it stops a curve that has stopped rising, never one still rising, and `sgf train` stops
where the rule says, recording how many rounds it used."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from sgf_cli.config import TrainConfig
from sgf_cli.errors import SgfError
from sgf_cli.irl.plateau import Plateau, moving_average


def first_stop(rule: Plateau, curve: list[float]) -> int | None:
    return next((t for t in range(1, len(curve) + 1) if rule.reached(curve[:t])), None)


def test_moving_average():
    assert moving_average([1, 2, 3, 4], 2) == [1.5, 2.5, 3.5]
    assert moving_average([1, 2], 3) == []


def test_a_rising_curve_never_plateaus():
    rising = [float(t) for t in range(200)]
    assert first_stop(Plateau(10, 0.05), rising) is None


def test_a_curve_that_levels_off_stops_a_window_after_its_best():
    curve = [-100 + 2.0 * t for t in range(40)] + [-22.0 + 0.3 * math.sin(t) for t in range(100)]
    stop = first_stop(Plateau(10, 0.05), curve)
    assert stop is not None and 40 + 10 <= stop <= 40 + 25  # the average flattens ~10 rounds after the rise ends


def test_a_flat_start_stops_once_two_windows_of_averages_exist():
    late = [0.0] * 40 + [float(t) for t in range(60)]
    assert first_stop(Plateau(10, 0.05), late) == 29  # 20 averages of 10 rounds: the rule's earliest stop
    assert first_stop(Plateau(30, 0.05), late) is None  # a longer window waits out the flat start
    assert first_stop(Plateau(0, 0.05), late) is None  # off


def test_nan_rounds_are_skipped():
    curve = [math.nan] * 5 + [1.0] * 40
    assert first_stop(Plateau(10, 0.05), curve) == 5 + 29


def test_bad_settings_are_one_line():
    with pytest.raises(ValueError, match="plateau_window/plateau_tol"):
        Plateau(-1)
    from stages.train import plateau

    with pytest.raises(SgfError, match="train.plateau_window/plateau_tol"):
        plateau(TrainConfig(plateau_tol=1.5))


def test_train_stops_at_the_plateau_and_says_so(tmp_path):
    from test_train import TASK, TINY

    from sgf_cli.config import AugmentConfig, CollectConfig
    from stages import augment, collect, train

    collect.run(TASK, CollectConfig(expert="scripted", episodes=12, seed=1), tmp_path / "d.parquet")
    augment.run(AugmentConfig(), tmp_path / "d.parquet", tmp_path / "a.parquet", None)
    cfg = replace(TINY, iterations=12, plateau_window=2, plateau_tol=0.5)
    res = train.run(TASK, cfg, tmp_path / "a.parquet", tmp_path / "m")
    import torch

    hist = torch.load(tmp_path / "m" / "checkpoint.pt", weights_only=False)["trainer"]["history"]
    returns = [h["true_return"] for h in hist]
    assert res["rounds_used"] == len(hist) < 12 and res["stopped_by"] == "plateau"
    assert Plateau(2, 0.5).reached(returns) and not Plateau(2, 0.5).reached(returns[:-1])  # the first round it held
    full = train.run(TASK, replace(cfg, plateau_window=0), tmp_path / "a.parquet", tmp_path / "full")
    assert full["rounds_used"] == 12 and full["stopped_by"] == "budget"
