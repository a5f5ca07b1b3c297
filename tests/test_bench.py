"""`sgf bench envs`: the numpy reference computes what the torch tasks compute, the fast neighbour sort
is a stable argsort, and the bench returns well-formed rows. `sgf bench train`: its round is
`train_round`'s, and its phases make up the round. No timing is asserted."""

from __future__ import annotations

import csv
import dataclasses
import math

import numpy as np
import pytest
import torch
from cli_support import run_cli
from conftest import random_actions, random_state

from sgf_cli.bench.envs import EnvSpeed, bench_envs, env_speed, mlp_policy, numpy_weights, timed
from sgf_cli.bench.numpy_ref import mlp_forward, numpy_reference
from sgf_cli.bench.train import TrainCost, bench_train, expert_batch, timed_round
from sgf_cli.config import PAPER_TASKS
from sgf_cli.envs import get_task
from sgf_cli.envs.base import NETWORK_MIN_ROWS, nearest_first, pair_distances, sorting_network
from sgf_cli.errors import SgfError
from sgf_cli.irl.trainer import AdversarialConfig, AdversarialTrainer
from sgf_cli.marl.mappo import MappoConfig
from sgf_cli.symmetry import dihedral
from stages.bench import TRAIN_COLUMNS, format_table, format_train_table, run_envs

B = 48


def world_arrays(task, state, i):
    """World i of a torch state as the numpy reference's tuple: the state's fields in order, the clock last."""
    return (*(getattr(state, f.name)[i].numpy() for f in dataclasses.fields(state) if f.name != "t"), int(state.t[i]))


@pytest.mark.parametrize("n", [2, 5, 11])
def test_numpy_reference_steps_like_the_torch_task(task_name, n):
    """Same states (walls, the torus seam, captures, time limits) -> same next state, reward, flags and
    observations, world by world."""
    task = get_task(task_name, n_agents=n)
    gen = torch.Generator().manual_seed(31 + n)
    state, action = random_state(task, gen, B), random_actions(task, gen, B)
    nxt, reward, term, trunc, obs = task.step_observe(state, action)
    obs0 = task.observe(state)
    ref = numpy_reference(task)
    if ref is None:
        pytest.skip(f"{task_name} has no numpy reference")
    for i in range(B):
        world = world_arrays(task, state, i)
        np.testing.assert_allclose(ref.observe(world), obs0[i].numpy(), rtol=1e-5, atol=1e-5)
        w2, r, te, tr, o = ref.step_observe(world, action[i].numpy())
        for got, want in zip(w2[:-1], world_arrays(task, nxt, i)[:-1], strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4)
        assert w2[-1] == int(nxt.t[i])
        assert r == pytest.approx(float(reward[i, 0]), rel=1e-5, abs=1e-6)
        assert (te, tr) == (bool(term[i]), bool(trunc[i]))
        np.testing.assert_allclose(o, obs[i].numpy(), rtol=1e-5, atol=1e-5)
        assert o.dtype == np.float32 and o.shape == (n, task.obs_dim)
    assert trunc.any() and (~trunc).any()
    if task.termination:
        assert term.any()


def test_step_observe_is_step_then_observe(task_name):
    task = get_task(task_name, n_agents=6)
    gen = torch.Generator().manual_seed(5)
    state, action = random_state(task, gen, B), random_actions(task, gen, B)
    *fused, obs = task.step_observe(state, action)
    nxt, reward, term, trunc = task.step(state, action)
    assert torch.equal(task.global_state(fused[0]), task.global_state(nxt))
    assert torch.equal(fused[1], reward) and torch.equal(fused[2], term) and torch.equal(fused[3], trunc)
    assert torch.equal(obs, task.observe(nxt))


