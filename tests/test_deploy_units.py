"""The deploy pipeline's pieces against closed forms: frames, kinematic maps, the integrator, the safety
filter, the watchdog (fake clock), the numpy observe against the task's, the metric, the fleet config."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from sgf_cli.deploy import observe as obs_fn
from sgf_cli.deploy.adapter import (
    Frame,
    PointMassIntegrator,
    VelocityFilter,
    control_points,
    differential_drive,
    mecanum,
    to_twist,
    twist_velocity,
    wrap,
)
from sgf_cli.deploy.fleet_config import FleetConfig, FleetConfigError, Limits, from_dict, limos
from sgf_cli.deploy.metrics import cumulative_distance
from sgf_cli.deploy.protocol import Pose, is_loopback, parse_pose, pose_msg, quat_to_yaw_tilt, yaw_to_quat
from sgf_cli.deploy.safety import Watchdog, clamp_speed, clamp_twist, geofence, separation
from sgf_cli.deploy.simulator import parse_fault
from sgf_cli.envs import get_task
from sgf_cli.envs.base import point_mass_step

RNG = np.random.default_rng(0)


# -- frames and kinematics -------------------------------------------------------------------


def test_frame_round_trip_and_rotation():
    f = Frame((1.0, -2.0), math.pi / 2, 25.0)
    q, th = f.to_arena(np.array([[1.0, -1.0]]), np.array([math.pi / 2]))
    assert np.allclose(q, [[1.0, 0.0]]) and np.allclose(th, [0.0])  # one metre along the arena's x axis
    xy = RNG.uniform(-3, 3, (10, 2))
    yaw = RNG.uniform(-math.pi, math.pi, 10)
    back, byaw = f.to_world(*f.to_arena(xy, yaw))
    assert np.allclose(back, xy) and np.allclose(wrap(byaw - yaw), 0.0)


def test_differential_drive_closed_form():
    v, w = differential_drive(np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]), np.array([0.0, 0.0, math.pi / 2]), 0.1)
    assert np.allclose(v, [1.0, 0.0, 1.0]) and np.allclose(w, [0.0, 10.0, -10.0])


def test_mecanum_is_the_body_frame_velocity():
    vx, vy = mecanum(np.array([[1.0, 0.0]]), np.array([math.pi / 2]))
    assert np.allclose([vx[0], vy[0]], [0.0, -1.0])


@pytest.mark.parametrize("differential", [True, False])
def test_twist_maps_invert(differential):
    vel = RNG.uniform(-1, 1, (8, 2))
    theta = RNG.uniform(-math.pi, math.pi, 8)
    mask = np.full(8, differential)
    cmd = to_twist(vel, theta, mask, 0.15)
    assert np.allclose(twist_velocity(cmd, theta, mask, 0.15), vel)
    assert np.allclose(cmd[:, 1], 0.0) if differential else np.allclose(cmd[:, 2], 0.0)


def test_diffeomorphism_moves_the_control_point_at_the_desired_velocity():
    """Integrating the unicycle under the map's (v, w) for a short time moves the point l ahead by vel*h."""
    ell, h = 0.1, 1e-4
    for _ in range(5):
        p, th = RNG.uniform(-1, 1, 2), RNG.uniform(-math.pi, math.pi)
        vel = RNG.uniform(-0.5, 0.5, 2)
        v, w = differential_drive(vel[None], np.array([th]), ell)
        cp0 = control_points(p[None], np.array([th]), ell, np.array([True]))[0]
        th1 = th + w[0] * h
        p1 = p + v[0] * h * np.array([math.cos(th + 0.5 * w[0] * h), math.sin(th + 0.5 * w[0] * h)])
        cp1 = control_points(p1[None], np.array([th1]), ell, np.array([True]))[0]
        assert np.allclose((cp1 - cp0) / h, vel, atol=1e-3)


# -- the integrator ------------------------------------------------------------------------------


def test_integrator_matches_the_tasks_dynamics_and_its_closed_form():
    task = get_task("rendezvous", n_agents=3)
    integ = PointMassIntegrator.zeros(3, task.dt, task.damping, task.a_max, task.v_max)
    a = np.array([[0.3, -0.2], [1.0, 1.0], [-0.05, 0.0]])
    v = np.zeros((3, 2))
    p = torch.zeros(1, 3, 2)
    vt = torch.zeros(1, 3, 2)
    for k in range(1, 40):
        v = integ.step(a)
        p, vt = point_mass_step(p, vt, torch.tensor(a[None], dtype=torch.float32), dt=task.dt, damping=task.damping,
                                a_max=task.a_max, v_max=task.v_max, half=1e9)
        assert np.allclose(v, vt[0].numpy(), atol=1e-4)
        c = 1 - task.damping
        free = task.a_max * task.dt * a[2] * (1 - c**k) / task.damping
        assert np.allclose(v[2], free)  # the unsaturated agent: geometric series
    assert np.isclose(np.linalg.norm(v[1]), task.v_max)  # the saturated one sits at v_max
    v0 = RNG.uniform(-3, 3, (4, 2))
    v1 = 0.9 * v0 + RNG.uniform(-0.9, 0.9, (4, 2))  # reachable: |a| < 1
    inv = integ.invert(v0, v1)
    integ.set(v0)
    assert np.allclose(integ.step(inv), v1)


