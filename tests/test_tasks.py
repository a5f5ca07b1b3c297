"""The three tasks as docs/design.md (Tasks) defines them: sizes, dynamics, rewards, observations, scripted laws,
and the auto-resetting vector env."""

from __future__ import annotations

import math

import pytest
import torch
from conftest import TASK_NAMES, is_torus, random_actions, random_state

from sgf_cli.envs import get_task, make, task_from_params
from sgf_cli.envs.base import point_mass_step, select
from sgf_cli.envs.pursuit import PursuitState, cell_edges
from sgf_cli.envs.rendezvous import RendezvousState
from sgf_cli.envs.rollout import random_policy, rollout, scripted_policy
from sgf_cli.envs.vicsek import VicsekState

DIMS = {  # (obs_dim, act_dim, state_dim, horizon) as docs/design.md counts them
    "rendezvous": lambda n: (4 + 5 * (n - 1), 2, 4 * n, 200),
    "pursuit": lambda n: (9 + 5 * (n - 1), 2, 4 * n + 4, 500),
    "vicsek": lambda n: (2 + 5 * (n - 1), 1, 4 * n, 300),
    "formation": lambda n: (4 + 5 * (n - 1), 2, 4 * n, 200),
}


@pytest.mark.parametrize("n", [2, 5, 10, 20])
def test_sizes_and_layouts(task_name, n):
    task = get_task(task_name, n_agents=n)
    obs_dim, act_dim, state_dim, horizon = DIMS[task_name](n) if task_name in DIMS else (
        task.obs_dim, task.act_dim, task.state_dim, task.horizon)
    assert (task.obs_dim, task.act_dim, task.state_dim, task.horizon) == (obs_dim, act_dim, state_dim, horizon)
    assert task.group.name == "D4"
    gen = torch.Generator().manual_seed(0)
    s = task.reset(gen, 3)
    assert task.observe(s).shape == (3, n, obs_dim) and task.observe(s).dtype == torch.float32
    assert task.global_state(s).shape == (3, state_dim)
    assert (s.t == 0).all()
    for act in (task.scripted_action(s, gen), task.random_action(s, gen)):
        assert act.shape == (3, n, act_dim)
    _, r, te, tr = task.step(s, task.random_action(s, gen))
    assert r.shape == (3, n) and te.shape == (3,) and tr.shape == (3,) and te.dtype == tr.dtype == torch.bool


def test_params_round_trip(task_name):
    task = get_task(task_name, n_agents=7)
    again = task_from_params({"name": task_name, **task.params()})
    assert again == task and again.params()["n_agents"] == 7


def test_state_vector_round_trip(task_name):
    task = get_task(task_name, n_agents=6)
    gen = torch.Generator().manual_seed(3)
    for s in (task.reset(gen, 16), random_state(task, gen, 16)):
        back = task.state_from_vector(task.global_state(s), s.t)
        for name, x in vars(s).items():
            y = getattr(back, name)
            if is_torus(task) and name == "pos":  # the seam +50 is stored as -50
                x, y = task.min_image(x), task.min_image(y)
            assert torch.equal(x, y), name
        assert (task.state_from_vector(task.global_state(s)).t == 0).all()


def test_resets_follow_the_design():
    gen = torch.Generator().manual_seed(0)
    r = get_task("rendezvous").reset(gen, 512)
    assert r.pos.abs().max() <= 45 and r.pos.abs().max() > 44 and (r.vel == 0).all()
    p = get_task("pursuit").reset(gen, 512)
    assert p.pos.abs().max() <= 45 and p.evader_pos.abs().max() <= 45 and (p.vel == 0).all()
    v = get_task("vicsek").reset(gen, 512)
    assert v.pos.abs().max() <= 50
    torch.testing.assert_close(v.heading.norm(dim=-1), torch.ones(512, 10))
    # Headings cover the circle.
    ang = torch.atan2(v.heading[..., 1], v.heading[..., 0])
    assert ang.min() < -3.0 and ang.max() > 3.0


# -- dynamics ---------------------------------------------------------------------------------


