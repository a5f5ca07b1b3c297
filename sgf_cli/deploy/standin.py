"""The stand-in fleet: a rosbridge v2 server (WebSocket JSON) in front of a simulated fleet.

It speaks what roslibpy and roslibjs send -- advertise, unadvertise, publish, subscribe, unsubscribe,
call_service -- and routes any topic between its clients (so a recorder hears the commands, and an
operator's e-stop reaches deploy). Commands on a robot's cmd topic drive that simulated base; its
mocap pose is published on its pose topic at `mocap_rate` with noise and latency. Two rosapi services
are answered (/rosapi/topics, /rosapi/get_time), others get rosbridge's error reply. roslibpy asks
for nothing on connect, so nothing else is needed.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import signal
import time
from collections.abc import Callable
from typing import Any

from sgf_cli.deploy.fleet_config import FleetConfig
from sgf_cli.deploy.protocol import BOOL_TYPE, POSE_TYPE, TWIST_TYPE, parse_twist, pose_msg, sec_to_stamp
from sgf_cli.deploy.simulator import FleetSim

_DUMPS = json.JSONEncoder(separators=(",", ":"), allow_nan=True).encode
QUEUE_LIMIT = 2000  # messages waiting for a slow client before the oldest are dropped


class _Client:
    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.queue: asyncio.Queue[str] = asyncio.Queue()
        self.topics: set[str] = set()

    def send(self, text: str) -> None:
        if self.queue.qsize() >= QUEUE_LIMIT:
            self.queue.get_nowait()
        self.queue.put_nowait(text)


class Standin:
    def __init__(self, fleet: FleetConfig, sim: FleetSim, mocap_rate: float = 50.0) -> None:
        self.fleet, self.sim, self.period = fleet, sim, 1.0 / mocap_rate
        self.clients: set[_Client] = set()
        self.subs: dict[str, set[_Client]] = {}
        self.types: dict[str, str] = {r.pose_topic: POSE_TYPE for r in fleet.robots}
        self.types.update({r.cmd_topic: TWIST_TYPE for r in fleet.robots})
        if fleet.estop_topic:
            self.types[fleet.estop_topic] = BOOL_TYPE
        self.cmd_index = {r.cmd_topic: i for i, r in enumerate(fleet.robots)}
        self.seq = 0
        self.dropped_clients = 0
        self.messages_in = 0

    # -- the mocap loop -------------------------------------------------------------------------
    async def mocap_loop(self) -> None:
        loop = asyncio.get_running_loop()
        latency = self.sim.params.pose_latency
        next_t = time.time()
        while True:
            now = time.time()
            self.sim.advance(now)
            poses = self.sim.mocap(now)
            self.seq += 1
            texts = []
            for r, p in zip(self.fleet.robots, poses, strict=True):
                if p is not None and self.subs.get(r.pose_topic):
                    msg = pose_msg(p.x, p.y, p.yaw, p.stamp, self.fleet.frame_id, self.seq)
                    texts.append((r.pose_topic, _DUMPS({"op": "publish", "topic": r.pose_topic, "msg": msg})))
            if texts:
                loop.call_later(latency, self._deliver, texts)
            if self.sim.socket_lost(now):
                for c in list(self.clients):
                    self._drop(c)
            next_t += self.period
            await asyncio.sleep(max(0.0, next_t - time.time()))

    def _deliver(self, texts: list[tuple[str, str]]) -> None:
        if self.sim.socket_lost(time.time()):
            return
        for topic, text in texts:
            for c in self.subs.get(topic, ()):
                c.send(text)

    def _drop(self, c: _Client) -> None:
        self.dropped_clients += 1
        self._forget(c)
        transport = getattr(c.ws, "transport", None)
        if transport is not None:
            transport.abort()  # a lost socket, not a polite close

    def _forget(self, c: _Client) -> None:
        self.clients.discard(c)
        for subs in self.subs.values():
            subs.discard(c)

    # -- one client -----------------------------------------------------------------------------
    async def handle(self, ws: Any) -> None:
        if self.sim.socket_lost(time.time()):
            transport = getattr(ws, "transport", None)
            if transport is not None:
                transport.abort()
            return
        c = _Client(ws)
        self.clients.add(c)
        writer = asyncio.create_task(self._writer(c))
        try:
            async for raw in ws:
                if c not in self.clients:
                    break
                self._on_message(c, raw)
        except Exception:
            pass  # a dropped client is business as usual
        finally:
            self._forget(c)
            writer.cancel()

    async def _writer(self, c: _Client) -> None:
        with contextlib.suppress(Exception):
            while True:
                await c.ws.send(await c.queue.get())

    def _on_message(self, c: _Client, raw: str | bytes) -> None:
        self.messages_in += 1
        try:
            msg = json.loads(raw)
            op = msg.get("op")
        except (ValueError, AttributeError):
            return
        topic = msg.get("topic", "")
        if op == "publish":
            self._publish(c, topic, msg.get("msg", {}))
        elif op == "subscribe":
            self.subs.setdefault(topic, set()).add(c)
            if msg.get("type"):
                self.types.setdefault(topic, msg["type"])
        elif op == "unsubscribe":
            self.subs.get(topic, set()).discard(c)
        elif op == "advertise":
            c.topics.add(topic)
            if msg.get("type"):
                self.types.setdefault(topic, msg["type"])
        elif op == "unadvertise":
            c.topics.discard(topic)
        elif op == "call_service":
            c.send(_DUMPS(self._service(msg)))

    def _publish(self, c: _Client, topic: str, body: dict) -> None:
        now = time.time()
        i = self.cmd_index.get(topic)
        if i is not None:
            self.sim.advance(now)
            self.sim.command(i, parse_twist(body), now)
        text = None
        for other in self.subs.get(topic, ()):
            if other is not c:
                text = text or _DUMPS({"op": "publish", "topic": topic, "msg": body})
                other.send(text)

    def _service(self, msg: dict) -> dict:
        name = msg.get("service", "")
        reply: dict[str, Any] = {"op": "service_response", "service": name, "result": True}
        if "id" in msg:
            reply["id"] = msg["id"]
        if name == "/rosapi/topics":
            topics = sorted(self.types)
            reply["values"] = {"topics": topics, "types": [self.types[t] for t in topics]}
        elif name == "/rosapi/get_time":
            reply["values"] = {"time": sec_to_stamp(time.time())}
        else:
            reply.update(result=False, values=f"Service {name} does not exist")
        return reply

    # -- running --------------------------------------------------------------------------------
    async def serve(self, host: str, port: int, on_ready: Callable[[int], None], duration: float = 0.0) -> None:
        from websockets.asyncio.server import serve

        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, stop.set)
        async with serve(self.handle, host, port, max_size=2**22, ping_interval=None, compression=None) as server:
            bound = next(iter(server.sockets)).getsockname()[1]
            on_ready(int(bound))
            mocap = asyncio.create_task(self.mocap_loop())
            try:
                if duration > 0:
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(stop.wait(), duration)
                else:
                    await stop.wait()
            finally:
                mocap.cancel()
                self.sim.advance(time.time())


def run(fleet: FleetConfig, sim: FleetSim, host: str, port: int, on_ready: Callable[[int], None],
        mocap_rate: float = 50.0, duration: float = 0.0) -> dict:
    """Serve until SIGINT/SIGTERM (or `duration` seconds); returns the ground truth."""
    standin = Standin(fleet, sim, mocap_rate)
    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(standin.serve(host, port, on_ready, duration))
    truth = sim.ground_truth()
    truth.update(messages_in=standin.messages_in, dropped_clients=standin.dropped_clients)
    return truth
