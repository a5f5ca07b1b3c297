"""Between robots and the task: frames, velocity estimates, the point-mass integrator, kinematic maps.

All numpy, one row per robot. The policy outputs accelerations of a point mass in the task frame;
the integrator turns them into a desired planar velocity with exactly the task's dynamics (design:
Point-mass dynamics), and the kinematic map turns that into the body-frame command of each base.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def wrap(angle: np.ndarray | float) -> np.ndarray:
    """Angles into (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), 2.0 * np.pi)


@dataclass(frozen=True)
class Frame:
    """World (mocap, m) -> arena (rotated about the centre, m) -> sim (task units)."""

    center: tuple[float, float]
    rotation: float
    scale: float

    def to_arena(self, xy: np.ndarray, yaw: np.ndarray | None = None):
        q = (np.asarray(xy, dtype=float) - np.asarray(self.center)) @ rot(self.rotation)  # R(-rot) (p - c)
        return q if yaw is None else (q, wrap(np.asarray(yaw, dtype=float) - self.rotation))

    def to_world(self, q: np.ndarray, theta: np.ndarray | None = None):
        xy = np.asarray(q, dtype=float) @ rot(self.rotation).T + np.asarray(self.center)
        return xy if theta is None else (xy, wrap(np.asarray(theta, dtype=float) + self.rotation))


def control_points(q: np.ndarray, theta: np.ndarray, offset: float, differential: np.ndarray) -> np.ndarray:
    """The point each base is steered by: `offset` ahead of a differential base's centre, the centre of a
    mecanum base (which moves sideways by itself)."""
    ahead = np.stack([np.cos(theta), np.sin(theta)], -1) * offset
    return q + np.where(np.asarray(differential)[:, None], ahead, 0.0)


class VelocityFilter:
    """Velocities by differencing positions at their mocap stamps, low-passed with time constant tau:
    exact for motion at constant velocity, and it damps the noise of 1/dt-amplified differences."""

    def __init__(self, n: int, tau: float) -> None:
        self.tau = tau
        self.p = np.full((n, 2), np.nan)
        self.stamp = np.full(n, np.nan)
        self.v = np.zeros((n, 2))

    def update(self, p: np.ndarray, stamp: np.ndarray, new: np.ndarray) -> np.ndarray:
        """Fold in the rows marked `new`; returns the estimate [n, 2]."""
        new = np.asarray(new, dtype=bool)
        first = new & np.isnan(self.stamp)
        dt = stamp - self.stamp
        step = new & ~first & (dt > 1e-6)
        if step.any():
            raw = (p[step] - self.p[step]) / dt[step, None]
            alpha = 1.0 - np.exp(-dt[step] / self.tau)
            self.v[step] = self.v[step] + alpha[:, None] * (raw - self.v[step])
        keep = first | step
        self.p[keep], self.stamp[keep] = p[keep], stamp[keep]
        return self.v.copy()


@dataclass
class PointMassIntegrator:
    """v <- (1 - c) v + a_max dt clip(a, -1, 1), then |v| <= v_max: the task's velocity update, in task units.
    Its state is the commanded velocity; `set` writes back what the safety filter allowed (no wind-up)."""

    dt: float
    damping: float
    a_max: float
    v_max: float
    v: np.ndarray

    @classmethod
    def zeros(cls, n: int, dt: float, damping: float, a_max: float, v_max: float) -> PointMassIntegrator:
        return cls(dt, damping, a_max, v_max, np.zeros((n, 2)))

    def step(self, action: np.ndarray) -> np.ndarray:
        v = (1.0 - self.damping) * self.v + (self.a_max * self.dt) * np.clip(action, -1.0, 1.0)
        speed = np.linalg.norm(v, axis=-1, keepdims=True)
        self.v = v * np.where(speed > self.v_max, self.v_max / np.maximum(speed, 1e-30), 1.0)
        return self.v.copy()

    def set(self, v: np.ndarray) -> None:
        self.v = np.array(v, dtype=float)

    def invert(self, v0: np.ndarray, v1: np.ndarray) -> np.ndarray:
        """The action that takes velocity v0 to v1 in one step (unclipped; |a| > 1 means v1 is unreachable)."""
        return (np.asarray(v1) - (1.0 - self.damping) * np.asarray(v0)) / (self.a_max * self.dt)


# -- kinematic maps ---------------------------------------------------------------------------


def differential_drive(vel: np.ndarray, theta: np.ndarray, offset: float) -> tuple[np.ndarray, np.ndarray]:
    """(v, omega) that move the point `offset` ahead of the axle centre at planar velocity `vel`:
    v = cos(th) xd + sin(th) yd, omega = (-sin(th) xd + cos(th) yd) / offset."""
    c, s = np.cos(theta), np.sin(theta)
    return c * vel[..., 0] + s * vel[..., 1], (-s * vel[..., 0] + c * vel[..., 1]) / offset


def mecanum(vel: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Body-frame (vx, vy) of a planar velocity: the base translates without turning."""
    c, s = np.cos(theta), np.sin(theta)
    return c * vel[..., 0] + s * vel[..., 1], -s * vel[..., 0] + c * vel[..., 1]


def to_twist(vel: np.ndarray, theta: np.ndarray, differential: np.ndarray, offset: float) -> np.ndarray:
    """[R, 3] (linear.x, linear.y, angular.z) per robot from planar velocities in the arena frame."""
    out = np.zeros((len(theta), 3))
    d = np.asarray(differential, dtype=bool)
    if d.any():
        out[d, 0], out[d, 2] = differential_drive(vel[d], theta[d], offset)
    m = ~d
    if m.any():
        out[m, 0], out[m, 1] = mecanum(vel[m], theta[m])
    return out


def twist_velocity(cmd: np.ndarray, theta: np.ndarray, differential: np.ndarray, offset: float) -> np.ndarray:
    """Planar velocity of the control point a twist produces (the inverse of `to_twist`)."""
    c, s = np.cos(theta), np.sin(theta)
    vx, vy, wz = cmd[..., 0], cmd[..., 1], cmd[..., 2]
    lat = np.where(np.asarray(differential, dtype=bool), offset * wz, vy)
    return np.stack([c * vx - s * lat, s * vx + c * lat], -1)
