"""`sgf record`: a run on robots (poses and the commands someone sent) -> demonstrations (design: Demo files).

The mocap stream is smoothed by a Gaussian kernel in time and sampled at the task's step dt; positions
are the control points in the sim frame, as deploy sees them. Velocities are backward differences of
those samples, v_k = (p_k - p_{k-1})/dt, because the task integrates p_{k+1} = p_k + v_{k+1} dt; the
actions then invert the velocity update, a_k = (v_{k+1} - (1 - c) v_k)/(a_max dt). So a recorded
transition replays through the task's dynamics exactly, up to the action clip [-1, 1] and the speed
clip v_max (both counted in the metadata). The commands actually received stay as an extra column.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from sgf_cli.data import DemoMeta, Demos
from sgf_cli.deploy.adapter import Frame, PointMassIntegrator, control_points
from sgf_cli.deploy.fleet_config import FleetConfig
from sgf_cli.envs import Task
from sgf_cli.envs.kinds import PointMass


class RecordError(ValueError):
    """The recording cannot be turned into demonstrations; the message says why."""


@dataclass(frozen=True)
class Recording:
    poses: list[np.ndarray]  # per robot [K_i, 4]: stamp, x, y, yaw (world frame)
    commands: list[np.ndarray]  # per robot [C_i, 4]: receive time (wall), linear.x, linear.y, angular.z
    clock_offset: float = 0.0  # median (receive wall time - stamp) of the poses: maps command times to stamps


def smooth_at(t: np.ndarray, stamps: np.ndarray, values: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian-kernel average of samples (stamps [M], values [M, F]) at times t [K] (zero phase).
    sigma 0, or a window with no samples (a dropout), falls back to linear interpolation."""
    lin = np.stack([np.interp(t, stamps, values[:, f]) for f in range(values.shape[1])], -1)
    if sigma <= 0:
        return lin
    out = lin.copy()
    lo = np.searchsorted(stamps, t - 3 * sigma)
    hi = np.searchsorted(stamps, t + 3 * sigma)
    for k in range(len(t)):
        if hi[k] - lo[k] >= 2:
            w = np.exp(-0.5 * ((stamps[lo[k]:hi[k]] - t[k]) / sigma) ** 2)
            out[k] = w @ values[lo[k]:hi[k]] / w.sum()
    return out


def sample(task: PointMass, fleet: FleetConfig, rec: Recording, smooth: float) -> dict[str, np.ndarray]:
    """Control points in the sim frame on the task's time grid: {'t', 'pos' [K, R, 2], 'yaw', 'cmd' [K, R, 3]}."""
    dt = task.dt
    good = []
    for i, p in enumerate(rec.poses):
        p = p[np.isfinite(p).all(-1)] if len(p) else p
        if len(p) < 4:
            raise RecordError(f"record: too few valid poses from {fleet.robots[i].name} ({len(p)})")
        good.append(p[np.argsort(p[:, 0], kind="stable")])
    t0 = max(p[0, 0] for p in good) + 2 * smooth
    t1 = min(p[-1, 0] for p in good) - 2 * smooth
    k = int(np.floor((t1 - t0) / dt)) + 1
    if k < 4:
        raise RecordError(f"record: only {max(t1 - t0, 0):.2f} s when every robot was tracked; need at least "
                          f"{3 * dt:.1f} s")
    t = t0 + dt * np.arange(k)
    xy = np.zeros((k, len(good), 2))
    yaw = np.zeros((k, len(good)))
    for i, p in enumerate(good):
        vals = np.stack([p[:, 1], p[:, 2], np.unwrap(p[:, 3])], -1)
        sm = smooth_at(t, p[:, 0], vals, smooth)
        xy[:, i], yaw[:, i] = sm[:, :2], sm[:, 2]
    scale = fleet.scale_for(task.arena / 2.0)
    frame = Frame(fleet.center, fleet.rotation, scale)
    diff = np.array([r.drive == "differential" and r.role == "agent" for r in fleet.robots])
    q, theta = frame.to_arena(xy.reshape(-1, 2), yaw.reshape(-1))
    cp = control_points(q, theta, fleet.offset, np.tile(diff, k)).reshape(k, -1, 2) * scale
    cmd = np.zeros((k, len(good), 3))
    for i, c in enumerate(rec.commands):
        if len(c):
            c = c[np.argsort(c[:, 0], kind="stable")]
            idx = np.searchsorted(c[:, 0] - rec.clock_offset, t, side="right") - 1
            cmd[:, i] = np.where((idx >= 0)[:, None], c[np.maximum(idx, 0), 1:], 0.0)
    return {"t": t, "pos": cp, "yaw": theta.reshape(k, -1), "cmd": cmd, "scale": np.asarray(scale)}


