"""The deploy control loop (design: Deployment): poses -> sim-frame state -> observe -> policy -> point-mass
integrator -> safety filter -> kinematic map -> one Twist per robot, at a fixed rate.

Faults stop robots rather than guess: a robot whose pose is stale, NaN or implausible is sent zeros
(the others go on, treating it as a stopped obstacle at its last pose) and the run is aborted if it
stays so for `limits.abort_after`; a lost prey, a robot outside the arena, a lost connection or the
operator's e-stop stop everything at once. Whatever ends the run, `stop` sends every robot zeros.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sgf_cli.deploy import observe as obs_fn
from sgf_cli.deploy.adapter import Frame, PointMassIntegrator, VelocityFilter, control_points, to_twist, wrap
from sgf_cli.deploy.fleet import Fleet
from sgf_cli.deploy.fleet_config import FleetConfig
from sgf_cli.deploy.metrics import cumulative_distance, summary_ms
from sgf_cli.deploy.safety import Watchdog, clamp_speed, clamp_twist, geofence, separation

# (state vector [state_dim], observations [N, obs_dim]) -> actions [N, act_dim]
Decide = Callable[[np.ndarray, np.ndarray], np.ndarray]
STATUS_EVERY = 1.0  # s (the fleet's clock) between calls of Controller.on_status


class DeployAbort(RuntimeError):
    """The run cannot go on (or start); every robot has been or will be stopped."""


class Terminated(BaseException):
    """SIGTERM, raised in the main thread so that every `finally` runs and the robots are stopped."""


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


@dataclass
class RunLog:
    rows: dict[str, list] = field(default_factory=dict)

    def add(self, **cols: Any) -> None:
        for k, v in cols.items():
            self.rows.setdefault(k, []).append(v)

    def __len__(self) -> int:
        return len(next(iter(self.rows.values()), []))

    def table(self, metadata: dict[str, Any] | None = None):
        """The log as an Arrow table: scalars as columns, arrays as fixed-size float32 lists."""
        import json

        import pyarrow as pa

        cols = {}
        for k, vs in self.rows.items():
            first = np.asarray(vs[0])
            if first.ndim == 0:
                cols[k] = pa.array(np.asarray(vs))
            else:
                flat = np.asarray(vs, dtype=np.float32 if first.dtype.kind == "f" else first.dtype)
                flat = flat.reshape(len(vs), -1)
                cols[k] = pa.FixedSizeListArray.from_arrays(pa.array(flat.ravel()), flat.shape[1])
        table = pa.table(cols)
        if metadata is not None:
            table = table.replace_schema_metadata({b"sgf.deploy": json.dumps(metadata, default=float)})
        return table


@dataclass
class RunResult:
    completed: bool
    reason: str
    log: RunLog
    preflight: dict[str, Any]
    events: list[dict]
    stopped_confirmed: bool = False
    interrupted: str = ""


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
        opts, lim = self.options, self.config.limits
        dist = opts.nudge_speed * opts.nudge_time
        s0 = self.sense()
        fence = self.config.half - lim.margin
        test, out = [], []
        for i in robots:
            u = np.array([math.cos(s0.theta[i]), math.sin(s0.theta[i])])
            others = np.delete(s0.q, i, axis=0)
            gap = np.linalg.norm(others - s0.q[i], axis=-1).min() if len(others) else np.inf
            ahead = s0.q[i] + u * (dist + 0.05)
            behind = s0.q[i] - u * (dist + 0.05)  # a flipped yaw moves it this way
            if gap < lim.min_separation + dist or (np.abs(ahead) > fence).any() or (np.abs(behind) > fence).any():
                out.append({"robot": self.names[i], "ok": None, "message": "skipped: no room to nudge"})
            else:
                test.append(i)
        if not test:
            return out
        cmd = self.backend.zero()
        cmd[test, 0] = opts.nudge_speed
        t0 = self.clock.now()
        # (arrival time of each robot's latest accepted pose - t0 [R], centres [R, 2]) after every tick
        samples: list[tuple[np.ndarray, np.ndarray]] = []
        while self.clock.now() < t0 + opts.nudge_time:
            self.backend.publish(cmd)
            self.clock.sleep(self.period)
            s = self.sense()
            samples.append((self.watchdog.advanced - t0, s.q.copy()))
        settle = self.clock.now() + 0.4
        while self.clock.now() < settle:
            self.backend.publish(self.backend.zero())
            self.clock.sleep(self.period)
            s = self.sense()
            samples.append((self.watchdog.advanced - t0, s.q.copy()))
        for i in test:
            d = samples[-1][1][i] - s0.q[i]
            moved = float(np.linalg.norm(d))
            err = float(wrap(math.atan2(d[1], d[0]) - s0.theta[i])) if moved > 0 else math.nan
            u = np.array([math.cos(s0.theta[i]), math.sin(s0.theta[i])]) * (1 if abs(err) < math.pi / 2 else -1)
            # A base that answers after L moves s(t) = speed (t - L): each pose gives L = t - s/speed.
            lat = [t[i] - (float((q[i] - s0.q[i]) @ u) / opts.nudge_speed) for t, q in samples
                   if t[i] <= opts.nudge_time and float((q[i] - s0.q[i]) @ u) > 0.003]
            latency = float(np.median(lat)) if lat else math.nan
            row = {"robot": self.names[i], "moved_m": round(moved, 4), "heading_error_deg": round(math.degrees(err), 1)
                   if moved > 0 else None, "latency_s": round(latency, 4) if lat else None}
            if moved < 0.4 * dist:
                row.update(ok=False, message=f"moved {100 * moved:.1f} cm for a {100 * dist:.0f} cm nudge (wrong "
                           f"cmd topic {self.config.robots[i].cmd_topic}, driver off, or poses from another robot?)")
            elif abs(err) > math.radians(45):
                hint = " (yaw flipped by pi?)" if abs(err) > math.radians(135) else ""
                row.update(ok=False, message=f"moved at {math.degrees(err):.0f} deg to its reported yaw{hint}")
            else:
                row.update(ok=True, message="ok")
            out.append(row)
        bystanders = [j for j in np.flatnonzero(self.commanded) if j not in test]
        drift = {self.names[j]: float(np.linalg.norm(samples[-1][1][j] - s0.q[j])) for j in bystanders}
        crossed = [f"{k} moved {100 * v:.1f} cm" for k, v in drift.items() if v > 0.015]
        if crossed and len(test) == 1:
            out[-1].update(ok=False, message=f"{', '.join(crossed)} when only {self.names[test[0]]} was commanded "
                           "(command or pose topics crossed?)")
        return out

class Controller(FleetView):
    def __init__(self, task: dict[str, Any], config: FleetConfig, backend: Fleet, decide: Decide,
                 options: DeployOptions = DeployOptions(), policy_name: str = "policy") -> None:
        obs_fn.check_task(task)
        super().__init__(config, backend, config.scale_for(task["arena"] / 2.0), options)
        self.task, self.decide, self.policy_name = task, decide, policy_name
        self.agents, self.evaders = np.array(config.agents), np.array(config.evaders, dtype=int)
        n_ev = obs_fn.evaders(task)
        if len(self.agents) != task["n_agents"] or len(self.evaders) != n_ev:
            raise DeployAbort(f"fleet: the policy's task is {task['name']} with {task['n_agents']} agents"
                              f"{' and 1 evader' if n_ev else ''}, but the fleet has {len(self.agents)} agent robots "
                              f"and {len(self.evaders)} evaders")
        offset = np.where(self.diff, config.offset, 0.0)
        self.d_min = config.limits.min_separation + offset[:, None] + offset[None, :]
        self.integ = PointMassIntegrator.zeros(len(self.agents), task["dt"], task["damping"], task["a_max"],
                                               task["v_max"])
        every = config.rate * task["dt"]
        if abs(every - round(every)) > 1e-6 or round(every) < 1:
            raise DeployAbort(f"rate: {config.rate:g} Hz must be a whole multiple of the policy rate "
                              f"1/dt = {1 / task['dt']:g} Hz")
        self.every = int(round(every))
        self._stopped = np.zeros(len(self.names), dtype=bool)
        self.on_start: Callable[[], None] | None = None  # called once the preflight has passed
        self.on_status: Callable[[dict[str, Any]], None] | None = None  # with `status`, each STATUS_EVERY s

    def state_vector(self, s: Sensed) -> np.ndarray:
        a, e = self.agents, self.evaders
        sc = self.scale
        return obs_fn.state_vector(self.task, s.cp[a] * sc, s.vel[a] * sc,
                                   s.cp[e[0]] * sc if len(e) else None, s.vel[e[0]] * sc if len(e) else None)

    # -- the loop -------------------------------------------------------------------------------
    def tick(self, k: int, log: RunLog) -> None:
        t_tick0 = time.perf_counter()
        now = self.clock.now()
        s = self.sense()
        lim, names = self.config.limits, self.names
        if not self.backend.connected():
            raise DeployAbort("connection to the fleet lost")
        if self.backend.estop():
            raise DeployAbort(f"e-stop on {self.config.estop_topic}")
        outside = np.flatnonzero((np.abs(s.q) > self.config.half).any(-1))
        if len(outside):
            i = outside[0]
            raise DeployAbort(f"{names[i]} left the arena at ({s.q[i, 0]:.2f}, {s.q[i, 1]:.2f}) m")
        stopped = self.commanded & ~s.fresh
        for i in np.flatnonzero(~s.fresh):
            age = now - self.watchdog.advanced[i]
            if age > lim.pose_timeout + lim.abort_after:
                raise DeployAbort(f"{names[i]}: {self.watchdog.stale_reason(i, now)}")
        lost_prey = [i for i in self.evaders if not s.fresh[i]]
        if lost_prey:
            stopped = self.commanded.copy()
        for i in np.flatnonzero(stopped & ~self._stopped):
            why = self.watchdog.stale_reason(i, now) if not s.fresh[i] else \
                f"prey {names[lost_prey[0]]}: {self.watchdog.stale_reason(lost_prey[0], now)}"
            self._event("stop", names[i], why)
        for i in np.flatnonzero(~stopped & self._stopped & self.commanded):
            self._event("resume", names[i], "fresh poses again")
        self._stopped = stopped

        t0 = time.perf_counter()
        vec = self.state_vector(s)
        policy_step = k % self.every == 0
        obs = action = None
        t1 = t0
        if policy_step:
            obs = obs_fn.observe(self.task, vec[None])[0]
            t1 = time.perf_counter()
            action = np.asarray(self.decide(vec, obs), dtype=float).reshape(len(self.agents), -1)
            self.integ.step(action)
        t2 = time.perf_counter()

        v = np.zeros((len(names), 2))
        v[self.agents] = self.integ.v / self.scale
        v[stopped | ~self.commanded] = 0.0
        v = clamp_speed(v, lim.max_speed)
        v_other = np.where((~self.commanded)[:, None], s.vel, 0.0)
        v = separation(s.cp, v, self.commanded & ~stopped, v_other, self.d_min, lim.brake_time)
        v = geofence(s.cp, v, self.config.half - lim.margin, lim.brake_time)
        self.integ.set(v[self.agents] * self.scale)
        cmd = clamp_twist(to_twist(v, s.theta, self.diff, self.config.offset), lim.max_linear, lim.max_angular)
        cmd[stopped | ~self.commanded] = 0.0
        sent = cmd if self.options.armed else self.backend.zero()
        bad = ~np.isfinite(np.asarray(cmd, dtype=float)).all(-1)  # what would be sent armed: dry runs catch it too
        if bad.any():  # the last gate: a NaN or inf never reaches a robot
            self.backend.publish(self.backend.zero())
            raise DeployAbort(f"non-finite command for {', '.join(names[i] for i in np.flatnonzero(bad))} "
                              "(policy output or fleet config): zeros sent to every robot")
        t3 = time.perf_counter()
        self.backend.publish(sent)
        t4 = time.perf_counter()
        log.add(tick=k, t=now - self.t_start, policy_step=policy_step,
                pose=np.concatenate([s.q, s.theta[:, None]], -1), fresh=s.fresh.copy(), stopped=stopped.copy(),
                state=vec, obs=obs if obs is not None else self._last_obs(log),
                action=action if action is not None else self._last_action(log), velocity=v, cmd=sent,
                cmd_planned=cmd, t_sense=t0 - t_tick0, t_observe=t1 - t0, t_policy=t2 - t1, t_safety=t3 - t2,
                t_publish=t4 - t3, t_compute=t4 - t_tick0, late=now - (self.t_start + k * self.period))

    def _last_obs(self, log: RunLog) -> np.ndarray:
        prev = log.rows.get("obs")
        return prev[-1] if prev else np.zeros((len(self.agents), obs_fn.obs_dim(self.task)), dtype=np.float32)

    def _last_action(self, log: RunLog) -> np.ndarray:
        prev = log.rows.get("action")
        return prev[-1] if prev else np.zeros((len(self.agents), 2))

    def run_loop(self, log: RunLog) -> None:
        self.t_start = self.clock.now()
        if self.on_start is not None:
            self.on_start()
        k = 0
        shown = None  # (ticks, time) at the last status, or after the first tick
        while self.clock.now() - self.t_start < self.options.duration - 1e-9:
            self.tick(k, log)
            k += 1
            now = self.clock.now()
            if shown is None:
                shown = (k, now)
            elif self.on_status is not None and now - shown[1] >= STATUS_EVERY:
                self.on_status(self.status(log, (k - shown[0]) / (now - shown[1])))
                shown = (k, now)
            self.clock.sleep_until(self.t_start + k * self.period)

    def status(self, log: RunLog, rate: float) -> dict[str, Any]:
        """The run at its last tick, for a live status line: seconds since the start, the tick rate (Hz) since
        the last status, the commanded robots driving (fresh poses, not stopped) and the spread (m)."""
        pose, ok = log.rows["pose"][-1], self.commanded & log.rows["fresh"][-1] & ~log.rows["stopped"][-1]
        ev = pose[self.evaders[0], :2] if len(self.evaders) else None
        return {"t": float(log.rows["t"][-1]), "rate_hz": rate, "robots_ok": int(ok.sum()),
                "robots": int(self.commanded.sum()), "spread_m": self._spread(pose[self.agents, :2], ev)}

    def execute(self) -> RunResult:
        """Preflight, then the loop for `duration`; the robots get zeros however it ends."""
        log, preflight = RunLog(), {}
        completed, reason, interrupted = False, "", ""
        try:
            preflight = self.preflight()
            self.run_loop(log)
            completed = True
        except DeployAbort as e:
            reason = str(e)
        except KeyboardInterrupt:
            reason, interrupted = "interrupted (Ctrl-C)", "SIGINT"
        except Terminated:
            reason, interrupted = "terminated (SIGTERM)", "SIGTERM"
        finally:
            confirmed = self.backend.stop(self.options.stop_timeout)
        if not confirmed:
            reason = (reason + "; " if reason else "") + "could not confirm the final zero commands"
            completed = False
        if reason:
            self._event("abort" if not interrupted else "interrupt", "", reason)
        return RunResult(completed, reason, log, preflight, self.events, confirmed, interrupted)

    # -- scoring --------------------------------------------------------------------------------
    def metrics(self, result: RunResult) -> dict[str, Any]:
        log = result.log
        out: dict[str, Any] = {"task": self.task["name"], "policy": self.policy_name,
                               "n_robots": len(self.names), "n_agents": len(self.agents), "completed": result.completed,
                               "reason": result.reason, "armed": self.options.armed, "rate_hz": self.config.rate,
                               "scale": self.scale, "ticks": len(log), "events": result.events,
                               "final_zeros_confirmed": result.stopped_confirmed, "preflight": result.preflight}
        if not len(log):
            return out
        t = np.asarray(log.rows["t"])
        dt = np.diff(np.append(t, t[-1] + self.period))
        pose = np.asarray(log.rows["pose"])
        pos = pose[:, self.agents, :2]
        ev = pose[:, self.evaders[0], :2] if len(self.evaders) else None
        cd = cumulative_distance(self.task["name"], pos, dt, ev)
        comp = np.asarray(log.rows["t_compute"]) * 1000
        cmd = np.asarray(log.rows["cmd"])
        d = np.linalg.norm(pose[:, :, None, :2] - pose[:, None, :, :2], axis=-1)
        iu = np.triu_indices(len(self.names), 1)
        out.update({
            "duration_s": float(t[-1] + self.period),
            "cumulative_distance": cd, "cumulative_distance_units": "m*s (arena frame)",
            "cumulative_distance_sim": cd * self.scale,
            "spread_start_m": self._spread(pos[0], None if ev is None else ev[0]),
            "spread_end_m": self._spread(pos[-1], None if ev is None else ev[-1]),
            "min_separation_m": float(d[:, iu[0], iu[1]].min()) if len(iu[0]) else None,
            "max_linear_cmd": float(np.abs(cmd[..., :2]).max()), "max_angular_cmd": float(np.abs(cmd[..., 2]).max()),
            "tick_ms": summary_ms(comp),
            "late_ticks": int((np.asarray(log.rows["late"]) > 0.5 * self.period).sum()),
        })
        return out

    def _spread(self, pos: np.ndarray, ev: np.ndarray | None) -> float:
        """Mean pairwise distance (rendezvous) or mean distance to the prey (pursuit), m."""
        if ev is not None:
            return float(np.linalg.norm(pos - ev, axis=-1).mean())
        d = np.linalg.norm(pos[:, None] - pos[None, :], axis=-1)
        n = len(pos)
        return float(d.sum() / (n * (n - 1))) if n > 1 else 0.0


def scripted(task: dict[str, Any]) -> Decide:
    return lambda vec, obs: obs_fn.scripted_action(task, vec[None])[0]


def random_policy(task: dict[str, Any], seed: int = 0) -> Decide:
    rng = np.random.default_rng(seed)
    return lambda vec, obs: rng.uniform(-1.0, 1.0, (int(task["n_agents"]), 2))