def test_point_mass_step():
    kw = dict(dt=0.1, damping=0.1, a_max=10.0, v_max=10.0, half=50.0)
    p = torch.tensor([[0.0, 0.0], [49.9, 0.0], [0.0, -50.0], [0.0, 0.0]])
    v = torch.tensor([[1.0, 2.0], [5.0, 3.0], [2.0, -4.0], [9.0, 9.0]])
    a = torch.tensor([[0.5, -2.0], [1.0, 0.0], [0.0, -1.0], [1.0, 1.0]])
    p2, v2 = point_mass_step(p, v, a, **kw)
    # Free: v <- 0.9 v + 10 * 0.1 * clip(a); p <- p + 0.1 v.
    torch.testing.assert_close(v2[0], torch.tensor([1.4, 0.8]))
    torch.testing.assert_close(p2[0], torch.tensor([0.14, 0.08]))
    # Wall at x = 50: position clipped, outward component stopped, the other kept.
    torch.testing.assert_close(p2[1], torch.tensor([50.0, 0.27]))
    torch.testing.assert_close(v2[1], torch.tensor([0.0, 2.7]))
    torch.testing.assert_close(p2[2], torch.tensor([0.18, -50.0]))
    torch.testing.assert_close(v2[2], torch.tensor([1.8, 0.0]))
    # Speed clipped to v_max: 0.9 * 9 + 1 = 9.1 on both axes, |v| = 12.87 -> 10.
    torch.testing.assert_close(v2[3], torch.tensor([10.0, 10.0]) / math.sqrt(2))


def test_rendezvous_reward_by_hand():
    task = get_task("rendezvous", n_agents=3)
    pos = torch.tensor([[[0.0, 0.0], [30.0, 0.0], [0.0, 80.0]]])
    s = RendezvousState(pos, torch.zeros_like(pos), torch.zeros(1, dtype=torch.long))
    a = torch.tensor([[[1.0, 0.0], [0.0, 0.0], [3.0, 0.0]]])  # clipped to 1 for the cost too
    s2, r, te, tr = task.step(s, a)
    p = s2.pos[0]
    d = [min(float((p[i] - p[j]).norm()), 40.0) / 40.0 for i, j in [(0, 1), (0, 2), (1, 2)]]
    expected = -sum(d) / 3 - 0.001 * (1 + 0 + 1) / 3
    torch.testing.assert_close(r, torch.full((1, 3), expected))
    assert not te.any() and not tr.any()


def test_pursuit_capture_reward_and_evader_move():
    task = get_task("pursuit", n_agents=2)
    pos = torch.tensor([[[10.0, 0.0], [-30.0, 0.0]], [[40.0, 0.0], [-40.0, 0.0]]])
    ev = torch.tensor([[10.5, 0.0], [0.0, 0.0]])
    s = PursuitState(pos, torch.zeros_like(pos), ev, torch.zeros_like(ev), torch.tensor([3, 499]))
    s2, r, te, tr = task.step(s, torch.zeros(2, 2, 2))
    # The evader moved first, at full speed (1.5 per step), away from its nearest pursuer.
    torch.testing.assert_close((s2.evader_pos - ev).norm(dim=-1), torch.full((2,), 1.5))
    torch.testing.assert_close(s2.evader_vel.norm(dim=-1), torch.full((2,), 15.0))
    assert s2.evader_pos[0, 0] > 10.5
    # World 0: 2 away from the pursuer after the move: no capture yet, reward -2/20.
    d0 = (s2.pos[0] - s2.evader_pos[0]).norm(dim=-1).min()
    torch.testing.assert_close(r[0], torch.full((2,), -float(d0) / 20.0))
    assert not te[0] and not tr[0]
    # World 1: the time limit, and the reward saturates at -1 beyond r_o.
    assert tr[1] and not te[1]
    torch.testing.assert_close(r[1], torch.full((2,), -1.0))
    # A pursuer reaching within 1 of the evader captures it: terminated, not truncated, even at T.
    pos = torch.tensor([[[49.5, 49.5], [0.0, 0.0]]])
    ev = torch.tensor([[50.0, 50.0]])  # cornered: the evader cannot get away
    s = PursuitState(pos, torch.zeros_like(pos), ev, torch.zeros_like(ev), torch.tensor([499]))
    _, r, te, tr = task.step(s, torch.zeros(1, 2, 2))
    assert te[0] and not tr[0] and r[0, 0] > -0.05


