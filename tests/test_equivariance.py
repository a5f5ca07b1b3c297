"""D4 is an exact symmetry of every task (design: Symmetry): step, observe, the evader rule and the Vicsek
expert all commute with the group, at the walls and across the torus seam included."""

from __future__ import annotations

import pytest
import torch
from conftest import TASK_NAMES, is_torus, random_actions, random_state

from sgf_cli.envs import get_task
from sgf_cli.envs.pursuit import evader_direction

G = range(8)
B = 64
RTOL = 1e-5
ATOL = 1e-5  # most quantities are O(1) after normalisation; positions are compared at ~1e-6 of the arena


def close(a, b, atol=ATOL):
    torch.testing.assert_close(a, b, rtol=RTOL, atol=atol)


def assert_states_close(task, s1, s2):
    v1, v2 = task.global_state(s1), task.global_state(s2)
    assert torch.equal(s1.t, s2.t)
    if is_torus(task):
        n2 = 2 * task.n_agents
        d = task.min_image(v1[:, :n2] - v2[:, :n2])  # positions modulo the torus
        close(d, torch.zeros_like(d), atol=RTOL * task.half)
        close(v1[:, n2:], v2[:, n2:])
        assert v1[:, :n2].abs().max() <= task.half and v2[:, :n2].abs().max() <= task.half
    else:
        close(v1, v2, atol=RTOL * task.half)


@pytest.fixture(scope="module", params=[(name, n) for name in TASK_NAMES for n in (2, 5)])
def case(request):
    name, n = request.param
    task = get_task(name, n_agents=n)
    gen = torch.Generator().manual_seed(1234 + n)
    state = random_state(task, gen, B)
    action = random_actions(task, gen, B)
    return task, state, action


def test_random_states_reach_the_awkward_places(case):
    task, state, action = case
    _, _, term, trunc = task.step(state, action)
    assert trunc.any() and (~trunc).any()
    if is_torus(task):
        assert ((task.half - state.pos.abs()) < task.v0 * task.dt).float().mean() > 0.5
    else:
        assert (state.pos.abs() == task.half).any()
    if task.n_uncontrolled:
        assert term.any() and (~term).any()
        assert (state.evader_pos.abs() == task.half).any()


@pytest.mark.parametrize("g", G)
def test_step_commutes_with_the_group(case, g):
    task, state, action = case
    s1, r1, te1, tr1 = task.step(task.transform_state(state, g), task.transform_action(action, g))
    s2, r2, te2, tr2 = task.step(state, action)
    assert_states_close(task, s1, task.transform_state(s2, g))
    close(r1, r2)
    assert torch.equal(te1, te2) and torch.equal(tr1, tr2)


@pytest.mark.parametrize("g", G)
def test_observe_commutes_with_the_group(case, g):
    task, state, _ = case
    rho = task.layouts.obs.rep(task.group)[g]
    o1 = task.observe(task.transform_state(state, g))
    o2 = task.observe(state) @ rho.T
    assert o1.shape == (B, task.n_agents, task.obs_dim)
    close(o1, o2)


@pytest.mark.parametrize("g", G)
def test_per_world_elements(case, g):
    """transform_state/transform_action with one element per world agree with the single-element path."""
    task, state, action = case
    gs = (torch.arange(B) + g) % 8
    ts, ta = task.transform_state(state, gs), task.transform_action(action, gs)
    for k in range(8):
        idx = gs == k
        close(task.global_state(ts)[idx], task.global_state(task.transform_state(state, k))[idx])
        close(ta[idx], task.transform_action(action, k)[idx])


LAWS = [(name, law) for name in TASK_NAMES for law in get_task(name).laws()]


@pytest.mark.parametrize("name,law", LAWS)
def test_scripted_rollouts_commute_with_the_group(name, law):
    """Ten steps of every deterministic scripted law from transformed states stay transformed."""
    task = get_task(name, n_agents=5)
    act = task.laws()[law]
    gen = torch.Generator().manual_seed(7)
    state = random_state(task, gen, 32)
    for g in G:
        s, sg = state, task.transform_state(state, g)
        for _ in range(10):
            if hasattr(task, "expert_action"):  # a noisy rule (Vicsek's): its noise-free part
                a = task.expert_action(s, torch.zeros(32, 5))
                ag = task.expert_action(sg, torch.zeros(32, 5))
            else:
                a, ag = act(s), act(sg)
            close(ag, task.transform_action(a, g))
            s, *_ = task.step(s, a)
            sg, *_ = task.step(sg, ag)
        assert_states_close(task, sg, task.transform_state(s, g))


# -- the evader rule -------------------------------------------------------------------------


@pytest.mark.parametrize("sense", [float("inf"), 30.0])
@pytest.mark.parametrize("n", [1, 2, 5, 12])
def test_evader_rule_is_equivariant(n, sense):
    task = get_task("pursuit", n_agents=max(n, 2))
    gen = torch.Generator().manual_seed(100 + n)
    state = random_state(task, gen, 256)
    e, p = state.evader_pos, state.pos[:, :n]
    d = evader_direction(e, p, task.half, sense)
    norm = d.norm(dim=-1)
    dist = (p - e[:, None]).norm(dim=-1)
    seen = (dist <= sense).any(-1)
    on_top = dist.amin(-1) == 0  # a pursuer exactly on the evader (both clipped into a corner): no bisector
    assert on_top.any() or n == 1
    close(norm[seen & ~on_top], torch.ones_like(norm[seen & ~on_top]))
    assert (d[~seen | on_top] == 0).all()
    if sense < float("inf"):
        assert seen.any() and (~seen).any()
    for g in G:
        m = task.group.matrices[g]
        dg = evader_direction(e @ m.T, p @ m.T, task.half, sense)
        close(dg, d @ m.T)


def test_evader_rule_by_hand():
    """One pursuer straight above: the edge is the horizontal bisector across the arena.
    Centred, alpha_v = 0 and the evader flees straight away. Off-centre at x = 10: eta_h = (0, 1),
    eta_v = (-1, 0), the -eta_v end is x = 50 so l = 40, L_r = 100, alpha_h = -50,
    alpha_v = (40^2 - 60^2) / (2 * 10) = -100: it heads along (-100, -50), to the longer side."""
    e = torch.tensor([[0.0, 0.0], [10.0, -5.0]])
    p = torch.tensor([[[0.0, 4.0]], [[10.0, 5.0]]])
    d = evader_direction(e, p, 50.0)
    close(d, torch.tensor([[0.0, -1.0], [-2.0 / 5**0.5, -1.0 / 5**0.5]]))
    # Two pursuers on the same spot are one pursuer.
    close(evader_direction(e, torch.cat([p, p], 1), 50.0), d)


# -- the Vicsek expert -----------------------------------------------------------------------


@pytest.mark.parametrize("r_v", [100.0, 20.0])
@pytest.mark.parametrize("n", [2, 5, 12])
def test_vicsek_expert_is_equivariant(n, r_v):
    task = get_task("vicsek", n_agents=n, r_v=r_v)
    gen = torch.Generator().manual_seed(200 + n)
    state = random_state(task, gen, 128)
    noise = (torch.rand(128, n, generator=gen) * 2 - 1) * task.noise
    dets = task.group.dets
    for xi in (noise, torch.zeros_like(noise)):
        a = task.expert_action(state, xi)
        assert a.shape == (128, n, 1) and a.abs().max() <= 1.0
        for g in G:
            ag = task.expert_action(task.transform_state(state, g), float(dets[g]) * xi)
            close(ag, task.transform_action(a, g))
            close(ag, float(dets[g]) * a)
