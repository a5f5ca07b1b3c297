"""A fleet of simulated Limo bases with a mocap system: what the stand-in server and the in-process sim
backend both run.

Bases latch the last command (the Limo driver has no timeout), saturate it (1 m/s), apply it after a
transport latency; mocap samples the true poses with noise, a latency, and injected faults. The
ground truth keeps every command received, collisions, arena exits, and a 10 Hz true trajectory.
Time is passed in explicitly (wall time in the stand-in, virtual time in the sim backend).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np

from sgf_cli.deploy.adapter import Frame, wrap
from sgf_cli.deploy.fleet_config import FleetConfig
from sgf_cli.deploy.protocol import Pose

FAULTS = ("freeze", "drop", "nan", "yaw-flip", "jump", "socket-loss")


@dataclass(frozen=True)
class Fault:
    """An injected fault on one robot's poses (or the socket), active for start <= t < end, in seconds since
    the first command the fleet received (so a test's faults do not depend on how long a client took to
    start); a fault from 0 is active from the very beginning."""

    kind: str
    robot: str = ""
    start: float = 0.0
    end: float = math.inf

    def active(self, t: float) -> bool:
        return self.start <= t < self.end


def parse_fault(text: str) -> Fault:
    """'KIND[:ROBOT][@START[-END]]', e.g. 'freeze:limo2@2', 'yaw-flip:limo1', 'socket-loss@3-4'."""
    m = re.fullmatch(r"([a-z-]+)(?::([\w./-]+))?(?:@([\d.]+)(?:-([\d.]+))?)?", text.strip())
    if not m or m.group(1) not in FAULTS:
        raise ValueError(f"fault: expected KIND[:ROBOT][@START[-END]] with KIND one of {', '.join(FAULTS)}, "
                         f"got {text!r}")
    kind, robot, start, end = m.groups()
    if kind != "socket-loss" and not robot:
        raise ValueError(f"fault: {kind} needs a robot, e.g. {kind}:limo1")
    return Fault(kind, robot or "", float(start or 0.0), float(end) if end else math.inf)


@dataclass(frozen=True)
class SimParams:
    noise_pos: float = 0.001  # m, mocap position noise (std)
    noise_yaw: float = 0.003  # rad
    pose_latency: float = 0.01  # s from capture to delivery
    cmd_latency: float = 0.02  # s from a command's arrival to the wheels
    max_linear: float = 1.0  # m/s saturation of the base
    max_angular: float = 3.0  # rad/s
    collision_distance: float = 0.3  # m between centres counts as a collision
    physics_dt: float = 0.005
    trajectory_dt: float = 0.1
    spawn_spacing: float = 0.6  # m between the random start positions
    spawn_margin: float = 0.5  # m inside the arena edge
    evader_margin: float = 0.2  # m: the simulated prey keeps this far inside the arena edge


@dataclass
class GroundTruth:
    commands: list[list[float]] = field(default_factory=list)  # [t, robot index, vx, vy, wz] as received
    collisions: list[dict] = field(default_factory=list)
    exits: list[dict] = field(default_factory=list)
    trajectory: list[list[float]] = field(default_factory=list)  # [t, x0, y0, yaw0, x1, ...]
    min_distance: float = math.inf


class FleetSim:
    def __init__(self, fleet: FleetConfig, params: SimParams = SimParams(), faults: tuple[Fault, ...] = (),
                 seed: int = 0, t0: float = 0.0, task: dict | None = None, start: np.ndarray | None = None) -> None:
        self.fleet, self.params, self.t0 = fleet, params, t0
        self.names = [r.name for r in fleet.robots]
        for f in faults:
            if f.robot and f.robot not in self.names:
                raise ValueError(f"fault: unknown robot {f.robot!r}; robots: {', '.join(self.names)}")
        self.faults = faults
        self.rng = np.random.default_rng(seed)
        self.frame = Frame(fleet.center, fleet.rotation, 1.0)
        n = len(fleet.robots)
        self.mecanum = np.array([r.drive == "mecanum" for r in fleet.robots])
        self.evader = np.array([r.role == "evader" for r in fleet.robots])
        if start is None:
            q, theta = self._spawn(n)
            start = np.concatenate([self.frame.to_world(q), wrap(theta + fleet.rotation)[:, None]], -1)
        self.xy, self.yaw = np.array(start[:, :2], dtype=float), np.array(start[:, 2], dtype=float)
        self.cmd = np.zeros((n, 3))
        self.pending: list[tuple[float, int, np.ndarray]] = []
        self.t = t0
        self.truth = GroundTruth()
        self._colliding: set[tuple[int, int]] = set()
        self._outside = np.zeros(n, dtype=bool)
        self._next_traj = t0
        self._frozen: dict[int, Pose] = {}
        self._task = task
        self._hunt = False
        self.t_first_cmd: float | None = None
        self._evader_dir = np.zeros((n, 2))
        self._next_rule = t0
        self._record_truth()

    # -- set-up -----------------------------------------------------------------------------
    def _spawn(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        half = self.fleet.half - self.params.spawn_margin
        pts: list[np.ndarray] = []
        for _ in range(10000):
            if len(pts) == n:
                break
            p = self.rng.uniform(-half, half, 2)
            if all(np.linalg.norm(p - o) >= self.params.spawn_spacing for o in pts):
                pts.append(p)
        if len(pts) < n:
            raise ValueError(f"standin: cannot place {n} robots {self.params.spawn_spacing} m apart in the arena")
        return np.array(pts), self.rng.uniform(-math.pi, math.pi, n)

    # -- commands ---------------------------------------------------------------------------
    def command(self, i: int, cmd: tuple[float, float, float], t: float) -> None:
        """A Twist for robot i arrived at time t: logged, and latched after the transport latency."""
        c = np.array(cmd, dtype=float)
        self.truth.commands.append([t, float(i), *map(float, c)])
        if self.t_first_cmd is None:
            self.t_first_cmd = t
        if not np.isfinite(c).all():
            return  # a driver drops a malformed message
        p = self.params
        c[:2] = np.clip(c[:2], -p.max_linear, p.max_linear)
        c[2] = np.clip(c[2], -p.max_angular, p.max_angular)
        if not self.mecanum[i]:
            c[1] = 0.0
        self.pending.append((t + p.cmd_latency, i, c))

    # -- physics ----------------------------------------------------------------------------
    def advance(self, t_to: float) -> None:
        h = self.params.physics_dt
        while self.t < t_to - 1e-12:
            step = min(h, t_to - self.t)
            self._apply_pending(self.t)
            self._evader_rule()
            self._integrate(step)
            self.t += step
            self._record_truth()
        self._apply_pending(self.t)

    def _apply_pending(self, t: float) -> None:
        if not self.pending:
            return
        keep = []
        for item in self.pending:
            if item[0] <= t + 1e-12:
                self.cmd[item[1]] = item[2]
                if np.any(item[2] != 0) and not self.evader[item[1]]:
                    self._hunt = True
            else:
                keep.append(item)
        self.pending = keep

    def _integrate(self, h: float) -> None:
        v, vy, w = self.cmd[:, 0], self.cmd[:, 1], self.cmd[:, 2]
        mid = self.yaw + 0.5 * w * h
        c, s = np.cos(mid), np.sin(mid)
        dx = np.where(self.mecanum, c * v - s * vy, c * v)
        dy = np.where(self.mecanum, s * v + c * vy, s * v)
        move = ~self.evader
        self.xy[move, 0] += dx[move] * h
        self.xy[move, 1] += dy[move] * h
        self.yaw[move] = wrap(self.yaw[move] + w[move] * h)
        if self.evader.any() and self._task is not None:
            speed = self._task["evader_speed"] / self.fleet.scale_for(self._task["arena"] / 2.0)
            q = self.frame.to_arena(self.xy[self.evader])
            lim = self.fleet.half - self.params.evader_margin
            q = np.clip(q + speed * h * self._evader_dir[self.evader], -lim, lim)
            self.xy[self.evader] = self.frame.to_world(q)
            # A holonomic prey that turns its body towards where it goes, at the bases' turn-rate limit.
            d = self._evader_dir[self.evader]
            moving = np.linalg.norm(d, axis=-1) > 0
            want = wrap(np.arctan2(d[:, 1], d[:, 0]) + self.fleet.rotation)
            w_max = self.params.max_angular * h
            turn = np.clip(wrap(want - self.yaw[self.evader]), -w_max, w_max)
            self.yaw[self.evader] = np.where(moving, wrap(self.yaw[self.evader] + turn), self.yaw[self.evader])

    def _evader_rule(self) -> None:
        """The pursuit prey's Voronoi rule on the sim-frame positions, re-decided every task step."""
        if not self.evader.any() or self._task is None or not self._hunt or self.t < self._next_rule:
            return
        import torch

        from sgf_cli.envs.pursuit import evader_direction

        task = self._task
        scale = self.fleet.scale_for(task["arena"] / 2.0)
        q = self.frame.to_arena(self.xy) * scale
        pursuers = torch.tensor(q[~self.evader], dtype=torch.float32)[None]
        for i in np.flatnonzero(self.evader):
            e = torch.tensor(q[i], dtype=torch.float32)[None]
            self._evader_dir[i] = evader_direction(e, pursuers, task["arena"] / 2.0,
                                                   task.get("sense_radius", math.inf))[0].numpy()
        self._next_rule = self.t + task["dt"]

    def _record_truth(self) -> None:
        q = self.frame.to_arena(self.xy)
        n = len(q)
        if n > 1:
            d = np.linalg.norm(q[:, None] - q[None, :], axis=-1)
            iu = np.triu_indices(n, 1)
            self.truth.min_distance = min(self.truth.min_distance, float(d[iu].min()))
            close = {(int(a), int(b)) for a, b in zip(*iu, strict=True)
                     if d[a, b] < self.params.collision_distance}
            for a, b in close - self._colliding:
                self.truth.collisions.append({"t": self.t, "robots": [self.names[a], self.names[b]],
                                              "distance": float(d[a, b])})
            self._colliding = close
        out = (np.abs(q) > self.fleet.half).any(-1)
        for i in np.flatnonzero(out & ~self._outside):
            self.truth.exits.append({"t": self.t, "robot": self.names[i], "x": float(q[i, 0]), "y": float(q[i, 1])})
        self._outside = out
        if self.t >= self._next_traj - 1e-9:
            self.truth.trajectory.append([self.t] + np.concatenate([self.xy, self.yaw[:, None]], -1).ravel().tolist())
            self._next_traj += self.params.trajectory_dt

    # -- mocap ------------------------------------------------------------------------------
    def fault_time(self, t: float) -> float:
        return 0.0 if self.t_first_cmd is None else t - self.t_first_cmd

    def socket_lost(self, t: float) -> bool:
        return any(f.kind == "socket-loss" and f.active(self.fault_time(t)) for f in self.faults)

    def mocap(self, t: float) -> list[Pose | None]:
        """Poses captured now (stamp t) with noise and faults; None where the stream is dropped."""
        p = self.params
        n = len(self.names)
        xy = self.xy + self.rng.normal(0.0, p.noise_pos, (n, 2))
        yaw = wrap(self.yaw + self.rng.normal(0.0, p.noise_yaw, n))
        out: list[Pose | None] = []
        for i in range(n):
            pose = Pose(float(xy[i, 0]), float(xy[i, 1]), float(yaw[i]), t)
            active = {f.kind for f in self.faults if f.robot == self.names[i] and f.active(self.fault_time(t))}
            if "freeze" in active:
                pose = self._frozen.setdefault(i, pose)
            else:
                self._frozen.pop(i, None)
            if "nan" in active:
                pose = Pose(math.nan, math.nan, pose.yaw, pose.stamp)
            if "yaw-flip" in active:
                pose = Pose(pose.x, pose.y, float(wrap(pose.yaw + math.pi)), pose.stamp)
            if "jump" in active:
                pose = Pose(pose.x + 0.5, pose.y, pose.yaw, pose.stamp)
            out.append(None if "drop" in active else pose)
        return out

    def ground_truth(self) -> dict:
        t = self.truth
        return {
            "robots": self.names, "t0": self.t0, "t_end": self.t, "commands": t.commands,
            "collisions": t.collisions, "exits": t.exits, "min_distance": t.min_distance if t.min_distance < math.inf
            else None, "trajectory": t.trajectory, "final_commands": self.cmd.tolist(),
            "pending_commands": [[a, i, *c.tolist()] for a, i, c in self.pending],
            "t_first_command": self.t_first_cmd, "collision_distance": self.params.collision_distance,
            "half": self.fleet.half,
            "center": list(self.fleet.center), "rotation": self.fleet.rotation,
            "faults": [{"kind": f.kind, "robot": f.robot, "start": f.start, "end": f.end if f.end < math.inf
                        else None} for f in self.faults],
        }
