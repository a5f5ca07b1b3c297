"""Property tests (hypothesis) of the symmetry layer and of every registered task's equivariance.

What the example tests (test_symmetry.py, test_equivariance.py) check on fixed layouts and seeded random
states, these check on generated ones: any layout and any D_n (rho is a homomorphism, rho(identity) = I,
rho(g^-1) = rho(g)^-1 = rho(g)^T, transform composes), every task of the registry at any small N (its own
layouts, the group acting on its states, observe / step / step_observe / the deterministic laws commuting with
every element), on states that sit exactly on walls and corners, a hair inside the torus seam, on top of each
other and at exactly the task's radii (tests/property_support.py).

Tolerances. D4's matrices are exactly 0 and +-1 in float32, so rho(g) only permutes and negates coordinates,
which is exact, and the dynamics are written from operations that commute with that (sums of two squares,
odd functions, clips by symmetric boxes): most quantities agree bit for bit. What does not is rounding that
depends on the sign or order of the coordinates: torch's 2-vector `norm` and the torus `wrap`
(remainder(p + L/2, L) - L/2 rounds p and -p differently). Each costs a few float32 roundings of its
scale, so observations, rewards and velocities (O(1) to O(v_max)) are compared at rtol = atol = 1e-5
(~100 ulp at 1), positions at POS_ULPS float32 ulps of the arena, modulo the arena on a torus.
"""

from __future__ import annotations

import pytest
import torch
from hypothesis import Phase, given, settings
from hypothesis import strategies as st
from property_support import (
    F32_EPS,
    TASK_NAMES,
    actions,
    assert_states_close,
    half_of,
    is_torus,
    props,
    radii,
    repeat_state,
    small_task,
    speed_scale,
    states,
)

from sgf_cli.envs import get_task
from sgf_cli.symmetry import Feature, Layout, dihedral

POS_ULPS = 16
ATOL = 1e-5

# -- layouts and their representations -------------------------------------------------------------------

KINDS = ("scalar", "vector", "pseudoscalar")


@st.composite
def layouts(draw, max_features: int = 6) -> Layout:
    kinds = draw(st.lists(st.tuples(st.sampled_from(KINDS), st.integers(0, 3)), max_size=max_features))
    return Layout(tuple(Feature(f"f{i}", k, c) for i, (k, c) in enumerate(kinds)))


def check_homomorphism(layout: Layout, n: int, dtype: torch.dtype, atol: float) -> None:
    group = dihedral(n)
    rho = layout.rep(group, dtype)
    d = layout.dim
    assert rho.shape == (group.order, d, d) and rho.dtype == dtype
    eye = torch.eye(d, dtype=dtype)
    torch.testing.assert_close(rho[0], eye, rtol=0, atol=0)  # the identity acts as the identity, exactly
    cayley = torch.as_tensor(group.cayley)
    products = torch.einsum("gij,hjk->ghik", rho, rho)  # rho(g) rho(h) for every pair
    torch.testing.assert_close(products, rho[cayley], rtol=0, atol=atol)  # = rho(g h)
    inv = torch.as_tensor(group.inverses)
    torch.testing.assert_close(rho[inv], rho.transpose(1, 2), rtol=0, atol=atol)  # rho(g^-1) = rho(g)^T
    torch.testing.assert_close(torch.einsum("gij,gjk->gik", rho, rho[inv]), eye.expand_as(rho), rtol=0, atol=atol)


@props(60)
@given(layouts(), st.integers(1, 8))
def test_rep_is_a_homomorphism_of_any_layout_and_any_dihedral_group(layout, n):
    check_homomorphism(layout, n, torch.float64, atol=1e-12)


@props(30)
@given(layouts(), st.sampled_from([1, 2, 4]))
def test_the_square_groups_act_exactly_in_float32(layout, n):
    """D1, D2, D4 (the subgroups of the arena's D4) have entries 0, +-1: float32 products are exact."""
    check_homomorphism(layout, n, torch.float32, atol=0.0)


