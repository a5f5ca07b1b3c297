"""Shared pieces of the property tests (hypothesis): one deterministic profile, and strategies for the states
and actions of any registered task, derived from its layouts and constants so that a new task is covered
without a line here.

How a state is generated (per world, per feature of the task's state layout):

* every vector feature whose name ends in ``pos`` is a set of points (the agents, an evader, ...), drawn
  together so that points of different features can coincide: anywhere, exactly on a wall, in a corner, a
  hair inside the wall / torus seam, on top of an earlier point, or at exactly one of the task's radii
  (constants named ``r_*`` or ``*radius``) from an earlier point, where the rules switch;
* a feature named ``heading`` holds unit vectors (the axes, the diagonals, any angle);
* every other vector is a velocity: zero, anywhere up to 1.5x the task's speed scale, exactly at it along an
  axis, far above it (the speed clip), or pointing out of the wall its point sits on;
* scalars and pseudoscalars are any number in [-10, 10].

A task with a ``min_image`` method lives on a torus. There the minimum image of an offset of exactly half the
arena is ambiguous (both signs are right, and no choice commutes with a reflection), and float32 rounding
in ``wrap`` can move a point a hair inside the seam onto it, so the generator keeps every pairwise offset at
least SEAM_GAP of the arena away from that tie; points on and across the seam themselves are kept.

TIES. ``wrap`` is not the identity on points already inside the torus (49.7 comes back as 49.699997), so a
transformed state is the exact image only to within an ulp, and where one agent sees two others at exactly
equal distances that ulp decides the nearest-first order: the two neighbour slots of the observation swap
(test_properties_symmetry.py::test_known_torus_tie_flip shows one). On a torus the generator therefore also
keeps the distances from any point to two others at different spots at least SEAM_GAP of the arena apart;
coincident agents (exact ties that stay exact) and the bounded tasks' ties are kept.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from sgf_cli.envs import TASKS, Task, get_task

TASK_NAMES = tuple(sorted(TASKS))  # from the registry: a fourth task is parametrized in automatically

# Deterministic (the examples depend only on the test function), no example database on disk, no deadline
# (a busy machine must not fail a test), small example counts: each file runs in seconds.
PROFILE = settings(derandomize=True, database=None, deadline=None, print_blob=False,
                   suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def props(max_examples: int) -> settings:
    return settings(PROFILE, max_examples=max_examples)


F32_EPS = float(np.finfo(np.float32).eps)
SEAM_GAP = 1e-3  # fraction of the arena

# -- tasks ----------------------------------------------------------------------------------------------


def small_task(name: str, n: int) -> Task:
    return get_task(name, n_agents=n)


def is_torus(task: Task) -> bool:
    return hasattr(task, "min_image")


def half_of(task: Task) -> float:
    return float(getattr(task, "half", task.params().get("arena", 100.0) / 2))


def radii(task: Task) -> list[float]:
    """The task's distance thresholds: constants named r_* or *radius that are finite and positive."""
    out = []
    for k, v in task.params().items():
        if (k.startswith("r_") or k.endswith("radius")) and isinstance(v, float) and math.isfinite(v) and v > 0:
            out.append(v)
    return out


def speed_scale(task: Task) -> float:
    """The largest speed constant (v_max, evader_speed, v0, ...), or 10."""
    speeds = [v for k, v in task.params().items()
              if isinstance(v, float) and math.isfinite(v) and (k.startswith("v") or "speed" in k)]
    return max(speeds, default=10.0)


# -- states ---------------------------------------------------------------------------------------------


def _f32(x: float) -> float:
    return float(np.float32(x))


def _coord(half: float) -> st.SearchStrategy[float]:
    return st.one_of(st.floats(-half, half, width=32), st.sampled_from([0.0, -half, half]))


