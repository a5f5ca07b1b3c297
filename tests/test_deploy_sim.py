"""The control loop on the in-process sim backend (virtual time, so runs take a fraction of real time):
convergence and safety, faults stopping robots, the preflight, e-stop, socket loss, pursuit, mecanum."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from sgf_cli.deploy.fleet import SimFleet
from sgf_cli.deploy.fleet_config import FleetConfig, limos
from sgf_cli.deploy.loop import Controller, random_policy, scripted
from sgf_cli.deploy.metrics import run_metrics
from sgf_cli.deploy.observe import evaders
from sgf_cli.deploy.preflight import DeployAbort, DeployOptions
from sgf_cli.deploy.simulator import FleetSim, SimParams, parse_fault
from sgf_cli.envs import get_task


def _task(name: str, n: int) -> dict:
    return {"name": name, **get_task(name, n_agents=n).params()}


def _run(name="rendezvous", n=5, faults=(), duration=12.0, policy="scripted", seed=1, drive="differential",
         estop_at=None, armed=True, on_status=None):
    task = _task(name, n)
    ev = evaders(task)
    cfg = FleetConfig(robots=limos(n + ev, ev, drive))
    sim = FleetSim(cfg, SimParams(), tuple(parse_fault(f) for f in faults), seed=seed, task=task)
    fleet = SimFleet(cfg, sim, estop_at=estop_at)
    fleet.connect(1.0)
    decide = scripted(task) if policy == "scripted" else random_policy(task, seed)
    ctl = Controller(task, cfg, fleet, decide, DeployOptions(duration=duration, armed=armed))
    ctl.on_status = on_status
    res = ctl.execute()
    return ctl, res, sim.ground_truth(), cfg


def _commands(truth):
    c = np.array(truth["commands"]).reshape(-1, 5)
    return {i: c[c[:, 1] == i] for i in range(len(truth["robots"]))}


def _spread(truth, row):
    tr = np.array(truth["trajectory"][row][1:]).reshape(-1, 3)[:, :2]
    d = np.linalg.norm(tr[:, None] - tr[None], axis=-1)
    return d.sum() / (len(tr) * (len(tr) - 1))


@pytest.mark.parametrize("drive", ["differential", "mecanum"])
def test_rendezvous_converges_safely_and_ends_with_zeros(drive):
    ctl, res, truth, cfg = _run(drive=drive)
    assert res.completed and res.stopped_confirmed, res.reason
    assert _spread(truth, -1) < 0.6 * _spread(truth, 0)
    assert not truth["collisions"] and not truth["exits"]
    lim = cfg.limits
    for c in _commands(truth).values():
        assert np.abs(c[:, 2:4]).max() <= lim.max_linear + 1e-9 and np.abs(c[:, 4]).max() <= lim.max_angular + 1e-9
        assert np.all(c[-1, 2:] == 0.0)  # the last command each robot got is zero ...
    assert np.all(np.array(truth["final_commands"]) == 0.0) and not truth["pending_commands"]  # ... and latched
    m = run_metrics(ctl, res)
    assert m["completed"] and m["cumulative_distance"] > 0 and m["spread_end_m"] < m["spread_start_m"]
    assert m["min_separation_m"] >= cfg.limits.min_separation - 0.05
    if drive == "mecanum":
        assert max(np.abs(c[:, 4]).max() for c in _commands(truth).values()) == 0.0  # translates, never turns
    table = res.log.table({"task": "rendezvous"})
    for col in ("pose", "obs", "action", "cmd", "t_policy", "t_compute", "state"):
        assert col in table.column_names
    assert table.num_rows == len(res.log) == round(12.0 * cfg.rate)


def test_scripted_beats_random_on_cumulative_distance():
    good = _run(duration=8.0)
    bad = _run(duration=8.0, policy="random")
    assert run_metrics(*good[:2])["cumulative_distance"] < 0.8 * run_metrics(*bad[:2])["cumulative_distance"]


def test_frozen_pose_stops_that_robot_within_the_timeout():
    ctl, res, truth, cfg = _run(faults=("freeze:limo2@3",), duration=8.0)
    assert not res.completed and "limo2" in res.reason and "frozen" in res.reason
    t_freeze = truth["t_first_command"] + 3.0
    limit = t_freeze + cfg.limits.pose_timeout + 2.0 / cfg.rate + 1e-6  # the timeout, then the next tick
    c = _commands(truth)[1]
    assert np.any(c[(c[:, 0] < t_freeze)][:, 2:] != 0)  # it was moving before
    assert np.all(c[c[:, 0] > limit][:, 2:] == 0.0)
    others = _commands(truth)[0]
    assert np.any(others[(others[:, 0] > limit) & (others[:, 0] < limit + 1.0)][:, 2:] != 0)  # the others go on
    assert any(e["kind"] == "stop" and e["robot"] == "limo2" for e in res.events)


def test_nan_poses_stop_the_robot_and_it_resumes():
    ctl, res, truth, _ = _run(faults=("nan:limo1@2-2.6",), duration=6.0)
    assert res.completed
    kinds = [(e["kind"], e["robot"]) for e in res.events]
    assert ("stop", "limo1") in kinds and ("resume", "limo1") in kinds
    assert any("NaN" in e["reason"] for e in res.events)


def test_yaw_flip_fails_the_preflight():
    ctl, res, truth, _ = _run(faults=("yaw-flip:limo3",))
    assert not res.completed and "preflight" in res.reason and "limo3" in res.reason and "flipped" in res.reason
    assert len(res.log) == 0
    for c in _commands(truth).values():
        assert np.abs(c[:, 2:]).max() <= 0.08 + 1e-12 and c[-1, 2] == 0.0  # only the nudge, then zeros


def test_yaw_flip_during_the_run_stops_the_robot():
    ctl, res, truth, _ = _run(faults=("yaw-flip:limo2@3",), duration=8.0)
    assert not res.completed and "limo2" in res.reason and "yaw jumped" in res.reason
    assert not truth["exits"] and not truth["collisions"]


def test_estop_stops_everything():
    ctl, res, truth, _ = _run(estop_at=4.0, duration=10.0)
    assert not res.completed and "e-stop" in res.reason
    assert all(np.all(c[-1, 2:] == 0) for c in _commands(truth).values())
    assert truth["t_end"] < 6.0


def test_socket_loss_aborts_and_the_zeros_follow_the_reconnect():
    ctl, res, truth, _ = _run(faults=("socket-loss@3-3.5",), duration=8.0)
    assert not res.completed and "connection" in res.reason and res.stopped_confirmed
    c = _commands(truth)
    t_back = truth["t_first_command"] + 3.5
    assert all(cc[-1, 0] >= t_back and np.all(cc[-1, 2:] == 0) for cc in c.values())
    assert np.all(np.array(truth["final_commands"]) == 0.0)


def test_dry_run_publishes_only_zeros():
    ctl, res, truth, _ = _run(duration=3.0, armed=False)
    assert res.completed and not res.preflight["heading"]
    assert all(np.all(c[:, 2:] == 0) for c in _commands(truth).values())
    assert np.abs(np.asarray(res.log.rows["cmd_planned"])).max() > 0  # ... while computing what it would send


def test_pursuit_with_a_prey_robot():
    good = _run("pursuit", 4, duration=10.0)
    bad = _run("pursuit", 4, duration=10.0, policy="random")
    assert good[1].completed and bad[1].completed
    assert not good[2]["collisions"] and not good[2]["exits"]
    assert 4 not in {int(i) for i in np.array(good[2]["commands"])[:, 1]}  # the prey is never commanded
    assert run_metrics(*good[:2])["cumulative_distance"] < run_metrics(*bad[:2])["cumulative_distance"]


def test_formation_runs_on_a_fleet_with_its_own_law():
    """formation observes as rendezvous does (its fleet twin) but its law has no numpy twin: deploy's scripted
    policy runs the task's own, and the robots close on the ring."""
    from sgf_cli.config import TaskConfig
    from stages.deploy import policy_for

    decide, task, _ = policy_for("scripted", TaskConfig(name="formation", n_agents=4), 0)
    cfg = FleetConfig(robots=limos(4))
    fleet = SimFleet(cfg, FleetSim(cfg, SimParams(), seed=1, task=task))
    fleet.connect(1.0)
    ctl = Controller(task, cfg, fleet, decide, DeployOptions(duration=12.0))
    res = ctl.execute()
    assert res.completed and res.stopped_confirmed, res.reason
    state = np.asarray(res.log.rows["state"])  # the sim frame's [pos, vel]
    off = [np.abs(np.linalg.norm(s[:8].reshape(4, 2), axis=-1) - task["radius"]).mean() for s in state[[0, -1]]]
    assert off[1] < 0.2 * off[0]
    assert run_metrics(ctl, res)["min_separation_m"] >= cfg.limits.min_separation - 0.05


