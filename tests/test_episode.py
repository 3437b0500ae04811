"""The episode controller's state machine, on a hand-driven clock (no DDS, no sleeps)."""
from __future__ import annotations

import numpy as np
import pytest

from aeroact_ros.episode import LINK_LOST, POLICY_STOP, EpisodeController, EpisodeSettings, episode_settings
from aeroact_ros.safety import Pose
from aeroact_ros.state import NavState, Phase
from aeroact_ros.worker import InlineDecider

FORWARD = "The next action is move forward 10 units."  # 2 primitives of 5 m: 4 s at 2.5 m/s
STOP = "The next action is stop."
FRAME = np.zeros((8, 8, 3), np.uint8)


class Script:
    def __init__(self, *texts: str) -> None:
        self.texts, self.calls, self.resets, self.seen = list(texts), 0, 0, []

    def reset(self) -> None:
        self.resets += 1

    def decide(self, frames, instruction, previous=()):
        self.seen.append((len(frames), list(previous)))
        text = self.texts[min(self.calls, len(self.texts) - 1)]
        self.calls += 1
        if isinstance(text, Exception):
            raise text
        return text


class Silent:
    """A decider whose decision never comes back."""

    late_results = 0

    def submit(self, *args) -> bool:
        return True

    def poll(self):
        return None

    def abandon(self) -> None:
        pass


def flat(command):
    linear, yaw_rate = command
    return [*linear, yaw_rate]


def controller(*texts, odom=None, **params):
    """A controller configured by navigator parameter names."""
    policy = Script(*texts)
    c = EpisodeController(episode_settings(params), InlineDecider(policy))
    if odom is not None:
        c.on_odom(odom)
    return c, policy


def started(*texts, **params):
    c, policy = controller(*texts, **params)
    c.start("fly", 1.0)
    c.on_frame(FRAME, 1.0, 1.0)
    return c, policy


def test_decide_fly_observe_then_stop():
    c, policy = started(FORWARD, STOP)
    assert c.phase is Phase.WAIT_FRAME and c.status.state is NavState.NAVIGATING
    tick = c.tick(1.0)  # observe -> decide -> fly, in one tick
    assert c.phase is Phase.MOVING and flat(tick.command) == pytest.approx([2.5, 0.0, 0.0, 0.0])
    assert [(d.text, d.primitives, d.accepted) for d in tick.decisions] == [(FORWARD, ("forward", "forward"), True)]
    assert policy.resets == 1 and c.motion_end == pytest.approx(5.0)
    assert [t for _, t in c.primitive_ends()] == pytest.approx([3.0, 5.0])
    c.on_frame(FRAME, 3.0, 3.0)
    assert c.tick(3.0).command is not None  # a frame mid-motion changes nothing
    c.on_frame(FRAME, 4.9, 4.9)  # stamped before the motion ended: not the observation
    assert c.tick(5.0).command is None and c.phase is Phase.WAIT_FRAME and c.status.episode_step == 2
    c.on_frame(FRAME, 5.2, 5.2)
    tick = c.tick(5.2)
    assert [d.previous for d in tick.decisions] == [("The next action is move forward 10 units.",)]
    assert c.phase is Phase.IDLE and (c.status.state, c.status.reason) == (NavState.STOPPED, POLICY_STOP)
    assert policy.seen == [(1, []), (2, ["The next action is move forward 10 units."])]
    assert c.status.counters.decisions == 2 and not c.active


def test_the_observation_is_the_first_frame_after_the_planned_end_however_late_the_tick():
    """By stamp, not by when a tick looks: a busy node or a replayed bag sees the same frame."""
    c, policy = started(FORWARD, STOP, settle_time=0.5)
    c.tick(1.0)  # flies until 5.0; the observation is the first frame stamped at or after 5.5
    for value, stamp in ((1, 5.4), (2, 5.6), (3, 5.8), (4, 6.0)):
        c.on_frame(np.full((8, 8, 3), value, np.uint8), stamp, stamp)
    tick = c.tick(6.1)  # the first tick after the motion ended
    assert tick.decisions[0].text == STOP and int(c.sample[-1].max()) == 2