@st.composite
def _point(draw, task: Task, earlier: list[tuple[float, float]]) -> tuple[float, float]:
    half = half_of(task)
    kinds = ["anywhere", "wall", "corner", "inside"] + (["same", "at_radius"] if earlier else [])
    kind = draw(st.sampled_from(kinds))
    coord = _coord(half)
    if kind == "anywhere":
        return draw(coord), draw(coord)
    if kind == "wall":
        side = draw(st.sampled_from([-half, half]))
        other = draw(coord)
        return (side, other) if draw(st.booleans()) else (other, side)
    if kind == "corner":
        return draw(st.sampled_from([-half, half])), draw(st.sampled_from([-half, half]))
    if kind == "inside":  # a hair (up to one step of travel) inside a wall / the seam
        gap = draw(st.floats(0.0, 0.5, width=32) | st.sampled_from([1e-6, 1e-4]))
        side = draw(st.sampled_from([-1.0, 1.0]))
        v = _f32(side * (half - gap))
        return (v, draw(coord)) if draw(st.booleans()) else (draw(coord), v)
    base = earlier[draw(st.integers(0, len(earlier) - 1))]
    if kind == "same":
        return base
    r = draw(st.sampled_from(radii(task) or [1.0]))
    angle = draw(st.sampled_from([0.0, math.pi / 2, math.pi / 4, math.pi, -3 * math.pi / 4])
                 | st.floats(-math.pi, math.pi))
    x, y = base[0] + r * math.cos(angle), base[1] + r * math.sin(angle)
    if not is_torus(task):
        x, y = min(max(x, -half), half), min(max(y, -half), half)
    return _f32(x), _f32(y)