def test_vicsek_turn_wrap_and_order():
    task = get_task("vicsek", n_agents=2)
    h = torch.tensor([[[1.0, 0.0], [0.0, 1.0]]])
    s = VicsekState(torch.tensor([[[49.8, 0.0], [0.0, -49.9]]]), h, torch.zeros(1, dtype=torch.long))
    s2, r, te, tr = task.step(s, torch.tensor([[[1.0], [-3.0]]]))  # turn by +0.1 pi and (clipped) -0.1 pi
    a0, a1 = 0.1 * math.pi, math.pi / 2 - 0.1 * math.pi
    expected = torch.tensor([[math.cos(a0), math.sin(a0)], [math.cos(a1), math.sin(a1)]])
    torch.testing.assert_close(s2.heading[0], expected)
    # Constant speed 0.5 per step; agent 0 crosses the seam at x = 50 and reappears near -50.
    x0 = 49.8 + 0.5 * math.cos(a0) - 100.0
    torch.testing.assert_close(s2.pos[0, 0], torch.tensor([x0, 0.5 * math.sin(a0)]), atol=1e-5, rtol=0)
    phi = float(s2.heading[0].mean(0).norm())
    torch.testing.assert_close(r, torch.full((1, 2), phi))
    assert not te.any() and not tr.any()


def test_formation_reward_and_law_by_hand():
    """N evenly spread on the ring at rest: no reward to gain and nothing for the law to do. Off it, the reward
    counts the distance from the ring over R and the crowding below the spacing, and the law pulls back."""
    task = get_task("formation", n_agents=4, radius=30.0)
    assert task.spacing == pytest.approx(30.0 * math.sqrt(2))
    ring = torch.tensor([[[30.0, 0.0], [0.0, 30.0], [-30.0, 0.0], [0.0, -30.0]]])
    at_rest = RendezvousState(ring, torch.zeros_like(ring), torch.zeros(1, dtype=torch.long))
    torch.testing.assert_close(task.scripted_action(at_rest), torch.zeros(1, 4, 2), atol=1e-6, rtol=0)
    _, r, te, tr = task.step(at_rest, torch.zeros(1, 4, 2))
    torch.testing.assert_close(r, torch.zeros(1, 4), atol=1e-6, rtol=0)
    assert not te.any() and not tr.any()
    # Agent 0 moved to the centre: 30 from the ring (off_ring 30/30 of 4 agents) and 30 from the others, below
    # s = 42.43 (each such pair counts 1 - 30/s twice of 12 ordered pairs; the others are s or 60 apart). The law
    # has no ring point to pull it to: it is pushed from the three sides, and (0, 30) away from it.
    pos = ring.clone()
    pos[0, 0] = 0.0
    s = RendezvousState(pos, torch.zeros_like(pos), torch.zeros(1, dtype=torch.long))
    push = 2 * (1 - 30.0 / task.spacing)
    a = task.scripted_action(s)
    torch.testing.assert_close(a[0, :2], torch.tensor([[push, 0.0], [0.0, push]]), atol=1e-5, rtol=0)
    _, r, _, _ = task.step(s, torch.zeros(1, 4, 2))  # at rest, with no action: nobody moves
    expected = -(30.0 / 30.0 / 4 + 6 * (1 - 30.0 / task.spacing) / 12)
    torch.testing.assert_close(r, torch.full((1, 4), expected))
    # An agent outside the ring is pulled in.
    pos = ring.clone()
    pos[0, 0, 0] = 45.0
    assert task.scripted_action(RendezvousState(pos, torch.zeros_like(pos), torch.zeros(1, dtype=torch.long)))[
        0, 0, 0] < 0