def to_demos(task: Task, fleet: FleetConfig, rec: Recording, producer: dict[str, Any], smooth: float = 0.05,
             source: str = "") -> tuple[Demos, dict[str, Any]]:
    """The recording as demonstrations of `task`, and a summary (clipped fractions, duration)."""
    if not isinstance(task, PointMass):  # rendezvous and pursuit are: their velocity update is inverted below
        raise RecordError(f"record: {task.name} has no point-mass dynamics to recover actions from")
    agents, evaders = fleet.agents, fleet.evaders
    n_ev = task.n_uncontrolled
    if len(agents) != task.n_agents or len(evaders) != n_ev:
        raise RecordError(f"record: {task.name} with {task.n_agents} agents needs {task.n_agents} agent robots and "
                          f"{n_ev} evader, the fleet has {len(agents)} and {len(evaders)}")
    g = sample(task, fleet, rec, smooth)
    pos, dt = g["pos"], task.dt
    vel = np.diff(pos, axis=0) / dt  # v_k for k = 1..K-1
    pos = pos[1:]
    parts = [pos[:, agents].reshape(len(pos), -1), vel[:, agents].reshape(len(pos), -1)]
    if n_ev:
        parts += [pos[:, evaders[0]], vel[:, evaders[0]]]
    states = np.concatenate(parts, -1)
    va = vel[:, agents]
    # a_k, k = 1..K-2: the action the task's velocity update needs for each recorded change of velocity
    raw = PointMassIntegrator.zeros(len(agents), dt, task.damping, task.a_max, task.v_max).invert(va[:-1], va[1:])
    action = np.clip(raw, -1.0, 1.0)
    rows = len(raw)
    s, s_next = states[:-1], states[1:]
    speed = np.linalg.norm(va[1:], axis=-1)
    # Episodes: split at the task's time limit (and at any capture), as collect would have.
    episode, step = np.zeros(rows, dtype=np.int64), np.zeros(rows, dtype=np.int32)
    ep, st = 0, 0
    with torch.no_grad():
        state = task.state_from_vector(torch.tensor(s, dtype=torch.float32))
        _, reward, terminated, _ = task.step(state, torch.tensor(action, dtype=torch.float32))
    term = terminated.numpy().copy()
    trunc = np.zeros(rows, dtype=bool)
    for k in range(rows):
        episode[k], step[k] = ep, st
        st += 1
        if term[k] or st >= task.horizon or k == rows - 1:
            trunc[k] = not term[k]
            ep, st = ep + 1, 0
    summary = {
        "rate_hz": 1.0 / dt, "scale": float(g["scale"]), "offset": fleet.offset, "smooth_s": smooth,
        "duration_s": float(g["t"][-1] - g["t"][0]), "robots": [r.name for r in fleet.robots],
        "source": source, "center": list(fleet.center), "rotation": fleet.rotation,
        "action_clipped": float((np.abs(raw) > 1.0).any(-1).mean()),
        "speed_clipped": float((speed > task.v_max).mean()),
        "max_abs_action": float(np.abs(raw).max()),
        "extra_columns": {"cmd": "[R, 3] per robot (fleet order): linear.x, linear.y, angular.z of the last command "
                                 "received before the state's time", "action_raw": "[N, 2] the recovered action "
                                 "before the clip to [-1, 1]"},
        "time_base": "mocap stamps; the states' times are t0 + dt * (step + episode offset)",
    }
    meta = DemoMeta.for_task(task, producer, episodes=int(episode.max()) + 1, rows=rows, recorded=summary)
    f32 = lambda x: torch.tensor(np.asarray(x), dtype=torch.float32)  # noqa: E731
    demos = Demos(meta=meta, episode=torch.from_numpy(episode), step=torch.from_numpy(step), state=f32(s),
                  action=f32(action), reward=reward.float().contiguous(), next_state=f32(s_next),
                  terminated=torch.from_numpy(term.astype(bool)), truncated=torch.from_numpy(trunc),
                  extra={"cmd": f32(g["cmd"][1:-1]), "action_raw": f32(raw)})
    return demos, summary
