"""Both ways users publish an instruction reach the navigator, each instruction starts once.

`ros2 topic pub` publishes reliable + volatile; the package's own tools publish latched
(transient-local). Real rclpy nodes on loopback DDS.
"""
from __future__ import annotations

import time
from typing import Any

from conftest import FAST, TextPolicy, make_navigator, spin_until

from aeroact_ros.interface import INSTRUCTION, LATCHED_QOS, PLAIN_QOS, OncePerSample

STOP = "The next action is stop."


def _spin_for(executor: Any, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)


def _publisher_node(context: Any, qos: Any) -> tuple[Any, Any]:
    from rclpy.node import Node
    from std_msgs.msg import String

    node = Node("instruction_publisher", context=context)
    return node, node.create_publisher(String, INSTRUCTION, qos)


def _fly(ros_context: Any, qos: Any, publish_first: bool) -> tuple[int, int]:
    """(episodes started, policy calls) after one instruction on a publisher with `qos`;
    `publish_first`: published before the navigator exists (only a latched one can arrive)."""
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    pub_node, pub = _publisher_node(ros_context, qos)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(pub_node)
    if publish_first:
        pub.publish(String(data="fly to the red tower"))
        _spin_for(executor, 0.3)
    policy = TextPolicy(STOP)
    nav = make_navigator(ros_context, policy, **{**FAST, "camera_timeout": 5.0})
    executor.add_node(nav)
    try:
        if not publish_first:
            spin_until(executor, lambda: pub.get_subscription_count() > 0, 10, "the navigator's subscription")
            pub.publish(String(data="fly to the red tower"))
        spin_until(executor, lambda: nav.status.episode_id > 0, 10, "the episode start")
        _spin_for(executor, 1.0)  # a duplicate delivery would arrive within this
        return nav.status.episode_id, policy.calls
    finally:
        executor.shutdown()
        nav.destroy_node()
        pub_node.destroy_node()


def test_plain_volatile_publisher_starts_one_episode(ros_context: Any) -> None:
    started, _ = _fly(ros_context, PLAIN_QOS, publish_first=False)
    assert started == 1


def test_latched_publisher_starts_one_episode(ros_context: Any) -> None:
    started, _ = _fly(ros_context, LATCHED_QOS, publish_first=False)
    assert started == 1  # delivered on both subscriptions, started once


def test_latched_instruction_reaches_a_navigator_started_later(ros_context: Any) -> None:
    started, _ = _fly(ros_context, LATCHED_QOS, publish_first=True)
    assert started == 1


def test_once_per_sample_passes_repeats_of_the_same_text() -> None:
    once = OncePerSample(window=2)
    a = {"source_timestamp": 10, "publication_sequence_number": 1}
    assert once.first(a, b"go") and not once.first(a, b"go")
    # the same text published again is a new sample: it starts a new episode
    assert once.first({"source_timestamp": 11, "publication_sequence_number": 2}, b"go")
