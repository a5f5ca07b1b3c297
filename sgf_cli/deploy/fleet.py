"""The fleet backend interface the control loop talks to, its clocks, and the in-process sim backend.

A backend delivers the latest pose of every robot (with when it arrived, on the backend's clock),
takes one command row per robot, reports the operator's e-stop and whether it is connected, and on
`stop` sends zeros to every commanded robot and makes sure they left. The rosbridge backend lives in
rosbridge.py; SimFleet runs a simulated fleet on a virtual clock (faster than real time).
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable

import numpy as np

from sgf_cli.deploy.fleet_config import FleetConfig
from sgf_cli.deploy.protocol import Pose
from sgf_cli.deploy.simulator import FleetSim


class FleetError(RuntimeError):
    """The fleet cannot be reached or stopped; the message says which robots or which URL."""


class Clock(ABC):
    @abstractmethod
    def now(self) -> float: ...

    @abstractmethod
    def sleep_until(self, t: float) -> None: ...

    def sleep(self, seconds: float) -> None:
        self.sleep_until(self.now() + seconds)


class RealClock(Clock):
    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t: float) -> None:
        left = t - time.monotonic()
        if left > 0:
            time.sleep(left)


class VirtualClock(Clock):
    """Time that passes only when someone sleeps; `on_advance(t)` moves the world to t first."""

    def __init__(self, on_advance: Callable[[float], None] | None = None, t: float = 0.0) -> None:
        self.t, self.on_advance = t, on_advance

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> None:
        if t > self.t:
            if self.on_advance is not None:
                self.on_advance(t)
            self.t = t


class Fleet(ABC):
    """What the control loop needs from a fleet. Rows follow `config.robots`."""

    def __init__(self, config: FleetConfig, clock: Clock, command: bool = True) -> None:
        self.config, self.clock = config, clock
        self.commanded = np.array([r.role == "agent" and command for r in config.robots], dtype=bool)

    @abstractmethod
    def connect(self, timeout: float) -> None:
        """Connect, subscribe to the poses and the e-stop, advertise the command topics."""

    @abstractmethod
    def latest(self) -> list[tuple[Pose | None, float]]:
        """(latest pose, arrival time on self.clock) per robot; (None, -inf) before the first."""

    @abstractmethod
    def publish(self, commands: np.ndarray) -> None:
        """commands [R, 3] (linear.x, linear.y, angular.z); rows of robots not commanded are ignored."""

    @abstractmethod
    def connected(self) -> bool: ...

    @abstractmethod
    def estop(self) -> bool: ...

    @abstractmethod
    def stop(self, timeout: float) -> bool:
        """Zeros to every commanded robot; True when the backend confirmed they were delivered."""

    @abstractmethod
    def close(self) -> None: ...

    def counts(self) -> np.ndarray:
        """Pose messages received per robot so far (rates for `deploy check`)."""
        return np.zeros(len(self.config.robots), dtype=np.int64)

    def pose_age(self) -> np.ndarray:
        """Wall-clock age (arrival - stamp) of each robot's latest pose, s: the mocap-to-deploy latency."""
        return np.full(len(self.config.robots), np.nan)

    def topics(self, timeout: float = 1.0) -> list[str] | None:
        """Topics the bridge knows of, when it can tell (rosapi); None otherwise."""
        return None

    def zero(self) -> np.ndarray:
        return np.zeros((len(self.config.robots), 3))


class SimFleet(Fleet):
    """The in-process sim backend: a FleetSim on a virtual clock, mocap delivered at `mocap_rate`."""

    def __init__(self, config: FleetConfig, sim: FleetSim, mocap_rate: float = 50.0,
                 estop_at: float | None = None) -> None:
        super().__init__(config, VirtualClock(self._advance, sim.t))
        self.sim, self.period = sim, 1.0 / mocap_rate
        self.pose_latency = sim.params.pose_latency
        n = len(config.robots)
        self._latest: list[tuple[Pose | None, float]] = [(None, -np.inf)] * n
        self._queue: list[tuple[float, list[Pose | None]]] = []
        self._next_capture = sim.t
        self._counts = np.zeros(n, dtype=np.int64)
        self._estop_at = estop_at
        self._up = False

    def _advance(self, t: float) -> None:
        while self._next_capture <= t:
            self.sim.advance(self._next_capture)
            self._queue.append((self._next_capture + self.pose_latency, self.sim.mocap(self._next_capture)))
            self._next_capture += self.period
        self.sim.advance(t)
        self._deliver(t)

    def _deliver(self, t: float) -> None:
        keep = []
        for due, poses in self._queue:
            if due > t:
                keep.append((due, poses))
                continue
            if self.sim.socket_lost(due):
                continue
            for i, p in enumerate(poses):
                if p is not None:
                    self._latest[i] = (p, due)
                    self._counts[i] += 1
        self._queue = keep

    def connect(self, timeout: float) -> None:
        if self.sim.socket_lost(self.clock.now()):
            raise FleetError("sim: no connection (socket loss injected)")
        self._up = True

    def latest(self) -> list[tuple[Pose | None, float]]:
        return list(self._latest)

    def publish(self, commands: np.ndarray) -> None:
        t = self.clock.now()
        if not self._up or self.sim.socket_lost(t):
            return
        for i in np.flatnonzero(self.commanded):
            self.sim.command(int(i), tuple(commands[i]), t)

    def connected(self) -> bool:
        return self._up and not self.sim.socket_lost(self.clock.now())

    def estop(self) -> bool:
        return self._estop_at is not None and self.clock.now() >= self._estop_at

    def stop(self, timeout: float) -> bool:
        deadline = self.clock.now() + timeout
        while not self.connected() and self.clock.now() < deadline:
            self.clock.sleep(0.05)
        if not self.connected():
            return False
        self.publish(self.zero())
        self.clock.sleep(0.05)  # let the zeros reach the bases
        return True

    def close(self) -> None:
        self._up = False

    def counts(self) -> np.ndarray:
        return self._counts.copy()

    def pose_age(self) -> np.ndarray:
        t = self.clock.now()
        return np.array([t - p.stamp if p is not None else np.nan for p, _ in self._latest])
