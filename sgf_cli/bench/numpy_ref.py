"""The paper's three tasks one world at a time in numpy, agents vectorised inside a world: how the original
ma_envs steps, kept lean (float32 arrays, no per-agent objects). `sgf bench envs` sets their speed beside
the batched torch tasks, and the tests check that they compute the same dynamics.

A reference reads its constants from the torch task it mirrors, so the two cannot drift apart. A world
state is a tuple of arrays (plus the step count) for the same reason the original used plain attributes:
per-step Python overhead is part of what is measured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sgf_cli.envs.base import Task
from sgf_cli.envs.pursuit import Pursuit
from sgf_cli.envs.rendezvous import Rendezvous
from sgf_cli.envs.vicsek import Vicsek

F32 = np.float32
WALLS = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]], dtype=F32)

World = tuple[Any, ...]  # (arrays..., t)


def _point_mass(p: np.ndarray, v: np.ndarray, a: np.ndarray, task: Rendezvous | Pursuit):
    """design: Point-mass dynamics, as envs.base.point_mass_step."""
    v = (1.0 - task.damping) * v + (task.a_max * task.dt) * np.clip(a, -1.0, 1.0)
    speed2 = (v * v).sum(-1, keepdims=True)
    v = v * np.where(speed2 > task.v_max * task.v_max, task.v_max / np.sqrt(np.maximum(speed2, 1e-30)), 1.0)
    p = p + v * task.dt
    hit_hi, hit_lo = p > task.half, p < -task.half
    p = np.clip(p, -task.half, task.half)
    v = np.where((hit_hi & (v > 0)) | (hit_lo & (v < 0)), 0.0, v).astype(F32, copy=False)
    return p, v


def _offsets(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """rel [N, N, 2] (row i, column j: p_j - p_i) and the distances [N, N]."""
    rel = p[None, :, :] - p[:, None, :]
    return rel, np.sqrt(rel[..., 0] * rel[..., 0] + rel[..., 1] * rel[..., 1])


def _nearest_first(dist: np.ndarray) -> np.ndarray:
    """Index [N, N-1] of the other agents, nearest first, ties to the lower index."""
    n = dist.shape[0]
    masked = dist.copy()
    np.fill_diagonal(masked, np.inf)
    return np.argsort(masked, axis=1, kind="stable")[:, : n - 1]


def _neighbours(rel_p: np.ndarray, rel_v: np.ndarray, dist: np.ndarray, order: np.ndarray, r_c: float,
                v_max: float) -> np.ndarray:
    rows = np.arange(order.shape[0])[:, None]
    nb = np.concatenate([rel_p[rows, order] / r_c, rel_v[rows, order] / v_max, dist[rows, order][..., None] / r_c],
                        axis=-1)
    return nb.reshape(order.shape[0], -1)


def _uniform(rng: np.random.Generator, shape: tuple[int, ...], half: float) -> np.ndarray:
    return ((rng.random(shape, dtype=F32) * 2.0 - 1.0) * half).astype(F32, copy=False)


@dataclass(frozen=True)
class NumpyRendezvous:
    task: Rendezvous

    def reset(self, rng: np.random.Generator) -> World:
        pos = _uniform(rng, (self.task.n_agents, 2), self.task.init_half)
        return pos, np.zeros_like(pos), 0

    def step_observe(self, world: World, action: np.ndarray):
        """(next world, reward, terminated, truncated, observation of the next world): one distance matrix."""
        task, (pos, vel, t) = self.task, world
        n = task.n_agents
        a = np.clip(action, -1.0, 1.0)
        pos, vel = _point_mass(pos, vel, a, task)
        t += 1
        rel, dist = _offsets(pos)
        spread = np.minimum(dist, task.r_c).sum() / (n * (n - 1) * task.r_c)
        reward = -(spread + task.action_cost * (a * a).sum(-1).mean())
        return (pos, vel, t), float(reward), False, t >= task.max_steps, self._observe(pos, vel, rel, dist)

    def observe(self, world: World) -> np.ndarray:
        pos, vel, _ = world
        return self._observe(pos, vel, *_offsets(pos))

    def _observe(self, pos, vel, rel, dist) -> np.ndarray:
        task = self.task
        nb = _neighbours(rel, vel[None, :, :] - vel[:, None, :], dist, _nearest_first(dist), task.r_c, task.v_max)
        return np.concatenate([pos / task.half, vel / task.v_max, nb], axis=-1)


def evader_direction(evader: np.ndarray, pursuers: np.ndarray, half: float, sense: float = math.inf) -> np.ndarray:
    """The 'line of control' heading of envs.pursuit.evader_direction for one world: evader [2], pursuers [N, 2]."""
    xi_all = pursuers - evader
    dist = np.sqrt((xi_all * xi_all).sum(-1))
    seen = dist <= sense
    if not seen.any():
        return np.zeros(2, dtype=F32)
    c = int(np.argmin(np.where(seen, dist, np.inf)))
    xi = xi_all[c]
    if np.abs(xi).max() == 0:  # a pursuer exactly on the evader: no bisector, stay put
        return np.zeros(2, dtype=F32)
    dxi = max(dist[c], F32(1e-12))
    eta_h = xi / dxi
    eta_v = np.array([-eta_h[1], eta_h[0]], dtype=F32)
    m = evader + 0.5 * xi
    # Half-planes n.x <= b: bisectors against the other sensed pursuers (c's twins left out), then the walls.
    normals = np.concatenate([xi_all, WALLS])
    bounds = np.concatenate([(xi_all * (evader + 0.5 * xi_all)).sum(-1), np.full(4, half, dtype=F32)])
    active = np.concatenate([seen & ~(xi_all == xi).all(-1), np.ones(4, dtype=bool)])
    slope = (normals * eta_v).sum(-1)
    room = bounds - (normals * m).sum(-1)
    eps = 1e-9
    t_ratio = room / np.where(np.abs(slope) > eps, slope, 1.0)
    t_hi = max(np.where(active & (slope > eps), t_ratio, np.inf).min(), 0.0)
    t_lo = min(np.where(active & (slope < -eps), t_ratio, -np.inf).max(), 0.0)
    edge, l = t_hi - t_lo, -t_lo
    alpha_h = -0.5 * edge
    alpha_v = (l * l - (edge - l) ** 2) / (2.0 * dxi)
    d = alpha_h * eta_h - alpha_v * eta_v
    return (d / max(math.sqrt(alpha_h**2 + alpha_v**2), 1e-12)).astype(F32)


@dataclass(frozen=True)
class NumpyPursuit:
    task: Pursuit

    def reset(self, rng: np.random.Generator) -> World:
        pos = _uniform(rng, (self.task.n_agents, 2), self.task.init_half)
        ev = _uniform(rng, (2,), self.task.init_half)
        return pos, np.zeros_like(pos), ev, np.zeros_like(ev), 0

    def step_observe(self, world: World, action: np.ndarray):
        task, (pos, vel, ev, _, t) = self.task, world
        heading = evader_direction(ev, pos, task.half, task.sense_radius)  # the evader moves first
        ev_next = np.clip(ev + (task.evader_speed * task.dt) * heading, -task.half, task.half)
        ev_vel = (ev_next - ev) / task.dt
        pos, vel = _point_mass(pos, vel, action, task)
        t += 1
        to_e = ev_next - pos
        e_dist = np.sqrt((to_e * to_e).sum(-1))
        d_min = e_dist.min()
        terminated = bool(d_min < task.capture_radius)
        nxt = (pos, vel, ev_next, ev_vel, t)
        return (nxt, -min(float(d_min), task.r_o) / task.r_o, terminated,
                t >= task.max_steps and not terminated, self._observe(nxt, to_e, e_dist))

    def observe(self, world: World) -> np.ndarray:
        to_e = world[2] - world[0]
        return self._observe(world, to_e, np.sqrt((to_e * to_e).sum(-1)))

    def _observe(self, world: World, to_e: np.ndarray, e_dist: np.ndarray) -> np.ndarray:
        task, (pos, vel, _, ev_vel, _) = self.task, world
        rel, dist = _offsets(pos)
        nb = _neighbours(rel, vel[None, :, :] - vel[:, None, :], dist, _nearest_first(dist), task.r_c, task.v_max)
        return np.concatenate([pos / task.half, vel / task.v_max, to_e / task.r_o, (ev_vel - vel) / task.v_max,
                               e_dist[:, None] / task.r_o, nb], axis=-1)


@dataclass(frozen=True)
class NumpyVicsek:
    task: Vicsek

    def reset(self, rng: np.random.Generator) -> World:
        n, half = self.task.n_agents, self.task.half
        theta = (rng.random(n, dtype=F32) * 2.0 - 1.0) * F32(math.pi)
        return self._wrap(_uniform(rng, (n, 2), half)), np.stack([np.cos(theta), np.sin(theta)], -1), 0

    def _wrap(self, p: np.ndarray) -> np.ndarray:
        return np.remainder(p + self.task.half, self.task.arena) - self.task.half

    def _min_image(self, d: np.ndarray) -> np.ndarray:
        return d - self.task.arena * np.round(d / self.task.arena)

    def step_observe(self, world: World, action: np.ndarray):
        task, (pos, heading, t) = self.task, world
        turn = (math.pi * task.dt) * np.clip(action[:, 0], -1.0, 1.0)
        c, s = np.cos(turn), np.sin(turn)
        hx, hy = heading[:, 0], heading[:, 1]
        h = np.stack([c * hx - s * hy, s * hx + c * hy], -1)
        h = h / np.sqrt((h * h).sum(-1, keepdims=True))
        pos = self._wrap(pos + (task.v0 * task.dt) * h)
        t += 1
        mean = h.mean(0)
        nxt = (pos, h, t)
        return nxt, float(np.sqrt((mean * mean).sum())), False, t >= task.max_steps, self.observe(nxt)

    def observe(self, world: World) -> np.ndarray:
        task, (pos, heading, _) = self.task, world
        rel = self._min_image(pos[None, :, :] - pos[:, None, :])
        dist = np.sqrt(rel[..., 0] * rel[..., 0] + rel[..., 1] * rel[..., 1])
        order = _nearest_first(dist)
        rows = np.arange(order.shape[0])[:, None]
        nb = np.concatenate([rel[rows, order] / task.r_v, heading[order], dist[rows, order][..., None] / task.r_v],
                            axis=-1)
        return np.concatenate([heading, nb.reshape(order.shape[0], -1)], axis=-1)


NumpyReference = NumpyRendezvous | NumpyPursuit | NumpyVicsek
REFERENCES: dict[type[Task], type] = {Rendezvous: NumpyRendezvous, Pursuit: NumpyPursuit, Vicsek: NumpyVicsek}


def numpy_reference(task: Task) -> NumpyReference | None:
    """The one-world numpy version of a torch task, with the same constants; None for a task without one (its
    exact class: a task built on another's is another task)."""
    ref = REFERENCES.get(type(task))
    return None if ref is None else ref(task)


def mlp_forward(weights: list[tuple[np.ndarray, np.ndarray]], x: np.ndarray) -> np.ndarray:
    """The bench's tanh MLP in numpy: weights [(W [in, out], b [out]), ...], tanh between layers."""
    for k, (w, b) in enumerate(weights):
        x = x @ w + b
        if k < len(weights) - 1:
            x = np.tanh(x)
    return x