def test_a_fixed_decision_latency_hangs_the_timeline_on_the_observed_stamp():
    """On time it holds until stamp + latency; late, it keeps that timeline and counts the overrun."""
    c, _ = started(FORWARD, STOP, fixed_decision_latency=0.5)
    assert c.tick(1.0).command is None and c.motion_end == pytest.approx(5.5)
    assert flat(c.tick(1.5).command) == pytest.approx([2.5, 0.0, 0.0, 0.0])
    assert c.status.counters.latency_overruns == 0
    late, _ = started(FORWARD, STOP, fixed_decision_latency=0.5)
    assert late.tick(2.0).command is not None and late.motion_end == pytest.approx(5.5)
    assert late.status.counters.latency_overruns == 1


def test_unparseable_output_is_retried_then_aborts_or_flies_the_fallback():
    c, policy = started("I am not sure.", max_decision_retries=2)
    c.tick(1.0)
    assert (c.status.state, c.phase) == (NavState.HOLDING, Phase.DECIDING)
    c.tick(1.05)
    c.tick(1.1)
    assert c.status.state is NavState.ABORTED and c.status.reason.startswith("3 failed decisions")
    assert policy.calls == 3 and c.status.counters.parse_failures == 3
    c, _ = started("I am not sure.", parse_failure_fallback="turn_right")
    tick = c.tick(1.0)
    assert tick.decisions[0].primitives == ("turn_right",) and flat(tick.command) == pytest.approx([0, 0, 0, -np.pi / 6])


def test_a_policy_error_and_a_slow_decision_hold_and_are_counted():
    c, _ = started(RuntimeError("boom"), STOP)
    c.tick(1.0)
    assert c.status.counters.policy_errors == 1 and c.status.state is NavState.HOLDING
    c.tick(1.05)
    assert c.status.state is NavState.STOPPED
    slow = EpisodeController(EpisodeSettings(decision_timeout=2.0, max_decision_retries=1, camera_timeout=100.0),
                             Silent())
    slow.start("fly", 1.0)
    slow.on_frame(FRAME, 1.0, 1.0)
    for t in (1.0, 2.0, 3.5, 6.0):
        slow.tick(t)
    assert slow.status.counters.decision_timeouts == 2 and slow.status.state is NavState.ABORTED


def test_camera_loss_mid_motion_stops_and_redecides_on_a_fresh_frame():
    c, policy = started(FORWARD, STOP, camera_timeout=0.5)
    c.tick(1.0)
    assert c.tick(1.4).command is not None
    assert c.tick(3.1).command is None  # 2.1 s without frames
    assert c.status.state is NavState.WAITING_FOR_CAMERA and c.status.counters.camera_timeouts == 1
    assert c.status.episode_step == 1  # 2.1 s of the 4 s plan: one whole primitive flown
    c.on_frame(FRAME, 3.3, 3.3)
    c.tick(3.3)
    assert c.status.state is NavState.STOPPED and policy.calls == 2


def test_vehicle_problems_hold_and_count_link_losses_once_the_vehicle_was_seen():
    c, _ = started(FORWARD)
    assert c.tick(1.0, "vehicle not armed in the requested mode yet").command is None
    assert c.status.state is NavState.HOLDING and c.status.counters.link_losses == 0
    c.on_frame(FRAME, 1.1, 1.1)
    assert c.tick(1.1).command is not None and c.status.state is NavState.NAVIGATING
    assert c.tick(1.2, LINK_LOST).command is None and c.status.counters.link_losses == 1
    assert c.phase is Phase.WAIT_FRAME  # the plan in flight is dropped


def test_geofence_refusal_retries_and_breach_aborts():
    c, _ = started(FORWARD, max_distance=5.0, max_decision_retries=0)
    c.tick(1.0)
    assert c.status.counters.geofence_refusals == 1 and c.status.state is NavState.ABORTED
    c, _ = started(FORWARD, max_distance=50.0, odom=Pose(0.0, 0.0, 10.0, 0.0))
    c.tick(1.0)
    c.on_odom(Pose(60.0, 0.0, 0.0, 0.0))
    assert c.tick(1.1).command is None and c.status.counters.fence_breaches == 1
    assert c.status.reason.startswith("geofence breached")


