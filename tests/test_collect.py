"""`sgf collect`: whole expert episodes in file order, true next states at episode ends, the metadata,
and bad input refused without touching outputs."""

from __future__ import annotations

import pytest
import torch
from cli_support import run_cli
from conftest import TASK_NAMES

from sgf_cli.data import collect, read_demos, read_meta
from sgf_cli.envs import get_task
from sgf_cli.envs.rollout import rollout, scripted_policy


def episode_ends(d) -> torch.Tensor:
    last = torch.ones(len(d), dtype=torch.bool)
    last[:-1] = d.episode[1:] != d.episode[:-1]
    return last


@pytest.mark.parametrize("name", TASK_NAMES)
def test_rows_are_whole_episodes_in_order_with_true_next_states(name):
    task = get_task(name, n_agents=4, max_steps={"pursuit": 120}.get(name, 40))
    d, res = collect(task, scripted_policy(task, torch.Generator().manual_seed(1)), 10, 7, {"expert": "scripted"},
                     with_obs=True, num_envs=4)
    ref = rollout(task, scripted_policy(task, torch.Generator().manual_seed(1)), 10, 7, num_envs=4)
    assert torch.equal(res.returns, ref.returns) and torch.equal(res.lengths, ref.lengths)
    assert d.episode.unique().tolist() == list(range(10))
    assert torch.equal(torch.bincount(d.episode), ref.lengths)
    # Per episode: steps 0..T-1, each next state the following row's state, the true reward summed is the return.
    ends = episode_ends(d)
    for e in range(10):
        rows = d.episode == e
        assert d.step[rows].tolist() == list(range(int(rows.sum())))
        assert torch.allclose(d.reward[rows, 0].sum(), ref.returns[e], rtol=1e-5)
    inner = ~ends
    assert torch.equal(d.next_state[:-1][inner[:-1]], d.state[1:][inner[:-1]])
    assert torch.equal(d.next_obs[:-1][inner[:-1]], d.obs[1:][inner[:-1]])
    # Episode ends carry the final state (what observe and the flags agree with), never a reset one.
    assert torch.equal(d.terminated[ends] | d.truncated[ends], torch.ones(10, dtype=torch.bool))
    assert not bool((d.terminated | d.truncated)[inner].any())
    final = task.state_from_vector(d.next_state[ends], d.step[ends].long() + 1)
    assert torch.allclose(task.observe(final), d.next_obs[ends], atol=1e-6)
    if name == "pursuit":
        captured = d.terminated[ends]
        assert bool(captured.any())
        gap = (final.pos - final.evader_pos[:, None]).norm(dim=-1).amin(-1)
        assert bool((gap[captured] < task.capture_radius).all())
    assert float(d.action.abs().max()) <= 1.0


def test_vicsek_rule_keeps_its_noise():
    task = get_task("vicsek", n_agents=5, max_steps=20)
    d, _ = collect(task, scripted_policy(task, torch.Generator().manual_seed(0)), 4, 0, {})
    noiseless = task.expert_action(task.state_from_vector(d.state), torch.zeros(len(d), 5))
    diff = (d.action - noiseless).abs()
    assert float(diff.max()) <= task.noise + 1e-6 and float(diff.mean()) > 0.05


def test_sgf_collect_writes_the_file_and_its_metadata(monkeypatch, capsys, tmp_path):
    out = tmp_path / "demos.parquet"
    code, stdout, err = run_cli(monkeypatch, capsys, "collect", "--task", "pursuit", "--n-agents", "3",
                                "--expert", "scripted", "--episodes", "5", "--seed", "2", "--out", str(out),
                                "--with-obs", "--set", "task.params={max_steps: 60}")
    assert code == 0, err
    task = get_task("pursuit", n_agents=3, max_steps=60)
    meta = read_meta(out, task, augmented=False)
    assert meta.episodes == 5 and meta.with_obs and meta.task_params["max_steps"] == 60
    assert meta.producer["expert"] == "scripted" and meta.producer["expert_sha256"] == "scripted"
    assert meta.producer["seed"] == 2 and meta.producer["sgf_version"]
    d = read_demos(out, task)
    assert len(d) == meta.rows and d.obs.shape == (meta.rows, 3, task.obs_dim)
    assert f"wrote {out}: 5 episodes, {meta.rows} transitions" in stdout
    ref = rollout(task, scripted_policy(task, torch.Generator().manual_seed(3)), 5, 2).summary()
    assert f"return {ref['return_mean']:.2f}" in stdout  # the episodes `sgf rollout --seed 2` scores
    assert not [p for p in tmp_path.iterdir() if p.name != "demos.parquet"]  # no temporary left behind


def test_a_trained_policy_acts_with_its_mean_and_is_hashed(monkeypatch, capsys, tmp_path):
    from sgf_cli.data import file_sha256
    from sgf_cli.marl import GaussianActor, save_policy

    task = get_task("rendezvous", n_agents=3, max_steps=15)
    actor = GaussianActor(task.obs_dim, task.act_dim, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        actor.net[-1].weight.mul_(300.0)  # large enough actions that some get clipped
    (tmp_path / "expert").mkdir()
    save_policy(tmp_path / "expert" / "policy.pt", actor, task)
    out = tmp_path / "demos.parquet"
    code, _, err = run_cli(monkeypatch, capsys, "collect", "--task", "rendezvous", "--n-agents", "3", "--expert",
                           str(tmp_path / "expert"), "--episodes", "3", "--out", str(out),
                           "--set", "task.params={max_steps: 15}")
    assert code == 0, err
    d = read_demos(out, task)
    assert d.meta.producer["expert_sha256"] == file_sha256(tmp_path / "expert" / "policy.pt")
    with torch.no_grad():
        mean = actor(task.observe(task.state_from_vector(d.state)))
    assert bool((mean.abs() > 1).any())
    assert torch.allclose(d.action, mean.clamp(-1, 1), atol=1e-6)


def test_bad_input_gets_one_line_and_leaves_outputs_alone(monkeypatch, capsys, tmp_path):
    earlier = tmp_path / "earlier.parquet"
    earlier.write_bytes(b"an earlier output")
    base = ["collect", "--task", "rendezvous", "--n-agents", "3", "--episodes", "2"]
    cases = {
        "no checkpoint": (["--expert", str(tmp_path / "none")], "error: policy: no such file or folder"),
        "empty folder": (["--expert", str(tmp_path)], "holds neither policy.pt nor expert.json"),
        "no episodes": (["--expert", "scripted", "--episodes", "0"], "error: collect.episodes: must be at least 1"),
        "unknown task": (["--expert", "scripted", "--task", "soccer"], "error: task.name: unknown task 'soccer'"),
        "bad n": (["--expert", "scripted", "--n-agents", "1"], "error: task.n_agents:"),
        "bad key": (["--expert", "scripted", "--set", "collect.epsiodes=3"], "collect.epsiodes: unknown"),
    }
    for what, (args, message) in cases.items():
        fresh = tmp_path / "fresh.parquet"
        for out in (fresh, earlier):
            code, _, err = run_cli(monkeypatch, capsys, *base, *args, "--out", str(out))
            lines = err.strip().splitlines()
            assert code == 2 and len(lines) == 1 and message in lines[0], (what, err)
            assert not fresh.exists() and earlier.read_bytes() == b"an earlier output", what
    assert sorted(p.name for p in tmp_path.iterdir()) == ["earlier.parquet"]
