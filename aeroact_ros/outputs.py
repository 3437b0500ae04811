"""Where the navigator's motion goes: cmd_vel (TwistStamped) or a MAVLink vehicle.

Both answer `not_ready()` with why the vehicle cannot be commanded ("" = it can), which the
episode loop turns into a hold (`episode.EpisodeController.tick`).
"""
from __future__ import annotations

from typing import Any

from geometry_msgs.msg import TwistStamped
from rclpy.node import Node

from aeroact_ros.episode import LINK_LOST
from msg_adapters.mavlink import MODE_REQUESTS, MavlinkLink, SetpointStreamer, mode_matches
from msg_adapters.twist import segment_to_twist

Vec3 = tuple[float, float, float]
NOT_ARMED = "vehicle not armed in the requested mode yet"


class TwistOutput:
    """cmd_vel publisher (body FLU TwistStamped)."""

    def __init__(self, node: Node) -> None:
        self._pub = node.create_publisher(TwistStamped, "cmd_vel", 10)

    def send(self, linear: Vec3, yaw_rate: float, stamp: Any) -> None:
        self._pub.publish(segment_to_twist(linear, yaw_rate, stamp))

    def not_ready(self) -> str:
        return ""

    def close(self) -> None:
        """Publisher is destroyed with the node."""


class MavlinkOutput:
    """Velocity setpoints to a MAVLink vehicle, streamed by msg_adapters' own thread."""

    def __init__(self, url: str, rate_hz: float, mode: str, link_timeout: float) -> None:
        if mode != "none" and mode not in MODE_REQUESTS:
            raise ValueError(f"mavlink_mode must be none or one of {MODE_REQUESTS}, got {mode!r}")
        self._mode = None if mode == "none" else mode
        self._link = MavlinkLink(url, link_timeout=link_timeout)
        self._streamer = SetpointStreamer(self._link, rate_hz=rate_hz, request_mode=self._mode,
                                          arm=self._mode is not None).start()

    def send(self, linear: Vec3, yaw_rate: float, stamp: Any) -> None:
        self._streamer.set_velocity(linear, yaw_rate)

    @property
    def streamer(self) -> SetpointStreamer:
        return self._streamer

    def not_ready(self) -> str:
        if self._streamer.link_lost:
            return LINK_LOST
        vehicle = self._link.vehicle
        if self._mode and vehicle is not None and not (
                vehicle.armed and mode_matches(self._mode, vehicle.base_mode, vehicle.custom_mode)):
            return NOT_ARMED
        return ""

    def close(self) -> None:
        self._streamer.stop()
        self._link.close()


def make_output(node: Node, p: dict[str, Any]) -> TwistOutput | MavlinkOutput:
    """The output the `output` parameter names."""
    if p["output"] == "twist":
        return TwistOutput(node)
    if p["output"] == "mavlink":
        return MavlinkOutput(p["mavlink_url"], p["mavlink_rate"], p["mavlink_mode"], p["mavlink_link_timeout"])
    raise ValueError(f"output must be twist or mavlink, got {p['output']!r}")
