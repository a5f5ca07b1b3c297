"""A deploy run's metrics; the paper's real-robot metric is computed the same way in simulation and on robots
(lower is better).

Rendezvous: sum_t sum_{i<j} |p_i - p_j| dt. Pursuit: sum_t sum_k |p_k - p_prey| dt. Whether there is a prey
decides, not the task's name.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from sgf_cli.deploy.loop import Controller
    from sgf_cli.deploy.runlog import RunResult


def cumulative_distance(pos: np.ndarray, dt: float | np.ndarray, evader_pos: np.ndarray | None = None) -> float:
    """pos [T, N, 2] of the agents (pursuers); evader_pos [T, 2] of the prey, if any; dt a step or [T] steps."""
    pos = np.asarray(pos, dtype=float)
    dt = np.broadcast_to(np.asarray(dt, dtype=float), pos.shape[:1])
    if evader_pos is not None:
        per_t = np.linalg.norm(pos - np.asarray(evader_pos, dtype=float)[:, None, :], axis=-1).sum(-1)
    else:
        d = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=-1)
        per_t = np.triu(d, k=1).sum((1, 2))
    return float((per_t * dt).sum())


def summary_ms(ms: np.ndarray) -> dict[str, float]:
    """mean, p50, p99 and max of durations in milliseconds: how tick costs are reported."""
    x = np.asarray(ms, dtype=float)
    return {"mean": float(x.mean()), "p50": float(np.median(x)), "p99": float(np.percentile(x, 99)),
            "max": float(x.max())}


def spread(pos: np.ndarray, evader: np.ndarray | None) -> float:
    """Mean pairwise distance (rendezvous) or mean distance to the prey (pursuit), m."""
    if evader is not None:
        return float(np.linalg.norm(pos - evader, axis=-1).mean())
    d = np.linalg.norm(pos[:, None] - pos[None, :], axis=-1)
    n = len(pos)
    return float(d.sum() / (n * (n - 1))) if n > 1 else 0.0


def run_metrics(ctl: Controller, result: RunResult) -> dict[str, Any]:
    """A run's metrics.json: how it ended, the paper's metric, spreads, separation, command peaks, tick costs."""
    log = result.log
    out: dict[str, Any] = {"task": ctl.task["name"], "policy": ctl.policy_name, "n_robots": len(ctl.names),
                           "n_agents": len(ctl.agents), "completed": result.completed, "reason": result.reason,
                           "armed": ctl.options.armed, "rate_hz": ctl.config.rate, "scale": ctl.scale,
                           "ticks": len(log), "events": result.events,
                           "final_zeros_confirmed": result.stopped_confirmed, "preflight": result.preflight}
    if not len(log):
        return out
    t = np.asarray(log.rows["t"])
    dt = np.diff(np.append(t, t[-1] + ctl.period))
    pose = np.asarray(log.rows["pose"])
    pos = pose[:, ctl.agents, :2]
    ev = pose[:, ctl.evaders[0], :2] if len(ctl.evaders) else None
    cd = cumulative_distance(pos, dt, ev)
    comp = np.asarray(log.rows["t_compute"]) * 1000
    cmd = np.asarray(log.rows["cmd"])
    d = np.linalg.norm(pose[:, :, None, :2] - pose[:, None, :, :2], axis=-1)
    iu = np.triu_indices(len(ctl.names), 1)
    out.update({
        "duration_s": float(t[-1] + ctl.period),
        "cumulative_distance": cd, "cumulative_distance_units": "m*s (arena frame)",
        "cumulative_distance_sim": cd * ctl.scale,
        "spread_start_m": spread(pos[0], None if ev is None else ev[0]),
        "spread_end_m": spread(pos[-1], None if ev is None else ev[-1]),
        "min_separation_m": float(d[:, iu[0], iu[1]].min()) if len(iu[0]) else None,
        "max_linear_cmd": float(np.abs(cmd[..., :2]).max()), "max_angular_cmd": float(np.abs(cmd[..., 2]).max()),
        "tick_ms": summary_ms(comp),
        "late_ticks": int((np.asarray(log.rows["late"]) > 0.5 * ctl.period).sum()),
    })
    return out