def _clear_of_the_tie(task: Task, pts: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """On a torus: nudge points until no pairwise offset lies within SEAM_GAP of half the arena, and no
    point sees two others (at different spots) at distances within SEAM_GAP of each other (see TIES)."""
    arena, half = 2 * half_of(task), half_of(task)
    gap = SEAM_GAP * arena
    pts = [list(p) for p in pts]
    for _ in range(16 * len(pts) + 16):
        p = task.wrap(torch.tensor(pts, dtype=torch.float32))
        off = task.min_image(p[None, :, :] - p[:, None, :])  # [P, P, 2]
        bad = ((off.abs() - half).abs() < gap).nonzero().tolist()
        if bad:
            i, j, c = bad[0]
            pts[max(i, j)][c] = _f32(pts[max(i, j)][c] + 3 * gap)
            continue
        dist = off.double().square().sum(-1).sqrt()  # [P, P]
        same = (p[None, :, :] == p[:, None, :]).all(-1)
        near = ((dist[:, :, None] - dist[:, None, :]).abs() < gap) & ~same[:, :, None] & ~same[:, None, :]
        near &= ~same[None, :, :]  # j and k themselves at different spots
        ties = near.nonzero().tolist()
        if not ties:
            return [tuple(q) for q in pts]
        i, j, k = ties[0]
        pts[max(j, k)][0] = _f32(pts[max(j, k)][0] + 3 * gap)
    raise AssertionError("could not clear the ties")  # not reached for small N


def _positions(task: Task) -> list[str]:
    return [f.name for f in task.layouts.state.features if f.kind == "vector" and f.name.endswith("pos")]


@st.composite
def world_vector(draw, task: Task) -> list[float]:
    """One world's global state vector, in the task's state layout."""
    half, speed = half_of(task), speed_scale(task)
    feats = task.layouts.state.features
    pos_names = _positions(task)
    pts: list[tuple[float, float]] = []
    owner: dict[str, list[tuple[float, float]]] = {}
    for f in feats:
        if f.name in pos_names:
            start = len(pts)
            for _ in range(f.count):
                pts.append(draw(_point(task, pts)))
            owner[f.name] = pts[start:]
    if is_torus(task):
        pts = _clear_of_the_tie(task, pts)
        i = 0
        for f in feats:
            if f.name in pos_names:
                owner[f.name], i = pts[i:i + f.count], i + f.count
    out: list[float] = []
    for f in feats:
        if f.name in owner:
            out += [c for p in owner[f.name] for c in p]
        elif f.kind == "vector" and f.name.endswith("heading"):
            for _ in range(f.count):
                a = draw(st.sampled_from([0.0, math.pi / 2, math.pi, -math.pi / 2, math.pi / 4, -3 * math.pi / 4])
                         | st.floats(-math.pi, math.pi))
                out += [_f32(math.cos(a)), _f32(math.sin(a))]
        elif f.kind == "vector":
            linked = owner.get(f.name.replace("vel", "pos"), [])
            for k in range(f.count):
                kind = draw(st.sampled_from(["zero", "anywhere", "axis", "huge", "outward"]))
                if kind == "zero":
                    v = (0.0, 0.0)
                elif kind == "anywhere":
                    v = (draw(st.floats(-1.5 * speed, 1.5 * speed, width=32)),
                         draw(st.floats(-1.5 * speed, 1.5 * speed, width=32)))
                elif kind == "axis":
                    s = draw(st.sampled_from([-speed, speed]))
                    v = (s, 0.0) if draw(st.booleans()) else (0.0, s)
                elif kind == "huge":
                    v = (draw(st.floats(-100 * speed, 100 * speed, width=32)),
                         draw(st.floats(-100 * speed, 100 * speed, width=32)))
                else:  # out of the wall the point sits on (or anywhere, off the walls)
                    p = linked[k] if k < len(linked) else (0.0, 0.0)
                    mag = draw(st.floats(0.0, 1.5 * speed, width=32))
                    v = tuple(math.copysign(mag, c) if abs(c) >= half else 0.5 * mag for c in p)
                out += [_f32(v[0]), _f32(v[1])]
        else:
            out += [draw(st.floats(-10.0, 10.0, width=32)) for _ in range(f.dim)]
    assert len(out) == task.state_dim
    return out


@st.composite
def states(draw, task: Task, max_worlds: int = 3) -> Any:
    """A batch of 1..max_worlds states, clocks anywhere up to the last step before the time limit."""
    b = draw(st.integers(1, max_worlds))
    vec = torch.tensor([draw(world_vector(task)) for _ in range(b)], dtype=torch.float32)
    t = torch.tensor([draw(st.integers(0, task.horizon - 1) | st.just(task.horizon - 1)) for _ in range(b)])
    return task.state_from_vector(vec, t)


def actions(task: Task, b: int) -> st.SearchStrategy[torch.Tensor]:
    """Actions [b, N, act_dim], the box edges and beyond it (the clip is part of the dynamics)."""
    elem = st.sampled_from([-1.0, 1.0, 0.0, -1.5, 1.5]) | st.floats(-2.0, 2.0, width=32)
    n = b * task.n_agents * task.act_dim
    return st.lists(elem, min_size=n, max_size=n).map(
        lambda xs: torch.tensor(xs, dtype=torch.float32).reshape(b, task.n_agents, task.act_dim))


def repeat_state(task: Task, state: Any, k: int) -> Any:
    """The batch of worlds repeated k times (world i of copy c is row c * B + i)."""
    return task.state_from_vector(task.global_state(state).repeat(k, 1), state.t.repeat(k))


def assert_states_close(task: Task, s1: Any, s2: Any, pos_atol: float, atol: float) -> None:
    """Same clocks; positions equal within pos_atol (on a torus: modulo the arena), the rest within atol."""
    assert torch.equal(s1.t, s2.t)
    v1, v2 = task.global_state(s1), task.global_state(s2)
    lay = task.layouts.state.slices()
    for name, sl in lay.items():
        a, b = v1[:, sl], v2[:, sl]
        if name in _positions(task):
            d = task.min_image(a - b) if is_torus(task) else a - b
            torch.testing.assert_close(d, torch.zeros_like(d), rtol=0, atol=pos_atol, msg=lambda m, n=name: f"{n}: {m}")
        else:
            torch.testing.assert_close(a, b, rtol=1e-5, atol=atol, msg=lambda m, n=name: f"{n}: {m}")
