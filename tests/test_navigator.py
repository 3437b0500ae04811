"""The navigator node through real DDS (in-process, wall clock): decisions, holds, counters,
limits; plus the pure safety and state code it relies on."""
from __future__ import annotations

from collections.abc import Sequence

import math
from pathlib import Path
from typing import Any

import pytest
import yaml
from conftest import ImagePolicy, TextPolicy, moving

from aeroact_ros.actions import Primitive
from aeroact_ros.safety import Limits, Pose, RepetitionRule, SafetyError, Watchdog, check_plan, clamp_command, predict
from aeroact_ros.state import NavigatorStatus, NavState

# ---------------------------------------------------------------- through the node


def test_decides_flies_and_stops(harness: Any) -> None:
    policy = ImagePolicy(stop_after=3)
    h = harness(policy)
    h.instruct("fly a little and stop")
    h.until(lambda: h.probe.state == "STOPPED", "the stop")
    assert len(h.probe.actions) == 4 and h.probe.actions[-1] == "The next action is stop."
    # the first decision sees one keyframe, then one more per decision
    assert [n for n, _ in policy.calls] == [1, 2, 3, 4]
    assert h.probe.states[-1]["episode_step"] > 0 and h.probe.states[-1]["decision_latency_ms"] >= 0
    assert moving(h.probe)[0][2] == pytest.approx(10.0)  # ascend at vertical_speed
    h.until(lambda: h.probe.cmd_vel and not any(h.probe.cmd_vel[-1]), "the hold after stop")


def test_unparseable_output_holds_then_aborts(harness: Any) -> None:
    h = harness(TextPolicy("I am not sure where to go."), max_decision_retries=2)
    h.instruct("go")
    h.until(lambda: h.probe.state == "ABORTED", "the abort")
    assert h.counters()["parse_failures"] == 3
    assert "HOLDING" in [s["state"] for s in h.probe.states]
    assert "unparseable" in h.probe.states[-1]["reason"]
    assert not moving(h.probe)  # never a motion the parser did not produce


def test_paper_fallback_turns_right_on_garbage(harness: Any) -> None:
    h = harness(TextPolicy("???", "The next action is stop."), parse_failure_fallback="turn_right")
    h.instruct("go")
    h.until(lambda: h.probe.state == "STOPPED", "the stop")
    assert h.counters()["parse_failures"] == 1
    assert moving(h.probe) and all(v[3] < 0 for v in moving(h.probe))  # turn right = negative yaw rate


def test_policy_exception_is_counted_and_retried(harness: Any) -> None:
    class Flaky(TextPolicy):
        def decide(self, frames: list, instruction: str, previous: Sequence[str] = ()) -> str:
            if self.calls == 0:
                self.calls += 1
                raise RuntimeError("CUDA out of memory")
            return super().decide(frames, instruction)

    h = harness(Flaky("The next action is stop.", "The next action is stop."))
    h.instruct("go")
    h.until(lambda: h.probe.state == "STOPPED", "the stop after a retry")
    assert h.counters()["policy_errors"] == 1


def test_the_policys_own_changes_to_the_models_moves_are_counted(harness: Any) -> None:
    class Reflexive(TextPolicy):  # as AeroActPolicy counts its clearance head's climbs and its cut climbs
        climbs_instead = climbs_capped = 0

        def decide(self, frames: list, instruction: str, previous: Sequence[str] = ()) -> str:
            text = super().decide(frames, instruction)
            self.climbs_instead += "ascend 2" in text
            self.climbs_capped += "ascend 4" in text
            return text

    h = harness(Reflexive("The next action is ascend 2 units.", "The next action is ascend 4 units.",
                          "The next action is ascend 4 units.", "The next action is stop."))
    h.instruct("go")
    h.until(lambda: h.probe.state == "STOPPED", "the stop after the climbs")
    assert h.counters()["clearance_climbs"] == 1 and h.counters()["capped_climbs"] == 2


def test_geofence_refuses_and_aborts(harness: Any) -> None:
    h = harness(TextPolicy("The next action is ascend 20 units."), max_altitude=10.0, max_decision_retries=1)
    h.instruct("climb")
    h.until(lambda: h.probe.state == "ABORTED", "the abort")
    assert h.counters()["geofence_refusals"] == 2
    assert "ceiling" in h.probe.states[-1]["reason"] and not moving(h.probe)