@props(40)
@given(layouts(), st.integers(1, 8), st.data())
def test_transform_composes_and_accepts_one_element_per_sample(layout, n, data):
    group = dihedral(n)
    rows = data.draw(st.integers(1, 6))
    x = torch.randn(rows, 3, layout.dim, dtype=torch.float64, generator=torch.Generator().manual_seed(rows))
    g = torch.tensor(data.draw(st.lists(st.integers(0, group.order - 1), min_size=rows, max_size=rows)))
    h = torch.tensor(data.draw(st.lists(st.integers(0, group.order - 1), min_size=rows, max_size=rows)))
    gh = torch.as_tensor(group.cayley)[g, h]
    once = layout.transform(x, group, gh[:, None])
    twice = layout.transform(layout.transform(x, group, h[:, None]), group, g[:, None])
    torch.testing.assert_close(twice, once, rtol=0, atol=1e-12)  # rho(g)(rho(h) x) = rho(gh) x
    for r in range(rows):  # one element per sample = that element alone
        torch.testing.assert_close(once[r], layout.transform(x[r], group, int(gh[r])), rtol=0, atol=1e-12)
    back = layout.transform(once, group, torch.as_tensor(group.inverses)[gh][:, None])
    torch.testing.assert_close(back, x, rtol=0, atol=1e-12)


def test_empty_layout_per_sample_transform():
    """What the property found: a Layout may have no features or only count-0 ones (Feature allows count 0),
    and transform with one element index worked on it, but with a tensor of indices it raised (a reshape
    with -1, which torch cannot infer for a last axis of 0). It now reshapes with the row count."""
    layout, group = Layout(()), dihedral(4)
    x = torch.zeros(3, 0)
    assert layout.transform(x, group, 1).shape == (3, 0)
    assert layout.transform(x, group, torch.tensor([0, 1, 2])).shape == (3, 0)


@props(40)
@given(layouts())
def test_layout_json_round_trip(layout):
    assert Layout.from_json(layout.to_json()) == layout
    sl = layout.slices()
    assert sum(s.stop - s.start for s in sl.values()) == layout.dim


# -- every registered task -------------------------------------------------------------------------------


@pytest.mark.parametrize("name", TASK_NAMES)
@props(15)
@given(n=st.integers(2, 7))
def test_task_layouts_are_representations_of_its_group(name, n):
    """The three layouts each task declares, under its own group, in float32: exact."""
    task = small_task(name, n)
    for layout in (task.layouts.state, task.layouts.obs, task.layouts.action):
        check_homomorphism(layout, task.group.n, torch.float32, atol=0.0)
    assert (task.state_dim, task.obs_dim, task.act_dim) == (
        task.layouts.state.dim, task.layouts.obs.dim, task.layouts.action.dim)


def _case(data, name: str, max_n: int = 5):
    task = small_task(name, data.draw(st.integers(2, max_n), label="n_agents"))
    state = data.draw(states(task), label="state")
    b = state.t.shape[0]
    action = data.draw(actions(task, b), label="action")
    return task, state, action, b


def _pos_atol(task) -> float:
    return POS_ULPS * F32_EPS * 2 * half_of(task)


def _every_element(task, state, b):
    """The worlds repeated once per group element, and the element of each row."""
    order = task.group.order
    return repeat_state(task, state, order), torch.arange(order).repeat_interleave(b)


@pytest.mark.parametrize("name", TASK_NAMES)
@props(40)
@given(data=st.data())
def test_the_group_acts_on_states(name, data):
    """transform_state is a group action: identity, g(h s) = (gh) s, g^-1 (g s) = s."""
    task, state, _, b = _case(data, name)
    group = task.group
    big, gs = _every_element(task, state, b)
    hs = torch.tensor(data.draw(st.lists(st.integers(0, group.order - 1), min_size=len(gs), max_size=len(gs)),
                                label="h"))
    atol = _pos_atol(task)
    assert_states_close(task, task.transform_state(state, 0), state, atol, 0.0)
    twice = task.transform_state(task.transform_state(big, hs), gs)
    once = task.transform_state(big, torch.as_tensor(group.cayley)[gs, hs])
    assert_states_close(task, twice, once, atol, 0.0)
    back = task.transform_state(task.transform_state(big, gs), torch.as_tensor(group.inverses)[gs])
    assert_states_close(task, back, big, atol, 0.0)
    if is_torus(task):  # wrapped positions stay on the torus
        sl = task.layouts.state.slices()["pos"]
        assert task.global_state(twice)[:, sl].abs().max() <= half_of(task)


