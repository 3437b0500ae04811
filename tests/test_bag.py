"""Bags: the committed AerialVLN bag drives a real navigator; a recorded closed-loop sim
episode replayed into a fresh navigator gives the same actions (deterministic policy)."""
from __future__ import annotations

import subprocess
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import REPO, ImagePolicy, TopicProbe, bag_command, make_navigator, spin_until
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from aeroact_ros.actions import parse_action

DEMO_BAG = REPO / "tests" / "data" / "aerialvln_demo_bag"
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def read_topic(bag: Path, topic: str) -> list[Any]:
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return [TYPESTORE.deserialize_cdr(raw, c.msgtype) for c, _, raw in reader.messages(connections=conns)]


def executor_for(context: Any, *nodes: Any) -> Any:
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=context)
    for node in nodes:
        executor.add_node(node)
    return executor


def test_demo_bag_is_small_and_real() -> None:
    size = sum(f.stat().st_size for f in DEMO_BAG.rglob("*") if f.is_file())
    assert size < 3_000_000
    instruction = read_topic(DEMO_BAG, "/aeroact/instruction")
    frames = read_topic(DEMO_BAG, "camera/image_raw/compressed")
    assert len(instruction) == 1 and "bridge" in instruction[0].data
    assert len(frames) >= 40 and all(f.format == "jpeg" for f in frames)


