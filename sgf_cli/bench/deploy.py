"""The deploy loop's cost per tick, phase by phase, from a run's log (`sgf bench deploy`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from sgf_cli.deploy.metrics import summary_ms

PHASES = ("t_sense", "t_observe", "t_policy", "t_safety", "t_publish", "t_compute")
LABELS = {"t_sense": "sense (poses, filter)", "t_observe": "observe*", "t_policy": "policy (onnxruntime)*",
          "t_safety": "safety + kinematics", "t_publish": "publish", "t_compute": "whole tick",
          "t_compute@policy": "whole tick*"}


def bench_arena(robots: int, rate: float) -> dict[str, Any]:
    """The fleet config of the benchmark: `robots` Limos at `rate` Hz with room for them 0.6 m apart."""
    return {"rate": rate, "half": 3.0 if robots > 10 else 2.0}


def phase_table(rows: dict[str, Any]) -> dict[str, dict[str, float]]:
    """{phase: mean/p50/p99/max ms} over a run log's ticks, leaving out the first (onnxruntime's warm-up).
    Observe and policy (and 'whole tick@policy') count only the ticks that ran the policy."""
    policy_tick = np.asarray(rows["policy_step"], dtype=bool)
    policy_tick[0] = False
    table = {}
    for ph in PHASES + ("t_compute@policy",):
        only_policy = ph in ("t_observe", "t_policy", "t_compute@policy")
        x = np.asarray(rows[ph.split("@")[0]])[policy_tick if only_policy else slice(1, None)] * 1000.0
        table[ph] = summary_ms(x)
    return table