def test_velocity_filter_is_exact_at_constant_velocity_and_low_passes():
    f = VelocityFilter(2, tau=0.1)
    v_true = np.array([[0.3, -0.1], [0.0, 0.2]])
    for k in range(30):
        t = 0.02 * k
        est = f.update(v_true * t, np.full(2, t), np.array([True, True]))
    # Exact differences from the second sample on: the estimate is v (1 - (1 - alpha)^k) with alpha = 1 - e^(-dt/tau).
    assert np.allclose(est, v_true * (1 - math.exp(-0.02 / 0.1 * 29)), atol=1e-12)
    g = VelocityFilter(1, tau=0.1)
    g.update(np.zeros((1, 2)), np.zeros(1), np.array([True]))
    est = g.update(np.array([[0.1, 0.0]]), np.array([0.05]), np.array([True]))
    assert np.allclose(est[0, 0], 2.0 * (1 - math.exp(-0.5)))  # one difference of 2 m/s, alpha = 1 - e^(-dt/tau)


# -- the safety filter -----------------------------------------------------------------------------


def test_clamps():
    v = clamp_speed(np.array([[3.0, 4.0], [0.1, 0.0]]), 0.5)
    assert np.allclose(v, [[0.3, 0.4], [0.1, 0.0]])
    c = clamp_twist(np.array([[1.0, -2.0, 5.0], [0.1, 0.0, -0.2]]), 0.6, 2.5)
    assert np.allclose(c, [[0.6, -0.6, 2.5], [0.1, 0.0, -0.2]])


def test_geofence_closed_form():
    q = np.array([[1.5, 0.0], [1.9, -1.9], [0.0, 0.0]])
    v = np.array([[2.0, 0.3], [1.0, -1.0], [0.4, -0.4]])
    out = geofence(q, v, fence=1.75, brake_time=0.5)
    assert np.allclose(out[0], [0.5, 0.3])  # (1.75 - 1.5) / 0.5 towards the fence, the tangent untouched
    assert np.allclose(out[1], [0.0, 0.0])  # beyond the fence: no outward motion on either axis
    assert np.allclose(out[2], v[2])
    assert np.allclose(geofence(q[1:2], -v[1:2], 1.75, 0.5), -v[1:2])  # inward is always allowed


def test_separation_closed_form():
    p = np.array([[0.0, 0.0], [1.0, 0.0]])
    v = np.array([[1.0, 0.2], [-1.0, 0.0]])
    out = separation(p, v, np.array([True, True]), np.zeros((2, 2)), 0.6, 0.5)
    assert np.allclose(out, [[0.4, 0.2], [-0.4, 0.0]])  # each may close (1 - 0.6)/0.5/2; the tangent stays
    v = np.array([[1.5, 0.2], [-1.0, 0.0]])
    out = separation(p, v, np.array([True, False]), np.array([[0.0, 0.0], [0.3, 0.0]]), 0.6, 0.5)
    assert np.allclose(out[0], [1.1, 0.2])  # against an uncontrolled robot leaving at 0.3: 0.8 + 0.3
    assert np.allclose(out[1], v[1])  # the uncontrolled one is not touched
    inside = separation(np.array([[0.0, 0.0], [0.5, 0.0]]), v, np.array([True, True]), np.zeros((2, 2)), 0.6, 0.5)
    assert np.allclose(inside, [[0.0, 0.2], [0.0, 0.0]])  # too close already: no further approach, none forced apart
    apart = separation(p, -v, np.array([True, True]), np.zeros((2, 2)), 0.6, 0.5)
    assert np.allclose(apart, -v)


def test_barriers_never_lengthen_a_velocity():
    for _ in range(20):
        p = RNG.uniform(-2, 2, (6, 2))
        v = RNG.uniform(-1, 1, (6, 2))
        out = geofence(p, separation(p, clamp_speed(v, 0.5), np.ones(6, bool), np.zeros((6, 2)), 0.5, 0.5), 1.75, 0.5)
        assert (np.linalg.norm(out, axis=-1) <= np.linalg.norm(clamp_speed(v, 0.5), axis=-1) + 1e-12).all()


