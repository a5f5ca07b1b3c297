"""The tasks' observations in numpy, for the robot-side host (no torch).

A twin here mirrors `Task.observe` exactly for every task that sgf_cli.task_names.FLEET_TWINS maps to it (the
tests compare them on random states, and deploy re-checks the exported policy's recorded states against it
before anything moves); a fleet runs only those tasks. Some scripted laws have numpy twins too; the others run
as the task's own (torch). A task is given as its parameter dict with its name, as written into policy.json.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from sgf_cli.task_names import FLEET_TWINS

DEPLOYABLE = tuple(FLEET_TWINS)
POINT_MASS = ("n_agents", "arena", "dt", "damping", "a_max", "v_max", "r_c")


class TaskSpecError(ValueError):
    """The task cannot be deployed, or its parameters are incomplete."""


@dataclass(frozen=True)
class Twin:
    """Point masses (design: Point-mass dynamics) that observe their own position and velocity, then each
    evader relative to them (pursuit's features), then the other agents nearest first (rendezvous's)."""

    evaders: int = 0  # bodies after the agents in the state vector, which no policy drives: prey robots
    need: tuple[str, ...] = POINT_MASS  # the task constants the fleet reads


TWINS = {"point_masses": Twin(), "pursuit": Twin(1, POINT_MASS + ("r_o", "evader_speed"))}


def twin(task: dict[str, Any]) -> Twin:
    name = task.get("name")
    if name not in FLEET_TWINS:
        raise TaskSpecError(f"task: {name!r} cannot be deployed on a fleet; deployable: {', '.join(DEPLOYABLE)}")
    return TWINS[FLEET_TWINS[name]]


def check_task(task: dict[str, Any]) -> None:
    for key in twin(task).need:
        if key not in task:
            raise TaskSpecError(f"task.{key}: missing from the task parameters of {task['name']}")


def evaders(task: dict[str, Any]) -> int:
    """The task's prey robots: none for a task no fleet runs."""
    return twin(task).evaders if task.get("name") in FLEET_TWINS else 0


def state_dim(task: dict[str, Any]) -> int:
    return 4 * int(task["n_agents"]) + 4 * evaders(task)


def obs_dim(task: dict[str, Any]) -> int:
    return 4 + 5 * (int(task["n_agents"]) - 1) + 5 * evaders(task)


def state_vector(task: dict[str, Any], pos: np.ndarray, vel: np.ndarray, evader_pos: np.ndarray | None = None,
                 evader_vel: np.ndarray | None = None) -> np.ndarray:
    """[state_dim] in the task's state layout: agents' positions, velocities, then the evader's."""
    parts = [np.asarray(pos, dtype=float).reshape(-1), np.asarray(vel, dtype=float).reshape(-1)]
    if evaders(task):
        parts += [np.asarray(evader_pos, dtype=float).reshape(2), np.asarray(evader_vel, dtype=float).reshape(2)]
    return np.concatenate(parts)


def split(task: dict[str, Any], vec: np.ndarray):
    """[B, state_dim] -> (pos [B,N,2], vel [B,N,2], evader_pos [B,2] | None, evader_vel | None)."""
    vec = np.asarray(vec, dtype=float)
    b, n = vec.shape[0], int(task["n_agents"])
    pos, vel = vec[:, : 2 * n].reshape(b, n, 2), vec[:, 2 * n : 4 * n].reshape(b, n, 2)
    if evaders(task):
        return pos, vel, vec[:, 4 * n : 4 * n + 2], vec[:, 4 * n + 2 : 4 * n + 4]
    return pos, vel, None, None


def _neighbours(pos: np.ndarray, vel: np.ndarray, r_c: float, v_max: float) -> np.ndarray:
    b, n = pos.shape[:2]
    rel_p = pos[:, None, :, :] - pos[:, :, None, :]  # [b, i, j] = p_j - p_i
    rel_v = vel[:, None, :, :] - vel[:, :, None, :]
    dist = np.linalg.norm(rel_p, axis=-1)
    masked = np.where(np.eye(n, dtype=bool), np.inf, dist)
    order = np.argsort(masked, axis=-1, kind="stable")[..., : n - 1]
    take = lambda x: np.take_along_axis(x, order[..., None], axis=2)  # noqa: E731
    nb = np.concatenate([take(rel_p) / r_c, take(rel_v) / v_max,
                         np.take_along_axis(dist, order, axis=-1)[..., None] / r_c], axis=-1)
    return nb.reshape(b, n, -1)


def observe(task: dict[str, Any], vec: np.ndarray) -> np.ndarray:
    """[B, state_dim] -> [B, N, obs_dim] float32, as Task.observe."""
    pos, vel, ev, ev_vel = split(task, vec)
    half, v_max, r_c = task["arena"] / 2.0, task["v_max"], task["r_c"]
    own = [pos / half, vel / v_max]
    if ev is not None:
        r_o = task["r_o"]
        e_rel = ev[:, None, :] - pos
        own += [e_rel / r_o, (ev_vel[:, None, :] - vel) / v_max, np.linalg.norm(e_rel, axis=-1, keepdims=True) / r_o]
    return np.concatenate(own + [_neighbours(pos, vel, r_c, v_max)], axis=-1).astype(np.float32)


def _to_centroid(task: dict[str, Any], pos: np.ndarray, vel: np.ndarray, ev: np.ndarray | None) -> np.ndarray:
    return np.clip(0.5 * (pos.mean(1, keepdims=True) - pos) - 0.2 * vel, -1.0, 1.0)


def _chase(task: dict[str, Any], pos: np.ndarray, vel: np.ndarray, ev: np.ndarray) -> np.ndarray:
    to_e = ev[:, None, :] - pos
    u = to_e / np.maximum(np.linalg.norm(to_e, axis=-1, keepdims=True), 1e-9)
    return np.clip((task["v_max"] * u - (1.0 - task["damping"]) * vel) / (task["a_max"] * task["dt"]), -1.0, 1.0)


# The numpy twins of the tasks' `scripted_action`: the PD law to the centroid, the velocity-steering chase.
LAWS: dict[str, Callable[..., np.ndarray]] = {"rendezvous": _to_centroid, "pursuit": _chase}


def scripted_action(task: dict[str, Any], vec: np.ndarray) -> np.ndarray:
    """[B, state_dim] -> [B, N, 2], as Task.scripted_action; KeyError for a task whose law has no twin here."""
    pos, vel, ev, _ = split(task, vec)
    return LAWS[task["name"]](task, pos, vel, ev)