@pytest.mark.parametrize("n", [2, 3, 6, 10, 17])
def test_neighbour_sort_is_a_stable_argsort_on_both_paths(n):
    """The sorting network (large batches) and torch.sort (small ones) give a stable argsort of the
    distances, exact ties included (agents on the same spot, coordinates clipped onto walls)."""
    gen = torch.Generator().manual_seed(n)
    for b in (3, NETWORK_MIN_ROWS // n + 1):
        pos = (torch.rand(b, n, 2, generator=gen) * 2 - 1) * 50
        pos = torch.where(torch.rand(b, n, 2, generator=gen) < 0.5, pos.sign() * 50, pos)
        pos[:, -1] = pos[:, 0]
        dist = pair_distances(pos).permute(2, 0, 1)  # [B, N, N], row i and column j
        order, d = nearest_first(dist)
        want = dist.masked_fill(torch.eye(n, dtype=torch.bool), math.inf).argsort(dim=-1, stable=True)[..., : n - 1]
        assert torch.equal(order, want)
        assert torch.equal(d, dist.gather(-1, want))
        if n > 2:
            assert (d[..., :-1] == d[..., 1:]).any()  # ties were there to break


def test_sorting_networks_sort_every_zero_one_input():
    for n in range(1, 13):
        net = sorting_network(n)
        bits = torch.tensor([[(k >> i) & 1 for i in range(n)] for k in range(1 << n)])
        cols = list(bits.t())
        for i, j in net:
            cols[i], cols[j] = torch.minimum(cols[i], cols[j]), torch.maximum(cols[i], cols[j])
        out = torch.stack(cols, 1)
        assert torch.equal(out, bits.sort(dim=1).values), n


def test_numpy_mlp_is_the_torch_mlp():
    policy = mlp_policy(29, 2, seed=3)
    x = torch.randn(7, 29)
    with torch.inference_mode():
        want = policy(x).numpy()
    np.testing.assert_allclose(mlp_forward(numpy_weights(policy), x.numpy()), want, rtol=1e-5, atol=1e-5)
    assert len(numpy_weights(policy)) == 3 and numpy_weights(policy)[1][0].shape == (64, 64)


@pytest.mark.parametrize("clock", ["wall", "cpu"])
def test_timed_counts_calls_per_second(clock):
    calls = []
    rate = timed(lambda: calls.append(sum(range(100))), seconds=0.03, rounds=3, clock=clock)
    assert rate > 0 and len(calls) >= 2 + 3


def test_bench_rows_are_well_formed():
    rows = bench_envs(["rendezvous", "pursuit"], [3], [1, 2], seconds=0.03)
    assert [(r.task, r.n_agents, r.batch) for r in rows] == [("rendezvous", 3, 1), ("rendezvous", 3, 2),
                                                             ("pursuit", 3, 1), ("pursuit", 3, 2)]
    for r in rows:
        speeds = (r.torch, r.torch_policy, r.numpy, r.numpy_policy)
        assert all(math.isfinite(s) and s > 0 for s in speeds)
        assert r.ratio == pytest.approx(r.torch / r.numpy)
        assert r.ratio_policy == pytest.approx(r.torch_policy / r.numpy_policy)
        assert set(r.as_dict()) >= {"task", "n_agents", "batch", "torch", "numpy_policy", "ratio_policy"}
    table = format_table(rows).splitlines()
    assert len(table) == 2 + len(rows) and len({len(line) for line in table}) == 1  # aligned
    assert table[0].split()[:3] == ["task", "N", "B"]


def test_vicsek_row_and_agent_steps_scale():
    row = env_speed("vicsek", 2, 3, seconds=0.03)
    assert isinstance(row, EnvSpeed) and row.numpy > 0 and row.torch_policy > 0


def test_run_envs_prints_and_writes_csv(tmp_path, capsys):
    out = tmp_path / "bench" / "envs.csv"
    rows = run_envs(["vicsek"], [2], [2], 0.03, out, threads=1)
    text = capsys.readouterr().out
    assert "1 threads" in text and "vicsek" in text
    with out.open() as f:
        table = list(csv.DictReader(f))
    assert len(table) == len(rows) == 1
    assert table[0]["task"] == "vicsek" and int(table[0]["batch"]) == 2 and float(table[0]["ratio"]) > 0
    assert int(table[0]["threads"]) == 1


def test_peers_are_timed_beside_rendezvous_in_the_same_run(tmp_path, capsys):
    """--peers: VMAS's simple_spread at each N and B, with ours over theirs and its own CSV beside out."""
    out = tmp_path / "envs.csv"
    rows = run_envs(["rendezvous"], [3], [4], 0.05, out, threads=1, peers=True)
    text = capsys.readouterr().out
    peer_line = next(ln for ln in text.splitlines() if ln.startswith("vmas simple_spread"))
    assert peer_line.split()[2:4] == ["3", "4"] and peer_line.endswith("x")
    with out.with_name("envs-peers.csv").open() as f:
        (peer,) = list(csv.DictReader(f))
    assert peer["peer"] == "vmas simple_spread" and float(peer["fixed"]) > 0 and float(peer["policy"]) > 0
    ratio = float(peer_line.split()[-1].rstrip("x"))
    assert ratio == pytest.approx(rows[0].torch_policy / float(peer["policy"]), abs=0.051)


def test_peers_without_vmas_is_a_one_line_error(tmp_path, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "vmas" else real(name, *a))
    out = tmp_path / "envs.csv"
    with pytest.raises(SgfError, match=r"^peers: vmas is not installed"):
        run_envs(["rendezvous"], [3], [4], 0.05, out, peers=True)
    assert not out.exists()


@pytest.mark.parametrize("args, kwargs, what", [
    ((["tag"], [5], [1], 1.0), {}, "tasks"),
    ((["rendezvous"], [1], [1], 1.0), {}, "agents"),
    ((["rendezvous"], [5], [0], 1.0), {}, "batches"),
    ((["rendezvous"], [5], [1], 0.0), {}, "seconds"),
    ((["rendezvous"], [5], [1], 1.0), {"threads": 0}, "threads"),
    ((["rendezvous"], [5], [1], 1.0), {"clock": "sundial"}, "clock"),
])
def test_bad_bench_arguments_name_the_parameter(tmp_path, args, kwargs, what):
    out = tmp_path / "envs.csv"
    with pytest.raises(SgfError, match=f"^{what}:"):
        run_envs(*args, out=out, **kwargs)
    assert not out.exists()


def test_the_paper_s_tasks_have_a_reference():
    for name in PAPER_TASKS:
        assert numpy_reference(get_task(name)).task.name == name


def test_a_task_without_a_reference_shows_dashes(monkeypatch):
    """A task with no numpy reference still gets its torch columns; its numpy ones are '-' (None in the CSV)."""
    from sgf_cli.bench import numpy_ref
    from sgf_cli.envs.rendezvous import Rendezvous

    monkeypatch.delitem(numpy_ref.REFERENCES, Rendezvous)
    (row,) = bench_envs(["rendezvous"], [3], [1], seconds=0.03)
    assert row.torch > 0 and row.numpy is row.numpy_policy is row.ratio is row.ratio_policy is None
    assert format_table([row]).splitlines()[-1].split()[-4:] == ["-"] * 4


def test_bench_envs_of_a_task_without_a_reference(monkeypatch, capsys, tmp_path):
    """formation has no numpy reference: `sgf bench envs` times its torch side and shows '-' for numpy."""
    out = tmp_path / "envs.csv"
    code, text, err = run_cli(monkeypatch, capsys, "bench", "envs", "--tasks", "formation", "--agents", "3",
                              "--batches", "2", "--seconds", "0.03", "--out", str(out))
    assert code == 0, err
    row = next(line.split() for line in text.splitlines() if line.startswith("formation"))
    assert row[:3] == ["formation", "3", "2"] and row[-4:] == ["-"] * 4
    with out.open() as f:
        (rec,) = list(csv.DictReader(f))
    assert float(rec["torch_policy"]) > 0 and rec["numpy"] == rec["ratio"] == ""


# -- sgf bench train ----------------------------------------------------------------------------

TINY_TRAIN = MappoConfig(num_envs=4, rollout_steps=12, epochs=2, minibatches=2, hidden=(16, 16))
TINY_ADV = AdversarialConfig(disc_steps=2, disc_batch=32)
TINY_SETS = ["train.num_envs=4", "train.rollout_steps=12", "train.epochs=2", "train.minibatches=2",
             "train.disc_steps=2", "train.disc_batch=32", "train.n_demos=20", "train.iterations=7"]


def test_expert_batch_is_m_transitions_times_the_group():
    task = get_task("rendezvous", n_agents=3, max_steps=15)
    plain = expert_batch(task, 20, group=None)
    aug = expert_batch(task, 20, group=dihedral(4))
    assert len(plain) == 20 and len(aug) == 8 * 20  # two episodes collected, cut at M
    assert torch.equal(aug.state[::8], plain.state) and not torch.equal(aug.state[1::8], plain.state)
    assert len(expert_batch(task, 2, unit="episodes")) == 2 * 15


def test_timed_round_is_train_rounds_round():
    """The benchmark times the loop `sgf train` runs: the same calls in the same order leave the same
    networks, optimisers and random streams behind (a change to train_round must reach the bench)."""
    task = get_task("rendezvous", n_agents=2, max_steps=10)
    expert = expert_batch(task, 20, group=dihedral(4))
    a, b = (AdversarialTrainer(task, expert, TINY_TRAIN, TINY_ADV, seed=3) for _ in range(2))
    a.train_round()
    cost = timed_round(b)
    assert a.round == b.round == 1
    for x, y in ((a.mappo.actor, b.mappo.actor), (a.mappo.critic, b.mappo.critic), (a.disc, b.disc)):
        for (k, p), q in zip(x.state_dict().items(), y.state_dict().values(), strict=True):
            assert torch.equal(p, q), k
    assert torch.equal(a.generator.get_state(), b.generator.get_state())
    assert torch.equal(a.mappo.generator.get_state(), b.mappo.generator.get_state())
    assert torch.equal(a.mappo.obs, b.mappo.obs)
    assert cost.total > 0


def test_bench_train_phases_are_positive_and_make_up_the_round():
    task = get_task("rendezvous", n_agents=2, max_steps=10)
    expert = expert_batch(task, 20, group=dihedral(4))
    row = bench_train(task, expert, TINY_TRAIN, TINY_ADV, iterations=150, rounds=2, warmup=1)
    assert isinstance(row, TrainCost) and (row.task, row.n_agents, row.rounds, row.expert_rows) == ("rendezvous", 2,
                                                                                                    2, 160)
    phases = [row.collect, row.disc, row.reward, row.update]
    assert all(math.isfinite(p) and p > 0 for p in phases)
    assert sum(phases) == pytest.approx(row.total, rel=0.05, abs=2e-3)  # the glue between the calls is all else
    assert row.total_min <= row.total <= row.total_max
    assert row.cell == pytest.approx(150 * row.total)
    assert set(row.as_dict()) >= {"task", "collect", "disc", "reward", "update", "total", "cell", "iterations"}
    table = format_train_table([row]).splitlines()
    assert len(table) == 3 and len({len(line) for line in table}) == 1


def test_cli_bench_train_prints_the_table_and_writes_csv(monkeypatch, capsys, tmp_path):
    monkeypatch.chdir(tmp_path)  # the train section's defaults, whatever ./params.yaml holds
    out = tmp_path / "train.csv"
    args = ["bench", "train", "--task", "rendezvous", "--agents", "2", "--rounds", "1", "--warmup", "0",
            "--set", "task.params={max_steps: 10}", "--csv", str(out)]
    for s in TINY_SETS:
        args += ["--set", s]
    code, text, err = run_cli(monkeypatch, capsys, *args)
    assert code == 0, err
    lines = text.splitlines()
    header = next(line for line in lines if line.startswith("task"))
    for col in TRAIN_COLUMNS:
        assert col in header
    row = lines[lines.index(header) + 2].split()
    assert row[:2] == ["rendezvous", "2"] and float(row[6]) > 0
    assert "ma-airl variant sad" in text and "M = 20 transitions x 8 D4 images" in text
    assert "train.iterations = 7 rounds" in text
    with out.open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 1 and rows[0]["task"] == "rendezvous" and int(rows[0]["iterations"]) == 7
    assert float(rows[0]["cell"]) == pytest.approx(7 * float(rows[0]["total"]))
    assert int(rows[0]["expert_rows"]) == 160 and int(rows[0]["threads"]) == 1


@pytest.mark.parametrize("args, what", [
    (["--task", "tag"], "tasks"),
    (["--agents", "1"], "agents"),
    (["--agents", "five"], "agents"),
    (["--rounds", "0"], "rounds"),
    (["--warmup", "-1"], "warmup"),
    (["--set", "train.num_envs=0"], "train.num_envs"),
    (["--set", "train.algo=bc", "--set", "train.sad=false"], "train.algo"),  # was an AttributeError
])
def test_bench_train_bad_arguments_name_the_parameter(monkeypatch, capsys, tmp_path, args, what):
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(monkeypatch, capsys, "bench", "train", "--task", "rendezvous", "--agents", "2", *args)
    assert code == 2 and err.startswith(f"error: {what}:"), err