def test_fleet_must_match_the_task():
    task = _task("rendezvous", 5)
    cfg = FleetConfig(robots=limos(4))
    fleet = SimFleet(cfg, FleetSim(cfg))
    with pytest.raises(DeployAbort, match="5 agents"):
        Controller(task, cfg, fleet, scripted(task))
    cfg5 = dataclasses.replace(FleetConfig(robots=limos(5)), rate=15.0)
    with pytest.raises(DeployAbort, match="whole multiple"):
        Controller(task, cfg5, SimFleet(cfg5, FleetSim(cfg5)), scripted(task))


@pytest.mark.parametrize(("when", "armed"), [(0, True), (40, True), (40, False)])
def test_a_non_finite_command_never_reaches_a_robot(when, armed):
    """A policy that turns NaN (an export fine at batch 8, NaN at batch 1 did this) stops the run at the last
    gate: no NaN is published, every robot gets zeros, and the run reports why."""
    task = _task("rendezvous", 5)
    cfg = FleetConfig(robots=limos(5, 0, "differential"))
    sim = FleetSim(cfg, SimParams(), (), seed=1, task=task)
    fleet = SimFleet(cfg, sim)
    fleet.connect(1.0)
    law, calls = scripted(task), []

    def goes_nan(vec, obs):
        calls.append(1)
        a = np.asarray(law(vec, obs), dtype=float)
        return a * np.nan if len(calls) > when else a

    res = Controller(task, cfg, fleet, goes_nan, DeployOptions(duration=12.0, armed=armed)).execute()
    truth = sim.ground_truth()
    assert not res.completed and "non-finite command" in res.reason
    c = np.array(truth["commands"]).reshape(-1, 5)
    assert np.isfinite(c).all() and len(c) > 0
    assert np.all(np.array(truth["final_commands"]) == 0.0)


