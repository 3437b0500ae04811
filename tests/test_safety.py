"""Fail-safe behaviour of the navigator, each failure provoked through real rclpy nodes over
loopback DDS (in-process, wall clock): camera loss mid-primitive, hung/slow policies, cancel and
new instructions mid-flight, hostile instructions and images, garbage model output, the
geofence and limits, MAVLink link loss; plus the pure pieces (worker, instruction decoding,
partial-flight accounting) they rely on.

"Within one control period" is checked on stamps: every cmd_vel carries the node-clock time
it was sent, and /aeroact/state carries the time the navigator handled the event.
"""
from __future__ import annotations

from collections.abc import Sequence

import math
import struct
import threading
import time
from typing import Any

import numpy as np
import pytest
from conftest import ImagePolicy, TextPolicy, moving

from aeroact_ros.actions import ActionParseError, Primitive, parse_action
from aeroact_ros.executor import Speeds, primitives_to_segments
from aeroact_ros.instruction import InstructionError, decode_instruction
from aeroact_ros.safety import Limits, clamp_speeds, flown_so_far
from aeroact_ros.worker import DecisionWorker

ROS_DOMAINS = range(180, 220)
PERIOD = 1.0 / 50.0  # FAST control_rate
SLACK = 0.15  # s of DDS delivery + executor scheduling allowed on the loaded 2-core CI machine
FORWARD_FAR = "The next action is move forward 60 units."
STOP = "The next action is stop."


def cdr(payload: bytes) -> bytes:
    """A serialized std_msgs/String (little-endian CDR) carrying arbitrary bytes."""
    return b"\x00\x01\x00\x00" + struct.pack("<I", len(payload) + 1) + payload + b"\x00"


def stamped_cmds(h: Any) -> list[tuple[float, tuple[float, ...]]]:
    return [(t, v) for t, v in h.probe.stamped_cmd_vel]


def last_state(h: Any) -> dict:
    return h.probe.states[-1]


class SequencePolicy:
    """Texts in order across episodes (reset() does not rewind); records every call."""

    def __init__(self, *texts: str) -> None:
        self.texts = list(texts)
        self.frames_seen: list[int] = []
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def decide(self, frames: list, instruction: str, previous: Sequence[str] = ()) -> str:
        self.frames_seen.append(len(frames))
        return self.texts[min(len(self.frames_seen), len(self.texts)) - 1]


# ---------------------------------------------------------------- pure pieces


def test_worker_runs_one_call_and_discards_late_results() -> None:
    release = threading.Event()
    worker = DecisionWorker(name="test-worker")
    hung = worker.submit(release.wait, 10.0)
    assert hung is not None and worker.busy
    assert worker.submit(lambda: "second") is None  # nothing queues behind a running call
    worker.abandon()
    threads = sum(t.name == "test-worker" for t in threading.enumerate())
    for _ in range(5):
        assert worker.submit(lambda: "never") is None  # still held by the abandoned call
    assert threads == 1 and sum(t.name == "test-worker" for t in threading.enumerate()) == 1
    assert worker.late_results == 0
    release.set()
    hung.done.wait(2.0)
    assert worker.late_results == 1 and not worker.busy
    call = worker.submit(lambda: 1 / 0)
    assert call is not None and call.done.wait(2.0)
    taken = worker.take()
    assert taken is call and isinstance(call.error, ZeroDivisionError) and worker.late_results == 1
    worker.shutdown()


def test_decode_instruction_is_strict() -> None:
    assert decode_instruction(cdr("  fly to the red tower \n".encode()), 100) == "fly to the red tower"
    assert decode_instruction(cdr("über den Fluss".encode()), 100) == "über den Fluss"
    big_endian = b"\x00\x00\x00\x00" + struct.pack(">I", 3) + b"go\x00"
    assert decode_instruction(big_endian, 100) == "go"
    cases = {cdr(b"\xff\xfe go"): "UTF-8", cdr(b""): "empty", cdr(b" \t\n"): "empty", cdr(b"a\x00b"): "NUL",
             cdr(b"x" * 101): "exceeds 100", cdr(b"x" * 1000): "bytes exceeds", b"\x00\x01": "truncated",
             b"\x07\x07\x00\x00" + bytes(8): "representation", cdr(b"go")[:-1]: "malformed"}
    for raw, reason in cases.items():
        with pytest.raises(InstructionError, match=reason):
            decode_instruction(raw, 100)


