"""The fleet: robots, topics, the lab arena and how it maps onto the task's arena, limits and rates.

Frames. *World*: the mocap frame, metres. *Arena*: world rotated by `rotation` about `center`, so the
arena is the square |x|, |y| <= half; the safety filter works here. *Sim*: arena scaled by `scale`
(task units per metre), the frame the policy was trained in. Differential-drive robots are steered by
their control point, `offset` metres ahead of the centre (the near-identity diffeomorphism); its
position is what the policy sees.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

DRIVES = ("differential", "mecanum")
ROLES = ("agent", "evader")


class FleetConfigError(ValueError):
    """A fleet config field is wrong; the message names it."""


@dataclass(frozen=True)
class RobotSpec:
    name: str
    cmd_topic: str
    pose_topic: str
    drive: str = "differential"
    role: str = "agent"  # agent: commanded by the policy; evader: the pursuit prey, only its pose is read


@dataclass(frozen=True)
class Limits:
    max_speed: float = 0.5  # m/s, planar speed of the control point
    max_linear: float = 0.6  # m/s, |linear.x| (and |linear.y| for mecanum)
    max_angular: float = 2.5  # rad/s, |angular.z|
    margin: float = 0.25  # m, the geofence lies this far inside the arena edge
    brake_time: float = 0.5  # s, the geofence and separation barriers allow approach at distance/brake_time
    min_separation: float = 0.4  # m between robot centres (control points keep this plus 2*offset)
    pose_timeout: float = 0.3  # s without a new pose stamp: that robot stops
    abort_after: float = 2.0  # s a robot may stay stopped by a fault before the run is aborted
    max_jump_speed: float = 3.0  # m/s; a pose implying more is a glitch and is rejected
    max_yaw_rate: float = 5.0  # rad/s; likewise (a yaw flipped by pi is a jump; keep rate * timeout < pi/2)


@dataclass(frozen=True)
class FleetConfig:
    robots: tuple[RobotSpec, ...]
    center: tuple[float, float] = (0.0, 0.0)  # arena centre in the world frame, m
    half: float = 2.0  # arena half-width, m
    rotation: float = 0.0  # yaw of the arena frame in the world frame, rad
    scale: float = 0.0  # task units per metre; 0: task arena half / half
    offset: float = 0.1  # m, control point ahead of a differential-drive robot's centre
    rate: float = 20.0  # Hz, command rate
    velocity_filter: float = 0.1  # s, time constant of the low-pass on differenced positions
    estop_topic: str = "/sgf/estop"  # std_msgs/Bool; true stops every robot and ends the run
    # s: the command timeout to set on each robot's base driver (its cmd_vel watchdog: no command for this
    # long, it stops). sgf cannot set it; it is the only protection when sgf dies (SIGKILL) or loses the
    # socket for good. 0 (the default): the bases have none, as limo_base has none (deploy then warns).
    cmd_timeout: float = 0.0
    frame_id: str = "world"
    limits: Limits = field(default_factory=Limits)

    def __post_init__(self) -> None:
        if not self.robots:
            raise FleetConfigError("robots: the fleet needs at least one robot")
        names = [r.name for r in self.robots]
        if len(set(names)) != len(names):
            raise FleetConfigError(f"robots: names must be unique, got {names}")
        for r in self.robots:
            if r.drive not in DRIVES:
                raise FleetConfigError(f"robots.{r.name}.drive: one of {', '.join(DRIVES)}, got {r.drive!r}")
            if r.role not in ROLES:
                raise FleetConfigError(f"robots.{r.name}.role: one of {', '.join(ROLES)}, got {r.role!r}")
            for key in ("cmd_topic", "pose_topic"):
                if not str(getattr(r, key)).startswith("/"):
                    raise FleetConfigError(f"robots.{r.name}.{key}: a topic name starting with '/', "
                                           f"got {getattr(r, key)!r}")
        topics = [t for r in self.robots for t in (r.cmd_topic, r.pose_topic)]
        shared = sorted({t for t in topics if topics.count(t) > 1})
        if shared:
            raise FleetConfigError(f"robots: two robots share the topic {shared[0]} (each needs its own)")
        for key in ("half", "rate", "velocity_filter", "scale", "offset", "cmd_timeout"):
            if not math.isfinite(getattr(self, key)):
                raise FleetConfigError(f"{key}: must be a finite number, got {getattr(self, key)!r}")
        for key in ("half", "rate", "velocity_filter"):
            if not getattr(self, key) > 0:
                raise FleetConfigError(f"{key}: must be positive, got {getattr(self, key)!r}")
        if self.cmd_timeout < 0:
            raise FleetConfigError(f"cmd_timeout: must not be negative (0: none), got {self.cmd_timeout}")
        if self.scale < 0 or self.offset < 0:
            raise FleetConfigError("scale and offset: must not be negative")
        if any(r.drive == "differential" for r in self.robots) and not self.offset > 0:
            raise FleetConfigError("offset: differential-drive robots need a positive control-point offset")
        for f in fields(Limits):
            v = getattr(self.limits, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise FleetConfigError(f"limits.{f.name}: must be a positive number, got {v!r}")
        if self.limits.margin >= self.half:
            raise FleetConfigError(f"limits.margin: must be below the arena half-width {self.half}")

    # -- roles ----------------------------------------------------------------------------------
    @property
    def agents(self) -> list[int]:
        return [i for i, r in enumerate(self.robots) if r.role == "agent"]

    @property
    def evaders(self) -> list[int]:
        return [i for i, r in enumerate(self.robots) if r.role == "evader"]

    def scale_for(self, task_half: float) -> float:
        return self.scale if self.scale > 0 else task_half / self.half

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["robots"] = [asdict(r) for r in self.robots]
        d["center"] = list(self.center)
        return d

    def with_robots(self, robots: tuple[RobotSpec, ...]) -> FleetConfig:
        from dataclasses import replace

        return replace(self, robots=robots)


def limos(n: int, evaders: int = 0, drive: str = "differential") -> tuple[RobotSpec, ...]:
    """N Limos on /limoK/cmd_vel and /vrpn_client_node/limoK/pose, K = 1..N; the last `evaders` are prey."""
    if n < 1:
        raise FleetConfigError(f"robots: need at least one robot, got {n}")
    return tuple(
        RobotSpec(f"limo{k}", f"/limo{k}/cmd_vel", f"/vrpn_client_node/limo{k}/pose", drive,
                  "evader" if k > n - evaders else "agent")
        for k in range(1, n + 1)
    )


def from_dict(data: dict[str, Any], robots: int | None = None, evaders: int = 0) -> FleetConfig:
    """A FleetConfig from a parsed YAML mapping; `robots` (with no robot list) means that many Limos."""
    if not isinstance(data, dict):
        raise FleetConfigError("fleet config: must be a mapping")
    data = dict(data)
    known = {f.name for f in fields(FleetConfig)}
    for key in data:
        if key not in known:
            raise FleetConfigError(f"{key}: unknown fleet config key; known: {', '.join(sorted(known))}")
    raw = data.pop("robots", None)
    if raw is None:
        if robots is None:
            raise FleetConfigError("robots: give a robot list in the fleet config or a robot count")
        specs = limos(robots, evaders)
    else:
        if not isinstance(raw, list):
            raise FleetConfigError("robots: must be a list of robots")
        specs = tuple(_robot(i, r) for i, r in enumerate(raw))
        if robots is not None and robots != len(specs):
            raise FleetConfigError(f"robots: the fleet config lists {len(specs)} robots, but {robots} were asked for")
    lim = data.pop("limits", None) or {}
    if not isinstance(lim, dict):
        raise FleetConfigError("limits: must be a mapping")
    lknown = {f.name for f in fields(Limits)}
    for key in lim:
        if key not in lknown:
            raise FleetConfigError(f"limits.{key}: unknown limit; known: {', '.join(sorted(lknown))}")
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key == "center":
            if not (isinstance(value, (list, tuple)) and len(value) == 2):
                raise FleetConfigError(f"center: expected [x, y], got {value!r}")
            out[key] = (_num("center", value[0]), _num("center", value[1]))
        elif key in ("estop_topic", "frame_id"):
            out[key] = str(value)
        else:
            out[key] = _num(key, value)
    return FleetConfig(robots=specs, limits=Limits(**{k: _num(f"limits.{k}", v) for k, v in lim.items()}), **out)


def _robot(i: int, r: Any) -> RobotSpec:
    if not isinstance(r, dict) or "name" not in r:
        raise FleetConfigError(f"robots[{i}]: expected a mapping with at least a name")
    name = str(r["name"])
    allowed = {f.name for f in fields(RobotSpec)}
    for key in r:
        if key not in allowed:
            raise FleetConfigError(f"robots.{name}.{key}: unknown robot key; known: {', '.join(sorted(allowed))}")
    return RobotSpec(name=name, cmd_topic=str(r.get("cmd_topic", f"/{name}/cmd_vel")),
                     pose_topic=str(r.get("pose_topic", f"/vrpn_client_node/{name}/pose")),
                     drive=str(r.get("drive", "differential")), role=str(r.get("role", "agent")))


def _num(key: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise FleetConfigError(f"{key}: expected a finite number, got {v!r}")
    return float(v)
