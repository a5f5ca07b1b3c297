"""The safety filter between the policy and the robots, and the watchdog on the pose streams.

Each barrier only removes velocity (a projection onto a half-plane never lengthens a vector), so
they compose in any order and the speed clamp still holds at the end. Barriers allow approach to a
boundary at (distance left) / brake_time, which brings a robot to rest exactly at the boundary.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sgf_cli.deploy.adapter import wrap
from sgf_cli.deploy.protocol import Pose


def clamp_speed(v: np.ndarray, max_speed: float) -> np.ndarray:
    speed = np.linalg.norm(v, axis=-1, keepdims=True)
    return v * np.where(speed > max_speed, max_speed / np.maximum(speed, 1e-30), 1.0)


def geofence(q: np.ndarray, v: np.ndarray, fence: float, brake_time: float) -> np.ndarray:
    """Per axis of the arena frame: v <= (fence - q)/T towards +fence, v >= -(fence + q)/T towards -fence;
    beyond the fence no outward motion at all (inward motion is always allowed)."""
    hi = np.maximum(fence - q, 0.0) / brake_time
    lo = -np.maximum(fence + q, 0.0) / brake_time
    return np.clip(v, lo, hi)


def separation(p: np.ndarray, v: np.ndarray, controlled: np.ndarray, v_other: np.ndarray, d_min: float | np.ndarray,
               brake_time: float, passes: int = 3) -> np.ndarray:
    """Keep every pair at least d_min apart. A controlled robot i may approach j along n_ij at
    (d - d_min)/(2T) when j is controlled too (each takes half), and at (d - d_min)/T + v_j.n_ij when j
    is not (an evader, a stopped robot) -- backing off if j drives at it. Alternating projections."""
    n = len(p)
    rel = p[None, :, :] - p[:, None, :]  # [i, j] = p_j - p_i
    d = np.linalg.norm(rel, axis=-1)
    np.fill_diagonal(d, np.inf)
    u = rel / np.maximum(d, 1e-9)[..., None]
    room = np.maximum(d - d_min, 0.0) / brake_time
    ctrl = np.asarray(controlled, dtype=bool)
    vo = np.where(ctrl[:, None], 0.0, v_other)
    bound = np.where(ctrl[None, :], 0.5 * room, room + (u * vo[None, :, :]).sum(-1))
    out = v.copy()
    for _ in range(passes):
        for j in range(n):
            excess = np.maximum((out * u[:, j]).sum(-1) - bound[:, j], 0.0)
            excess = np.where(ctrl & np.isfinite(d[:, j]), excess, 0.0)
            out = out - excess[:, None] * u[:, j]
    return out


def clamp_twist(cmd: np.ndarray, max_linear: float, max_angular: float) -> np.ndarray:
    out = cmd.copy()
    out[:, :2] = np.clip(out[:, :2], -max_linear, max_linear)
    out[:, 2] = np.clip(out[:, 2], -max_angular, max_angular)
    return out


JUMP_MARGIN = 0.05  # m of mocap noise and latency allowed beyond the distance a robot can drive


@dataclass
class Watchdog:
    """Per robot: the last accepted pose and when its stamp last advanced (on the loop's clock).

    A pose is new when its stamp advanced; NaN, a stamp going backwards, or a move faster than the
    fleet can go (a marker swap, a yaw flipped by pi) is rejected. A robot whose stamp has not advanced
    for `timeout` -- frozen, dropped or rejected -- is stale and must be stopped. Robots we do not command
    (a prey) keep moving while stale and their yaw is not used: for them only positions are checked,
    against the whole time since the last accepted pose."""

    n: int
    timeout: float
    max_jump_speed: float
    max_yaw_rate: float
    commanded: np.ndarray | None = None  # [n] bool; None: all
    max_speed: float = math.inf  # m/s a commanded robot can go: a pose further than that allows is a fault
    brake_time: float = 0.0  # s it takes to stop once its poses go stale (it drives on meanwhile)

    def __post_init__(self) -> None:
        if self.commanded is None:
            self.commanded = np.ones(self.n, dtype=bool)
        self.last: list[Pose | None] = [None] * self.n
        self.advanced = np.full(self.n, -np.inf)
        self.reason: list[str] = [""] * self.n
        self.rejected = np.zeros(self.n, dtype=np.int64)
        self._rejected_stamp = [math.nan] * self.n

    def offer(self, i: int, pose: Pose | None, now: float) -> bool:
        """Fold in robot i's latest pose; True when it was new and accepted."""
        if pose is None:
            return False
        last = self.last[i]
        if last is not None and pose.stamp == last.stamp:
            return False
        if pose.stamp == self._rejected_stamp[i]:
            return False
        why = self._implausible(last, pose, self.commanded is None or bool(self.commanded[i]))
        if why:
            self.rejected[i] += 1
            self._rejected_stamp[i] = pose.stamp
            self.reason[i] = why
            return False
        self.last[i] = pose
        self.advanced[i] = now
        return True

    def _implausible(self, last: Pose | None, pose: Pose, commanded: bool = True) -> str:
        if not pose.finite:
            return "pose is not finite (NaN)"
        if last is None:
            return ""
        dt = pose.stamp - last.stamp
        if dt <= 0:
            return f"pose stamp went backwards by {-dt:.3f} s"
        # A robot without fresh poses is stopped, so it cannot have gone far since: the allowance stops
        # growing at the timeout (else a persistently flipped yaw would pass once enough time went by).
        dt = min(max(dt, 1e-3), self.timeout) if commanded else max(dt, 1e-3)
        jump = math.hypot(pose.x - last.x, pose.y - last.y)
        if jump / dt > self.max_jump_speed:
            return f"pose jumped {jump:.2f} m in {dt:.3f} s"
        if not commanded:
            return ""
        # A jump that persists (a marker re-assigned, a rigid body re-defined) would pass the glitch rate once
        # enough time went by; it must not pass what the robot can drive, so it stays a fault.
        # It drives at most max_speed until its poses are stale (dt is capped at the timeout), then brakes.
        if jump > 1.2 * self.max_speed * (dt + self.brake_time / 2) + JUMP_MARGIN:
            return f"pose moved {jump:.2f} m in {dt:.3f} s, more than the robot can drive"
        turn = abs(float(wrap(pose.yaw - last.yaw)))
        if turn / dt > self.max_yaw_rate:
            return f"yaw jumped {math.degrees(turn):.0f} deg in {dt:.3f} s"
        return ""

    def fresh(self, now: float) -> np.ndarray:
        return now - self.advanced <= self.timeout

    def stale_reason(self, i: int | np.integer, now: float) -> str:
        if self.last[i] is None:
            return self.reason[i] or "no pose received"
        age = now - self.advanced[i]
        return f"no new pose for {age:.2f} s" + (f" ({self.reason[i]})" if self.reason[i] else " (frozen or dropped)")
