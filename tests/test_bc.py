"""Behaviour cloning, the reference: it imitates the demos (and SGDA's images help it where data is short),
writes a run folder `sgf evaluate` scores, learns no reward, and has no SAD."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch
from test_train import TASK, TINY, demos  # noqa: F401  (the module's demo files)

from sgf_cli.config import EvaluateConfig
from sgf_cli.errors import SgfError
from sgf_cli.marl.bc import BcConfig, behaviour_clone
from sgf_cli.marl.policy import GaussianActor
from sgf_cli.methods import VARIANT_FLAGS, has_variant, variant_of
from stages import evaluate, train
from stages.grid import _product

BC = replace(TINY, algo="bc", sad=False, bc_steps=600)


def test_fit_reaches_a_linear_teacher():
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(4000, 3, generator=gen) * 5 + 2  # un-normalised inputs: the normaliser must handle them
    y = torch.tanh(x @ torch.tensor([[0.1, -0.2], [0.05, 0.1], [-0.1, 0.0]]))
    actor = GaussianActor(3, 2, (32, 32), generator=gen)
    fit = behaviour_clone(actor, x, y, BcConfig(steps=800, batch=256, lr=3e-3), gen)
    assert fit["bc_mse"] < 1e-3 < float(y.var()) and fit["bc_samples"] == 4000
    assert torch.allclose(actor.obs_norm.mean, x.mean(0), atol=1e-4)


def test_bc_run_is_scored_and_learns_no_reward(demos, tmp_path):  # noqa: F811
    out = tmp_path / "bc"
    res = train.run(TASK, BC, demos["aug"], out)
    assert res["variant"] == "normal" and res["rounds_used"] == 0 and res["bc_samples"] == 60 * 8 * 3
    assert (out / "policy.pt").is_file() and not (out / "disc.pt").exists()
    m = evaluate.run(None, EvaluateConfig(episodes=8, recovery_episodes=1), out, tmp_path / "eval")
    assert m["algo"] == "bc" and math.isnan(m["reward_pearson_expert"]) and math.isnan(m["learned_reward_policy"])
    assert not (tmp_path / "eval" / "reward_landscape.png").exists()
    assert m["normalized_score"] > 0.8  # rendezvous' PD law is smooth: 60 transitions teach it (0.946 measured)


def test_bc_refuses_sad(demos, tmp_path):  # noqa: F811
    with pytest.raises(SgfError, match="train.sad: bc has no discriminator"):
        train.run(TASK, replace(BC, sad=True), demos["aug"], tmp_path / "x")
    assert not (tmp_path / "x").exists()


def test_the_names_of_the_methods():
    assert {v: variant_of(*f) for v, f in VARIANT_FLAGS.items()} == {v: v for v in VARIANT_FLAGS}
    assert variant_of(False, True) == "sad-only"
    assert not has_variant("bc", "sad") and has_variant("bc", "normal") and has_variant("ma-airl", "sad")
    cells = _product("r", ["rendezvous"], [3], [10], ["ma-airl", "bc"], ["none", "normal", "sad"], [0])
    assert sorted((c.algo, c.variant) for c in cells) == [("bc", "none"), ("bc", "normal"), ("ma-airl", "none"),
                                                          ("ma-airl", "normal"), ("ma-airl", "sad")]


def test_a_bc_warm_start_starts_the_generator_near_the_demos(demos, tmp_path):  # noqa: F811
    import json

    cold = train.run(TASK, replace(TINY, iterations=1), demos["aug"], tmp_path / "cold")
    warm = train.run(TASK, replace(TINY, iterations=1, bc_warm_start=True, bc_steps=600), demos["aug"],
                     tmp_path / "warm")
    first = {k: json.loads((tmp_path / k / "metrics.json").read_text())["final_true_return"] for k in ("cold", "warm")}
    assert first["warm"] > first["cold"] + 1.0, first  # round 1's true return, from the start it was given
    assert cold["rounds_used"] == warm["rounds_used"] == 1
    with pytest.raises(SgfError, match="train.bc_lr: must be positive, got 0.0"):
        train.run(TASK, replace(TINY, bc_warm_start=True, bc_lr=0.0), demos["aug"], tmp_path / "bad")