def test_bad_instructions_and_images_are_counted(harness: Any) -> None:
    from sensor_msgs.msg import Image

    h = harness(ImagePolicy(stop_after=2))
    h.instruct("   ")
    h.until(lambda: h.probe.states and h.counters()["rejected_instructions"] == 1, "the blank rejection")
    h.instruct("x" * 30000)
    h.bad_images.extend([Image(height=4, width=4, encoding="rgb8", step=12, data=bytes(5)),
                         Image(height=4, width=4, encoding="yuv422", step=8, data=bytes(32)),
                         Image(height=100000, width=100000, encoding="mono8", step=100000, data=b"")])
    h.until(lambda: h.probe.states and h.counters()["rejected_images"] == 3
            and h.counters()["rejected_instructions"] == 2, "the rejections")
    assert h.probe.states[-1]["state"] == "IDLE"
    h.instruct("now a real one")
    h.until(lambda: h.probe.state == "STOPPED", "the stop")


def test_cancel_stops_motion_within_a_control_period(harness: Any) -> None:
    h = harness(TextPolicy("The next action is move forward 60 units."), linear_speed=2.0)
    h.instruct("go far")
    h.until(lambda: len(moving(h.probe)) > 3, "motion")
    h.cancel()
    h.until(lambda: h.probe.state == "ABORTED", "the cancel")
    seen = len(h.probe.cmd_vel)
    h.until(lambda: len(h.probe.cmd_vel) > seen + 5, "more commands")
    assert not any(any(v) for v in h.probe.cmd_vel[seen + 1:])
    assert h.counters()["cancels"] == 1 and h.probe.states[-1]["reason"] == "cancelled"


def test_camera_loss_waits_then_resumes(harness: Any) -> None:
    h = harness(ImagePolicy(stop_after=2))
    h.camera_on = False
    h.instruct("go")
    h.until(lambda: h.probe.state == "WAITING_FOR_CAMERA", "the camera watchdog")
    assert h.counters()["camera_timeouts"] == 1 and not h.probe.actions
    h.camera_on = True
    h.until(lambda: h.probe.state == "STOPPED", "the stop once frames return")


def test_new_instruction_mid_flight_restarts(harness: Any) -> None:
    policy = TextPolicy("The next action is move forward 60 units.", "The next action is stop.")
    h = harness(policy, linear_speed=2.0)
    h.instruct("first")
    h.until(lambda: len(moving(h.probe)) > 3, "motion")
    h.instruct("second")
    h.until(lambda: h.probe.states[-1]["episode_id"] == 2, "the new episode")
    assert h.probe.states[-1]["instruction"] == "second" and h.probe.states[-1]["episode_step"] == 0
    h.until(lambda: len(h.probe.actions) == 2, "the new episode's first decision")
    assert policy.calls == 1  # reset() ran: the new episode starts the policy afresh


def test_config_yaml_matches_declared_parameters() -> None:
    from aeroact_ros.navigator import PARAMETERS

    config = yaml.safe_load((Path(__file__).parents[1] / "config" / "navigator.yaml").read_text())
    params = config["navigator"]["ros__parameters"]
    assert params == {name: default for name, (default, _) in PARAMETERS.items()}


# ---------------------------------------------------------------- pure safety and state


def test_predict_and_fence() -> None:
    start = Pose(0.0, 0.0, 5.0, 0.0)
    pose = predict(predict(start, Primitive("turn_left", 90.0)), Primitive("forward", 5.0))
    assert (pose.x, pose.y, pose.z) == pytest.approx((0.0, 5.0, 5.0)) and pose.yaw == pytest.approx(math.pi / 2)
    limits = Limits(max_altitude=10.0, max_distance=8.0)
    assert check_plan(start, start, [Primitive("forward", 5.0)], limits, 0) == ""
    assert "distance" in check_plan(start, start, [Primitive("forward", 5.0)] * 2, limits, 0)
    assert "ceiling" in check_plan(start, start, [Primitive("ascend", 2.0)] * 3, limits, 0)
    assert "max_episode_steps" in check_plan(start, start, [Primitive("forward", 5.0)], Limits(max_episode_steps=3), 3)
    with pytest.raises(SafetyError):
        Limits(min_altitude=5.0, max_altitude=1.0)


def test_clamp_and_watchdog_and_repetition() -> None:
    limits = Limits(max_linear_speed=2.0, max_vertical_speed=1.0, max_yaw_rate_deg=45.0)
    (vx, vy, vz), yaw_rate = clamp_command((3.0, 4.0, -5.0), 2.0, limits)
    assert math.hypot(vx, vy) == pytest.approx(2.0) and vz == -1.0 and yaw_rate == pytest.approx(math.radians(45))
    assert clamp_command((math.nan, 0.0, 0.0), 0.0, limits) == ((0.0, 0.0, 0.0), 0.0)
    dog = Watchdog(1.0)
    assert not dog.expired(100.0)
    dog.arm(100.0)
    assert not dog.expired(100.5) and dog.expired(101.5)
    dog.feed(101.5)
    assert not dog.expired(102.0)
    rule = RepetitionRule(max_identical=4, max_turns=3)
    assert rule.update(["forward"] * 3) == "" and "identical" in rule.update(["forward"])
    rule.reset()
    assert "turns" in rule.update(["turn_left", "turn_right", "turn_left"])


