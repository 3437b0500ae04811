"""sim_bridge through real DDS: sim clock faster than wall time, camera/odom/instruction,
cmd_vel integration, episode end on collision and on the navigator's STOPPED, reload."""
from __future__ import annotations

import json
import math
import time
from typing import Any

import pytest
from conftest import TopicProbe, spin_until

from sim_bridge.episodes import load_episode
from sim_bridge.node import EpisodeRun


class SimHarness:
    def __init__(self, context: Any, **params: Any) -> None:
        from geometry_msgs.msg import TwistStamped
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter
        from rclpy.qos import qos_profile_sensor_data
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import Image
        from std_msgs.msg import String

        from aeroact_ros.interface import LATCHED_QOS
        from sim_bridge.node import SimBridge

        self.sim = SimBridge(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in {"real_time_factor": 20.0, "camera_rate": 2.0, **params}.items()])
        self.probe = TopicProbe(context)
        node = self.probe.node
        self.clock: list[float] = []
        self.images: list[Any] = []
        self.odom: list[tuple[float, float, float]] = []
        self.instructions: list[str] = []
        node.create_subscription(Clock, "/clock", lambda m: self.clock.append(m.clock.sec + m.clock.nanosec * 1e-9), 10)
        node.create_subscription(Image, "camera/image_raw", self.images.append, qos_profile_sensor_data)
        node.create_subscription(Odometry, "odom", lambda m: self.odom.append(
            (m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z)), 10)
        node.create_subscription(String, "/aeroact/instruction", lambda m: self.instructions.append(m.data),
                                 LATCHED_QOS)
        self.cmd = node.create_publisher(TwistStamped, "cmd_vel", 10)
        self.state = node.create_publisher(String, "/aeroact/state", 10)
        self._string = String
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.sim)
        self.executor.add_node(node)

    def until(self, done: Any, what: str, timeout: float = 20.0) -> None:
        spin_until(self.executor, done, timeout, what)

    def fly(self, linear: tuple[float, float, float], yaw_rate: float, sim_seconds: float) -> None:
        from msg_adapters.twist import segment_to_twist

        end = self.sim.sim_t + sim_seconds
        while self.sim.sim_t < end and not self.sim.run.done:
            self.cmd.publish(segment_to_twist(linear, yaw_rate, 0.0))
            self.executor.spin_once(timeout_sec=0.01)

    def navigator_state(self, state: str) -> None:
        self.state.publish(self._string(data=json.dumps({"state": state})))

    def close(self) -> None:
        self.executor.shutdown()
        self.sim.destroy_node()
        self.probe.node.destroy_node()


@pytest.fixture
def sim(ros_context: Any) -> Any:
    harness = SimHarness(ros_context, split="val_unseen", seed=0, episode_index=1)
    yield harness
    harness.close()


def test_clock_camera_odom_instruction(sim: SimHarness) -> None:
    _, episode = load_episode("val_unseen", 0, 1)
    sim.until(lambda: len(sim.images) >= 3 and sim.odom and sim.instructions, "camera, odom and instruction")
    assert sim.instructions == [episode.instruction]
    wall, sim_time = time.monotonic(), sim.clock[-1]
    sim.until(lambda: time.monotonic() - wall > 1.0, "a wall second")
    assert sim.clock[-1] - sim_time > 3.0 * (time.monotonic() - wall)  # real_time_factor 20 (3 on a busy CPU)
    image = sim.images[-1]
    assert (image.height, image.width, image.encoding) == (224, 224, "rgb8")
    assert 0 < image.header.stamp.sec + image.header.stamp.nanosec * 1e-9 <= sim.clock[-1]
    assert sim.odom[0] == pytest.approx(episode.start_position)


def test_cmd_vel_is_integrated_in_the_body_frame(sim: SimHarness) -> None:
    sim.until(lambda: sim.sim.run is not None, "the episode")
    run = sim.sim.run
    start, yaw = run.uav.state.position.copy(), run.uav.state.yaw
    sim.fly((0.0, 0.0, 2.0), 0.0, 2.0)  # climb 4 m first: clear of the ground
    sim.fly((2.0, 0.0, 0.0), 0.0, 1.0)
    sim.fly((0.0, 0.0, 0.0), 0.0, 1.0)  # hold: the pose is recorded as a path point
    dx, dy, dz = run.uav.state.position - start
    assert dz == pytest.approx(4.0, abs=0.3)
    assert math.hypot(dx, dy) == pytest.approx(2.0, abs=0.3)
    assert math.atan2(dy, dx) == pytest.approx(yaw, abs=0.05)
    assert run.path[-1] == pytest.approx(tuple(run.uav.state.position))