# -- the watchdog (fake clock: times are passed in) ------------------------------------------------


def _pose(x=0.0, y=0.0, yaw=0.0, stamp=0.0):
    return Pose(x, y, yaw, stamp)


def test_watchdog_timeout():
    w = Watchdog(1, timeout=0.3, max_jump_speed=3.0, max_yaw_rate=5.0)
    assert not w.fresh(0.0)[0]
    assert w.offer(0, _pose(stamp=10.0), now=0.0)
    assert w.fresh(0.29)[0] and not w.fresh(0.31)[0]
    assert w.offer(0, _pose(0.01, stamp=10.02), now=0.2) and w.fresh(0.49)[0]


def test_watchdog_freeze_nan_jump_and_flip():
    w = Watchdog(1, timeout=0.3, max_jump_speed=3.0, max_yaw_rate=5.0)
    w.offer(0, _pose(stamp=1.0), now=0.0)
    assert not w.offer(0, _pose(stamp=1.0), now=0.1)  # a frozen stream repeats its stamp: nothing new
    assert not w.fresh(0.31)[0] and "frozen" in w.stale_reason(0, 0.31)
    assert not w.offer(0, _pose(math.nan, stamp=1.02), now=0.32)
    assert "NaN" in w.reason[0]
    assert not w.offer(0, _pose(0.5, stamp=1.04), now=0.33)  # 0.5 m in 40 ms
    assert "jumped" in w.reason[0]
    assert not w.offer(0, _pose(yaw=math.pi, stamp=1.06), now=0.34)
    assert "yaw jumped" in w.reason[0]
    # However long it has been, a pose flipped by pi relative to the last accepted one stays rejected.
    assert not w.offer(0, _pose(yaw=math.pi, stamp=60.0), now=59.0)
    assert not w.offer(0, _pose(yaw=0.05, stamp=0.5), now=59.1)  # a stamp going backwards
    assert w.offer(0, _pose(0.01, yaw=0.05, stamp=61.0), now=60.0)  # a plausible pose is accepted again
    assert w.rejected[0] == 5


# -- observe, scripted laws, the metric -------------------------------------------------------------


@pytest.mark.parametrize("name", obs_fn.DEPLOYABLE)
@pytest.mark.parametrize("n", [2, 4, 7])
def test_numpy_observe_and_scripted_match_the_task(name, n):
    """Every task a fleet runs: its twin's observation is the task's, and so is its law where it has a numpy twin."""
    task = get_task(name, n_agents=n)
    gen = torch.Generator().manual_seed(n)
    state = task.reset(gen, 32)
    for _ in range(8):
        state = task.step(state, task.random_action(state, gen))[0]
    vec = task.global_state(state).numpy()
    spec = {"name": name, **task.params()}
    assert obs_fn.obs_dim(spec) == task.obs_dim and obs_fn.state_dim(spec) == task.state_dim
    assert np.abs(obs_fn.observe(spec, vec) - task.observe(state).numpy()).max() < 1e-5
    if name in obs_fn.LAWS:
        assert np.abs(obs_fn.scripted_action(spec, vec) - task.scripted_action(state).numpy()).max() < 1e-5


def test_the_torch_law_of_a_task_without_a_numpy_twin_acts_as_the_twin_would():
    """deploy --policy scripted runs a task's own law where deploy/observe.py has no numpy twin of it."""
    from sgf_cli.deploy.loop import scripted, task_law

    task = get_task("rendezvous", n_agents=4)
    state = task.reset(torch.Generator().manual_seed(0), 1)
    vec, spec = task.global_state(state)[0].double().numpy(), {"name": "rendezvous", **task.params()}
    np.testing.assert_allclose(task_law(task)(vec, None), scripted(spec)(vec, None), atol=1e-6)


def test_vicsek_is_refused():
    with pytest.raises(obs_fn.TaskSpecError, match="vicsek"):
        obs_fn.check_task({"name": "vicsek", **get_task("vicsek", n_agents=3).params()})


def test_cumulative_distance_closed_form():
    pos = np.zeros((10, 3, 2))
    pos[:, 1, 0], pos[:, 2, 1] = 3.0, 4.0  # pairwise 3, 4, 5
    assert math.isclose(cumulative_distance(pos, 0.1), 12.0)
    ev = np.zeros((10, 2))
    assert math.isclose(cumulative_distance(pos, np.full(10, 0.1), ev), 7.0)


# -- messages and the fleet config ----------------------------------------------------------------


