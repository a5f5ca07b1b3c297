"""Shared helpers: random states that reach the awkward places (walls, the torus seam, capture)."""

from __future__ import annotations

import math

import pytest
import torch

from sgf_cli.envs import TASKS, get_task

TASK_NAMES = tuple(TASKS)  # from the registry: a new task is parametrized in automatically


def _wall_points(gen: torch.Generator, b: int, n: int, half: float, v_max: float):
    """Positions uniform in the arena, about a third of the coordinates clipped exactly onto a wall,
    with velocities pointing out of the wall there (what the wall rule must cancel)."""
    pos = (torch.rand(b, n, 2, generator=gen) * 2 - 1) * half
    vel = (torch.rand(b, n, 2, generator=gen) * 2 - 1) * v_max
    at_wall = torch.rand(b, n, 2, generator=gen) < 0.35
    side = torch.where(torch.rand(b, n, 2, generator=gen) < 0.5, -1.0, 1.0)
    pos = torch.where(at_wall, side * half, pos)
    vel = torch.where(at_wall, side * vel.abs().clamp_min(0.5), vel)
    return pos, vel


def is_torus(task) -> bool:
    return hasattr(task, "min_image")


def random_state(task, gen: torch.Generator, b: int):
    """A batch of states in the task's own layout, built through state_from_vector: agents on a torus with
    headings (Vicsek), else point masses (positions and velocities), with an evader where the task has one."""
    n = task.n_agents
    t = torch.randint(0, task.horizon, (b,), generator=gen)
    t[: b // 4] = task.horizon - 1  # a quarter of the worlds reach the time limit in one step
    if is_torus(task):
        # Every agent within one step (0.5) of the seam of the torus, on either side, or anywhere.
        step = task.v0 * task.dt
        near = task.half - torch.rand(b, n, 2, generator=gen) * step
        side = torch.where(torch.rand(b, n, 2, generator=gen) < 0.5, -1.0, 1.0)
        anywhere = (torch.rand(b, n, 2, generator=gen) * 2 - 1) * task.half
        pos = torch.where(torch.rand(b, n, 2, generator=gen) < 0.7, side * near, anywhere)
        theta = (torch.rand(b, n, generator=gen) * 2 - 1) * math.pi
        heading = torch.stack([theta.cos(), theta.sin()], -1)
        vec = torch.cat([pos.reshape(b, -1), heading.reshape(b, -1)], -1)
        return task.state_from_vector(vec, t)
    pos, vel = _wall_points(gen, b, n, task.half, 1.2 * task.v_max)  # some above v_max: the speed clip
    if not task.n_uncontrolled:
        return task.state_from_vector(torch.cat([pos.reshape(b, -1), vel.reshape(b, -1)], -1), t)
    ev, ev_vel = _wall_points(gen, b, 1, task.half, task.evader_speed)
    ev, ev_vel = ev[:, 0], ev_vel[:, 0]
    # A quarter of the worlds have the evader cornered with a pursuer right beside it: capture in the step.
    close = torch.arange(b) % 4 == 1
    corner = torch.where(torch.rand(b, 2, generator=gen) < 0.5, -1.0, 1.0) * task.half
    ev[close], ev_vel[close] = corner[close], 0.0
    pos[close, 0] = corner[close] - corner[close].sign() * (0.2 + 0.4 * torch.rand(int(close.sum()), 2, generator=gen))
    vel[close, 0] = 0.0
    vec = torch.cat([pos.reshape(b, -1), vel.reshape(b, -1), ev, ev_vel], -1)
    return task.state_from_vector(vec, t)


def random_actions(task, gen: torch.Generator, b: int) -> torch.Tensor:
    """Actions in [-1.5, 1.5]: the clip to [-1, 1] is part of what is tested."""
    return (torch.rand(b, task.n_agents, task.act_dim, generator=gen) * 2 - 1) * 1.5


@pytest.fixture(params=TASK_NAMES)
def task_name(request) -> str:
    return request.param


def small_task(name: str, n: int = 6):
    return get_task(name, n_agents=n)
