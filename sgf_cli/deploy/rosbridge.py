"""The default fleet backend: a rosbridge v2 server over WebSocket, through roslibpy.

What a lab with rosbridge_server, limo_base and vrpn_client_ros runs. roslibpy's Twisted reactor runs
in a daemon thread (one per process); pose callbacks store the latest pose per robot under a lock.
Stopping is confirmed by a round trip: zeros are published, then a service call goes out on the same
socket, and rosbridge answers in order (even "no such service" is an answer), so once the reply is
back the zeros have reached the bridge.
"""

from __future__ import annotations

import contextlib
import threading
import time
from typing import Any

import numpy as np

from sgf_cli.deploy.fleet import Clock, Fleet, FleetError, RealClock
from sgf_cli.deploy.fleet_config import FleetConfig
from sgf_cli.deploy.protocol import BOOL_TYPE, POSE_TYPE, TWIST_TYPE, Pose, parse_pose, parse_twist, twist_msg


class RosbridgeFleet(Fleet):
    def __init__(self, config: FleetConfig, url: str, clock: Clock | None = None, listen_commands: bool = False,
                 keep_history: bool = False) -> None:
        """listen_commands: a recorder -- subscribe to the command topics instead of publishing on them.
        keep_history: keep every pose (stamp, x, y, yaw) and command (wall time, vx, vy, wz) received."""
        super().__init__(config, clock or RealClock(), command=not listen_commands)
        self.url, self.listen_commands, self.keep_history = url, listen_commands, keep_history
        self.pose_history: list[list[tuple[float, float, float, float]]] = [[] for _ in config.robots]
        self.cmd_history: list[list[tuple[float, float, float, float]]] = [[] for _ in config.robots]
        self.age_history: list[float] = []
        n = len(config.robots)
        self._lock = threading.Lock()
        self._latest: list[tuple[Pose | None, float]] = [(None, -np.inf)] * n
        self._counts = np.zeros(n, dtype=np.int64)
        self._age = np.full(n, np.nan)
        self._estop = False
        self._lost = False
        self.ros: Any = None  # a roslibpy.Ros once connect() made one (roslibpy has no types)
        self._cmd: dict[int, Any] = {}  # roslibpy.Topic by robot

    # -- connection -------------------------------------------------------------------------
    def connect(self, timeout: float) -> None:
        import roslibpy
        from roslibpy.comm import select_factory

        factory = select_factory()
        factory.set_initial_delay(0.2)  # reconnect quickly after a dropped socket
        factory.set_max_delay(1.0)
        self.ros = roslibpy.Ros(host=self.url)
        try:
            self.ros.run(timeout=timeout)
        except Exception:
            self._terminate()
            raise FleetError(f"rosbridge: no connection to {self.url} within {timeout:g} s "
                             "(is rosbridge_server running there?)") from None
        self.ros.on("close", self._on_close)
        self.ros.on("ready", self._on_ready)
        for i, r in enumerate(self.config.robots):
            topic = roslibpy.Topic(self.ros, r.pose_topic, POSE_TYPE, queue_length=1)
            topic.subscribe(lambda msg, i=i: self._on_pose(i, msg))
            if self.commanded[i]:
                cmd = roslibpy.Topic(self.ros, r.cmd_topic, TWIST_TYPE, queue_size=1)
                cmd.advertise()
                self._cmd[i] = cmd
            elif self.listen_commands:
                roslibpy.Topic(self.ros, r.cmd_topic, TWIST_TYPE).subscribe(lambda msg, i=i: self._on_cmd(i, msg))
        if self.config.estop_topic:
            roslibpy.Topic(self.ros, self.config.estop_topic, BOOL_TYPE).subscribe(self._on_estop)

    def _on_close(self, *_) -> None:
        self._lost = True

    def _on_ready(self, *_) -> None:
        self._lost = False

    def _on_pose(self, i: int, msg: dict) -> None:
        pose = parse_pose(msg)
        now = self.clock.now()
        wall = time.time()
        with self._lock:
            self._latest[i] = (pose, now)
            self._counts[i] += 1
            self._age[i] = wall - pose.stamp
            if self.keep_history:
                self.pose_history[i].append((pose.stamp, pose.x, pose.y, pose.yaw))
                self.age_history.append(wall - pose.stamp)

    def _on_cmd(self, i: int, msg: dict) -> None:
        with self._lock:
            self.cmd_history[i].append((time.time(), *parse_twist(msg)))

    def _on_estop(self, msg: dict) -> None:
        if bool(msg.get("data")):
            self._estop = True

    # -- the interface ----------------------------------------------------------------------
    def latest(self) -> list[tuple[Pose | None, float]]:
        with self._lock:
            return list(self._latest)

    def publish(self, commands: np.ndarray) -> None:
        for i, topic in self._cmd.items():
            topic.publish(twist_msg(*commands[i]))

    def connected(self) -> bool:
        return self.ros is not None and not self._lost and bool(self.ros.is_connected)

    def estop(self) -> bool:
        return self._estop

    def stop(self, timeout: float) -> bool:
        if self.ros is None:
            return False
        if not self._cmd:
            return True
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:  # until a round trip proves the zeros arrived, or the bound
            reconnected = not self.connected()
            while not self.connected() and time.monotonic() < deadline:
                time.sleep(0.02)
            if not self.connected():
                return False
            # After a reconnect a fresh ROS publisher needs a moment before subscribers hear it: keep repeating.
            repeat_until = time.monotonic() + (0.5 if reconnected else 0.0)
            with contextlib.suppress(Exception):  # the socket may drop again mid-way: go round
                for k in range(100):
                    self.publish(self.zero())
                    if k >= 2 and time.monotonic() >= repeat_until:
                        break
                    time.sleep(0.02)
                if self._round_trip(min(2.0, max(0.2, deadline - time.monotonic()))):
                    return True
            time.sleep(0.05)
        return False

    def _round_trip(self, timeout: float) -> bool:
        import roslibpy

        try:
            roslibpy.Service(self.ros, "/rosapi/get_time", "rosapi/GetTime").call(roslibpy.ServiceRequest(),
                                                                                  timeout=timeout)
        except roslibpy.core.ServiceException:
            pass  # an error reply still proves the bridge has read everything sent before it
        except Exception:
            return False
        return True

    def close(self) -> None:
        if self.ros is None:
            return
        with contextlib.suppress(Exception):
            if self.ros.is_connected:
                self.ros.close(timeout=1.0)
        self._terminate()

    def _terminate(self) -> None:
        with contextlib.suppress(Exception):
            self.ros.factory.manager.terminate()

    def counts(self) -> np.ndarray:
        with self._lock:
            return self._counts.copy()

    def pose_age(self) -> np.ndarray:
        with self._lock:
            return self._age.copy()

    def topics(self, timeout: float = 1.0) -> list[str] | None:
        import roslibpy

        try:
            res = roslibpy.Service(self.ros, "/rosapi/topics", "rosapi/Topics").call(roslibpy.ServiceRequest(),
                                                                                     timeout=timeout)
            return list(res["topics"])
        except Exception:
            return None
