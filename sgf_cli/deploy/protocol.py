"""The ROS messages deploy speaks, as rosbridge v2 JSON dicts (ROS 1 and ROS 2 stamp spellings).

geometry_msgs/PoseStamped in (mocap), geometry_msgs/Twist out (one per robot), std_msgs/Bool for the
operator's e-stop. Kept free of roslibpy so the stand-in and the tests share one definition.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

POSE_TYPE = "geometry_msgs/PoseStamped"
TWIST_TYPE = "geometry_msgs/Twist"
BOOL_TYPE = "std_msgs/Bool"


@dataclass(frozen=True)
class Pose:
    """One mocap sample in the world (mocap) frame: metres, radians, stamp in seconds."""

    x: float
    y: float
    yaw: float
    stamp: float
    tilt: float = 0.0  # angle between the body z axis and the world z axis (a robot on its side is not planar)
    quat_norm: float = 1.0

    @property
    def finite(self) -> bool:
        return all(math.isfinite(v) for v in (self.x, self.y, self.yaw, self.stamp))


def yaw_to_quat(yaw: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2.0), "w": math.cos(yaw / 2.0)}


def quat_to_yaw_tilt(q: dict) -> tuple[float, float, float]:
    """(yaw, tilt, norm) of a quaternion; yaw of the body x axis projected on the floor."""
    x, y, z, w = (float(q.get(k, 0.0)) for k in ("x", "y", "z", "w"))
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not norm > 0 or not math.isfinite(norm):
        return math.nan, math.nan, norm
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    cos_tilt = 1.0 - 2.0 * (x * x + y * y)  # z-z entry of the rotation matrix
    return yaw, math.acos(max(-1.0, min(1.0, cos_tilt))), norm


def stamp_to_sec(stamp: dict) -> float:
    if "secs" in stamp:
        return float(stamp["secs"]) + 1e-9 * float(stamp.get("nsecs", 0))
    return float(stamp.get("sec", 0)) + 1e-9 * float(stamp.get("nanosec", 0))


def sec_to_stamp(t: float) -> dict[str, int]:
    secs = math.floor(t)
    return {"secs": int(secs), "nsecs": int(round((t - secs) * 1e9)) % 1_000_000_000}


def pose_msg(x: float, y: float, yaw: float, stamp: float, frame_id: str = "world", seq: int = 0) -> dict:
    return {
        "header": {"seq": seq, "stamp": sec_to_stamp(stamp), "frame_id": frame_id},
        "pose": {"position": {"x": x, "y": y, "z": 0.0}, "orientation": yaw_to_quat(yaw)},
    }


def parse_pose(msg: dict) -> Pose:
    """A PoseStamped dict -> Pose; malformed fields give NaNs (the watchdog rejects them)."""
    try:
        p, q = msg["pose"]["position"], msg["pose"]["orientation"]
        stamp = stamp_to_sec(msg.get("header", {}).get("stamp", {}))
        yaw, tilt, norm = quat_to_yaw_tilt(q)
        x = float(p["x"]) if p.get("x") is not None else math.nan
        y = float(p["y"]) if p.get("y") is not None else math.nan
        return Pose(x, y, yaw, stamp, tilt, norm)
    except (KeyError, TypeError, ValueError):
        return Pose(math.nan, math.nan, math.nan, math.nan, math.nan, math.nan)


def twist_msg(vx: float, vy: float, wz: float) -> dict:
    return {"linear": {"x": float(vx), "y": float(vy), "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": float(wz)}}


def parse_twist(msg: dict) -> tuple[float, float, float]:
    """(linear.x, linear.y, angular.z); NaN for anything malformed."""
    try:
        return float(msg["linear"]["x"]), float(msg["linear"].get("y", 0.0)), float(msg["angular"]["z"])
    except (KeyError, TypeError, ValueError):
        return math.nan, math.nan, math.nan


def is_loopback(url: str) -> bool:
    """Whether a ws:// URL points at this machine (where non-zero commands need no --arm)."""
    import ipaddress
    import socket
    from urllib.parse import urlparse

    try:
        host = (urlparse(url).hostname or "").lower()
    except ValueError:
        return False
    if not host:
        return False
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a name: loopback only if every address it resolves to is (127.evil.example is not)
        pass
    try:
        addrs = {str(info[4][0]) for info in socket.getaddrinfo(host, None)}  # IPv4/IPv6: always a str
    except (OSError, UnicodeError):
        return False
    return bool(addrs) and all(ipaddress.ip_address(a.split("%")[0]).is_loopback for a in addrs)
