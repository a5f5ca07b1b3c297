"""The plateau rule: it stops a curve that has stopped rising, never one still rising, and `sgf train` stops
where the rule says, recording how many rounds it used."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from sgf_cli.config import TrainConfig
from sgf_cli.errors import SgfError
from sgf_cli.irl.plateau import Plateau, choose, evaluate_rules, moving_average, stop_round


def first_stop(rule: Plateau, curve: list[float]) -> int | None:
    t = stop_round(rule, curve)
    return t if rule.reached(curve[:t]) else None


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


def test_rules_are_judged_by_the_rounds_they_save_and_the_score_they_lose():
    levels = [-100 + 2.0 * t for t in range(40)] + [-20.0] * 110  # plateaus at round 40 of 150
    late = [-100.0] * 60 + [-100 + 1.0 * t for t in range(60)] + [-40.0] * 30  # a second rise after a flat start
    curves = [(levels, 80.0), (late, 80.0)]
    eager, patient, off = Plateau(5, 0.05), Plateau(30, 0.05), Plateau(0)
    e, p, o = evaluate_rules(curves, [eager, patient, off])
    assert o.rounds_share == 1.0 and o.worst_loss == 0.0
    assert e.rounds_share < p.rounds_share < 1.0
    assert e.worst_loss == pytest.approx(60 / 80)  # stopped in the flat start of `late`: its score from -100
    assert p.worst_loss == pytest.approx(0.0, abs=1e-9)  # waits out the flat start, stops on the plateaus
    assert choose([e, p, o], max_loss=0.02).rule == patient
    assert choose([e, p, o], max_loss=1.0).rule == eager
    assert choose([e, p], max_loss=-1.0) is None
    never_ended = ([None] * 150, 80.0)  # no episode ended: no score to lose, so no rule may be judged safe on it
    assert evaluate_rules([never_ended], [patient])[0].worst_loss == math.inf


def test_bad_settings_are_one_line():
    with pytest.raises(ValueError, match="plateau_window/plateau_tol"):
        Plateau(-1)
    with pytest.raises(SgfError, match=r"train.plateau_tol: must lie in \[0, 1\), got 1.5"):
        TrainConfig(plateau_tol=1.5)  # the key's range says so before the library is asked


def test_train_stops_at_the_plateau_and_says_so(tmp_path):
    from test_train import TASK, TINY

    from sgf_cli.config import AugmentConfig, CollectConfig
    from stages import augment, collect, train

    collect.run(TASK, CollectConfig(expert="scripted", episodes=12, seed=1), tmp_path / "d.parquet")
    augment.run(AugmentConfig(), tmp_path / "d.parquet", tmp_path / "a.parquet", None)
    cfg = replace(TINY, iterations=12, plateau_window=2, plateau_tol=0.5)
    res = train.run(TASK, cfg, tmp_path / "a.parquet", tmp_path / "m")
    import torch

    hist = torch.load(tmp_path / "m" / "checkpoint.pt", weights_only=False)["trainer"]["mappo"]["history"]
    returns = [h["episode_return"] for h in hist]
    assert res["rounds_used"] == len(hist) < 12 and res["stopped_by"] == "plateau"
    assert Plateau(2, 0.5).reached(returns) and not Plateau(2, 0.5).reached(returns[:-1])  # the first round it held
    full = train.run(TASK, replace(cfg, plateau_window=0), tmp_path / "a.parquet", tmp_path / "full")
    assert full["rounds_used"] == 12 and full["stopped_by"] == "budget"


def test_a_choice_says_where_it_stopped_each_curve():
    levels = [-100 + 2.0 * t for t in range(40)] + [-20.0] * 110
    flat = [-50.0] * 150
    c = evaluate_rules([(levels, 80.0), (flat, 80.0)], [Plateau(10, 0.05)])[0]
    assert c.stops == (stop_round(Plateau(10, 0.05), levels), stop_round(Plateau(10, 0.05), flat))
    assert c.rounds_share == pytest.approx(sum(c.stops) / 300)
