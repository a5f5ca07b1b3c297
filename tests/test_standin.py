"""sgf standin as a real server process on an ephemeral port: the rosbridge v2 protocol (advertise,
publish, subscribe, unsubscribe, rosapi), simulated bases, faults, and the ground truth on SIGTERM."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from deploy_support import Standin
from websockets.sync.client import connect

from sgf_cli.deploy.protocol import parse_pose, twist_msg


def _recv_until(ws, pred, timeout=10.0):
    end = time.time() + timeout
    while time.time() < end:
        msg = json.loads(ws.recv(timeout=max(0.01, end - time.time())))
        if pred(msg):
            return msg
    raise TimeoutError


def _poses(ws, topic, count):
    out = []
    while len(out) < count:
        m = _recv_until(ws, lambda m: m.get("op") == "publish" and m["topic"] == topic)
        out.append(parse_pose(m["msg"]))
    return out


def _pose_after(ws, topic, t):
    """The first pose of `topic` stamped after t (the socket queues the stream meanwhile)."""
    m = _recv_until(ws, lambda m: m.get("op") == "publish" and m["topic"] == topic and parse_pose(m["msg"]).stamp > t)
    return parse_pose(m["msg"])


@pytest.fixture
def standin(tmp_path):
    s = Standin(tmp_path, "--robots", "3", "--seed", "4", "--fault", "nan:limo3", "--drive", "mecanum",
                "--noise", "0.001")
    yield s
    s.kill()


def test_protocol_motion_and_ground_truth(standin):
    with connect(standin.url) as ws, connect(standin.url) as listener:
        ws.send(json.dumps({"op": "subscribe", "id": "s1", "topic": "/vrpn_client_node/limo1/pose",
                            "type": "geometry_msgs/PoseStamped"}))
        first = _poses(ws, "/vrpn_client_node/limo1/pose", 5)
        assert all(p.finite for p in first) and abs(first[-1].stamp - time.time()) < 1.0
        span = first[-1].stamp - first[0].stamp
        assert 0.04 < span < 0.5  # ~50 Hz
        # rosapi: the robot topics are listed; an unknown service gets rosbridge's error reply.
        ws.send(json.dumps({"op": "call_service", "id": "c1", "service": "/rosapi/topics", "args": {}}))
        rep = _recv_until(ws, lambda m: m.get("op") == "service_response")
        assert rep["id"] == "c1" and rep["result"] and "/limo2/cmd_vel" in rep["values"]["topics"]
        ws.send(json.dumps({"op": "call_service", "id": "c2", "service": "/nope", "args": {}}))
        rep = _recv_until(ws, lambda m: m.get("op") == "service_response")
        assert rep["id"] == "c2" and rep["result"] is False
        # A second client hears the commands (how sgf record listens to a teleoperator).
        listener.send(json.dumps({"op": "subscribe", "topic": "/limo1/cmd_vel", "type": "geometry_msgs/Twist"}))
        time.sleep(0.2)
        ws.send(json.dumps({"op": "advertise", "id": "a1", "topic": "/limo1/cmd_vel", "type": "geometry_msgs/Twist"}))
        t0 = time.time()
        ws.send(json.dumps({"op": "publish", "topic": "/limo1/cmd_vel", "msg": twist_msg(0.0, 0.3, 0.0)}))
        heard = _recv_until(listener, lambda m: m.get("op") == "publish")
        assert heard["msg"]["linear"]["y"] == 0.3
        # The mecanum base moves sideways (its body y) with the latched command, at 0.3 m/s.
        time.sleep(1.0)
        p = _pose_after(ws, "/vrpn_client_node/limo1/pose", t0 + 1.0)
        yaw = first[-1].yaw
        side = np.array([-math.sin(yaw), math.cos(yaw)])
        moved = np.array([p.x - first[-1].x, p.y - first[-1].y])
        assert 0.2 < moved @ side < 0.45 and abs(moved @ np.array([side[1], -side[0]])) < 0.03
        ws.send(json.dumps({"op": "publish", "topic": "/limo1/cmd_vel", "msg": twist_msg(5.0, 0.0, 0.0)}))
        ws.send(json.dumps({"op": "publish", "topic": "/limo1/cmd_vel", "msg": twist_msg(0.0, 0.0, 0.0)}))
        # The faulty robot's stream is NaN; unsubscribing ends a stream.
        ws.send(json.dumps({"op": "subscribe", "topic": "/vrpn_client_node/limo3/pose"}))
        bad = _poses(ws, "/vrpn_client_node/limo3/pose", 2)
        assert not bad[-1].finite
        ws.send(json.dumps({"op": "unsubscribe", "id": "s1", "topic": "/vrpn_client_node/limo1/pose"}))
        ws.send(json.dumps({"op": "unsubscribe", "topic": "/vrpn_client_node/limo3/pose"}))
        # Messages already in flight may still arrive; after them the socket must go quiet (a stream that
        # went on would keep it busy past the deadline, however loaded the machine).
        deadline = time.time() + 10.0
        while True:
            try:
                _recv_until(ws, lambda m: m.get("op") == "publish", timeout=0.7)
            except TimeoutError:
                break
            if time.time() > deadline:
                pytest.fail("pose streams go on after unsubscribe")
    truth = standin.stop()
    cmds = np.array(truth["commands"])
    assert cmds.shape == (3, 5) and np.allclose(cmds[:, 1], 0) and cmds[0, 0] >= t0 - 0.01
    assert cmds[1, 2] == 5.0  # logged as received, though the base saturates it at 1 m/s
    assert truth["final_commands"][0] == [0.0, 0.0, 0.0] and truth["robots"] == ["limo1", "limo2", "limo3"]
    assert truth["trajectory"] and not truth["collisions"]


def test_bad_messages_do_not_break_the_server(standin):
    with connect(standin.url) as ws:
        ws.send("not json")
        ws.send(json.dumps({"op": "publish", "topic": "/limo2/cmd_vel", "msg": {"linear": "fast"}}))
        ws.send(json.dumps({"op": "call_service", "id": "c", "service": "/rosapi/get_time"}))
        rep = _recv_until(ws, lambda m: m.get("op") == "service_response")
        assert abs(rep["values"]["time"]["secs"] - time.time()) < 5
    truth = standin.stop()
    assert math.isnan(truth["commands"][0][2]) and truth["final_commands"][1] == [0.0, 0.0, 0.0]


def test_the_prey_runs_the_evader_rule_once_the_hunt_starts(tmp_path):
    s = Standin(tmp_path, "--robots", "3", "--task", "pursuit", "--seed", "2", name="pursuit")
    try:
        with connect(s.url) as ws:
            topic = "/vrpn_client_node/limo3/pose"
            ws.send(json.dumps({"op": "subscribe", "topic": topic}))
            p0 = _poses(ws, topic, 1)[0]
            time.sleep(0.5)
            p1 = _pose_after(ws, topic, time.time())
            assert math.hypot(p1.x - p0.x, p1.y - p0.y) < 0.01  # the prey waits for the hunt
            ws.send(json.dumps({"op": "publish", "topic": "/limo1/cmd_vel", "msg": twist_msg(0.1, 0.0, 0.0)}))
            t0 = time.time()
            time.sleep(1.0)
            p2 = _pose_after(ws, topic, t0 + 1.0)
            ws.send(json.dumps({"op": "publish", "topic": "/limo1/cmd_vel", "msg": twist_msg(0.0, 0.0, 0.0)}))
        truth = s.stop()
    finally:
        s.kill()
    moved = math.hypot(p2.x - p1.x, p2.y - p1.y)
    assert 0.2 < moved < 0.7  # 15 task units/s at 25 units/m is 0.6 m/s (less where it meets the arena edge)
    assert all(int(c[1]) == 0 for c in truth["commands"])


@pytest.mark.parametrize(("host", "warned"), [("0.0.0.0", True), ("127.0.0.1", False)])
def test_listening_beyond_this_machine_warns(host, warned, caplog, monkeypatch):
    from sgf_cli.config import TaskConfig
    from sgf_cli.deploy import standin
    from stages import standin as stage

    monkeypatch.setattr(standin, "run", lambda *a, **k: {"commands": [], "collisions": [], "exits": []})  # no server
    stage.run(TaskConfig(name="rendezvous", n_agents=2), 2, "", host, 0, duration=0.3)
    warnings = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert any("reachable from other machines" in w for w in warnings) is warned