def test_a_persistent_pose_jump_is_a_fault_not_a_new_truth():
    """jump:limo2 (+0.5 m for good): the jumped pose used to be accepted after 0.2 s, with no event, and the
    safety filter worked on a pose 0.5 m wrong. Now limo2 is stopped, with an event, and the run ends."""
    ctl, res, truth, _ = _run(faults=("jump:limo2@3",), duration=8.0)
    stops = [e for e in res.events if e.get("kind") == "stop" and e.get("robot") == "limo2"]
    assert stops and "more than the robot can drive" in stops[0]["reason"]
    assert not res.completed and "limo2" in res.reason
    assert not truth["exits"] and not truth["collisions"]


def test_an_export_says_its_task_and_n(tmp_path, monkeypatch, capsys):
    """params.yaml's task is N = 5; the export is of N = 3: without --n-agents the export's own task plays,
    with a flag that disagrees it is refused."""
    from cli_support import run_cli
    from deploy_support import rendezvous_export

    export = rendezvous_export(tmp_path, n=3)
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(monkeypatch, capsys, "deploy", "--backend", "sim", "--policy", str(export),
                           "--duration", "0.5", "--out", "run")
    assert code == 0, err
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["n_agents"] == 3
    code, _, err = run_cli(monkeypatch, capsys, "deploy", "--backend", "sim", "--policy", str(export),
                           "--duration", "0.5", "--out", "run2", "--n-agents", "4")
    assert code != 0 and "4" in err and not (tmp_path / "run2").exists()


def test_the_status_each_second_counts_the_robots_driving():
    """Controller.on_status (sgf deploy's live status line): once a second, the tick rate, the robots with
    fresh poses that are not stopped, and the spread. limo1's poses are NaN for 1.5 s (after the ~1 s
    preflight, from about 2 s into the loop)."""
    seen = []
    ctl, res, truth, _ = _run(faults=("nan:limo1@3-4.5",), duration=6.0, on_status=seen.append)
    assert res.completed and [round(s["t"]) for s in seen] == [1, 2, 3, 4, 5]
    assert all(s["rate_hz"] == pytest.approx(20.0) and s["robots"] == 5 for s in seen)
    ok = [s["robots_ok"] for s in seen]
    assert ok[0] == ok[-1] == 5 and 4 in ok, ok
    assert seen[-1]["spread_m"] < seen[0]["spread_m"]  # rendezvous: they gather
