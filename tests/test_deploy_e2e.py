"""End to end, in subprocesses on an ephemeral port: sgf standin + sgf deploy of an exported rendezvous
policy over roslibpy. The robots converge; the stand-in's ground truth shows no collision, no arena exit,
every command within limits, and zeros to every robot within 0.3 s of deploy ending (also on SIGTERM)."""

from __future__ import annotations

import json
import signal
import time

import numpy as np
import pyarrow.parquet as pq
import pytest
from deploy_support import Standin, commands_by_robot, rendezvous_export, spread, start, wait_for

from sgf_cli.deploy.fleet_config import Limits

LIM = Limits()


@pytest.fixture(scope="module")
def export(tmp_path_factory):
    return rendezvous_export(tmp_path_factory.mktemp("export"))


def _deploy_args(url, export, out, duration):
    return ["deploy", "--backend", "rosbridge", "--url", url, "--policy", str(export), "--duration", str(duration),
            "--out", str(out)]


def _assert_zero_at_the_end(truth, t_exit):
    for i, c in commands_by_robot(truth).items():
        assert len(c), f"robot {i} got no command"
        assert np.all(c[-1, 1:] == 0.0), f"robot {i}'s last command {c[-1]} is not zero"
        assert c[-1, 0] <= t_exit + 0.3, f"robot {i}'s zero came {c[-1, 0] - t_exit:.3f} s after deploy ended"
    assert np.all(np.array(truth["final_commands"]) == 0.0) and not truth["pending_commands"]


def test_deploy_converges_safely_and_ends_with_zeros(tmp_path, export):
    standin = Standin(tmp_path, "--robots", "5", "--seed", "0")  # starts spread out: 1.9 m mean pairwise
    try:
        proc, err = start(_deploy_args(standin.url, export, tmp_path / "run", 7), tmp_path, "deploy")
        rc = proc.wait(120)
        t_exit = time.time()
        truth = standin.stop()
    finally:
        standin.kill()
    assert rc == 0, err.read_text()
    assert not truth["collisions"] and not truth["exits"]
    for c in commands_by_robot(truth).values():
        assert np.abs(c[:, 1:3]).max() <= LIM.max_linear + 1e-9 and np.abs(c[:, 3]).max() <= LIM.max_angular + 1e-9
    _assert_zero_at_the_end(truth, t_exit)
    assert spread(truth, -1) < min(1.1, 0.6 * spread(truth, 0))  # a cluster held apart by the separation filter
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["completed"] and m["final_zeros_confirmed"] and m["cumulative_distance"] > 0
    assert all(h["ok"] for h in m["preflight"]["heading"])
    log = pq.read_table(tmp_path / "run" / "run.parquet")
    assert {"pose", "obs", "action", "cmd", "t_compute"} <= set(log.column_names) and log.num_rows == 140
    assert b"sgf.deploy" in log.schema.metadata


def test_sigterm_stops_every_robot_within_0_3_s(tmp_path, export):
    standin = Standin(tmp_path, "--robots", "5", "--seed", "5")
    try:
        proc, err = start(_deploy_args(standin.url, export, tmp_path / "run", 30), tmp_path, "deploy")
        wait_for(err, "preflight passed", proc)
        time.sleep(1.5)
        t_kill = time.time()
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(60)
        t_exit = time.time()
        truth = standin.stop()
    finally:
        standin.kill()
    assert rc == 143, err.read_text()
    _assert_zero_at_the_end(truth, t_exit)
    for c in commands_by_robot(truth).values():
        moving = c[np.abs(c[:, 1:]).sum(-1) > 0]
        assert len(moving) and moving[-1, 0] < t_kill + 0.1  # nothing non-zero after the signal (one tick in flight)
        assert c[-1, 0] >= t_kill  # the zeros answer the signal
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert not m["completed"] and "SIGTERM" in m["reason"]


def test_operator_estop_stops_every_robot(tmp_path, export):
    from websockets.sync.client import connect

    standin = Standin(tmp_path, "--robots", "5", "--seed", "6")
    try:
        proc, err = start(_deploy_args(standin.url, export, tmp_path / "run", 30), tmp_path, "deploy")
        wait_for(err, "preflight passed", proc)
        time.sleep(1.0)
        with connect(standin.url) as ws:  # an operator's console on the same bridge
            ws.send(json.dumps({"op": "advertise", "topic": "/sgf/estop", "type": "std_msgs/Bool"}))
            t_stop = time.time()
            ws.send(json.dumps({"op": "publish", "topic": "/sgf/estop", "msg": {"data": True}}))
            rc = proc.wait(60)
        t_exit = time.time()
        truth = standin.stop()
    finally:
        standin.kill()
    assert rc == 3 and "e-stop on /sgf/estop" in err.read_text()
    _assert_zero_at_the_end(truth, t_exit)
    for c in commands_by_robot(truth).values():
        moving = c[np.abs(c[:, 1:]).sum(-1) > 0]
        assert moving[-1, 0] < t_stop + 0.3