def test_status_json_round_trip() -> None:
    status = NavigatorStatus()
    status.new_episode("go to the red tower")
    status.counters.rejected_images = 3
    status.set(NavState.HOLDING, "bad output")
    back = NavigatorStatus.from_json(status.to_json())
    assert back == status and back.to_dict()["state"] == "HOLDING"
    assert set(back.to_dict()) >= {"state", "episode_step", "last_action", "decision_latency_ms", "counters"}
    with pytest.raises(ValueError):
        NavigatorStatus.from_json('{"state": "FLYING"}')


def test_num_threads_sets_torch_threads_before_the_policy_loads(ros_context) -> None:
    import torch
    from rclpy.parameter import Parameter

    from aeroact_ros.navigator import Navigator

    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        nav = Navigator(context=ros_context, parameter_overrides=[Parameter("policy", value="expert"),
                                                                  Parameter("num_threads", value=1)])
        assert torch.get_num_threads() == 1
        nav.destroy_node()
    finally:
        torch.set_num_threads(before)


@pytest.mark.parametrize("mode, custom_mode", [("px4_offboard", 6 << 16), ("ardupilot_guided", 4)])
def test_mavlink_mode_holds_until_the_vehicle_is_armed_in_that_mode(mode: str, custom_mode: int) -> None:
    import time

    from pymavlink.dialects.v20 import common as mavlink

    from aeroact_ros.outputs import NOT_ARMED, MavlinkOutput
    from msg_adapters.mavlink import VehicleState

    out = MavlinkOutput("udpout:127.0.0.1:14999", 20.0, mode, 3.0)
    try:
        custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        for base, shown, expected in ((custom, custom_mode, NOT_ARMED), (custom | mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 0,
                                      NOT_ARMED), (custom | mavlink.MAV_MODE_FLAG_SAFETY_ARMED, custom_mode, "")):
            out._link.vehicle = VehicleState(1, 1, 2, 3, base, shown, time.monotonic())
            assert out.not_ready() == expected
    finally:
        out.close()
    with pytest.raises(ValueError, match="mavlink_mode"):
        MavlinkOutput("udpout:127.0.0.1:14999", 20.0, "offboard", 3.0)


def test_parameters_are_read_once_so_setting_them_later_is_refused(ros_context) -> None:
    from rclpy.parameter import Parameter

    from conftest import TextPolicy, make_navigator

    nav = make_navigator(ros_context, TextPolicy("The next action is stop."))
    try:
        result = nav.set_parameters([Parameter("max_altitude", value=500.0)])[0]
        assert not result.successful and nav.limits.max_altitude == 120.0
    finally:
        nav.destroy_node()


def test_the_node_flies_the_history_the_checkpoint_was_trained_with(ros_context, tmp_path) -> None:
    import json

    from conftest import TextPolicy, make_navigator

    (tmp_path / "PROVENANCE.json").write_text(json.dumps({"config": {"data": {"history": "fifo", "num_frames": 4}}}))
    nav = make_navigator(ros_context, TextPolicy("The next action is stop."), policy=str(tmp_path))
    try:
        assert (nav.settings.num_frames, nav.settings.history) == (4, "fifo")
    finally:
        nav.destroy_node()
    nav = make_navigator(ros_context, TextPolicy("The next action is stop."), policy=str(tmp_path),
                         history="current", num_frames=6)  # parameters win
    try:
        assert (nav.settings.num_frames, nav.settings.history) == (6, "current")
    finally:
        nav.destroy_node()


def test_numeric_parameters_have_ranges(ros_context) -> None:
    from rclpy.exceptions import InvalidParameterValueException

    from conftest import TextPolicy, make_navigator

    from aeroact_ros.parameters import PARAMETERS, RANGES

    numeric = {n for n, (d, _) in PARAMETERS.items() if isinstance(d, (int, float)) and not isinstance(d, bool)}
    assert numeric == set(RANGES)
    assert all(lo <= PARAMETERS[n][0] <= hi for n, (lo, hi) in RANGES.items())  # the defaults are inside
    with pytest.raises(InvalidParameterValueException, match="control_rate"):
        make_navigator(ros_context, TextPolicy("The next action is stop."), control_rate=0.0)
