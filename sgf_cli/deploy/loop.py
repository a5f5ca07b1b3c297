"""The deploy control loop (design: Deployment): poses -> sim-frame state -> observe -> policy -> point-mass
integrator -> safety filter -> kinematic map -> one Twist per robot, at a fixed rate.

Faults stop robots rather than guess: a robot whose pose is stale, NaN or implausible is sent zeros
(the others go on, treating it as a stopped obstacle at its last pose) and the run is aborted if it
stays so for `limits.abort_after`; a lost prey, a robot outside the arena, a lost connection or the
operator's e-stop stop everything at once. Whatever ends the run, `stop` sends every robot zeros.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from sgf_cli.deploy import observe as obs_fn
from sgf_cli.deploy.adapter import PointMassIntegrator, to_twist
from sgf_cli.deploy.fleet import Fleet
from sgf_cli.deploy.fleet_config import FleetConfig
from sgf_cli.deploy.metrics import spread
from sgf_cli.deploy.preflight import DeployAbort, DeployOptions, FleetView, Sensed
from sgf_cli.deploy.runlog import RunLog, RunResult
from sgf_cli.deploy.safety import clamp_speed, clamp_twist, geofence, separation

if TYPE_CHECKING:
    from sgf_cli.envs import Task

# (state vector [state_dim], observations [N, obs_dim]) -> actions [N, act_dim]
Decide = Callable[[np.ndarray, np.ndarray], np.ndarray]
STATUS_EVERY = 1.0  # s (the fleet's clock) between calls of Controller.on_status


class Terminated(BaseException):
    """SIGTERM, raised in the main thread so that every `finally` runs and the robots are stopped."""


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
        stopped = self._faults(s, now)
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
        v, cmd = self._command(s, stopped)
        sent = cmd if self.options.armed else self.backend.zero()
        t3 = time.perf_counter()
        self.backend.publish(sent)
        t4 = time.perf_counter()
        log.add(tick=k, t=now - self.t_start, policy_step=policy_step,
                pose=np.concatenate([s.q, s.theta[:, None]], -1), fresh=s.fresh.copy(), stopped=stopped.copy(),
                state=vec, obs=obs if obs is not None else self._last_obs(log),
                action=action if action is not None else self._last_action(log), velocity=v, cmd=sent,
                cmd_planned=cmd, t_sense=t0 - t_tick0, t_observe=t1 - t0, t_policy=t2 - t1, t_safety=t3 - t2,
                t_publish=t4 - t3, t_compute=t4 - t_tick0, late=now - (self.t_start + k * self.period))

    def _faults(self, s: Sensed, now: float) -> np.ndarray:
        """Abort on what stops the fleet (connection, e-stop, a robot out of the arena, a pose stale too long);
        otherwise the robots to stop this tick [R] (stale poses; all of them while the prey is lost)."""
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
        return stopped

    def _command(self, s: Sensed, stopped: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The integrator's velocities through the safety filter, as (velocities [R, 2], twists [R, 3])."""
        lim, names = self.config.limits, self.names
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
        bad = ~np.isfinite(np.asarray(cmd, dtype=float)).all(-1)  # what would be sent armed: dry runs catch it too
        if bad.any():  # the last gate: a NaN or inf never reaches a robot
            self.backend.publish(self.backend.zero())
            raise DeployAbort(f"non-finite command for {', '.join(names[i] for i in np.flatnonzero(bad))} "
                              "(policy output or fleet config): zeros sent to every robot")
        return v, cmd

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
                "robots": int(self.commanded.sum()), "spread_m": spread(pose[self.agents, :2], ev)}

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


def scripted(task: dict[str, Any]) -> Decide:
    """The task's scripted law in numpy (deploy/observe.py's LAWS)."""
    return lambda vec, obs: obs_fn.scripted_action(task, vec[None])[0]


def task_law(task: Task, seed: int = 0) -> Decide:
    """The task's own scripted law (torch), for a task whose law has no numpy twin."""
    import torch

    gen = torch.Generator().manual_seed(seed)

    def decide(vec: np.ndarray, obs: np.ndarray) -> np.ndarray:
        state = task.state_from_vector(torch.as_tensor(vec, dtype=torch.float32)[None])
        return task.scripted_action(state, gen)[0].double().numpy()

    return decide


def random_policy(task: dict[str, Any], seed: int = 0) -> Decide:
    rng = np.random.default_rng(seed)
    return lambda vec, obs: rng.uniform(-1.0, 1.0, (int(task["n_agents"]), 2))
