"""Executor commands -> geometry_msgs/TwistStamped in the body FLU frame.

geometry_msgs is imported lazily so this module can be imported (and its validation tested)
without the ROS wheels; only building a message needs them.
"""
from __future__ import annotations

import math
from typing import Any

from msg_adapters.stamps import time_msg

Vec3 = tuple[float, float, float]


def segment_to_twist(linear: Vec3, yaw_rate: float, stamp: Any, frame_id: str = "base_link") -> Any:
    """A body-FLU velocity (m/s) and yaw rate (rad/s, CCW +) as a TwistStamped.

    Raises ValueError on non-finite values: a NaN must never reach a flight controller.
    """
    from geometry_msgs.msg import TwistStamped

    values = (*linear, yaw_rate)
    if len(values) != 4 or not all(math.isfinite(v) for v in values):
        raise ValueError(f"twist needs three finite linear components and a finite yaw rate, got {linear!r}, {yaw_rate!r}")
    msg = TwistStamped()
    msg.header.stamp = time_msg(stamp)
    msg.header.frame_id = frame_id
    msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z = (float(v) for v in linear)
    msg.twist.angular.z = float(yaw_rate)
    return msg


def zero_twist(stamp: Any, frame_id: str = "base_link") -> Any:
    """The hold command: zero velocity and yaw rate."""
    return segment_to_twist((0.0, 0.0, 0.0), 0.0, stamp, frame_id)


def twist_to_command(msg: Any) -> tuple[Vec3, float]:
    """Inverse of `segment_to_twist` (for receivers such as the simulator): (linear FLU, yaw rate)."""
    twist = msg.twist
    return (float(twist.linear.x), float(twist.linear.y), float(twist.linear.z)), float(twist.angular.z)