def test_collision_ends_the_episode(sim: SimHarness) -> None:
    sim.until(lambda: sim.sim.run is not None, "the episode")
    sim.fly((0.0, 0.0, -2.0), 0.0, 3.0)  # into the ground
    sim.until(lambda: sim.probe.result is not None, "the episode result")
    result = sim.probe.result
    assert result["end_reason"] == "collision" and result["metrics"]["collision"] == 1.0
    assert {"ne", "success", "ndtw", "sdtw", "spl"} <= set(result["metrics"])


def test_navigator_stop_ends_episode_and_reload_republishes(sim: SimHarness) -> None:
    from rclpy.parameter import Parameter

    sim.until(lambda: sim.instructions, "the instruction")
    sim.navigator_state("STOPPED")  # a stale STOPPED before the navigator flew must not end it
    sim.until(lambda: sim.sim.sim_t > 5.0, "some sim time")
    assert sim.probe.result is None
    sim.navigator_state("NAVIGATING")
    sim.navigator_state("STOPPED")
    sim.until(lambda: sim.probe.result is not None, "the episode result")
    assert sim.probe.result["end_reason"] == "stop"
    refused = sim.sim.set_parameters([Parameter("real_time_factor", value=1.0)])[0]
    assert not refused.successful and sim.sim.p["real_time_factor"] != 1.0  # read once at start: refused
    assert sim.sim.set_parameters([Parameter("episode_index", value=2)])[0].successful
    _, episode = load_episode("val_unseen", 0, 2)
    sim.until(lambda: sim.instructions[-1:] == [episode.instruction], "the next episode's instruction")


def test_episode_run_records_rest_poses() -> None:
    scene, episode = load_episode("val_unseen", 0, 1)
    run = EpisodeRun(scene, episode, radius=1.0, path_spacing=5.0, t0=1.0)
    for _ in range(20):
        run.step((0.0, 0.0, 1.0), 0.0, 0.1)
    run.step((0.0, 0.0, 0.0), 0.0, 0.1)
    assert len(run.path) == 2 and run.path[1][2] == pytest.approx(episode.start_position[2] + 2.0)
    result = run.result(3.0, 20.0)
    assert result["sim_duration"] == 2.0 and result["end_reason"] == ""


def test_lockstep_waits_for_the_command_of_each_tick_and_parameters_have_ranges(ros_context: Any) -> None:
    from rclpy.exceptions import InvalidParameterValueException

    from msg_adapters.twist import segment_to_twist
    from sim_bridge.node import PARAMETERS, RANGES

    numeric = {n for n, (d, _) in PARAMETERS.items() if isinstance(d, (int, float)) and not isinstance(d, bool)}
    assert numeric <= set(RANGES) and all(lo <= PARAMETERS[n][0] <= hi for n, (lo, hi) in RANGES.items()
                                          if n in PARAMETERS)
    with pytest.raises(InvalidParameterValueException, match="physics_rate"):
        SimHarness(ros_context, physics_rate=0.0)
    h = SimHarness(ros_context, split="val_unseen", seed=0, episode_index=1, lockstep=True, lockstep_timeout=30.0)
    try:
        h.until(lambda: h.sim.run is not None, "the episode")
        for _ in range(20):  # no command for this tick: sim time stands still
            h.executor.spin_once(timeout_sec=0.01)
        start = h.sim.sim_t
        assert h.clock == [] or max(h.clock) <= start
        for k in range(10):  # one command per tick, stamped with the sim time it is for: one tick each
            t = h.sim.sim_t
            h.cmd.publish(segment_to_twist((2.0, 0.0, 0.0), 0.0, t))
            h.until(lambda: h.sim.sim_t > t, "the next tick", 10.0)
            assert h.sim.sim_t == pytest.approx(start + (k + 1) * h.sim.dt, abs=1e-9)
        x0 = load_episode("val_unseen", 0, 1)[1].start_position
        moved = math.dist(h.sim.run.position, x0)
        assert moved == pytest.approx(10 * h.sim.dt * 2.0, abs=1e-9)  # exactly the commanded 10 ticks
        assert h.sim.lockstep_misses == 0
    finally:
        h.close()