def replay_demo_bag(ros_context: Any, ros_env: dict[str, str], policy: Any, done: Any,
                    **params: Any) -> tuple[Any, str]:
    """Play the committed bag (bag time on /clock) into a navigator until `done(probe)` or the bag
    ends; returns the probe and the player's output."""
    nav = make_navigator(ros_context, policy, use_sim_time=True, image_transport="compressed", odom_topic="",
                         **params)
    probe = TopicProbe(ros_context)
    executor = executor_for(ros_context, nav, probe.node)
    # Rate 2: 12 s of wall time for the 24 s bag, room for the decide-fly-observe cycles on a busy machine.
    player = subprocess.Popen(bag_command("play", str(DEMO_BAG), "--rate", "2", "--clock", "100", "--delay", "1",
                                          "--wait-for-subscribers", "30"),
                              env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        spin_until(executor, lambda: done(probe) or player.poll() is not None, 60, "the replay")
    finally:
        executor.shutdown()
        player.wait(timeout=30)
        nav.destroy_node()
        probe.node.destroy_node()
    return probe, player.stdout.read() if player.stdout else ""


def check_motion(probe: Any, plans: list[Any]) -> None:
    """cmd_vel carries the parsed plans (all of them flown), within the speed limits; nothing was rejected."""
    moving = [v for v in probe.cmd_vel if any(v)]
    flown = {p[0].name for p in plans if p[0].name != "stop"}
    if "forward" in flown:
        assert any(v[0] == pytest.approx(2.5) for v in moving)
    if flown & {"turn_left", "turn_right"}:
        assert any(v[3] != 0 for v in moving)
    assert moving and all(abs(v[0]) <= 5.0 and abs(v[3]) <= 1.05 for v in moving)
    counters = probe.states[-1]["counters"]
    assert counters["rejected_images"] == 0 and counters["parse_failures"] == 0


@pytest.mark.timeout(90)
def test_demo_bag_through_navigator(ros_context: Any, ros_env: dict[str, str]) -> None:
    """CI replay: real AerialVLN frames + instruction in, valid actions and cmd_vel out."""
    probe, played = replay_demo_bag(ros_context, ros_env, ImagePolicy(stop_after=5), lambda p: p.state == "STOPPED")
    assert probe.state == "STOPPED", (probe.states[-1:], played)
    assert len(probe.actions) == 6 and probe.actions[-1] == "The next action is stop."
    plans = [parse_action(a) for a in probe.actions]
    assert all(plans)
    check_motion(probe, plans)
    assert probe.states[-1]["episode_step"] == sum(len(p) for p in plans[:-1])


@pytest.mark.timeout(120)
def test_demo_bag_through_navigator_with_the_embedded_model(ros_context: Any, ros_env: dict[str, str]) -> None:
    """The shipped checkpoint on real AerialVLN imagery: every decision is a valid action and is flown."""
    from aeroact_ros.policy import load_policy

    probe, played = replay_demo_bag(ros_context, ros_env, load_policy("embedded", num_threads=1),
                                    lambda p: len(p.actions) >= 3)
    assert len(probe.actions) >= 2, (probe.states[-1:], played)
    plans = [parse_action(a) for a in probe.actions]
    check_motion(probe, plans[:-1])  # the last decision may still be in flight when the replay stops
    assert probe.states[-1]["decision_latency_ms"] > 0


@pytest.mark.timeout(300)  # record, then replay: on a slow 2-core CI machine 120 s ran out
def test_record_closed_loop_then_replay_same_actions(ros_context: Any, ros_env: dict[str, str], launch: Any,
                                                     tmp_path: Path) -> None:
    import rclpy
    from std_msgs.msg import String

    from aeroact_ros.interface import LATCHED_QOS

    bag = tmp_path / "episode_bag"
    # A fixed decision latency makes frame selection independent of how fast each run decides.
    nav_params = {"use_sim_time": True, "odom_topic": "", "settle_time": 0.5, "fixed_decision_latency": 2.0}
    # Same frames only if every frame gets through: the camera is best effort (sensor data QoS), and
    # 224 px frames (150 kB, many UDP fragments) were at times lost on a loaded 2-core CI machine.
    sim = launch("sim_bridge.node", {"split": "val_unseen", "seed": 0, "episode_index": 1, "real_time_factor": 5.0,
                                     "camera_rate": 4.0, "publish_instruction": False,
                                     "image_width": 64, "image_height": 64})
    probe = TopicProbe(ros_context)
    executor = executor_for(ros_context, probe.node)
    # The operator's latched instruction publisher exists before the recorder, so the bag keeps its QoS.
    instruction = probe.node.create_publisher(String, "/aeroact/instruction", LATCHED_QOS)
    spin_until(executor, lambda: probe.node.count_publishers("camera/image_raw") > 0, 30, "the sim")
    recorder = subprocess.Popen(
        bag_command("record", "-o", str(bag), "--use-sim-time", "camera/image_raw", "/aeroact/instruction",
                    "/aeroact/action:std_msgs/msg/String"),
        env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    original = ImagePolicy(stop_after=6)
    nav = make_navigator(ros_context, original, **nav_params)
    executor.add_node(nav)
    # The instruction goes out once the navigator and the recorder both listen.
    # (the navigator subscribes twice, volatile and latched: aeroact_ros.interface)
    spin_until(executor, lambda: instruction.get_subscription_count() >= 3, 30, "navigator and recorder")
    spin_until(executor, lambda: probe.node.count_subscribers("camera/image_raw") >= 2, 30, "the recorder")
    instruction.publish(String(data="Take off, then turn towards the brighter side and stop after six moves."))
    try:
        spin_until(executor, lambda: probe.state == "STOPPED", 120, "the recorded episode's stop")
        until = time.monotonic() + 1.0  # keep recording: the replay may observe a frame or two later
        spin_until(executor, lambda: time.monotonic() > until, 5, "the recording tail")
    finally:
        executor.shutdown()
        nav.destroy_node()
        probe.node.destroy_node()
        sim.stop()
        recorder.send_signal(2)
        recorder.wait(timeout=20)
    recorded = [m.data for m in read_topic(bag, "/aeroact/action")]
    assert recorded == probe.actions and recorded[-1] == "The next action is stop."
    seen = probe.states[-1]["counters"]["frames"]  # to tell a lost frame from a wrong pick if the replay differs

    # Replay camera + instruction (not the actions) into a fresh navigator in a fresh context.
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    try:
        replayed = ImagePolicy(stop_after=6)
        nav = make_navigator(context, replayed, **nav_params)
        probe = TopicProbe(context)
        executor = executor_for(context, nav, probe.node)
        player = subprocess.Popen(
            # real time: at twice the rate a slow machine's replaying navigator lost best-effort frames
            bag_command("play", str(bag), "--rate", "1", "--clock", "200", "--delay", "1", "--linger", "5",
                        "--wait-for-subscribers", "30", "--topics", "camera/image_raw", "/aeroact/instruction"),
            env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            spin_until(executor, lambda: probe.state == "STOPPED", 120, "the replayed episode's stop")
        finally:
            executor.shutdown()
            player.wait(timeout=30)
            nav.destroy_node()
            probe.node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    frames = (f"frames: the recording navigator got {seen}, the bag holds {len(list(read_topic(bag, 'camera/image_raw')))}, "
              f"the replaying navigator got {probe.states[-1]['counters']['frames']}")
    assert probe.actions == recorded, frames
    assert [text for _, text in replayed.calls] == [text for _, text in original.calls], frames


def test_record_duration_counts_from_the_start_of_recording(ros_context: Any, tmp_path: Path) -> None:
    """`--duration 3` records about 3 s, not until node-clock time 3 (which wall time passed long ago)."""
    import threading

    from rclpy.node import Node
    from std_msgs.msg import String

    from aeroact_ros.bag import record

    node = Node("duration_publisher", context=ros_context)
    pub = node.create_publisher(String, "/aeroact/test_duration", 10)
    stop = threading.Event()

    def publish() -> None:
        while not stop.is_set():
            pub.publish(String(data="tick"))
            time.sleep(0.05)

    thread = threading.Thread(target=publish)
    thread.start()
    try:
        began = time.monotonic()
        counts = record(tmp_path / "bag", ["/aeroact/test_duration"], duration=3.0, context=ros_context)
        elapsed = time.monotonic() - began
    finally:
        stop.set()
        thread.join()
        node.destroy_node()
    assert 3.0 <= elapsed < 12.0
    assert counts["/aeroact/test_duration"] >= 20  # ~60 at 20 Hz


def test_a_late_player_slips_bag_time_instead_of_bursting() -> None:
    """A player 3 s late for a message plays it at its stamp and keeps the spacing after it."""
    from aeroact_ros.bag import PlayClock

    wall = [0.0]
    clock = PlayClock(start_ns=0, rate=2.0, slack=0.1, monotonic=lambda: wall[0])
    wall[0] = 1.0
    assert clock.reach(5_000_000_000) == 2_000_000_000  # on time: 1 wall s is 2 bag s
    wall[0] = 3.55  # 7.1 bag s: 2.1 s late for the message at 5 s
    assert clock.reach(5_000_000_000) == 5_000_000_000
    wall[0] = 3.8
    assert clock.now() == 5_500_000_000  # bag time went on from 5 s, not from 7.6 s
    wall[0] = 3.84  # within the slack: played on time, no slip
    assert clock.reach(5_550_000_000) == 5_550_000_000 and clock.now() == 5_580_000_000


@pytest.mark.timeout(90)
def test_a_player_told_to_wait_for_subscribers_plays_to_one_that_comes_late(ros_context: Any) -> None:
    """--wait-for-subscribers: the camera frames of a bag played into no one wait for the subscriber
    that comes 3 s later (a fixed 0.5 s delay alone would have played most of them to no one)."""
    import threading

    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import CompressedImage

    from aeroact_ros.bag import play

    topic = "camera/image_raw/compressed"
    played: list[int] = []
    player = threading.Thread(target=lambda: played.append(play(DEMO_BAG, rate=8.0, topics=[topic], delay=0.5,
                                                                 context=ros_context, wait_for_subscribers=60)))
    player.start()
    time.sleep(3.0)  # the 24 s bag at rate 8 lasts 3 s
    node = Node("late_subscriber", context=ros_context)
    got: list[Any] = []
    node.create_subscription(CompressedImage, topic, got.append,
                             QoSProfile(depth=500, reliability=ReliabilityPolicy.BEST_EFFORT))  # as the camera's
    executor = executor_for(ros_context, node)
    try:
        spin_until(executor, lambda: not player.is_alive(), 60, "the player")
        until = time.monotonic() + 1.0
        spin_until(executor, lambda: time.monotonic() > until, 5, "the last frames")
    finally:
        executor.shutdown()
        node.destroy_node()
    frames = len(read_topic(DEMO_BAG, topic))
    assert played == [frames] and len(got) >= frames - 2, (len(got), frames)