def test_repetition_and_step_limits_force_a_stop():
    c, _ = started("The next action is turn left 45 degrees.", repeat_stop_turns=6, camera_timeout=100.0)
    t = 1.0
    while c.active:
        c.tick(t)
        t += 0.5
        c.on_frame(FRAME, t, t)
    assert c.status.reason == "forced stop: 6 turns in a row" and c.status.counters.forced_stops == 1
    c, _ = started(FORWARD, max_episode_steps=3)
    c.tick(1.0)
    c.on_frame(FRAME, 5.5, 5.5)
    tick = c.tick(5.5)
    assert tick.decisions[0].primitives == ("forward",)  # cut to the one step left, not refused
    c.on_frame(FRAME, 8.0, 8.0)
    c.tick(8.0)
    assert c.status.reason == "forced stop: reached max_episode_steps 3"


def test_without_keyframe_selection_every_primitive_frame_is_a_keyframe():
    kept = []
    c = EpisodeController(episode_settings({"keyframes": "primitives"}), InlineDecider(Script(FORWARD, STOP)),
                          on_keyframe=kept.append)
    c.start("fly", 1.0)
    c.on_frame(FRAME, 1.0, 1.0)
    c.tick(1.0)
    c.on_frame(FRAME + 1, 3.0, 3.0)  # the first primitive ended at 3.0
    c.tick(3.0)
    c.on_frame(FRAME + 2, 5.1, 5.1)
    tick = c.tick(5.1)  # motion over -> observe -> decide
    assert [int(k[0, 0, 0]) for k in kept] == [0, 1, 2] and tick.decisions[0].frames == (0, 1, 2)
    with_ks, _ = started(FORWARD, STOP)
    with_ks.tick(1.0)
    with_ks.on_frame(FRAME, 3.0, 3.0)
    with_ks.tick(3.0)
    with_ks.on_frame(FRAME, 5.1, 5.1)
    assert with_ks.tick(5.1).decisions[0].frames == (0, 1)


def test_cancel_new_instruction_and_clock_problems():
    c, _ = started(FORWARD)
    c.tick(1.0)
    assert c.cancel(1.5) and c.status.state is NavState.ABORTED and c.status.counters.cancels == 1
    assert not c.cancel(1.6)
    c.start("again", 2.0)
    assert c.status.episode_id == 2 and c.phase is Phase.WAIT_FRAME
    assert not c.on_frame(FRAME, 100.0, 2.0) and c.status.counters.clock_mismatches == 1
    assert "ahead of the node clock" in c.clock_problem
    assert c.on_frame(FRAME, 2.1, 2.1) and c.clock_problem == ""
    c.on_clock(0.0)
    assert c.clock_problem.startswith("the node clock is 0")
    c.on_clock(3.0)
    assert c.clock_problem == ""


def test_settings_follow_the_checkpoint_unless_parameters_say_otherwise():
    from aeroact_ros.parameters import PARAMETERS

    provenance = {"config": {"data": {"num_frames": 4, "history": "fifo", "keyframe_selection": False}}}
    s = episode_settings({}, provenance)
    assert (s.num_frames, s.history, s.keyframe_selection) == (4, "fifo", False)
    s = episode_settings({"num_frames": 6, "history": "current", "keyframes": "decisions"}, provenance)
    assert (s.num_frames, s.history, s.keyframe_selection) == (6, "current", True)
    node = episode_settings({name: default for name, (default, _) in PARAMETERS.items()})
    assert node == EpisodeSettings()  # the node's defaults are the controller's
    fast = episode_settings({"linear_speed": 9.0})
    assert fast.speeds.linear == fast.limits.max_linear_speed == 5.0
    with pytest.raises(ValueError, match="keyframes"):
        episode_settings({"keyframes": "all"})
