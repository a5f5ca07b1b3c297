"""`sgf train` and `sgf evaluate`: bad input, resume, atomic outputs, and that the methods learn."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from sgf_cli.cli import app
from sgf_cli.config import EvaluateConfig, TaskConfig, TrainConfig
from sgf_cli.errors import Interrupted, SgfError
from stages import augment, collect, evaluate, train

TASK = TaskConfig(name="rendezvous", n_agents=3, params={"max_steps": 30})
TINY = TrainConfig(n_demos=60, iterations=2, num_envs=8, rollout_steps=30, epochs=2, minibatches=2, disc_steps=2,
                   disc_batch=64, checkpoint_every=1)


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("demos")
    from sgf_cli.config import AugmentConfig, CollectConfig

    collect.run(TASK, CollectConfig(expert="scripted", episodes=12, seed=1), d / "demos.parquet")
    augment.run(AugmentConfig(), d / "demos.parquet", d / "aug.parquet", None)
    return {"plain": d / "demos.parquet", "aug": d / "aug.parquet"}


def _cli(args: list[str]):
    from typer.testing import CliRunner

    return CliRunner().invoke(app, args)


def test_train_then_evaluate_writes_the_artefacts(demos, tmp_path):
    out = tmp_path / "model"
    res = train.run(TASK, TINY, demos["aug"], out)
    assert res["rounds"] == 2 and res["variant"] == "sad"
    for name in ("policy.pt", "disc.pt", "train.json", "metrics.json", "learning_curve.png", "checkpoint.pt"):
        assert (out / name).is_file(), name
    assert not out.with_name("model.partial").exists()
    info = json.loads((out / "train.json").read_text())
    assert info["demos_file"]["source_transitions"] == 60 and info["demos_file"]["rows"] == 480
    m = evaluate.run(None, EvaluateConfig(episodes=6, recovery_episodes=2), out, tmp_path / "eval")
    for k in ("return_mean", "expert_return", "random_return", "normalized_score", "reward_pearson_expert",
              "reward_spearman_other"):
        assert k in m
    expect = (m["return_mean"] - m["random_return"]) / (m["expert_return"] - m["random_return"])
    assert m["normalized_score"] == pytest.approx(expect)
    assert m["algo"] == "ma-airl" and m["variant"] == "sad" and m["demos"] == 60 and m["eval_seed"] == 12345
    levels = [m[f"learned_reward_{k}"] for k in ("expert", "random", "policy")]  # the reward on each policy
    assert all(math.isfinite(v) for v in levels) and len(set(levels)) == 3
    assert (tmp_path / "eval" / "reward_landscape.png").stat().st_size > 1000
    on_disk = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert on_disk["return_mean"] == pytest.approx(m["return_mean"])


def test_resume_reaches_the_same_weights(demos, tmp_path):
    whole = tmp_path / "whole"
    train.run(TASK, replace(TINY, iterations=4), demos["aug"], whole)
    part = tmp_path / "part"
    train.run(TASK, replace(TINY, iterations=2), demos["aug"], part)
    train.run(TASK, replace(TINY, iterations=4), demos["aug"], part, resume=True)
    a = torch.load(whole / "policy.pt", weights_only=True)["state_dict"]
    b = torch.load(part / "policy.pt", weights_only=True)["state_dict"]
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=1e-6)
    da = torch.load(whole / "disc.pt", weights_only=True)["state_dict"]
    db = torch.load(part / "disc.pt", weights_only=True)["state_dict"]
    for k in da:
        torch.testing.assert_close(da[k], db[k], rtol=0, atol=1e-6)


def killed_then_resumed(demos, out: Path, cfg: TrainConfig, killed_at: int, monkeypatch) -> dict:
    """Train until round `killed_at` is interrupted (as by Ctrl-C), then resume to the end."""
    from sgf_cli.irl import trainer as tr

    calls = {"n": 0}
    real = tr.AdversarialTrainer.train_round

    def dies(self):
        calls["n"] += 1
        if calls["n"] == killed_at:
            raise KeyboardInterrupt
        return real(self)

    monkeypatch.setattr(tr.AdversarialTrainer, "train_round", dies)
    with pytest.raises(Interrupted):  # a Ctrl-C, turned into how to resume
        train.run(TASK, cfg, demos["aug"], out)
    assert not out.exists() and (out.with_name(out.name + ".partial") / "checkpoint.pt").is_file()
    monkeypatch.setattr(tr.AdversarialTrainer, "train_round", real)
    return train.run(TASK, cfg, demos["aug"], out, resume=True)


def test_a_killed_run_resumes_from_its_partial_checkpoint(demos, tmp_path, monkeypatch):
    out = tmp_path / "model"
    res = killed_then_resumed(demos, out, replace(TINY, iterations=4), 3, monkeypatch)
    assert res["rounds"] == 4 and (out / "policy.pt").is_file()


def test_a_resumed_log_holds_each_round_once(demos, tmp_path, monkeypatch):
    """Killed after round 3 with a checkpoint at round 2: round 3 is trained again, and logged once."""
    out = tmp_path / "model"
    killed_then_resumed(demos, out, replace(TINY, iterations=4, checkpoint_every=2), 4, monkeypatch)
    logged = (out / "dvclive" / "plots" / "metrics" / "episode_return.tsv").read_text().splitlines()
    assert [line.split("\t")[0] for line in logged] == ["step", "0", "1", "2", "3"]


@pytest.mark.parametrize(
    "args, message",
    [
        (["--no-sgda", "--demos", "{aug}"], "is augmented, but train.sgda is off"),
        (["--sgda", "--demos", "{plain}"], "is not augmented, but train.sgda is on"),
        (["--n-agents", "4", "--demos", "{aug}"], "n_agents is 3, expected 4"),
        (["--task", "pursuit", "--demos", "{aug}"], "task is rendezvous, expected pursuit"),
        (["--n-demos", "100000", "--demos", "{aug}"], "transitions, 100000 requested"),
        (["--algo", "gail", "--demos", "{aug}"], "train.algo: expected ma-gail, ma-airl or bc"),
        (["--algo", "bc", "--demos", "{aug}"], "train.sad: bc has no discriminator"),
        (["--set", "train.lr=0", "--demos", "{aug}"], "train.lr: must be positive"),
        (["--demos", "{missing}"], "no such file"),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(demos, tmp_path, args, message, capsys):
    import subprocess
    import sys

    fill = {"aug": str(demos["aug"]), "plain": str(demos["plain"]), "missing": str(tmp_path / "nope.parquet")}
    args = [a.format(**fill) for a in args]
    base = ["--task", "rendezvous", "--n-agents", "3", "--set", "task.params={max_steps: 30}", "--iterations", "1"]
    # later flags win: the parametrised ones come last
    cmd = [sys.executable, "-m", "sgf_cli.cli", "train", *base, *args, "--out", str(tmp_path / "m")]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.strip().splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and message in lines[0], p.stderr
    assert not (tmp_path / "m").exists() and not (tmp_path / "m.partial").exists()


def test_nan_in_a_loss_stops_the_run_and_keeps_an_earlier_output(demos, tmp_path, monkeypatch):
    out = tmp_path / "model"
    train.run(TASK, TINY, demos["aug"], out)
    before = (out / "policy.pt").read_bytes()
    from sgf_cli.irl import discriminator as dmod

    def nan_loss(self, expert, generated, logp_fn, sad, generator=None, expert_logp=None, generated_logp=None):
        z = self.logits(expert, None).sum() * float("nan")
        return z, {"loss": float("nan"), "acc_expert": 0.0, "acc_generated": 0.0, "loss_sym": 0.0}

    monkeypatch.setattr(dmod.Discriminator, "loss", nan_loss)
    with pytest.raises(SgfError, match="discriminator loss is nan"):
        train.run(TASK, TINY, demos["aug"], out)
    assert (out / "policy.pt").read_bytes() == before


@pytest.mark.parametrize("algo", ["ma-gail", "ma-airl"])
def test_both_methods_beat_a_random_policy(algo, tmp_path_factory):
    """Tiny rendezvous (N = 3, T = 50), S- variant, fixed seed: the learned policy closes a clear part of
    the gap between random (about -42 here) and the scripted expert (about -23). The observation input
    learns in 30 rounds; the default state input needs ~150, too many for a unit test."""
    from sgf_cli.config import AugmentConfig, CollectConfig
    from sgf_cli.envs import get_task
    from sgf_cli.envs.rollout import random_policy, rollout, scripted_policy
    from sgf_cli.marl.mappo import actor_policy
    from sgf_cli.marl.policy import load_policy_file

    d = tmp_path_factory.mktemp("learn")
    task_cfg = TaskConfig(name="rendezvous", n_agents=3, params={"max_steps": 50})
    collect.run(task_cfg, CollectConfig(expert="scripted", episodes=20, seed=1), d / "d.parquet")
    augment.run(AugmentConfig(), d / "d.parquet", d / "a.parquet", None)
    cfg = TrainConfig(algo=algo, n_demos=200, iterations=30, num_envs=16, rollout_steps=50, checkpoint_every=100,
                      disc_input="obs")
    train.run(task_cfg, cfg, d / "a.parquet", d / "m")
    task = get_task("rendezvous", n_agents=3, max_steps=50)
    actor, _, _ = load_policy_file(d / "m" / "policy.pt")
    learned = rollout(task, actor_policy(actor), 30, 5).summary()["return_mean"]
    rand = rollout(task, random_policy(task, torch.Generator().manual_seed(0)), 30, 5).summary()["return_mean"]
    expert = rollout(task, scripted_policy(task), 30, 5).summary()["return_mean"]
    assert learned > rand + 0.4 * (expert - rand), (learned, rand, expert)


def test_evaluate_checks_the_recorded_expert(tmp_path, monkeypatch):
    """The score is normalised by the expert that made the demos, found at the path collect recorded: a
    different file there (or none, from another folder) is refused, not scored against."""
    from sgf_cli.config import AugmentConfig, CollectConfig, TrainExpertConfig
    from stages import train_expert

    monkeypatch.chdir(tmp_path)
    train_expert.run(TASK, TrainExpertConfig(expert="scripted", eval_episodes=2), Path("expert"))
    collect.run(TASK, CollectConfig(expert="expert", episodes=6, seed=1), "demos.parquet")
    augment.run(AugmentConfig(), "demos.parquet", "aug.parquet", None)
    train.run(TASK, TINY, "aug.parquet", "model")
    cfg = EvaluateConfig(episodes=2, recovery_episodes=1)
    assert evaluate.run(None, cfg, "model", "eval")["expert_return"] < 0
    spec = json.loads(Path("expert/expert.json").read_text())
    Path("expert/expert.json").write_text(json.dumps({**spec, "task": {**spec["task"], "v_max": 1.0}}))
    with pytest.raises(SgfError, match="not the expert that made the demos"):
        evaluate.run(None, cfg, "model", "eval2")
    assert evaluate.run(None, replace(cfg, expert="scripted"), "model", "eval2")  # named explicitly: allowed
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    with pytest.raises(SgfError, match="expert 'expert' is not there"):
        evaluate.run(None, cfg, tmp_path / "model", "eval")


@pytest.mark.parametrize(("text", "message"), [("{not json", "is not JSON"), ("[1, 2]", "a list, not a mapping")])
def test_evaluate_refuses_a_broken_train_json(demos, tmp_path, text, message):
    out = tmp_path / "model"
    train.run(TASK, TINY, demos["aug"], out)
    (out / "train.json").write_text(text)
    with pytest.raises(SgfError, match=message):
        evaluate.run(None, EvaluateConfig(episodes=2), out, tmp_path / "eval")
    with pytest.raises(SgfError, match="recovery_episodes: must be at least 1"):
        evaluate.run(None, EvaluateConfig(episodes=2, recovery_episodes=0), out, tmp_path / "eval")


def test_resume_refuses_changed_demos_or_settings(demos, tmp_path):
    """Only --iterations (and checkpoint_every) may change on --resume: a changed lr was ignored (the restored
    optimiser won) yet recorded in train.json, and changed demos were trained on silently."""
    out = tmp_path / "m"
    train.run(TASK, TINY, demos["aug"], out)
    for change, message in (({"lr": 1e-2}, "train.lr is 0.01, the checkpoint's 0.0003"),
                            ({"disc_steps": 3}, "train.disc_steps is 3")):
        with pytest.raises(SgfError, match=message):
            train.run(TASK, replace(TINY, iterations=3, **change), demos["aug"], out, resume=True)
    changed = tmp_path / "changed.parquet"
    from sgf_cli.config import AugmentConfig, CollectConfig

    collect.run(TASK, CollectConfig(expert="scripted", episodes=12, seed=2), tmp_path / "d2.parquet")
    augment.run(AugmentConfig(), tmp_path / "d2.parquet", changed, None)
    with pytest.raises(SgfError, match="changed since"):
        train.run(TASK, replace(TINY, iterations=3), changed, out, resume=True)
    res = train.run(TASK, replace(TINY, iterations=3, checkpoint_every=2), demos["aug"], out, resume=True)
    assert res["rounds"] == 3
    ckpt = torch.load(out / "checkpoint.pt", weights_only=True)
    ckpt["trainer"]["format"] = "sgf-irl/1"  # from before the round count and log were the generator's alone
    torch.save(ckpt, out / "checkpoint.pt")
    with pytest.raises(SgfError, match="does not restore \\(format: expected 'sgf-irl/2', got 'sgf-irl/1'\\)"):
        train.run(TASK, replace(TINY, iterations=4), demos["aug"], out, resume=True)


def test_task_and_n_come_from_the_demo_file(demos, tmp_path, monkeypatch, capsys):
    """params.yaml says N = 5 and no flag names the task: the file's rendezvous N = 3 is what trains."""
    from cli_support import run_cli

    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(monkeypatch, capsys, "train", "--demos", str(demos["aug"]), "--iterations", "1",
                           "--num-envs", "2", "--out", "m")
    assert code == 0, err
    assert json.loads((tmp_path / "m" / "train.json").read_text())["task_params"]["n_agents"] == 3


def test_ctrl_c_says_how_to_resume(demos, tmp_path, monkeypatch, capsys):
    from cli_support import run_cli

    from sgf_cli.irl.trainer import AdversarialTrainer

    real = AdversarialTrainer.train_round

    def interrupt_at_round_3(self):
        if self.round == 2:
            raise KeyboardInterrupt
        return real(self)

    monkeypatch.setattr(AdversarialTrainer, "train_round", interrupt_at_round_3)
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(monkeypatch, capsys, "train", "--demos", str(demos["aug"]), "--iterations", "4",
                           "--num-envs", "2", "--set", "train.checkpoint_every=1", "--out", "m")
    assert code == 130 and "`sgf train --resume` continues from m.partial (its checkpoint at round 2)" in err
    assert (tmp_path / "m.partial" / "checkpoint.pt").is_file() and not (tmp_path / "m").exists()