@pytest.mark.parametrize("name", TASK_NAMES)
@props(60)
@given(data=st.data())
def test_observe_commutes_with_every_element(name, data):
    """observe(g s) = rho_obs(g) observe(s) for every g of the task's group."""
    task, state, _, b = _case(data, name)
    big, gs = _every_element(task, state, b)
    o1 = task.observe(task.transform_state(big, gs))
    o2 = task.layouts.obs.transform(task.observe(big), task.group, gs[:, None])
    assert o1.shape == (len(gs), task.n_agents, task.obs_dim)
    assert torch.isfinite(o1).all()
    torch.testing.assert_close(o1, o2, rtol=1e-5, atol=ATOL)


@pytest.mark.parametrize("name", TASK_NAMES)
@props(60)
@given(data=st.data())
def test_step_commutes_with_every_element(name, data):
    """step(g s, g a) = g step(s, a): the next state, and the same reward, termination and truncation."""
    task, state, action, b = _case(data, name)
    big, gs = _every_element(task, state, b)
    big_a = action.repeat(task.group.order, 1, 1)
    s1, r1, te1, tr1 = task.step(task.transform_state(big, gs), task.transform_action(big_a, gs))
    s2, r2, te2, tr2 = task.step(big, big_a)
    assert_states_close(task, s1, task.transform_state(s2, gs), _pos_atol(task), ATOL * 10)
    torch.testing.assert_close(r1, r2, rtol=1e-5, atol=ATOL)
    assert torch.equal(te1, te2) and torch.equal(tr1, tr2)


@pytest.mark.parametrize("name", TASK_NAMES)
@props(30)
@given(data=st.data())
def test_step_observe_is_step_then_observe(name, data):
    """The shared-geometry fast path gives exactly what step and observe give."""
    task, state, action, _ = _case(data, name)
    nxt, r, te, tr, obs = task.step_observe(state, action)
    nxt2, r2, te2, tr2 = task.step(state, action)
    assert torch.equal(task.global_state(nxt), task.global_state(nxt2)) and torch.equal(nxt.t, nxt2.t)
    assert torch.equal(r, r2) and torch.equal(te, te2) and torch.equal(tr, tr2)
    assert torch.equal(obs, task.observe(nxt2))


@pytest.mark.parametrize("name", TASK_NAMES)
@props(30)
@given(data=st.data())
def test_deterministic_laws_commute_with_every_element(name, data):
    """Every law that draws no noise (the same action under two generators) is equivariant:
    law(g s) = rho_action(g) law(s). Noisy laws (Vicsek's) are covered by their noise-free rule in
    test_equivariance.py."""
    task, state, _, b = _case(data, name)
    big, gs = _every_element(task, state, b)
    for law_name, law in task.laws().items():
        a = law(big, torch.Generator().manual_seed(1))
        if not torch.equal(a, law(big, torch.Generator().manual_seed(2))):
            continue
        ag = law(task.transform_state(big, gs), torch.Generator().manual_seed(1))
        torch.testing.assert_close(ag, task.transform_action(a, gs), rtol=1e-5, atol=ATOL,
                                   msg=lambda m, n=law_name: f"{n}: {m}")


@pytest.mark.xfail(strict=True, reason="known, not fixed: Vicsek's wrap moves in-range points by an ulp "
                   "(49.7 -> 49.699997), which decides exact distance ties in the nearest-first order")
def test_known_torus_tie_flip():
    """What the property found on the torus, kept as an example. Agent 1 at (0, -49.7) sees agents 0 and 2
    at exactly 49.7; rotated by 270 degrees, agent 2's x = -49.7 maps to y = +49.7, which wrap returns as
    49.699997, so agent 2 becomes the nearer neighbour and the two neighbour slots swap (an error of
    49.7 / r_v = 0.497 in the observation). Exactly equal distances are measure zero in collected
    demonstrations; a fix (a wrap that is exact inside the arena) changes Vicsek's dynamics at the ulp
    level, so it is left to a deliberate change. When it is fixed this test XPASSes: drop the xfail and
    the tie clearing in property_support.py."""
    task = small_task("vicsek", 3)
    pos = torch.tensor([[[0.0, 0.0], [0.0, -49.7], [-49.7, -49.7]]])
    heading = torch.tensor([[[1.0, 0.0]] * 3])
    state = task.state_from_vector(torch.cat([pos.reshape(1, -1), heading.reshape(1, -1)], -1))
    o1 = task.observe(task.transform_state(state, 3))
    o2 = task.layouts.obs.transform(task.observe(state), task.group, 3)
    torch.testing.assert_close(o1, o2, rtol=1e-5, atol=ATOL)


