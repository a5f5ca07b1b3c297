"""sgf record of a stand-in run (deploy driving, record listening): a demo file that sgf augment and sgf
train accept, whose recovered actions re-create the recorded states through the task's dynamics."""

from __future__ import annotations

import signal

import numpy as np
import pytest
from deploy_support import Standin, rendezvous_export, start, wait_for

from sgf_cli.data import read_demos, read_meta
from sgf_cli.deploy.adapter import PointMassIntegrator
from sgf_cli.deploy.fleet_config import FleetConfig, limos
from sgf_cli.deploy.record import RecordError, Recording, smooth_at, to_demos
from sgf_cli.envs import get_task

NOISE = 0.001  # the stand-in's mocap noise, m


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("record")
    export = rendezvous_export(tmp)
    standin = Standin(tmp, "--robots", "5", "--seed", "0", "--noise", str(NOISE))
    try:
        rec, rec_err = start(["record", "--url", standin.url, "--duration", "60", "--out", str(tmp / "rec.parquet")],
                             tmp, "record")
        wait_for(rec_err, "listening", rec)
        dep, dep_err = start(["deploy", "--backend", "rosbridge", "--url", standin.url, "--policy", str(export),
                              "--duration", "4", "--out", str(tmp / "run")], tmp, "deploy")
        assert dep.wait(120) == 0, dep_err.read_text()
        rec.send_signal(signal.SIGTERM)  # stops early, and still writes what it heard
        assert rec.wait(120) == 0, rec_err.read_text()
        standin.stop()
    finally:
        standin.kill()
    return tmp


def test_recording_is_a_demo_file_that_replays(recorded):
    path = recorded / "rec.parquet"
    meta = read_meta(path)
    assert meta.recorded is not None and meta.recorded["rate_hz"] == 10.0 and meta.recorded["scale"] == 25.0
    assert meta.producer["stage"] == "record" and "cmd" in meta.recorded["extra_columns"]
    task = meta.make_task()
    demos = read_demos(path, task)
    assert task.name == "rendezvous" and task.n_agents == 5 and len(demos) > 40
    cmd = demos.extra["cmd"]
    assert cmd.shape == (len(demos), 5, 3) and float(cmd.abs().max()) > 0  # the commands deploy sent
    n = task.n_agents
    state = task.state_from_vector(demos.state, demos.step.long())
    nxt = task.global_state(task.step(state, demos.action)[0])
    err = (nxt - demos.next_state)[:, : 2 * n].abs().max(-1).values  # positions, task units
    raw = demos.extra["action_raw"]
    speed = demos.next_state[:, 2 * n:].reshape(-1, n, 2).norm(dim=-1).max(-1).values
    exact = (raw.abs().max(-1).values.max(-1).values <= 1.0) & (speed <= task.v_max)
    assert exact.float().mean() > 0.3  # the rest hit the action clip: mocap noise on saturated accelerations
    assert float(err[exact].max()) < 1e-3  # the recovered actions re-create these transitions (float32 rounding)
    noise = NOISE * meta.recorded["scale"]
    assert float(err.median()) < noise and float(err.quantile(0.9)) < 3 * noise  # the rest within the noise
    moving = demos.state[:, 2 * n:].abs().max(-1).values > 1.0
    assert int(moving.sum()) > 20  # it recorded the run, not only the robots standing still


def test_augment_and_train_accept_the_recording(recorded):
    proc, err = start(["augment", "--in", str(recorded / "rec.parquet"), "--out", str(recorded / "aug.parquet")],
                      recorded, "augment")
    assert proc.wait(180) == 0, err.read_text()
    aug = read_meta(recorded / "aug.parquet", augmented=True)
    assert aug.rows == 8 * read_meta(recorded / "rec.parquet").rows
    proc, err = start(["train", "--demos", str(recorded / "aug.parquet"), "--out", str(recorded / "model"),
                       "--n-demos", "30", "--iterations", "1", "--num-envs", "2", "--disc-steps", "1",
                       "--disc-batch", "32", "--set", "train.rollout_steps=10"], recorded, "train")
    assert proc.wait(300) == 0, err.read_text()
    assert (recorded / "model").is_dir()


def test_recovered_actions_invert_the_dynamics_on_a_synthetic_recording():
    """A noise-free recording of point masses under known actions gives those actions back."""
    task = get_task("rendezvous", n_agents=2)
    fleet = FleetConfig(robots=limos(2, drive="mecanum"))  # centres are the control points: no offset
    integ = PointMassIntegrator.zeros(2, task.dt, task.damping, task.a_max, task.v_max)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-0.8, 0.8, (30, 2, 2))
    p = np.zeros((2, 2)) + np.array([[-0.5, 0.0], [0.5, 0.3]]) * 25
    fine = []
    t = 100.0
    for a in acts:
        p0 = p.copy()
        v1 = integ.step(a)
        p = p0 + v1 * task.dt
        for s in np.linspace(0, 1, 5, endpoint=False):  # 50 Hz samples along the straight segment
            fine.append((t + s * task.dt, *(p0 + s * (p - p0)).ravel()))
        t += task.dt
    fine.append((t, *p.ravel()))
    arr = np.array(fine)
    poses = [np.stack([arr[:, 0], arr[:, 1 + 2 * i] / 25, arr[:, 2 + 2 * i] / 25, np.zeros(len(arr))], -1)
             for i in range(2)]
    demos, summary = to_demos(task, fleet, Recording(poses, [np.zeros((0, 4))] * 2), {"stage": "test"}, smooth=0.0)
    assert summary["action_clipped"] == 0.0
    got = demos.action.numpy()
    # Sampled on the task's grid starting with the first sample: transition k carries the action of step k+1.
    assert np.allclose(got, acts[1: 1 + len(got)], atol=1e-3)


def test_smoothing_and_short_recordings():
    t = np.linspace(0, 1, 51)
    vals = np.stack([2 * t, np.ones_like(t)], -1)
    assert np.allclose(smooth_at(np.array([0.5]), t, vals, 0.05), [[1.0, 1.0]], atol=1e-9)  # linear: unchanged
    task = get_task("rendezvous", n_agents=2)
    short = [np.array([[0.0, 0, 0, 0], [0.02, 0, 0, 0]])] * 2
    with pytest.raises(RecordError, match="too few"):
        to_demos(task, FleetConfig(robots=limos(2)), Recording(short, [np.zeros((0, 4))] * 2), {})
    with pytest.raises(RecordError, match="agent robots"):
        to_demos(task, FleetConfig(robots=limos(3)), Recording(short * 2, [np.zeros((0, 4))] * 3), {})