def test_flown_so_far_and_speed_clamps() -> None:
    segments = primitives_to_segments([Primitive("forward", 5.0)] * 3 + [Primitive("turn_left", 15.0)], Speeds(2.5))
    flown, steps = flown_so_far(segments, 5.0)  # 12.5 m of the 15 m forward segment
    assert steps == ["forward", "forward"] and flown == [Primitive("forward", pytest.approx(12.5))]
    flown, steps = flown_so_far(segments, 6.25)  # forward done + half the turn
    assert steps == ["forward"] * 3 and flown[-1] == Primitive("turn_left", pytest.approx(7.5))
    assert flown_so_far(segments, 0.0) == ([], [])
    limits = Limits(max_linear_speed=3.0, max_vertical_speed=0.5, max_yaw_rate_deg=20.0)
    assert clamp_speeds(Speeds(8.0, 1.0, 30.0), limits) == Speeds(3.0, 0.5, 20.0)
    assert clamp_speeds(Speeds(1.0, 0.2, 10.0), limits) == Speeds(1.0, 0.2, 10.0)


# ---------------------------------------------------------------- watchdogs


def test_camera_drop_mid_primitive_stops_motion_and_redecides(harness: Any) -> None:
    policy = SequencePolicy(FORWARD_FAR, STOP)
    h = harness(policy, linear_speed=2.0)  # 60 m at 2 m/s: the primitive would last 30 s
    h.instruct("go far")
    h.until(lambda: len(moving(h.probe)) > 5, "motion")
    t_off = h.nav.now()
    h.camera_on = False
    h.until(lambda: h.probe.state == "WAITING_FOR_CAMERA", "the camera watchdog")
    h.until(lambda: h.probe.stamped_cmd_vel[-1][0] > t_off + 1.0, "commands after the timeout")
    deadline = t_off + 0.5 + PERIOD + SLACK  # camera_timeout 0.5 s (FAST)
    assert [t for t, v in stamped_cmds(h) if any(v)][-1] < deadline
    assert not any(any(v) for t, v in stamped_cmds(h) if t >= deadline)
    assert last_state(h)["counters"]["camera_timeouts"] == 1 and len(policy.frames_seen) == 1
    h.camera_on = True
    h.until(lambda: h.probe.state == "STOPPED", "the re-decision once frames return")
    assert policy.frames_seen == [1, 2]  # the rest of the 30 s plan was discarded, not resumed
    assert last_state(h)["episode_step"] == 0  # < 5 m flown: no whole primitive completed


def test_hung_policy_holds_counts_and_never_piles_up_threads(harness: Any) -> None:
    release = threading.Event()

    class Hung(TextPolicy):
        def decide(self, frames: list, instruction: str, previous: Sequence[str] = ()) -> str:
            if self.calls == 0:
                self.calls += 1
                release.wait(20.0)  # e.g. a wedged GPU driver call
                return FORWARD_FAR  # late: must be discarded, never flown
            return super().decide(frames, instruction)

    policy = Hung(STOP, STOP)
    # An earlier test's worker thread may still be on its way out: count only the ones this node starts.
    before = {t for t in threading.enumerate() if t.name == "aeroact-policy"}
    h = harness(policy, decision_timeout=0.3, max_decision_retries=20)
    h.instruct("go")
    h.until(lambda: h.probe.states and last_state(h)["counters"]["decision_timeouts"] >= 3, "repeated timeouts")
    assert sum(t.name == "aeroact-policy" and t not in before for t in threading.enumerate()) == 1
    assert policy.calls == 1  # no decide was started while the hung one held the thread
    assert last_state(h)["state"] == "HOLDING" and "decision_timeout" in last_state(h)["reason"]
    release.set()
    h.until(lambda: h.probe.state == "STOPPED", "the decision after the hung call returned")
    assert last_state(h)["counters"]["late_decisions"] == 1 and policy.calls == 2
    assert not moving(h.probe) and FORWARD_FAR not in h.probe.actions  # the late result was discarded


# ---------------------------------------------------------------- instructions


