"""`sgf bench envs`: the numpy reference computes what the torch tasks compute, the fast neighbour sort
is a stable argsort, and the bench returns well-formed rows. No timing is asserted."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest
import torch
from conftest import TASK_NAMES, random_actions, random_state

from sgf_cli.bench.envs import EnvSpeed, bench_envs, env_speed, mlp_policy, numpy_weights, timed
from sgf_cli.bench.numpy_ref import mlp_forward, numpy_reference
from sgf_cli.envs import get_task
from sgf_cli.envs.base import NETWORK_MIN_ROWS, nearest_first, pairs, sorting_network
from sgf_cli.errors import SgfError
from stages.bench import format_table, run_envs

B = 48


def world_arrays(task, state, i):
    """World i of a torch state as the numpy reference's tuple."""
    t = int(state.t[i])
    if task.name == "rendezvous":
        return state.pos[i].numpy(), state.vel[i].numpy(), t
    if task.name == "pursuit":
        return state.pos[i].numpy(), state.vel[i].numpy(), state.evader_pos[i].numpy(), state.evader_vel[i].numpy(), t
    return state.pos[i].numpy(), state.heading[i].numpy(), t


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
    if task_name == "pursuit":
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
        dist = pairs(pos).dist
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


def test_every_task_has_a_reference():
    for name in TASK_NAMES:
        assert numpy_reference(get_task(name)).task.name == name