@pytest.mark.xfail(strict=True, reason="known, not fixed: Pursuit.step measures the capture distance with "
                   "torch's norm, which rounds (x, y) and (y, x) differently")
def test_known_capture_flip_at_the_capture_radius():
    """Found by a directed search after the zero-tolerance run of the step property showed Pursuit's rewards
    1 ulp apart: the step computes d_min with `.norm(dim=-1)` (control_edge avoids it for this reason),
    so where the next state's pursuer-evader distance lies within an ulp of capture_radius, a world and
    its image under a 90-degree rotation or a diagonal reflection disagree on `terminated`. Here the
    evader senses nobody (sense_radius 1.9) and stays put, and pursuer 0 ends at offset
    (-0.19963264, 0.9798708): |.| < 1 one way, not the other. About 1% of states built on that boundary
    flip; in collected demos it is measure zero. The fix (sqrt of the sum of squares) changes Pursuit's
    rewards at the ulp level, so it is left to a deliberate change; when made, this XPASSes."""
    task = get_task("pursuit", n_agents=2, sense_radius=1.9)
    vec = torch.tensor([[-20.349811553955078, 10.83881664276123, 45.0, 45.0, 1.996326208114624, -9.798707962036133,
                         0.0, 0.0, -19.950546264648438, 8.879075050354004, 0.0, 0.0]])
    action = torch.tensor([[[0.19963261485099792, -0.9798707962036133], [0.0, 0.0]]])
    state = task.state_from_vector(vec)
    _, _, te, _ = task.step(state, action)
    for g in range(task.group.order):
        _, _, te_g, _ = task.step(task.transform_state(state, g), task.transform_action(action, g))
        assert torch.equal(te_g, te), f"g = {g}"


def _points(task, state) -> torch.Tensor:
    """Every point of the state's position features, [B, P, 2]."""
    v, sl = task.global_state(state), task.layouts.state.slices()
    return torch.cat([v[:, sl[f]].reshape(v.shape[0], -1, 2) for f in _pos_features(task)], 1)


def _pos_features(task) -> list[str]:
    return [f.name for f in task.layouts.state.features if f.kind == "vector" and f.name.endswith("pos")]


@pytest.mark.parametrize("name", TASK_NAMES)
def test_the_generator_reaches_the_awkward_places(name):
    """The strategies do produce what the properties are meant to cover (else they would pass vacuously)."""
    task = small_task(name, 4)
    half = half_of(task)
    checks = {
        "a point exactly on a wall / the seam": lambda s: bool((_points(task, s).abs() == half).any()),
        "a corner": lambda s: bool((_points(task, s).abs() == half).all(-1).any()),
        "coincident points": lambda s: bool(
            ((_points(task, s)[:, :, None] == _points(task, s)[:, None]).all(-1).sum((1, 2))
             > _points(task, s).shape[1]).any()),
        "a point a hair inside": lambda s: bool(((half - _points(task, s).abs()) < 1e-3).logical_and(
            _points(task, s).abs() < half).any()),
        "the last step before the time limit": lambda s: bool((s.t == task.horizon - 1).any()),
    }
    sl = task.layouts.state.slices()
    speeds = [f.name for f in task.layouts.state.features
              if f.kind == "vector" and f.name not in _pos_features(task) and not f.name.endswith("heading")]
    for f in speeds:
        checks[f"{f} above the speed clip"] = lambda s, f=f: bool(
            (task.global_state(s)[:, sl[f]].reshape(-1, 2).norm(dim=-1) > speed_scale(task) * 1.5).any())
    if not is_torus(task) and radii(task):
        r = min(radii(task))
        checks[f"two points at exactly r = {r}"] = lambda s: bool(
            ((torch.cdist(_points(task, s).double(), _points(task, s).double()) - r).abs() < 1e-5).any())
    hits: set[str] = set()

    @settings(props(120), phases=[Phase.generate])  # generate only: nothing fails here, so nothing to shrink
    @given(states(task))
    def sample(state):
        hits.update(label for label, pred in checks.items() if label not in hits and pred(state))

    sample()
    assert hits == set(checks), f"never generated: {sorted(set(checks) - hits)}"
