"""Faults end to end through the stand-in (subprocesses, ephemeral port): a frozen pose stops that robot
within the watchdog timeout; a yaw flipped by pi fails the preflight and `sgf deploy check --arm`; a
dropped socket aborts the run and the zeros still reach every robot after the reconnect."""

from __future__ import annotations

import numpy as np
import pytest
from deploy_support import Standin, commands_by_robot, rendezvous_export, start

from sgf_cli.deploy.fleet_config import Limits

LIM = Limits()
RATE = 20.0


@pytest.fixture(scope="module")
def export(tmp_path_factory):
    return rendezvous_export(tmp_path_factory.mktemp("export"))


def _deploy(tmp, url, export, duration, name="deploy", *extra):
    proc, err = start(["deploy", "--backend", "rosbridge", "--url", url, "--policy", str(export), "--duration",
                       str(duration), "--out", str(tmp / name), *extra], tmp, name)
    return proc.wait(120), err.read_text()


def _deploy_under(tmp, export, seed: int, fault: str, duration: float) -> tuple[int, str, dict]:
    """sgf deploy against a stand-in with one fault; (exit code, stderr, the stand-in's ground truth)."""
    standin = Standin(tmp, "--robots", "5", "--seed", str(seed), "--fault", fault)
    try:
        rc, err = _deploy(tmp, standin.url, export, duration)
        truth = standin.stop()
    finally:
        standin.kill()
    return rc, err, truth


@pytest.mark.parametrize(("kind", "says"), [("freeze", "frozen"), ("drop", "limo2"), ("nan", "limo2"),
                                          ("jump", "limo2")])
def test_a_pose_fault_stops_that_robot_within_half_a_second(tmp_path, export, kind, says):
    """Every per-robot pose fault of the stand-in, through the real bridge: from 0.5 s after the fault (the
    watchdog timeout, one tick and a transport allowance) the stand-in, an independent listener, hears only
    zeros for limo2; the run ends with every robot at zero."""
    rc, err, truth = _deploy_under(tmp_path, export, 0, f"{kind}:limo2@2.5", 8)
    assert rc == 3 and "limo2" in err and says in err, err
    t_fault = truth["t_first_command"] + 2.5
    cmds = commands_by_robot(truth)
    before = cmds[1][cmds[1][:, 0] < t_fault]
    assert np.any(before[:, 1:] != 0)  # limo2 was moving
    bound = LIM.pose_timeout + 1.0 / RATE + 0.15
    assert bound <= 0.5
    after = cmds[1][cmds[1][:, 0] > t_fault + bound]
    assert len(after) and np.all(after[:, 1:] == 0.0)
    assert np.all(np.array(truth["final_commands"]) == 0.0)


def test_yaw_flip_fails_the_preflight_and_the_check(tmp_path, export):
    standin = Standin(tmp_path, "--robots", "5", "--seed", "1", "--fault", "yaw-flip:limo3")
    try:
        rc, err = _deploy(tmp_path, standin.url, export, 5)
        proc, check_err = start(["deploy", "check", "--backend", "rosbridge", "--url", standin.url, "--robots", "5",
                                 "--arm", "--listen", "1"], tmp_path, "check")
        out, _ = proc.communicate(timeout=120)
        check_rc = proc.returncode
        truth = standin.stop()
    finally:
        standin.kill()
    assert rc == 3 and "heading test failed" in err and "limo3" in err and "flipped" in err
    assert not (tmp_path / "deploy").exists()  # nothing ran, nothing written
    for c in commands_by_robot(truth).values():
        assert np.abs(c[:, 1:3]).max() <= 0.08 + 1e-12 and np.all(c[:, 3] == 0) and np.all(c[-1, 1:] == 0)
    assert check_rc == 2, check_err.read_text()
    rows = {line.split()[0]: line for line in out.splitlines() if line.startswith("limo")}
    assert "flipped" in rows["limo3"] and rows["limo1"].rstrip().endswith("ok")
    assert "command-to-pose latency" in out


def test_socket_loss_aborts_and_the_zeros_follow(tmp_path, export):
    rc, err, truth = _deploy_under(tmp_path, export, 2, "socket-loss@2.5-3.0", 8)
    assert rc == 3 and "connection to the fleet lost" in err
    assert truth["dropped_clients"] >= 1
    t_back = truth["t_first_command"] + 3.0
    for c in commands_by_robot(truth).values():
        assert c[-1, 0] >= t_back and np.all(c[-1, 1:] == 0.0)
    assert np.all(np.array(truth["final_commands"]) == 0.0)


def test_a_long_socket_loss_still_ends_with_every_robot_at_zero(tmp_path, export):
    """socket-loss for 3.5 s, longer than the old 2 s stop bound that left five robots driving at up to
    0.22 m/s: deploy keeps reconnecting and sending zeros until they are confirmed. The stand-in's ground
    truth (an independent record of what each robot received) ends with zeros for every robot."""
    rc, err, truth = _deploy_under(tmp_path, export, 2, "socket-loss@2.5-6.0", 8)
    assert rc == 3 and "connection to the fleet lost" in err and "NOT confirmed" not in err
    t_back = truth["t_first_command"] + 6.0
    for c in commands_by_robot(truth).values():
        assert c[-1, 0] >= t_back and np.all(c[-1, 1:] == 0.0)
    assert np.all(np.array(truth["final_commands"]) == 0.0)