def test_observations_by_hand():
    task = get_task("rendezvous", n_agents=3)
    pos = torch.tensor([[[0.0, 0.0], [10.0, 0.0], [0.0, -4.0]]])
    vel = torch.tensor([[[1.0, 0.0], [0.0, 2.0], [0.0, 0.0]]])
    o = task.observe(RendezvousState(pos, vel, torch.zeros(1, dtype=torch.long)))[0, 0]
    expected = [0, 0, 0.1, 0] + [0, -4 / 40, -0.1, 0, 4 / 40] + [10 / 40, 0, -0.1, 0.2, 10 / 40]  # nearest first
    torch.testing.assert_close(o, torch.tensor(expected))
    task = get_task("pursuit", n_agents=2)
    s = PursuitState(pos[:, :2], vel[:, :2], torch.tensor([[0.0, 20.0]]), torch.tensor([[3.0, 0.0]]),
                     torch.zeros(1, dtype=torch.long))
    o = task.observe(s)[0, 1]
    expected = [0.2, 0, 0, 0.2, -0.5, 1.0, 0.3, -0.2, math.hypot(10, 20) / 20, -10 / 40, 0, 0.1, -0.2, 10 / 40]
    torch.testing.assert_close(o, torch.tensor(expected))
    task = get_task("vicsek", n_agents=2)
    h = torch.tensor([[[1.0, 0.0], [0.0, 1.0]]])
    o = task.observe(VicsekState(torch.tensor([[[48.0, 0.0], [-48.0, 0.0]]]), h, torch.zeros(1, dtype=torch.long)))
    # The other agent is 4 away through the seam (minimum image), not 96.
    torch.testing.assert_close(o[0, 0], torch.tensor([1.0, 0.0, 4 / 100, 0.0, 0.0, 1.0, 4 / 100]))


def test_observation_order_is_nearest_first(task_name):
    task = get_task(task_name, n_agents=8)
    s = random_state(task, torch.Generator().manual_seed(1), 32)
    o = task.observe(s)
    start = task.layouts.obs.slices()["nb0.rel_pos"].start
    d = o[..., start:].reshape(32, 8, 7, 5)[..., 4]
    assert (d[..., 1:] >= d[..., :-1]).all()


def plain_point_mass_step(task, p, v, a):
    """design: Point-mass dynamics, written the obvious way (a reduction over the pair, two where's)."""
    v = (1.0 - task.damping) * v + (task.a_max * task.dt) * a.clamp(-1.0, 1.0)
    speed2 = (v * v).sum(-1, keepdim=True)
    v = v * torch.where(speed2 > task.v_max * task.v_max, task.v_max / speed2.clamp_min(1e-30).sqrt(), 1.0)
    p = p + v * task.dt
    hit_hi, hit_lo = p > task.half, p < -task.half
    return p.clamp(-task.half, task.half), torch.where((hit_hi & (v > 0)) | (hit_lo & (v < 0)), 0.0, v)


def plain_observation(task, state):
    """design: Observations, written the obvious way: [B, N, N] offsets (row i, column j), a stable argsort
    of the distances, one gather per feature, the features stacked."""
    b, n = state.pos.shape[:2]
    x, y = state.pos[..., 0], state.pos[..., 1]
    dx, dy = x[:, None, :] - x[:, :, None], y[:, None, :] - y[:, :, None]
    if task.name == "vicsek":
        dx, dy = task.min_image(dx), task.min_image(dy)
    dist = (dx * dx + dy * dy).sqrt()
    order = dist.masked_fill(torch.eye(n, dtype=torch.bool), math.inf).argsort(dim=-1, stable=True)[..., : n - 1]
    if task.name == "vicsek":
        u, v = (h[:, None, :].expand(b, n, n) for h in state.heading.unbind(-1))
        own, scales = [state.heading], (task.r_v, task.r_v, 1.0, 1.0, task.r_v)
    else:
        u, v = (w[:, None, :] - w[:, :, None] for w in state.vel.unbind(-1))
        own, scales = [state.pos / task.half, state.vel / task.v_max], (task.r_c, task.r_c, task.v_max, task.v_max,
                                                                          task.r_c)
    if task.name == "pursuit":
        e = state.evader_pos[:, None, :] - state.pos
        own += [e / task.r_o, (state.evader_vel[:, None, :] - state.vel) / task.v_max,
                e.norm(dim=-1, keepdim=True) / task.r_o]
    nb = torch.stack([f.gather(2, order) / s for f, s in zip((dx, dy, u, v, dist), scales, strict=True)], -1)
    return torch.cat([*own, nb.reshape(b, n, -1)], -1)


def bits(x: torch.Tensor) -> torch.Tensor:
    return x.view(torch.int32) if x.dtype == torch.float32 else x


