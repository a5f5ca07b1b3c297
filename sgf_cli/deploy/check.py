"""`sgf deploy check`: is the fleet ready? Topics live and their rates, poses plausible, and (armed)
each robot's heading and command-to-pose latency by a small forward nudge, one robot at a time."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sgf_cli.deploy.preflight import FleetView


def check_fleet(view: FleetView, listen: float = 2.0, arm: bool = False, min_rate: float = 20.0) -> dict[str, Any]:
    """A report with one row per robot and `ok` overall; nothing moves unless `arm`."""
    clock, backend, cfg = view.clock, view.backend, view.config
    topics = backend.topics()
    c0 = backend.counts()
    t0 = clock.now()
    qs, ages = [], []
    while clock.now() < t0 + listen:
        backend.publish(backend.zero())
        clock.sleep(view.period)
        s = view.sense()
        qs.append(np.concatenate([s.q, s.theta[:, None]], -1))
        ages.append(backend.pose_age())
    span = clock.now() - t0
    rate = (backend.counts() - c0) / span
    q, age = np.array(qs), np.array(ages)
    fresh = view.watchdog.fresh(clock.now())
    rows: list[dict[str, Any]] = []
    for i, r in enumerate(cfg.robots):
        p = view.watchdog.last[i]
        problems = []
        if rate[i] == 0:
            problems.append(f"no pose messages on {r.pose_topic}")
        elif rate[i] < min_rate:
            problems.append(f"pose rate {rate[i]:.0f} Hz is below {min_rate:g} Hz")
        if view.watchdog.rejected[i]:
            problems.append(f"{view.watchdog.rejected[i]} implausible poses ({view.watchdog.reason[i]})")
        if p is not None and rate[i] > 0:
            if not fresh[i]:
                problems.append("poses are stale (frozen stamps?)")
            if not (0.9 < p.quat_norm < 1.1) or p.tilt > math.radians(20):
                problems.append(f"orientation not planar (tilt {math.degrees(p.tilt):.0f} deg)")
            if (np.abs(q[-1, i, :2]) > cfg.half).any():
                problems.append(f"outside the arena at ({q[-1, i, 0]:.2f}, {q[-1, i, 1]:.2f}) m")
        if topics is not None:
            for key in ("pose_topic", "cmd_topic") if r.role == "agent" else ("pose_topic",):
                if getattr(r, key) not in topics:
                    problems.append(f"{getattr(r, key)} is not a topic the bridge knows")
        finite = np.isfinite(q[:, i, :2]).all(-1)
        noise = float(np.nanstd(q[finite, i, :2], axis=0).max() * 1000) if finite.sum() > 2 else None
        rows.append({"robot": r.name, "role": r.role, "pose_topic": r.pose_topic, "cmd_topic": r.cmd_topic,
                     "pose_rate_hz": round(float(rate[i]), 1),
                     "pose_age_ms": round(float(np.nanmedian(age[:, i]) * 1000), 1)
                     if np.isfinite(age[:, i]).any() else None,
                     "position_jitter_mm": round(noise, 2) if noise is not None else None,
                     "x": None if p is None else round(float(q[-1, i, 0]), 3),
                     "y": None if p is None else round(float(q[-1, i, 1]), 3),
                     "yaw_deg": None if p is None else round(math.degrees(float(q[-1, i, 2])), 1),
                     "problems": problems})
    heading: list[dict] = []
    if arm and all(not row["problems"] for row in rows):
        heading = view.heading_test(list(np.flatnonzero(view.commanded)), sequential=True)
        by_name = {h["robot"]: h for h in heading}
        for row in rows:
            h = by_name.get(row["robot"])
            if h is not None:
                row["heading"] = h
                if h["ok"] is False:
                    row["problems"].append(f"heading test: {h['message']}")
    lat = [h["latency_s"] for h in heading if h.get("latency_s") is not None]
    return {"ok": all(not row["problems"] for row in rows), "robots": rows,
            "topics_known": topics is not None, "listened_s": round(span, 2), "armed": arm,
            "heading_tested": bool(heading),
            "command_to_pose_latency_s": round(float(np.median(lat)), 4) if lat else None}