def test_pose_messages_round_trip():
    for yaw in (-3.0, -1.0, 0.0, 0.5, 3.1):
        p = parse_pose(pose_msg(1.0, -2.0, yaw, 123.456))
        assert math.isclose(p.yaw, yaw, abs_tol=1e-9) and math.isclose(p.stamp, 123.456, abs_tol=1e-6)
        assert p.tilt < 1e-9 and math.isclose(p.quat_norm, 1.0)
    _, tilt, _ = quat_to_yaw_tilt({"x": math.sin(math.pi / 4), "y": 0.0, "z": 0.0, "w": math.cos(math.pi / 4)})
    assert math.isclose(tilt, math.pi / 2)  # on its side
    assert not parse_pose({"pose": {}}).finite
    assert yaw_to_quat(0.0)["w"] == 1.0
    ros2 = {"header": {"stamp": {"sec": 5, "nanosec": 500_000_000}}, "pose": {"position": {"x": 0, "y": 0},
                                                                            "orientation": {"w": 1}}}
    assert parse_pose(ros2).stamp == 5.5
    assert is_loopback("ws://127.0.0.1:9090") and is_loopback("ws://localhost:1") and not is_loopback("ws://10.0.0.2")


def test_fleet_config_defaults_and_errors():
    cfg = from_dict({}, robots=3)
    assert [r.cmd_topic for r in cfg.robots] == ["/limo1/cmd_vel", "/limo2/cmd_vel", "/limo3/cmd_vel"]
    assert cfg.robots[2].pose_topic == "/vrpn_client_node/limo3/pose"
    assert from_dict({}, robots=5, evaders=1).evaders == [4]
    assert math.isclose(cfg.scale_for(50.0), 25.0)
    with pytest.raises(FleetConfigError, match="bogus"):
        from_dict({"bogus": 1}, robots=2)
    with pytest.raises(FleetConfigError, match="limits.speed"):
        from_dict({"limits": {"speed": 1}}, robots=2)
    with pytest.raises(FleetConfigError, match="lists 1 robots, but 2"):
        from_dict({"robots": [{"name": "a"}]}, robots=2)
    with pytest.raises(FleetConfigError, match="drive"):
        from_dict({"robots": [{"name": "a", "drive": "tank"}]})
    with pytest.raises(FleetConfigError, match="max_speed"):
        FleetConfig(robots=limos(2), limits=Limits(max_speed=-1.0))


def test_packaged_limo5_config():
    from importlib import resources

    import yaml

    cfg = from_dict(yaml.safe_load((resources.files("sgf_cli.resources") / "limo5.yaml").read_text()))
    assert [r.name for r in cfg.robots] == [f"limo{k}" for k in range(1, 6)]
    assert all(r.pose_topic == f"/vrpn_client_node/{r.name}/pose" for r in cfg.robots)
    assert cfg.rate == 20.0 and cfg.agents == [0, 1, 2, 3, 4]


def test_fault_syntax():
    f = parse_fault("freeze:limo2@1.5-3")
    assert (f.kind, f.robot, f.start, f.end) == ("freeze", "limo2", 1.5, 3.0)
    assert parse_fault("socket-loss@2").end == math.inf
    for bad in ("melt:limo1", "freeze", "nan:limo1@x"):
        with pytest.raises(ValueError, match="fault"):
            parse_fault(bad)


@pytest.mark.parametrize(("url", "local"), [
    ("ws://127.0.0.1:9090", True), ("ws://127.9.9.9:1", True), ("ws://[::1]:9090", True), ("ws://localhost:1", True),
    ("ws://127.attacker.example:9090", False), ("ws://127.0.0.1.attacker.example:9090", False),
    ("ws://10.0.0.2:9090", False), ("ws://[::ffff:10.0.0.2]:1", False), ("not a url", False), ("ws://:9090", False),
])
def test_is_loopback_parses_and_resolves_the_host(url, local):
    assert is_loopback(url) is local


@pytest.mark.parametrize(("data", "message"), [
    ({"offset": math.inf}, "offset: expected a finite number"),
    ({"half": math.inf}, "half: expected a finite number"),
    ({"rate": math.nan}, "rate: expected a finite number"),
    ({"scale": -math.inf}, "scale: expected a finite number"),
    ({"robots": [{"name": "a"}, {"name": "b", "cmd_topic": "/a/cmd_vel"}]}, "share the topic /a/cmd_vel"),
])
def test_fleet_configs_with_non_finite_values_or_shared_topics_are_refused(data, message):
    with pytest.raises(FleetConfigError, match=message):
        from_dict(data, robots=None if "robots" in data else 3)
