"""The package's ROS plumbing in one place: topic names, QoS profiles, the node clock and `run_node`
(stamp conversions are message adapters: `msg_adapters.stamps`).

Every node, tool, bench and test takes its topic names and QoS from here, so the interface in
docs/ros.md is defined once.
"""
from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

INSTRUCTION = "/aeroact/instruction"
CANCEL = "/aeroact/cancel"
ACTION = "/aeroact/action"
STATE = "/aeroact/state"
QUERY = "/aeroact/query"
ANSWER = "/aeroact/answer"
PROGRESS = "/aeroact/progress"
SIM_EPISODE = "/aeroact/sim/episode"
SIM_PATH = "/aeroact/sim/path"
DIAGNOSTICS = "/diagnostics"

#: Latched: a node started after the publisher still gets the last message.
LATCHED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: What `ros2 topic pub` and most scripts publish with (reliable, volatile).
PLAIN_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def node_seconds(node: Node) -> float:
    """The node's clock (sim time under use_sim_time) in seconds."""
    return node.get_clock().now().nanoseconds * 1e-9


class OncePerSample:
    """Passes each published sample once although it may arrive on two subscriptions.

    A sample is named by its writer's source timestamp and publication sequence number (the
    rmw message info), which both subscriptions see alike; the last `window` names are kept.
    """

    def __init__(self, window: int = 32) -> None:
        self._seen: deque[tuple] = deque(maxlen=window)

    def first(self, info: dict[str, Any], payload: bytes) -> bool:
        key = (info.get("source_timestamp"), info.get("publication_sequence_number"), payload)
        if key in self._seen:
            return False
        self._seen.append(key)
        return True


def subscribe_latched_or_plain(node: Node, msg_type: Any, topic: str, callback: Callable[[bytes], None]) -> None:
    """Subscribe `callback(raw bytes)` so that both a plain (volatile) and a latched
    (transient-local) publisher reach it, each sample once.

    One transient-local subscription alone is incompatible with volatile publishers (the message
    never arrives: `ros2 topic pub` publishes volatile); a volatile one alone misses the latched
    message of a publisher that was there first. So there are two, and samples the latched
    publisher delivers to both are passed once.
    """
    once = OncePerSample()

    def deliver(raw: bytes, info: dict[str, Any]) -> None:
        if once.first(info, bytes(raw)):
            callback(raw)

    node.create_subscription(msg_type, topic, deliver, PLAIN_QOS, raw=True)
    node.create_subscription(msg_type, topic, deliver, LATCHED_QOS, raw=True)


def run_node(make_node: Callable[[], Node], args: Sequence[str] | None) -> None:
    """The Jazzy init / spin / destroy / try_shutdown pattern shared by this package's nodes."""
    rclpy.init(args=args)
    node = None
    try:
        node = make_node()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
