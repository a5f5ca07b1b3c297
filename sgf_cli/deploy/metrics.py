"""The paper's real-robot metric, computed the same way in simulation and on robots (lower is better).

Rendezvous: sum_t sum_{i<j} |p_i - p_j| dt. Pursuit: sum_t sum_k |p_k - p_prey| dt.
"""

from __future__ import annotations

import numpy as np


def cumulative_distance(task: str, pos: np.ndarray, dt: float | np.ndarray, evader_pos: np.ndarray | None = None
                        ) -> float:
    """pos [T, N, 2] of the agents (pursuers); evader_pos [T, 2] for pursuit; dt a step or [T] steps."""
    pos = np.asarray(pos, dtype=float)
    dt = np.broadcast_to(np.asarray(dt, dtype=float), pos.shape[:1])
    if task == "pursuit":
        if evader_pos is None:
            raise ValueError("pursuit: the cumulative distance needs the prey's positions")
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
