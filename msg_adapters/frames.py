"""Frame conversions between ROS conventions (world ENU, body FLU) and MAVLink's (NED, FRD).

ROS REP 103 uses x-East/y-North/z-Up for the world and x-Forward/y-Left/z-Up for the body;
MAVLink uses x-North/y-East/z-Down and x-Forward/y-Right/z-Down. Each conversion is its own
inverse, but both directions are named so call sites say which way they go.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

Vec3 = tuple[float, float, float]


def wrap_angle(angle: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def flu_to_enu(v_body: Vec3, yaw: float) -> Vec3:
    """Body vector Forward-Left-Up -> world East-North-Up, for a body at ENU `yaw` (level flight)."""
    vx, vy, vz = (float(c) for c in v_body)
    c, s = math.cos(yaw), math.sin(yaw)
    return (c * vx - s * vy, s * vx + c * vy, vz)


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of a rotation by `yaw` about +z (AerialVLN's start_rotation order)."""
    return (math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0))


def quaternion_to_yaw(q: Sequence[float]) -> float:
    """Yaw (about +z) of a (w, x, y, z) quaternion."""
    w, x, y, z = (float(v) for v in q)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def enu_to_ned(v: Vec3) -> Vec3:
    """World vector East-North-Up -> North-East-Down."""
    x, y, z = v
    return (float(y), float(x), -float(z))


def ned_to_enu(v: Vec3) -> Vec3:
    """World vector North-East-Down -> East-North-Up."""
    return enu_to_ned(v)


def flu_to_frd(v: Vec3) -> Vec3:
    """Body vector Forward-Left-Up -> Forward-Right-Down."""
    x, y, z = v
    return (float(x), -float(y), -float(z))


def frd_to_flu(v: Vec3) -> Vec3:
    """Body vector Forward-Right-Down -> Forward-Left-Up."""
    return flu_to_frd(v)


def yaw_rate_flu_to_frd(yaw_rate: float) -> float:
    """Yaw rate about body Up (CCW positive, ROS) -> about body Down (CW positive, MAVLink)."""
    return -float(yaw_rate)


def yaw_rate_frd_to_flu(yaw_rate: float) -> float:
    """Yaw rate about body Down (MAVLink) -> about body Up (ROS)."""
    return -float(yaw_rate)


def _wrap_pi(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


def yaw_enu_to_ned(yaw: float) -> float:
    """Heading in ENU (0 = East, CCW) -> NED (0 = North, CW), wrapped to (-pi, pi]."""
    return _wrap_pi(math.pi / 2.0 - float(yaw))


def yaw_ned_to_enu(yaw: float) -> float:
    """Heading in NED (0 = North, CW) -> ENU (0 = East, CCW), wrapped to (-pi, pi]."""
    return yaw_enu_to_ned(yaw)
