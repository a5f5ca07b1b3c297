"""`sgf deploy check`: is the fleet ready? Topics live and their rates, poses plausible, and (armed)
each robot's heading and command-to-pose latency by a small forward nudge, one robot at a time."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sgf_cli.deploy.preflight import FleetView


@dataclass(frozen=True)
class _Heard:
    """What the fleet sent while check_fleet listened."""

    q: np.ndarray  # [T, R, 3] accepted x, y, yaw after every tick
    age: np.ndarray  # [T, R] pose ages, s
    rate: np.ndarray  # [R] pose messages per second
    span: float  # s listened


def check_fleet(view: FleetView, listen: float = 2.0, arm: bool = False, min_rate: float = 20.0) -> dict[str, Any]:
    """A report with one row per robot and `ok` overall; nothing moves unless `arm`."""
    topics = view.backend.topics()
    heard = _listen(view, listen)
    fresh = view.watchdog.fresh(view.clock.now())
    rows = [_row(view, i, heard, bool(fresh[i]), topics, min_rate) for i in range(len(view.config.robots))]
    heading: list[dict] = []
    if arm and all(not row["problems"] for row in rows):
        heading = _heading_test(view, rows)
    lat = [h["latency_s"] for h in heading if h.get("latency_s") is not None]
    return {"ok": all(not row["problems"] for row in rows), "robots": rows,
            "topics_known": topics is not None, "listened_s": round(heard.span, 2), "armed": arm,
            "heading_tested": bool(heading),
            "command_to_pose_latency_s": round(float(np.median(lat)), 4) if lat else None}


def _listen(view: FleetView, listen: float) -> _Heard:
    """`listen` s of zero commands at the command rate, the poses read back after each: nothing moves."""
    clock, backend = view.clock, view.backend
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
    return _Heard(np.array(qs), np.array(ages), (backend.counts() - c0) / span, span)


def _row(view: FleetView, i: int, heard: _Heard, fresh: bool, topics: list[str] | None,
         min_rate: float) -> dict[str, Any]:
    r, p, q, age = view.config.robots[i], view.watchdog.last[i], heard.q, heard.age
    problems = _problems(view, i, heard, fresh, topics, min_rate)
    finite = np.isfinite(q[:, i, :2]).all(-1)
    noise = float(np.nanstd(q[finite, i, :2], axis=0).max() * 1000) if finite.sum() > 2 else None
    return {"robot": r.name, "role": r.role, "pose_topic": r.pose_topic, "cmd_topic": r.cmd_topic,
            "pose_rate_hz": round(float(heard.rate[i]), 1),
            "pose_age_ms": round(float(np.nanmedian(age[:, i]) * 1000), 1) if np.isfinite(age[:, i]).any() else None,
            "position_jitter_mm": round(noise, 2) if noise is not None else None,
            "x": None if p is None else round(float(q[-1, i, 0]), 3),
            "y": None if p is None else round(float(q[-1, i, 1]), 3),
            "yaw_deg": None if p is None else round(math.degrees(float(q[-1, i, 2])), 1),
            "problems": problems}


def _problems(view: FleetView, i: int, heard: _Heard, fresh: bool, topics: list[str] | None,
              min_rate: float) -> list[str]:
    """Robot i's problems, each a line saying what to look at."""
    r, p, wd, rate, q = view.config.robots[i], view.watchdog.last[i], view.watchdog, heard.rate[i], heard.q[-1, i]
    problems = []
    if rate == 0:
        problems.append(f"no pose messages on {r.pose_topic}")
    elif rate < min_rate:
        problems.append(f"pose rate {rate:.0f} Hz is below {min_rate:g} Hz")
    if wd.rejected[i]:
        problems.append(f"{wd.rejected[i]} implausible poses ({wd.reason[i]})")
    if p is not None and rate > 0:
        if not fresh:
            problems.append("poses are stale (frozen stamps?)")
        if not (0.9 < p.quat_norm < 1.1) or p.tilt > math.radians(20):
            problems.append(f"orientation not planar (tilt {math.degrees(p.tilt):.0f} deg)")
        if (np.abs(q[:2]) > view.config.half).any():
            problems.append(f"outside the arena at ({q[0]:.2f}, {q[1]:.2f}) m")
    if topics is not None:
        for key in ("pose_topic", "cmd_topic") if r.role == "agent" else ("pose_topic",):
            if getattr(r, key) not in topics:
                problems.append(f"{getattr(r, key)} is not a topic the bridge knows")
    return problems


def _heading_test(view: FleetView, rows: list[dict[str, Any]]) -> list[dict]:
    """Every commanded robot nudged in turn; a failed one's row gets its heading and the problem."""
    heading = view.heading_test(list(np.flatnonzero(view.commanded)), sequential=True)
    by_name = {h["robot"]: h for h in heading}
    for row in rows:
        h = by_name.get(row["robot"])
        if h is not None:
            row["heading"] = h
            if h["ok"] is False:
                row["problems"].append(f"heading test: {h['message']}")
    return heading
