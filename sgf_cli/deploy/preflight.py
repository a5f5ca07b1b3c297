"""The fleet as the deploy loop sees it, and the preflight that must pass before any robot is driven: every
pose fresh, finite, planar and inside the arena, then (armed) each robot nudged to check its heading."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sgf_cli.deploy.adapter import Frame, VelocityFilter, control_points, wrap
from sgf_cli.deploy.fleet import Fleet
from sgf_cli.deploy.fleet_config import FleetConfig
from sgf_cli.deploy.safety import Watchdog


class DeployAbort(RuntimeError):
    """The run cannot go on (or start); every robot has been or will be stopped."""


@dataclass(frozen=True)
class DeployOptions:
    duration: float = 30.0
    armed: bool = True  # False: a dry run -- everything computed and logged, zeros published
    heading_test: bool = True  # preflight nudge of every robot (only when armed)
    nudge_speed: float = 0.08  # m/s
    nudge_time: float = 0.5  # s
    pose_wait: float = 3.0  # s for every robot's first pose
    stop_timeout: float = 30.0  # s to deliver the final zeros, reconnecting as often as needed (2 s left a
    # fleet driving through a 4 s socket loss: the base keeps its last command unless its watchdog stops it)


@dataclass
class Sensed:
    q: np.ndarray  # [R, 2] centres in the arena frame, m (last accepted pose)
    theta: np.ndarray  # [R] headings in the arena frame
    cp: np.ndarray  # [R, 2] control points, m
    vel: np.ndarray  # [R, 2] filtered control-point velocities, m/s
    fresh: np.ndarray  # [R] bool


class FleetView:
    """The fleet as the loop sees it: accepted poses in the arena frame, control points, filtered
    velocities, freshness; the pose preflight and the heading test. Needs no task (deploy check)."""

    def __init__(self, config: FleetConfig, backend: Fleet, scale: float, options: DeployOptions = DeployOptions()
                 ) -> None:
        self.config, self.backend, self.options, self.scale = config, backend, options, scale
        self.clock = backend.clock
        self.frame = Frame(config.center, config.rotation, scale)
        r = len(config.robots)
        self.names = [rb.name for rb in config.robots]
        self.commanded = backend.commanded.copy()
        self.diff = np.array([rb.drive == "differential" for rb in config.robots]) & self.commanded
        lim = config.limits
        self.watchdog = Watchdog(r, lim.pose_timeout, lim.max_jump_speed, lim.max_yaw_rate, self.commanded.copy(),
                                 lim.max_speed, lim.brake_time)
        self.vfilter = VelocityFilter(r, config.velocity_filter)
        self.period = 1.0 / config.rate
        self.events: list[dict] = []
        self.t_start = self.clock.now()

    # -- sensing --------------------------------------------------------------------------------
    def sense(self) -> Sensed:
        now = self.clock.now()
        new = np.zeros(len(self.names), dtype=bool)
        for i, (pose, arrived) in enumerate(self.backend.latest()):
            new[i] = self.watchdog.offer(i, pose, arrived)
        last = self.watchdog.last
        xy = np.array([[p.x, p.y] if p else [np.nan, np.nan] for p in last])
        yaw = np.array([p.yaw if p else np.nan for p in last])
        stamp = np.array([p.stamp if p else np.nan for p in last])
        q, theta = self.frame.to_arena(xy, yaw)
        cp = control_points(q, theta, self.config.offset, self.diff)
        vel = self.vfilter.update(cp, stamp, new)
        return Sensed(q, theta, cp, vel, self.watchdog.fresh(now))

    def _event(self, kind: str, robot: str, reason: str) -> None:
        self.events.append({"t": round(self.clock.now() - self.t_start, 4),
                            "kind": kind, "robot": robot, "reason": reason})

    # -- preflight ------------------------------------------------------------------------------
    def preflight(self) -> dict[str, Any]:
        """Every pose fresh, finite, planar and inside the arena; then, when armed, every robot's heading."""
        self.backend.publish(self.backend.zero())
        deadline = self.clock.now() + self.options.pose_wait
        while True:
            s = self.sense()
            if s.fresh.all() or self.clock.now() >= deadline:
                break
            self.clock.sleep(0.05)
            self.backend.publish(self.backend.zero())
        now = self.clock.now()
        bad = [f"{self.names[i]} on {self.config.robots[i].pose_topic}: {self.watchdog.stale_reason(i, now)}"
               for i in np.flatnonzero(~s.fresh)]
        if bad:
            raise DeployAbort("preflight: no fresh pose from " + "; ".join(bad))
        for i, p in enumerate(self.watchdog.last):
            assert p is not None
            if not (0.9 < p.quat_norm < 1.1) or p.tilt > math.radians(20):
                raise DeployAbort(f"preflight: {self.names[i]}'s orientation is not a planar pose "
                                  f"(tilt {math.degrees(p.tilt):.0f} deg, quaternion norm {p.quat_norm:.2f})")
        half, fence = self.config.half, self.config.half - self.config.limits.margin
        for i in range(len(self.names)):
            if (np.abs(s.q[i]) > half).any():
                raise DeployAbort(f"preflight: {self.names[i]} is outside the arena at ({s.q[i, 0]:.2f}, "
                                  f"{s.q[i, 1]:.2f}) m in the arena frame (half-width {half:g} m)")
            if (np.abs(s.cp[i]) > fence).any():
                self._event("warning", self.names[i], "starts beyond the geofence: it may only move inwards")
        report: dict[str, Any] = {"poses": "fresh", "heading": []}
        if self.options.armed and self.options.heading_test:
            report["heading"] = self.heading_test(list(np.flatnonzero(self.commanded)))
            failed = [h for h in report["heading"] if h["ok"] is False]
            if failed:
                raise DeployAbort("preflight: heading test failed: " + "; ".join(
                    f"{h['robot']}: {h['message']}" for h in failed))
        return report

    def heading_test(self, robots: list[int], sequential: bool = False) -> list[dict]:
        """Drive each robot forward a few centimetres and compare where it went with its reported yaw
        (a yaw flipped by pi shows as 180 deg); the pose response gives the command-to-pose latency."""
        if sequential:
            return [r for i in robots for r in self._nudge([i])]
        return self._nudge(robots)

    def _nudge(self, robots: list[int]) -> list[dict]:
        dist = self.options.nudge_speed * self.options.nudge_time
        s0 = self.sense()
        test: list[int] = []
        out: list[dict[str, Any]] = []
        for i in robots:
            if self._room_to_nudge(s0, i, dist):
                test.append(i)
            else:
                out.append({"robot": self.names[i], "ok": None, "message": "skipped: no room to nudge"})
        if not test:
            return out
        samples = self._drive(test)
        out += [self._judge(i, s0, samples, dist) for i in test]
        crossed = self._crossed(test, s0, samples)
        if crossed and len(test) == 1:
            out[-1].update(ok=False, message=f"{', '.join(crossed)} when only {self.names[test[0]]} was commanded "
                           "(command or pose topics crossed?)")
        return out

    def _room_to_nudge(self, s0: Sensed, i: int, dist: float) -> bool:
        """Clear of the others and of the geofence either way it may go (a flipped yaw moves it backwards)."""
        lim = self.config.limits
        fence = self.config.half - lim.margin
        u = np.array([math.cos(s0.theta[i]), math.sin(s0.theta[i])])
        others = np.delete(s0.q, i, axis=0)
        gap = np.linalg.norm(others - s0.q[i], axis=-1).min() if len(others) else np.inf
        ahead = s0.q[i] + u * (dist + 0.05)
        behind = s0.q[i] - u * (dist + 0.05)
        return not (gap < lim.min_separation + dist or (np.abs(ahead) > fence).any() or (np.abs(behind) > fence).any())

    def _drive(self, test: list[int]) -> list[tuple[np.ndarray, np.ndarray]]:
        """`test` forward at the nudge speed, then 0.4 s of zeros to settle; after every tick (the arrival time
        of each robot's latest accepted pose since the nudge began [R], centres [R, 2])."""
        opts = self.options
        cmd = self.backend.zero()
        cmd[test, 0] = opts.nudge_speed
        t0 = self.clock.now()
        samples: list[tuple[np.ndarray, np.ndarray]] = []
        while self.clock.now() < t0 + opts.nudge_time:
            samples.append(self._tick(cmd, t0))
        settle = self.clock.now() + 0.4
        while self.clock.now() < settle:
            samples.append(self._tick(self.backend.zero(), t0))
        return samples

    def _tick(self, cmd: np.ndarray, t0: float) -> tuple[np.ndarray, np.ndarray]:
        self.backend.publish(cmd)
        self.clock.sleep(self.period)
        s = self.sense()
        return self.watchdog.advanced - t0, s.q.copy()

    def _judge(self, i: int, s0: Sensed, samples: list[tuple[np.ndarray, np.ndarray]], dist: float) -> dict[str, Any]:
        """Robot i's row: how far it went, at what angle to its reported yaw, and how late."""
        opts = self.options
        d = samples[-1][1][i] - s0.q[i]
        moved = float(np.linalg.norm(d))
        err = float(wrap(math.atan2(d[1], d[0]) - s0.theta[i])) if moved > 0 else math.nan
        u = np.array([math.cos(s0.theta[i]), math.sin(s0.theta[i])]) * (1 if abs(err) < math.pi / 2 else -1)
        # A base that answers after L moves s(t) = speed (t - L): each pose gives L = t - s/speed.
        lat = [t[i] - (float((q[i] - s0.q[i]) @ u) / opts.nudge_speed) for t, q in samples
               if t[i] <= opts.nudge_time and float((q[i] - s0.q[i]) @ u) > 0.003]
        latency = float(np.median(lat)) if lat else math.nan
        row: dict[str, Any] = {"robot": self.names[i], "moved_m": round(moved, 4),
                               "heading_error_deg": round(math.degrees(err), 1) if moved > 0 else None,
                               "latency_s": round(latency, 4) if lat else None}
        if moved < 0.4 * dist:
            row.update(ok=False, message=f"moved {100 * moved:.1f} cm for a {100 * dist:.0f} cm nudge (wrong "
                       f"cmd topic {self.config.robots[i].cmd_topic}, driver off, or poses from another robot?)")
        elif abs(err) > math.radians(45):
            hint = " (yaw flipped by pi?)" if abs(err) > math.radians(135) else ""
            row.update(ok=False, message=f"moved at {math.degrees(err):.0f} deg to its reported yaw{hint}")
        else:
            row.update(ok=True, message="ok")
        return row

    def _crossed(self, test: list[int], s0: Sensed, samples: list[tuple[np.ndarray, np.ndarray]]) -> list[str]:
        """The commanded robots outside `test` that moved anyway, each a line."""
        bystanders = [j for j in np.flatnonzero(self.commanded) if j not in test]
        drift = {self.names[j]: float(np.linalg.norm(samples[-1][1][j] - s0.q[j])) for j in bystanders}
        return [f"{k} moved {100 * v:.1f} cm" for k, v in drift.items() if v > 0.015]