@pytest.mark.parametrize(("n", "b"), [(2, 1), (3, 700), (10, 1), (10, 300), (20, 3), (20, 130)])
def test_batched_step_and_observation_are_the_plain_formulas_bit_for_bit(task_name, n, b):
    """The batched observation (worlds last, a sorting network once B*N reaches NETWORK_MIN_ROWS, one gather
    to interleave) and rendezvous' fused step_observe are the plain formulas to the bit (-0.0 included), on
    states with walls, coincident agents (exact ties), the seam, captures, and on their D4 images."""
    task = get_task(task_name, n_agents=n)
    gen = torch.Generator().manual_seed(7 * n + b)
    state = random_state(task, gen, b)
    for g in range(task.group.order):
        s = task.transform_state(state, g)
        assert torch.equal(bits(task.observe(s)), bits(plain_observation(task, s))), g
    action = random_actions(task, gen, b)
    nxt, reward, *_, obs = task.step_observe(state, action)
    assert torch.equal(bits(obs), bits(plain_observation(task, nxt)))
    if task_name != "vicsek":
        pos, vel = plain_point_mass_step(task, state.pos, state.vel, action)
        assert torch.equal(bits(nxt.pos), bits(pos)) and torch.equal(bits(nxt.vel), bits(vel))
    if task_name == "rendezvous":
        a = action.clamp(-1.0, 1.0)
        dist = (pos[:, None, :, :] - pos[:, :, None, :]).square().sum(-1).sqrt()
        spread = dist.clamp(max=task.r_c).sum((1, 2)) / (n * (n - 1) * task.r_c)
        want = (-(spread + task.action_cost * (a * a).sum(-1).mean(-1)))[:, None].expand(-1, n)
        assert torch.equal(bits(reward), bits(want))


# -- scripted policies ------------------------------------------------------------------------


def test_scripted_laws_by_hand():
    task = get_task("rendezvous", n_agents=2)
    pos = torch.tensor([[[0.0, 0.0], [2.0, 0.0]]])
    vel = torch.tensor([[[1.0, 0.0], [0.0, 0.0]]])
    a = task.scripted_action(RendezvousState(pos, vel, torch.zeros(1, dtype=torch.long)))
    torch.testing.assert_close(a[0], torch.tensor([[0.5 - 0.2, 0.0], [-0.5, 0.0]]))
    task = get_task("pursuit", n_agents=2)
    s = PursuitState(torch.tensor([[[0.0, 0.0], [0.0, 0.0]]]), torch.tensor([[[0.0, 0.0], [0.0, 5.0]]]),
                     torch.tensor([[3.0, 4.0]]), torch.zeros(1, 2), torch.zeros(1, dtype=torch.long))
    a = task.scripted_action(s)
    # (v_max u - 0.9 v) / (a_max dt) = (6, 8) -> clipped; and (6, 8 - 4.5) -> clipped.
    torch.testing.assert_close(a[0], torch.tensor([[1.0, 1.0], [1.0, 1.0]]))
    task = get_task("vicsek", n_agents=2)
    h = torch.tensor([[[1.0, 0.0], [0.0, 1.0]]])
    s = VicsekState(torch.zeros(1, 2, 2), h, torch.zeros(1, dtype=torch.long))
    a = task.expert_action(s, torch.tensor([[0.1, 0.0]]))
    # Summed heading (1, 1): agent 0 turns +pi/4 (+ noise 0.1), agent 1 turns -pi/4.
    torch.testing.assert_close(a[0, :, 0], torch.tensor([math.pi / 4 + 0.1, -math.pi / 4]))


def test_cornering_law_by_hand():
    """Evader at (10, -5), pursuers at (10, 5) and (10, 20). The first's edge is y = 0 across the arena,
    midpoint (0, 0): it heads there, not straight down at the evader. The second's bisector y = 7.5
    lies beyond the first's: it bounds nothing, so that pursuer chases."""
    task = get_task("pursuit", n_agents=2)
    s = PursuitState(torch.tensor([[[10.0, 5.0], [10.0, 20.0]]]), torch.tensor([[[0.0, 0.0], [3.0, 0.0]]]),
                     torch.tensor([[10.0, -5.0]]), torch.zeros(1, 2), torch.zeros(1, dtype=torch.long))
    mid, length, shared = cell_edges(s.evader_pos, s.pos, task.half)
    assert shared.tolist() == [[True, False]]
    torch.testing.assert_close(mid[0, 0], torch.tensor([0.0, 0.0]))
    assert float(length[0, 0]) == pytest.approx(100.0)
    a = task.cornering_action(s)
    chase = task.scripted_action(s)
    torch.testing.assert_close(a[0, 1], chase[0, 1])
    # (v_max u - 0.9 v) / (a_max dt) with u = (-2, -1)/sqrt(5): (-8.9, -4.5), clipped.
    torch.testing.assert_close(a[0, 0], torch.tensor([-1.0, -1.0]))
    assert set(task.laws()) == {"scripted", "cornering"} and task.teacher == "cornering"
    assert set(get_task("rendezvous").laws()) == {"scripted"} and get_task("rendezvous").teacher == "scripted"


