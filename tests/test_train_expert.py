"""`sgf train-expert` and the policy loader: outputs, resume after a kill, bad input, refusals."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from sgf_cli.config import TaskConfig, TrainExpertConfig, make_task
from sgf_cli.envs import get_task
from sgf_cli.errors import Interrupted, SgfError
from sgf_cli.marl import Mappo
from stages import train_expert
from stages.io import MARKER, MARKER_TEXT
from stages.policies import load_actor, load_policy


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Small tensors: one intra-op thread (as the CLI uses); a second one waiting for a busy core
    made these tests several times slower. Module-wide, so the `straight` run and the resumed ones
    share it: float sums, hence bit-exact resume, depend on the thread count."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


TASK = TaskConfig(name="rendezvous", n_agents=3, params={"max_steps": 12})
# The warm start (a DAgger fit to the scripted law) runs in the fixture and the resume tests, where its
# result must survive a checkpoint; elsewhere it is off to keep the file fast.
CFG = TrainExpertConfig(iterations=4, num_envs=4, rollout_steps=8, epochs=2, minibatches=2, hidden=16,
                        critic_hidden=16, checkpoint_every=2, eval_episodes=6, critic_warmup=1,
                        warm_start_rounds=2, warm_start_samples=480, warm_start_steps=20,
                        warm_start_epochs=200)
COLD = dataclasses.replace(CFG, warm_start="none")


def weights(folder: Path) -> dict[str, torch.Tensor]:
    return torch.load(folder / "policy.pt", weights_only=True)["state_dict"]


def same_weights(a: Path, b: Path) -> bool:
    wa, wb = weights(a), weights(b)
    return wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)


@pytest.fixture(scope="module")
def straight(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("straight") / "expert"
    train_expert.run(TASK, CFG, out)
    return out


def test_outputs(straight):
    names = {p.name for p in straight.iterdir()}
    assert {"policy.pt", "checkpoint.pt", "metrics.json", "learning_curve.png", "dvclive", "config.json"} <= names
    assert not straight.with_name("expert.partial").exists()
    m = json.loads((straight / "metrics.json").read_text())
    assert m["iterations"] == 4 and m["env_steps"] == 4 * 4 * 8
    assert set(m["eval"]) == {"mappo", "scripted", "random"}
    assert m["eval"]["mappo"]["episodes"] == 6 and m["agent_steps_per_s"] > 0
    assert m["warm_start"]["kind"] == "auto" and m["warm_start"]["law"] == "scripted"  # rendezvous' teacher
    assert 0 <= m["warm_start"]["imitation_mse"] < 0.5
    assert (straight / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    logged = (straight / "dvclive" / "plots" / "metrics" / "train" / "entropy.tsv").read_text().splitlines()
    assert len(logged) == 1 + 4  # header + one row per iteration
    task = make_task(TASK)
    pol = load_policy(str(straight), task)
    state = task.reset(torch.Generator().manual_seed(0), 2)
    a = pol(state, task.observe(state))
    assert a.shape == (2, 3, 2) and float(a.abs().max()) <= 1.0
    actor, meta = load_actor(str(straight / "policy.pt"), task)
    assert meta["iteration"] == 4 and actor.obs_dim == task.obs_dim


def test_resume_after_a_kill_is_exact(straight, tmp_path, monkeypatch):
    out = tmp_path / "expert"
    real = Mappo.train_iteration

    def dies_at_3(self, *args, **kwargs):
        if self.iteration == 3:
            raise KeyboardInterrupt
        return real(self, *args, **kwargs)

    monkeypatch.setattr(Mappo, "train_iteration", dies_at_3)
    with pytest.raises(Interrupted):  # a Ctrl-C, turned into how to resume
        train_expert.run(TASK, CFG, out)
    monkeypatch.setattr(Mappo, "train_iteration", real)
    assert not out.exists()  # nothing finished, nothing claimed
    partial = out.with_name("expert.partial")
    ckpt = torch.load(partial / "checkpoint.pt", weights_only=True)
    assert ckpt["trainer"]["iteration"] == 2  # the last complete checkpoint
    train_expert.run(TASK, CFG, out, resume=True)
    assert same_weights(out, straight)
    assert not partial.exists()
    m = json.loads((out / "metrics.json").read_text())
    assert m["warm_start"] == json.loads((straight / "metrics.json").read_text())["warm_start"]
    rows = (out / "dvclive" / "plots" / "metrics" / "train" / "entropy.tsv").read_text().splitlines()
    assert len(rows) == 1 + 4  # the log was rebuilt from the checkpoint, not appended twice


def test_extend_a_finished_run(straight, tmp_path):
    out = tmp_path / "expert"
    train_expert.run(TASK, dataclasses.replace(CFG, iterations=2), out)
    first = weights(out)
    train_expert.run(TASK, CFG, out, resume=True)  # 2 more from out/checkpoint.pt
    assert same_weights(out, straight)
    assert not all(torch.equal(first[k], weights(out)[k]) for k in first)


def test_failed_run_leaves_the_earlier_folder(tmp_path, monkeypatch):
    out = tmp_path / "expert"
    out.mkdir()
    (out / "keep.txt").write_text("earlier")
    (out / MARKER).write_text(MARKER_TEXT)  # an earlier run's folder, which a successful run would replace

    def boom(self, *args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(Mappo, "train_iteration", boom)
    with pytest.raises(RuntimeError):
        train_expert.run(TASK, COLD, out)
    assert sorted(p.name for p in out.iterdir()) == sorted([MARKER, "keep.txt"])


def test_bad_resume_and_expert(tmp_path):
    out = tmp_path / "nothing"
    with pytest.raises(SgfError, match="resume: no checkpoint"):
        train_expert.run(TASK, CFG, out, resume=True)
    assert not out.exists() and not out.with_name("nothing.partial").exists()
    with pytest.raises(SgfError, match="train_expert.expert: expected auto, mappo or scripted, got 'ppo'"):
        train_expert.run(TASK, dataclasses.replace(CFG, expert="ppo"), out)
    with pytest.raises(SgfError, match="train_expert.warm_start: unknown 'bc'"):
        train_expert.run(TASK, dataclasses.replace(CFG, warm_start="bc"), out)
    with pytest.raises(SgfError, match="unknown 'cornering' for rendezvous; choose one of auto, none, scripted$"):
        train_expert.run(TASK, dataclasses.replace(CFG, warm_start="cornering"), out)
    with pytest.raises(SgfError, match="train_expert.warm_start_rounds: must be at least 1"):
        train_expert.run(TASK, dataclasses.replace(CFG, warm_start_rounds=0), out)
    assert not out.exists()
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / MARKER).write_text(MARKER_TEXT)
    (bad / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(SgfError, match="resume: .*checkpoint.pt is not a readable torch file"):
        train_expert.run(TASK, CFG, bad, resume=True)
    assert sorted(p.name for p in bad.iterdir()) == sorted([MARKER, "checkpoint.pt"])


def test_resume_refuses_other_settings(straight, tmp_path):
    out = tmp_path / "expert"
    out.mkdir()
    (out / MARKER).write_text(MARKER_TEXT)
    (out / "checkpoint.pt").write_bytes((straight / "checkpoint.pt").read_bytes())
    with pytest.raises(SgfError, match=r"resume: train_expert.lr is 0.01, the checkpoint's 0.0003"):
        train_expert.run(TASK, dataclasses.replace(CFG, lr=0.01, iterations=6), out, resume=True)
    other = dataclasses.replace(TASK, params={"max_steps": 13})
    with pytest.raises(SgfError, match=r"resume: task.max_steps is 13, the checkpoint's 12"):
        train_expert.run(other, dataclasses.replace(CFG, iterations=6), out, resume=True)
    with pytest.raises(SgfError, match="already"):
        train_expert.run(TASK, CFG, out, resume=True)


def test_cli_error_is_one_line(tmp_path):
    p = subprocess.run([sys.executable, "-m", "sgf_cli.cli", "train-expert", "--task", "rendezvous", "--n-agents", "3",
                        "--out", str(tmp_path / "x"), "--resume"], capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode == 2, p.stderr
    assert p.stderr.count("\n") == 1 and p.stderr.startswith("error: resume: no checkpoint"), p.stderr
    assert list(tmp_path.iterdir()) == []


def test_vicsek_expert_is_the_rule(tmp_path):
    out = tmp_path / "vicsek"
    cfg = dataclasses.replace(COLD, eval_episodes=4)
    task_cfg = TaskConfig(name="vicsek", n_agents=4, params={"max_steps": 30})
    train_expert.run(task_cfg, cfg, out)
    spec = json.loads((out / "expert.json").read_text())
    assert spec["kind"] == "scripted" and spec["task"]["name"] == "vicsek" and spec["task"]["n_agents"] == 4
    m = json.loads((out / "metrics.json").read_text())
    assert m["expert"] == "scripted" and m["eval"]["scripted"]["return_mean"] > m["eval"]["random"]["return_mean"]
    task = make_task(task_cfg)
    pol = load_policy(str(out), task)
    state = task.reset(torch.Generator().manual_seed(0), 2)
    assert pol(state, task.observe(state)).shape == (2, 4, 1)
    with pytest.raises(SgfError, match="n_agents=4, not 5"):
        load_policy(str(out), get_task("vicsek", n_agents=5))
    with pytest.raises(SgfError, match="nothing to resume"):
        train_expert.run(task_cfg, cfg, out, resume=True)


def test_load_policy_refuses_another_task(straight, tmp_path):
    with pytest.raises(SgfError, match="is for task 'rendezvous', not 'pursuit'"):
        load_policy(str(straight), get_task("pursuit", n_agents=3))
    with pytest.raises(SgfError, match="is for n_agents=3, not 4"):
        load_policy(str(straight / "policy.pt"), get_task("rendezvous", n_agents=4))
    with pytest.raises(SgfError, match=r"observes the task differently \(r_c=40.0, here 30.0\)"):
        load_policy(str(straight), get_task("rendezvous", n_agents=3, r_c=30.0))
    load_policy(str(straight), get_task("rendezvous", n_agents=3, max_steps=500))  # the horizon may differ
    with pytest.raises(SgfError, match="no such file or folder"):
        load_policy(str(tmp_path / "missing"), get_task("rendezvous", n_agents=3))
    with pytest.raises(SgfError, match="neither policy.pt nor expert.json"):
        load_policy(str(tmp_path), get_task("rendezvous", n_agents=3))
    with pytest.raises(SgfError, match="is not an sgf policy file"):
        load_policy(str(straight / "checkpoint.pt"), get_task("rendezvous", n_agents=3))
    task = get_task("rendezvous", n_agents=3)
    s = task.reset(torch.Generator().manual_seed(0), 1)
    assert torch.equal(load_policy("scripted", task)(s, task.observe(s)), task.scripted_action(s))
    assert load_policy("random", task)(s, task.observe(s)).shape == (1, 3, 2)
    with pytest.raises(SgfError, match=r"rendezvous has no law 'cornering' \(its laws: scripted;"):
        load_policy("cornering", task)
    pursuit = get_task("pursuit", n_agents=3)
    s = pursuit.reset(torch.Generator().manual_seed(0), 2)
    assert torch.equal(load_policy("cornering", pursuit)(s, pursuit.observe(s)), pursuit.cornering_action(s))


def test_pursuit_warm_starts_from_the_cornering_law(tmp_path):
    """auto picks the task's teacher; the evaluation puts the expert beside every law of the task."""
    task = TaskConfig(name="pursuit", n_agents=2, params={"max_steps": 15})
    cfg = dataclasses.replace(CFG, iterations=1, checkpoint_every=1, eval_episodes=4)
    m = train_expert.run(task, cfg, tmp_path / "expert")
    # 480 agent-steps a round: 12 worlds of 2 pursuers for 20 steps
    assert m["warm_start"]["law"] == "cornering" and m["warm_start"]["imitation_samples"] == 2 * 480
    assert set(m["eval"]) == {"mappo", "scripted", "cornering", "random"}
    assert 0.0 <= m["capture_rate"] <= 1.0 and 0.0 <= m["warm_start"]["terminated_rate"] <= 1.0
    assert -15.0 <= m["warm_start"]["return_mean"] <= 0.0  # r in [-1, 0] for 15 steps at most
