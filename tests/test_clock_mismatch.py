"""Frames stamped on another clock are named, counted and held on, not waited on forever."""
from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from conftest import TextPolicy

from aeroact_ros.safety import clock_mismatch

WALL = 1.8e9  # a 2027 wall-clock time, seconds


def _camera(h: Any, stamp_of: Any) -> None:
    """Replace the harness camera by one whose stamps are `stamp_of(node seconds)`."""
    from builtin_interfaces.msg import Time

    from msg_adapters.image import rgb_to_image

    h.camera_on = False
    frame = np.full((32, 48, 3), 90, np.uint8)

    def publish() -> None:
        t = stamp_of(h.probe.node.get_clock().now().nanoseconds * 1e-9)
        h._image_pub.publish(rgb_to_image(frame, Time(sec=int(t), nanosec=int((t % 1) * 1e9))))

    h.probe.node.create_timer(0.05, publish)


@pytest.mark.parametrize("stamp_of, fix", [
    (lambda now: 100.0 + now % 10, "use_sim_time:=true"),  # sim_bridge frames on a wall-clock navigator
    (lambda now: now - 60.0, "60 s behind"),  # a camera driver on another clock
])
def test_skewed_camera_is_reported_counted_and_held(harness: Any, stamp_of: Any, fix: str) -> None:
    h = harness(TextPolicy("The next action is move forward 10 units."), camera_timeout=0.5)
    _camera(h, stamp_of)
    h.until(lambda: h.probe.states and fix in h.probe.states[-1]["reason"], "the mismatch before any instruction")
    assert h.probe.state == "IDLE"
    h.instruct("fly to the red tower")
    h.until(lambda: h.probe.state == "WAITING_FOR_CAMERA" and fix in h.probe.states[-1]["reason"],
            "the hold naming the clock", timeout=5.0)
    assert h.counters()["clock_mismatches"] == 1 and h.counters()["decisions"] == 0
    assert h.nav.policy.calls == 0 and not any(any(c) for c in h.probe.cmd_vel)  # held, never moved


def test_clock_mismatch_says_what_to_do() -> None:
    assert clock_mismatch(WALL, WALL - 0.2, 5.0) == ""
    assert clock_mismatch(WALL, 120.0, 0.0) == ""  # check off
    assert "use_sim_time:=true" in clock_mismatch(WALL, 120.0, 5.0)
    assert "start without use_sim_time" in clock_mismatch(120.0, WALL, 5.0)
    assert "nothing publishes /clock" in clock_mismatch(0.0, WALL, 5.0)
    assert clock_mismatch(WALL, WALL + 30.0, 5.0).startswith("camera stamps are 30 s ahead")
    assert clock_mismatch(300.0, 200.0, 5.0).startswith("camera stamps are 100 s behind")


def test_sim_time_without_clock_is_named_although_node_clock_timers_stand_still(ros_context: Any) -> None:
    from rclpy.executors import SingleThreadedExecutor

    from conftest import FAST, TopicProbe, make_navigator, spin_until

    nav = make_navigator(ros_context, TextPolicy("The next action is stop."), **{**FAST, "use_sim_time": True})
    probe = TopicProbe(ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(nav)
    executor.add_node(probe.node)
    try:
        spin_until(executor, lambda: probe.states and "nothing publishes /clock" in probe.states[-1]["reason"], 5,
                   "the state naming the missing /clock")
        assert probe.states[-1]["counters"]["clock_mismatches"] == 1
    finally:
        executor.shutdown()
        nav.destroy_node()
        probe.node.destroy_node()
