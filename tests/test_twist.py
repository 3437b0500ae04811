"""Executor commands -> geometry_msgs/TwistStamped (real messages from the installed wheels)."""
import math

import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import TwistStamped
from rclpy.serialization import deserialize_message, serialize_message

from aeroact_ros.actions import ACTION_SPACES
from aeroact_ros.executor import PrimitiveExecutor, primitives_to_segments
from msg_adapters.twist import segment_to_twist, twist_to_command, zero_twist


def test_turn_left_segment_becomes_body_flu_twist_that_survives_serialization():
    executor = PrimitiveExecutor(primitives_to_segments([ACTION_SPACES["aerialvln"].primitive("turn_left")]))
    executor.start(0.0)
    linear, yaw_rate = executor.command(0.1)
    msg = segment_to_twist(linear, yaw_rate, Time(sec=12, nanosec=5))
    wire = deserialize_message(serialize_message(msg), TwistStamped)
    assert wire.header.frame_id == "base_link"
    assert (wire.header.stamp.sec, wire.header.stamp.nanosec) == (12, 5)
    assert wire.twist.angular.z == pytest.approx(math.radians(30.0))
    assert twist_to_command(wire) == ((0.0, 0.0, 0.0), pytest.approx(math.radians(30.0)))


def test_linear_components_and_float_stamp():
    msg = segment_to_twist((2.5, -1.0, 0.5), 0.0, 3.25, frame_id="uav1/base_link")
    assert (msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z) == (2.5, -1.0, 0.5)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (3, 250_000_000)
    assert msg.header.frame_id == "uav1/base_link"


def test_zero_twist_holds():
    msg = zero_twist(Time(sec=1))
    assert twist_to_command(msg) == ((0.0, 0.0, 0.0), 0.0)
    assert msg.header.frame_id == "base_link"


@pytest.mark.parametrize("linear, yaw_rate, stamp", [((float("nan"), 0.0, 0.0), 0.0, 0.0),
                                                     ((0.0, 0.0, 0.0), float("inf"), 0.0),
                                                     ((1.0, 0.0), 0.0, 0.0),
                                                     ((0.0, 0.0, 0.0), 0.0, -1.0)])
def test_non_finite_or_malformed_commands_are_refused(linear, yaw_rate, stamp):
    with pytest.raises(ValueError):
        segment_to_twist(linear, yaw_rate, stamp)