def test_cornering_beats_the_chase():
    """The cornering law captures the faster evader far more often and sooner than the chase
    (N = 5, 32 episodes: about 100% vs 60%, return -60 vs -220)."""
    task = get_task("pursuit", n_agents=5)
    chase = rollout(task, lambda s, o: task.scripted_action(s), 32, seed=3)
    corner = rollout(task, lambda s, o: task.cornering_action(s), 32, seed=3)
    assert corner.terminated.float().mean() >= chase.terminated.float().mean() + 0.2
    assert corner.returns.mean() >= chase.returns.mean() + 60.0


def test_vicsek_expert_sees_only_within_r_v():
    task = get_task("vicsek", n_agents=3, r_v=10.0)
    h = torch.tensor([[[1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]])
    pos = torch.tensor([[[0.0, 0.0], [5.0, 0.0], [30.0, 0.0]]])
    a = task.expert_action(VicsekState(pos, h, torch.zeros(1, dtype=torch.long)), torch.zeros(1, 3))
    # Agent 0 sees agent 1 only: summed heading (1, 1) -> +pi/4 > 0.7. Agent 2 sees itself: no turn.
    torch.testing.assert_close(a[0, :, 0], torch.tensor([math.pi / 4, -math.pi / 4, 0.0]))


@pytest.mark.parametrize("policy", ["scripted", "random"])
def test_policies_are_batched_and_bounded(task_name, policy):
    task = get_task(task_name, n_agents=6)
    gen = torch.Generator().manual_seed(5)
    s = random_state(task, gen, 40)
    act = task.scripted_action(s, gen) if policy == "scripted" else task.random_action(s, gen)
    assert act.shape == (40, 6, task.act_dim) and act.abs().max() <= 1.0
    assert act.abs().max() > 0.5
    # Batched means world-by-world identical (for the deterministic laws).
    if policy == "scripted" and torch.equal(task.scripted_action(s), task.scripted_action(s)):
        for i in (0, 17, 39):
            torch.testing.assert_close(task.scripted_action(select(s, slice(i, i + 1)))[0], act[i])


# Scripted vs random on the true return, a few episodes with fixed seeds (the figures of an earlier
# numpy prototype in brackets): rendezvous -26 vs -170 (-23 vs -176), pursuit N=10 -157 vs -497 (-86 vs -494),
# vicsek 297 vs 119 (297 vs 102). The margins below hold with plenty of room.
# formation -19 vs -106 at N = 5.
BEATS = {"rendezvous": (5, 100.0), "pursuit": (10, 150.0), "vicsek": (5, 100.0), "formation": (5, 50.0)}


@pytest.mark.parametrize("name", TASK_NAMES)
def test_scripted_beats_random(name):
    n, margin = BEATS.get(name, (5, 0.0))
    task = get_task(name, n_agents=n)
    eps = 16
    scripted = rollout(task, scripted_policy(task, torch.Generator().manual_seed(1)), eps, seed=11)
    rand = rollout(task, random_policy(task, torch.Generator().manual_seed(1)), eps, seed=11)
    assert scripted.returns.shape == (eps,) and (scripted.lengths <= task.horizon).all()
    s, r = scripted.returns.mean(), rand.returns.mean()
    assert s > r + margin, (float(s), float(r))
    if task.termination:
        assert scripted.terminated.float().mean() >= 0.5 and not rand.terminated.any()
        assert (scripted.lengths[~scripted.terminated] == task.horizon).all()
    else:
        assert (scripted.lengths == task.horizon).all() and not scripted.terminated.any()


# -- the auto-resetting vector env ------------------------------------------------------------


def test_vecenv_resets_exactly_the_finished_worlds():
    task = get_task("pursuit", n_agents=4)
    env = make("pursuit", num_envs=12, seed=0, n_agents=4)
    env.reset()
    gen = torch.Generator().manual_seed(2)
    # Worlds 1, 5, 9: captured this step; 0, 4, 8: time limit; the rest go on (see random_state).
    state = random_state(task, gen, 12)
    state = type(state)(**{**vars(state), "t": torch.where(torch.arange(12) % 4 == 0, task.horizon - 1,
                                                           torch.where(torch.arange(12) % 4 == 1, 7, 9))})
    env.state = state
    env._ret = torch.arange(12, dtype=torch.float32)  # returns accumulated so far
    action = random_actions(task, gen, 12)
    nxt, reward, term, trunc = task.step(state, action)
    out = env.step(action)
    done = term | trunc
    assert torch.equal(out.terminated, term) and torch.equal(out.truncated, trunc)
    assert torch.equal(torch.arange(12)[done] % 4 <= 1, torch.ones(int(done.sum()), dtype=torch.bool))
    assert done.sum() == 6 and term.sum() == 3
    torch.testing.assert_close(out.reward, reward)
    # The ended episodes' last observation and state, and their returns and lengths.
    torch.testing.assert_close(out.final_obs, task.observe(nxt))
    torch.testing.assert_close(out.final_global, task.global_state(nxt))
    torch.testing.assert_close(out.episode_return, torch.where(done, torch.arange(12.0) + reward[:, 0], 0.0))
    assert torch.equal(out.episode_length, torch.where(done, nxt.t, 0))
    # Finished worlds start afresh (t = 0, pursuers at rest inside [-45, 45]); the others carry on.
    assert (env.state.t[done] == 0).all() and torch.equal(env.state.t[~done], nxt.t[~done])
    assert (env.state.vel[done] == 0).all() and env.state.pos[done].abs().max() <= 45
    torch.testing.assert_close(env.global_state()[~done], task.global_state(nxt)[~done])
    assert not torch.allclose(env.global_state()[done], task.global_state(nxt)[done])
    torch.testing.assert_close(out.obs, task.observe(env.state))
    torch.testing.assert_close(out.obs[~done], out.final_obs[~done])
    # The running return restarts in the new episodes and goes on in the others.
    out2 = env.step(torch.zeros(12, 4, 2))
    ret2 = torch.where(done, 0.0, torch.arange(12.0) + reward[:, 0]) + out2.reward[:, 0]
    live2 = ~(out2.terminated | out2.truncated)
    torch.testing.assert_close(env._ret[live2], ret2[live2])


def test_vecenv_episode_accounting_over_a_horizon():
    env = make("rendezvous", num_envs=3, seed=1, n_agents=3, max_steps=5)
    env.reset()
    total = torch.zeros(3)
    for k in range(1, 11):
        out = env.step(torch.zeros(3, 3, 2))
        total += out.reward[:, 0]
        if k % 5 == 0:
            assert out.truncated.all() and torch.equal(out.episode_length, torch.full((3,), 5))
            torch.testing.assert_close(out.episode_return, total)
            total = torch.zeros(3)
            assert (env.state.t == 0).all()
        else:
            assert not out.truncated.any() and (out.episode_return == 0).all() and (out.episode_length == 0).all()


def test_vecenv_rejects_no_worlds():
    with pytest.raises(ValueError, match="num_envs"):
        make("vicsek", num_envs=0)


def test_task_traits_say_what_the_stages_branch_on():
    """The facts stages once keyed on task names: auto's expert, bodies no policy drives, what ends an episode."""
    from sgf_cli.config import PAPER_TASKS, TrainExpertConfig
    from stages.train_expert import which_expert

    auto = {name: which_expert(TrainExpertConfig(), get_task(name)) for name in PAPER_TASKS}
    assert auto == {"rendezvous": "mappo", "pursuit": "mappo", "vicsek": "scripted"}
    pursuit = get_task("pursuit", n_agents=3)
    assert pursuit.n_uncontrolled == 1 and pursuit.termination == "capture"
    assert pursuit.state_dim == 4 * (pursuit.n_agents + pursuit.n_uncontrolled)  # the evader is in the state
    for name in ("rendezvous", "vicsek"):
        assert get_task(name).n_uncontrolled == 0 and get_task(name).termination is None