def test_rclpy_decodes_invalid_utf8_leniently(ros_context: Any) -> None:
    """What the navigator guards against: a typed subscription never sees the corruption."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from std_msgs.msg import String

    node = Node("utf8_probe", context=ros_context)
    got: list[str] = []
    node.create_subscription(String, "/utf8", lambda m: got.append(m.data), 10)
    pub = node.create_publisher(String, "/utf8", 10)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    try:
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:
            pub.publish(cdr(b"\xff\xfe go"))  # serialized bytes, as a bag player or C++ node sends them
            executor.spin_once(timeout_sec=0.1)
        assert got and got[0] == "\ufffd\ufffd go"  # replaced, no exception anywhere
    finally:
        executor.shutdown()
        node.destroy_node()


def test_hostile_instructions_are_rejected_with_reasons(harness: Any) -> None:
    h = harness(ImagePolicy(stop_after=1))
    cases = [(cdr(b""), "empty"), (cdr(b"   \t"), "empty"), (cdr(b"fly \xc3\x28 north"), "not valid UTF-8"),
             (cdr(b"x" * 100_000), "exceeds 20000")]
    for n, (raw, reason) in enumerate(cases, 1):
        h.instruct_raw(raw)
        h.until(lambda: h.probe.states and last_state(h)["counters"]["rejected_instructions"] == n, reason)
        assert reason in last_state(h)["last_rejection"]
    assert last_state(h)["state"] == "IDLE" and not h.probe.actions and not moving(h.probe)
    h.instruct("a real one")
    h.until(lambda: h.probe.state == "STOPPED", "the valid instruction's flight")


def test_cancel_mid_primitive_stops_at_once(harness: Any) -> None:
    h = harness(TextPolicy(FORWARD_FAR), linear_speed=2.0)
    h.instruct("go far")
    h.until(lambda: len(moving(h.probe)) > 5, "motion")
    sent = h.nav.now()
    h.cancel()
    h.until(lambda: h.probe.state == "ABORTED", "the cancel")
    handled = last_state(h)["stamp"]
    h.until(lambda: h.probe.stamped_cmd_vel[-1][0] > handled + 0.3, "commands after the cancel")
    assert handled - sent < SLACK  # delivery of the cancel itself
    assert not any(any(v) for t, v in stamped_cmds(h) if t >= handled)
    assert any(handled <= t <= handled + PERIOD for t, v in stamped_cmds(h))  # the hold went out at once
    assert last_state(h)["counters"]["cancels"] == 1 and last_state(h)["reason"] == "cancelled"


def test_new_instruction_mid_flight_is_a_clean_restart(harness: Any) -> None:
    policy = SequencePolicy(FORWARD_FAR, STOP)
    h = harness(policy, linear_speed=2.0)
    h.instruct("first")
    h.until(lambda: len(moving(h.probe)) > 5, "motion")
    h.instruct("second")
    h.until(lambda: h.probe.states and last_state(h)["episode_id"] == 2, "the new episode")
    handled = last_state(h)["stamp"]
    h.until(lambda: h.probe.state == "STOPPED", "the second episode's stop")
    assert not any(any(v) for t, v in stamped_cmds(h) if t >= handled)  # motion stopped at once
    assert policy.frames_seen == [1, 1] and policy.resets == 2  # buffer cleared, policy reset
    assert last_state(h)["instruction"] == "second" and last_state(h)["episode_step"] == 0


# ---------------------------------------------------------------- garbage model output


def garbage_texts(n: int, seed: int = 0) -> list[Any]:
    """Random model output that parse_action rejects (checked), plus non-strings and near misses."""
    rng = np.random.default_rng(seed)
    alphabet = list("abcdefghijklmnopqrstuvwxyz0123456789 .,;:!?-_'\"()[]{}<>/\\\n\t") + ["é", "世", "🚁", "\u202e"]
    texts: list[Any] = [None, 42, b"The next action is move forward 5 units.", "x" * 1_000_000,
                        "The next action is move forward -5 units.", "The next action is ascend 5 degrees."]
    while len(texts) < n:
        text = "".join(rng.choice(alphabet, size=int(rng.integers(0, 80))))
        try:
            parse_action(text)
        except ActionParseError:
            texts.append(text)
    return texts


def test_garbage_model_output_holds_then_aborts_and_never_moves(harness: Any) -> None:
    texts = garbage_texts(12)
    h = harness(SequencePolicy(*texts), max_decision_retries=len(texts) - 1)
    h.instruct("go")
    h.until(lambda: h.probe.state == "ABORTED", "the abort", timeout=30)
    state = last_state(h)
    assert state["counters"]["parse_failures"] == len(texts) and state["counters"]["decisions"] == 0
    assert f"{len(texts)} failed decisions" in state["reason"] and "unparseable" in state["reason"]
    assert "HOLDING" in [s["state"] for s in h.probe.states]
    assert len(h.probe.actions) == len(texts) and all(len(a) <= 2000 for a in h.probe.actions)
    assert h.probe.cmd_vel and not moving(h.probe)  # zero throughout: never a motion the parser did not produce


# ---------------------------------------------------------------- geofence and limits


@pytest.mark.parametrize("params, text, state, reason, counter", [
    ({"max_altitude": 10.0}, "The next action is ascend 20 units.", "ABORTED", "above ceiling", "geofence_refusals"),
    ({"start_altitude": 5.0, "min_altitude": 3.0}, "The next action is descend 4 units.", "ABORTED", "below floor",
     "geofence_refusals"),
    ({"max_distance": 8.0}, "The next action is move forward 10 units.", "ABORTED", "from start exceeds",
     "geofence_refusals"),
    ({"max_episode_steps": 4}, "The next action is move forward 15 units.", "STOPPED", "max_episode_steps 4",
     "forced_stops"),  # 3 + 3 steps asked: the second plan is cut to 1 at the limit, then the forced stop
    ({"repeat_stop_identical": 4}, "The next action is move forward 5 units.", "STOPPED", "4 identical forward",
     "forced_stops"),
    ({"repeat_stop_turns": 5}, "The next action is turn left 15 degrees.", "STOPPED", "5 turns in a row",
     "forced_stops"),
], ids=["ceiling", "floor", "distance", "episode-steps", "identical", "turns"])
def test_fence_and_limits_through_the_node(harness: Any, params: dict, text: str, state: str, reason: str,
                                           counter: str) -> None:
    h = harness(TextPolicy(text), max_decision_retries=1, **params)
    h.instruct("fly")
    h.until(lambda: h.probe.state == state, state)
    assert reason in last_state(h)["reason"] and last_state(h)["counters"][counter] >= 1
    if "max_episode_steps" in params:
        assert last_state(h)["episode_step"] == params["max_episode_steps"]
    if state == "ABORTED":
        assert not moving(h.probe)  # a refused plan never moves


def test_speed_clamps_and_primitive_cap(harness: Any) -> None:
    h = harness(SequencePolicy("The next action is move forward 100 units.", STOP), linear_speed=8.0,
                max_linear_speed=3.0, max_primitives=2)
    h.instruct("fly fast")
    h.until(lambda: h.probe.state == "STOPPED", "the stop")
    speeds = [math.hypot(v[0], v[1]) for v in moving(h.probe)]
    assert max(speeds) == pytest.approx(3.0)
    assert last_state(h)["episode_step"] == 2  # 20 primitives asked, 2 flown
    assert len(speeds) * PERIOD == pytest.approx(10.0 / 3.0, abs=0.1)  # timed at the clamped speed: 10 m


def test_odometry_leaving_the_fence_in_flight_aborts(harness: Any) -> None:
    h = harness(TextPolicy(FORWARD_FAR), linear_speed=2.0, odom_topic="odom", max_distance=100.0)
    h.publish_odom(0.0, 0.0, 5.0)
    h.instruct("go")
    h.until(lambda: len(moving(h.probe)) > 5, "motion")
    h.publish_odom(0.0, 103.0, 5.0)  # pushed sideways by wind: outside 100 m + 2 m tolerance
    h.until(lambda: h.probe.state == "ABORTED", "the breach")
    handled = last_state(h)["stamp"]
    assert "breached" in last_state(h)["reason"] and last_state(h)["counters"]["fence_breaches"] == 1
    h.until(lambda: h.probe.stamped_cmd_vel[-1][0] > handled + 0.2, "commands after the breach")
    assert not any(any(v) for t, v in stamped_cmds(h) if t >= handled)
