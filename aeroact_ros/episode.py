"""One episode loop for the node, `aeroact-eval` and DAgger: decide -> fly -> observe, clock-driven.

Pure code (no rclpy). Whoever owns time calls `start`, `cancel`, `on_frame`, `on_odom` as things
happen and `tick(now)` at its control rate; `tick` returns the body-FLU velocity to fly (None:
hold). The ROS node passes its node clock and a policy thread (`worker.ThreadDecider`); the
evaluator passes a simulated clock, advanced by each primitive's duration, and a synchronous
call (`worker.InlineDecider`). So the model flies the same code offline and on the drone.

Execution follows the paper: one decision (one model call), its primitives flown open loop,
then the first frame stamped after the motion ended (plus `settle_time`) is the next
observation and the next keyframe.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from aeroact_ros.actions import ActionParseError, Primitive, action_text, get_space, parse_action
from aeroact_ros.executor import PrimitiveExecutor, Speeds, primitives_to_segments
from aeroact_ros.keyframes import HISTORY_STRATEGIES, KeyframeBuffer
from aeroact_ros.safety import (
    NO_CLOCK,
    Limits,
    Pose,
    RepetitionRule,
    SafetyError,
    Watchdog,
    check_plan,
    clamp_speeds,
    clock_mismatch,
    fence_violation,
    flown_so_far,
    predict,
)
from aeroact_ros.state import NavigatorStatus, NavState, Phase
from msg_adapters.image import downscale

Vec3 = tuple[float, float, float]
Command = tuple[Vec3, float]
#: What a vehicle output reports while its link is down (counted in `link_losses`).
LINK_LOST = "vehicle link lost"
POLICY_STOP = "policy chose stop"
#: `keyframes` values: AeroAct's keyframe selection (one keyframe per decision) or every primitive's frame.
KEYFRAME_MODES = ("decisions", "primitives")


@dataclass(frozen=True)
class EpisodeSettings:
    """Everything the loop needs, read once. Defaults are the navigator parameters' defaults."""

    space: str = "aerialvln"
    num_frames: int = 8  # K
    history: str = "uniform"  # keyframes.HISTORY_STRATEGIES
    keyframe_selection: bool = True  # False: the frame after every primitive is a keyframe too
    limits: Limits = field(default_factory=Limits)
    speeds: Speeds = field(default_factory=Speeds)  # already clamped to `limits`
    fallback: str = ""  # primitive flown on unparseable output; "" = decide again
    max_decision_retries: int = 3
    decision_timeout: float = 60.0
    settle_time: float = 0.0
    fixed_decision_latency: float = 0.0
    camera_timeout: float = 2.0
    max_clock_skew: float = 5.0
    fence_tolerance: float = 2.0
    start_altitude: float = 0.0
    keyframe_size: int = 224  # 0: keep camera resolution
    control_period: float = 0.05
    repeat_stop_identical: int = 40
    repeat_stop_turns: int = 30

    def __post_init__(self) -> None:
        if self.history not in HISTORY_STRATEGIES:
            raise SafetyError(f"history must be one of {HISTORY_STRATEGIES}, got {self.history!r}")
        if self.num_frames < 1:
            raise SafetyError(f"num_frames must be >= 1, got {self.num_frames}")
        if self.fallback:
            get_space(self.space).primitive(self.fallback)  # KeyError names the known ones


def episode_settings(params: Mapping[str, Any], provenance: Mapping[str, Any] | None = None) -> EpisodeSettings:
    """Settings from navigator-parameter names (any subset) over a checkpoint's PROVENANCE.json.

    `num_frames` 0, `history` '' and `keyframes` '' mean "as the checkpoint was trained" (AeroAct's
    K = 8, uniform, keyframe selection without one), so a model flies the history it learned.
    """
    d = EpisodeSettings()
    data = (provenance or {}).get("config", {}).get("data", {})

    get = params.get
    keyframes = get("keyframes", "") or ("decisions" if data.get("keyframe_selection", True) else "primitives")
    if keyframes not in KEYFRAME_MODES:
        raise SafetyError(f"keyframes must be '' or one of {KEYFRAME_MODES}, got {keyframes!r}")
    lim = d.limits
    limits = Limits(**{name: get(name, getattr(lim, name)) for name in lim.__dataclass_fields__})
    speeds = Speeds(get("linear_speed", d.speeds.linear), get("vertical_speed", d.speeds.vertical),
                    get("yaw_rate_deg", d.speeds.yaw_rate_deg))
    rate = get("control_rate", 1.0 / d.control_period)
    return EpisodeSettings(
        space=get_space(get("action_space", d.space)).name,
        num_frames=get("num_frames", 0) or int(data.get("num_frames", d.num_frames)),
        history=get("history", "") or data.get("history", d.history),
        keyframe_selection=keyframes == "decisions",
        limits=limits, speeds=clamp_speeds(speeds, limits),
        fallback=get("parse_failure_fallback", d.fallback),
        control_period=1.0 / rate,
        **{name: get(name, getattr(d, name)) for name in (
            "max_decision_retries", "decision_timeout", "settle_time", "fixed_decision_latency", "camera_timeout",
            "max_clock_skew", "fence_tolerance", "start_altitude", "keyframe_size", "repeat_stop_identical",
            "repeat_stop_turns")})


class Decider(Protocol):
    """Runs `policy.decide` for the controller: at once (evaluation) or on a thread (the node)."""

    late_results: int  # abandoned calls that returned after all

    def submit(self, frames: list[np.ndarray], instruction: str, previous: list[str], reset: bool) -> bool:
        """Start a decision (reset the policy first when `reset`); False while still busy."""

    def poll(self) -> Any:
        """The finished call (`.value` or `.error`), or None while it runs."""

    def abandon(self) -> None:
        """Give up on the running call; its result is discarded."""


@dataclass(frozen=True)
class Decision:
    """One policy output: what it said, what was flown of it, and what it saw."""

    text: str
    primitives: tuple[str, ...]  # flown names ([] when it was not flown: unparseable, refused)
    frames: tuple[int, ...]  # indices of the keyframes shown (into all keyframes of the episode)
    previous: tuple[str, ...]  # merged actions executed before it (the prompt's progress)
    accepted: bool


@dataclass(frozen=True)
class Tick:
    command: Command | None  # body FLU m/s and yaw rate rad/s; None = hold
    decisions: tuple[Decision, ...]  # policy outputs handled during this tick


@dataclass(frozen=True)
class Frame:
    rgb: np.ndarray
    stamp: float  # seconds on the caller's clock (the header stamp, or receipt time when unset)


def _quiet(level: str, message: str, repeats: bool = False) -> None:
    """Default log: the evaluator needs none."""


class EpisodeController:
    """The decide -> fly -> observe state machine. `status` is its one state object.

    `log(level, message, repeats)` receives what an operator should read ("info" | "warning" |
    "error"; `repeats`: it can come at camera rate, so a node should throttle it);
    `on_keyframe(rgb)` every keyframe as it joins the history (DAgger stores them).
    """

    def __init__(self, settings: EpisodeSettings, decider: Decider, status: NavigatorStatus | None = None,
                 log: Callable[[str, str, bool], None] = _quiet,
                 on_keyframe: Callable[[np.ndarray], None] | None = None) -> None:
        self.settings = settings
        self.status = status or NavigatorStatus()
        self._decider = decider
        self._log = log
        self._on_keyframe = on_keyframe
        self._buffer = KeyframeBuffer(k=max(settings.num_frames, 2), strategy=settings.history)
        self._watchdog = Watchdog(settings.camera_timeout)
        self._repetition = RepetitionRule(settings.repeat_stop_identical, settings.repeat_stop_turns)
        self._fallback = get_space(settings.space).primitive(settings.fallback) if settings.fallback else None
        self.frame: Frame | None = None  # the newest usable frame
        self.odom: Pose | None = None
        self.clock_problem = ""  # clock_mismatch() of the last frame ("" = its stamp was usable)
        self.instruction = ""
        self._pose = Pose(0.0, 0.0, settings.start_altitude, 0.0)  # dead-reckoned
        self._origin = self._pose
        self._origin_from_odom = False
        self._frame_after = 0.0
        self._next_frame: Frame | None = None  # the first usable frame stamped at or after _frame_after
        self._plan: list[Primitive] = []
        self._motion: PrimitiveExecutor | None = None
        self._motion_start = 0.0
        self._boundaries: list[float] = []  # stamps after which the next primitive's frame is a keyframe
        self._executed: list[str] = []  # merged actions flown this episode: the policy's `previous`
        self._sample: list[np.ndarray] = []  # what the pending decision (and its retries) sees
        self._sample_indices: tuple[int, ...] = ()
        self._reset_pending = False
        self._submitted = False
        self._decision_started = 0.0
        self._observed_at = 0.0
        self._invalid_streak = 0
        self._vehicle_problem = ""
        self._vehicle_was_ready = False
        self._handled: list[Decision] = []

    # ---------------------------------------------------------------- what the owner reads

    @property
    def phase(self) -> Phase:
        return self.status.phase

    @property
    def active(self) -> bool:
        return self.status.phase is not Phase.IDLE

    @property
    def sample(self) -> list[np.ndarray]:
        """The keyframes the last decision saw."""
        return self._sample

    @property
    def motion_end(self) -> float | None:
        """When the plan in flight ends on the owner's clock (None when not flying)."""
        return None if self._motion is None else self._motion_start + self._motion.total_duration

    def primitive_ends(self) -> list[tuple[Primitive, float]]:
        """The plan in flight, primitive by primitive, with the time each one ends."""
        if self._motion is None:
            return []
        moving = [p for p in self._plan if p.name != "stop"]
        t, ends = self._motion_start, []
        for primitive, segment in zip(moving, primitives_to_segments(moving, self.settings.speeds, merge=False)):
            t += segment.duration
            ends.append((primitive, t))
        return ends

    # ---------------------------------------------------------------- inputs

    def start(self, instruction: str, now: float) -> None:
        """A new instruction always starts a clean episode, even mid-flight (motion stops at once)."""
        self._decider.abandon()
        self._submitted = False
        self._motion = None
        self._buffer.clear()
        self._repetition.reset()
        self._reset_pending = True
        self._executed = []
        self.instruction = instruction
        self._invalid_streak = 0
        self._pose = self.odom or Pose(0.0, 0.0, self.settings.start_altitude, 0.0)
        self._origin = self._pose
        self._origin_from_odom = self.odom is not None
        self._observe_after(now)
        self._watchdog.last = None
        self._watchdog.arm(now)
        self.status.new_episode(instruction)
        self.status.phase = Phase.WAIT_FRAME
        self._log("info", f"episode {self.status.episode_id}: {instruction[:120]!r}")

    def cancel(self, now: float) -> bool:
        """End the running episode (ABORTED); False when none runs."""
        if not self.active:
            return False
        self.status.counters.cancels += 1
        self._end(NavState.ABORTED, "cancelled")
        return True

    def reject(self, kind: str, reason: str) -> None:
        """Count an input refused before it reached the loop ("image" | "instruction")."""
        if kind == "image":
            self.status.counters.rejected_images += 1
        else:
            self.status.counters.rejected_instructions += 1
        self.status.last_rejection = f"{kind}: {reason}"[:300]

    def on_odom(self, pose: Pose) -> None:
        self.odom = pose
        if not self._origin_from_odom and self.active:
            self._origin = pose  # odometry arrived after the episode began: fence around where we are
            self._origin_from_odom = True

    def on_frame(self, rgb: np.ndarray, stamp: float, now: float) -> bool:
        """A decoded camera frame (`stamp` 0: unset, receipt time is used); False when unusable."""
        if stamp > 0:
            self.status.camera_age_ms = 1000.0 * (now - stamp)
        if self.check_clock(clock_mismatch(now, stamp, self.settings.max_clock_skew) if stamp > 0 else ""):
            return False  # never usable as an observation: the camera watchdog is not fed
        self.frame = Frame(rgb, stamp if stamp > 0 else now)
        self.status.counters.frames += 1
        self._watchdog.feed(now)
        if self._next_frame is None and self.frame.stamp >= self._frame_after:
            self._next_frame = self.frame
        if self._boundaries and self.frame.stamp >= self._boundaries[0]:  # keyframe_selection off
            self._boundaries = [t for t in self._boundaries if t > self.frame.stamp]
            self._keyframe(self.frame, now)
        return True

    def check_clock(self, problem: str) -> bool:
        """Track the frame clock (or NO_CLOCK); True while frames are unusable (the reason is then shown)."""
        if problem and not self.clock_problem:
            self.status.counters.clock_mismatches += 1
            self._log("error", f"frames not used: {problem}")
        elif self.clock_problem and not problem:
            self._log("info", "camera stamps match the node clock again")
            if self.status.reason == self.clock_problem:
                self.status.reason = ""
        self.clock_problem = problem
        if problem and self.status.state in (NavState.IDLE, NavState.WAITING_FOR_CAMERA):
            self.status.reason = problem  # what an operator sees before sending, or while held
        return bool(problem)

    def on_clock(self, now: float) -> None:
        """A node clock standing at 0 (use_sim_time without /clock) is a clock problem too."""
        if now == 0.0:
            self.check_clock(NO_CLOCK)
        elif self.clock_problem == NO_CLOCK:
            self.check_clock("")

    # ---------------------------------------------------------------- the loop

    def tick(self, now: float, vehicle_problem: str = "") -> Tick:
        """Advance to `now`; `vehicle_problem` is why the vehicle cannot be commanded ("" = it can)."""
        self.status.counters.late_decisions = self._decider.late_results
        self._handled = []
        command = None
        if self._vehicle_ready(now, vehicle_problem) and not (self.active and self._camera_lost(now)):
            command = self._advance(now)
        return Tick(command, tuple(self._handled))

    def _advance(self, now: float) -> Command | None:
        # Phases chain within one tick (motion over -> observe -> decide -> fly) while they change.
        for _ in range(len(Phase)):
            phase = self.status.phase
            if phase is Phase.MOVING:
                command = self._fly(now)
                if command is not None:
                    return command
            elif phase is Phase.WAIT_FRAME:
                self._await_frame(now)
            elif phase is Phase.DECIDING:
                self._poll(now)
            if self.status.phase is phase:
                return None
        return None

    def _vehicle_ready(self, now: float, problem: str) -> bool:
        """False while the vehicle cannot be commanded: nothing moves, and a plan in flight is
        dropped (open-loop timing no longer holds) and re-decided from a frame taken after."""
        if problem == self._vehicle_problem:
            return not problem
        previous, self._vehicle_problem = self._vehicle_problem, problem
        if problem:
            if problem == LINK_LOST and self._vehicle_was_ready:  # not counted before the vehicle was first heard
                self.status.counters.link_losses += 1
            self._log("warning", f"{problem}: holding")
            self._interrupt(now)
            if not self.status.terminal:
                self.status.set(NavState.HOLDING, problem)
            return False
        self._vehicle_was_ready = True
        self._log("info", f"vehicle ready again ({previous} cleared)")
        if self.status.reason == previous:
            self.status.set(NavState.NAVIGATING if self.active else NavState.IDLE)
        self._observe_after(now)
        return True

    def _camera_lost(self, now: float) -> bool:
        if not self._watchdog.expired(now):
            return False
        if self.status.state is not NavState.WAITING_FOR_CAMERA:
            self.status.counters.camera_timeouts += 1
            self._interrupt(now)
            self.status.set(NavState.WAITING_FOR_CAMERA, self.clock_problem or
                            f"no valid camera frame for {self._watchdog.timeout:g} s")
            self._log("warning", "camera watchdog expired: holding")
        return True

    def _interrupt(self, now: float) -> None:
        """Stop motion and decision and wait for a fresh frame. A plan cut short is accounted as
        far as it was flown (dead-reckoned pose, whole steps); the rest is discarded."""
        if self._motion is not None:
            flown, steps = flown_so_far(self._motion.segments, max(0.0, now - self._motion_start))
            for primitive in flown:
                self._pose = predict(self._pose, primitive)
            self.status.episode_step += len(steps)
            self._repetition.update(steps)
            self._motion = None
            self._boundaries = []
        if self.status.phase is Phase.DECIDING:
            self._decider.abandon()
            self._submitted = False
        if self.active:
            self.status.phase = Phase.WAIT_FRAME
            self._observe_after(now)

    def _fly(self, now: float) -> Command | None:
        assert self._motion is not None
        if now < self._motion_start:
            return None  # holding until the fixed decision latency has passed
        s = self.settings
        breach = fence_violation(self._origin, self.odom, s.limits, s.fence_tolerance) if self.odom else ""
        if breach:
            self.status.counters.fence_breaches += 1
            self._end(NavState.ABORTED, f"geofence breached in flight: {breach}")
            return None
        command = self._motion.command(now, s.control_period)
        if command is None:
            self._motion_done()
        return command

    def _observe_after(self, t: float) -> None:
        """The next observation is the first frame stamped at or after `t`: by stamp, not by when a
        tick looks, so a busy machine or a replayed bag picks the same frame."""
        self._frame_after = t
        self._next_frame = self.frame if self.frame is not None and self.frame.stamp >= t else None

    def _await_frame(self, now: float) -> None:
        frame = self._next_frame
        if frame is None:
            return
        if self.status.state is NavState.WAITING_FOR_CAMERA:
            self.status.set(NavState.NAVIGATING)
        if not self._keyframe(frame, now):
            return
        self._sample_indices = tuple(self._buffer.sampled_indices())
        self._sample = self._buffer.sample()
        self._observed_at = frame.stamp
        self._submit(now)

    def _keyframe(self, frame: Frame, now: float) -> bool:
        rgb = downscale(frame.rgb, self.settings.keyframe_size)
        try:
            self._buffer.add(rgb, frame.stamp)
        except ValueError as exc:  # stamp went backwards (clock reset, bag loop): wait for a newer one
            self._log("warning", f"frame not used: {exc}", True)
            self._observe_after(now)
            return False
        if self._on_keyframe is not None:
            self._on_keyframe(rgb)
        return True

    def _submit(self, now: float) -> None:
        self._decision_started = now
        self.status.phase = Phase.DECIDING
        self._send()

    def _send(self) -> None:
        """Hand the decision over; it stays pending while an abandoned call still runs."""
        self._submitted = self._decider.submit(self._sample, self.instruction, list(self._executed),
                                               self._reset_pending)
        if self._submitted:
            self._reset_pending = False

    def _poll(self, now: float) -> None:
        if not self._submitted:
            self._send()
        call = self._decider.poll() if self._submitted else None
        latency = now - self._decision_started
        if call is None:
            if latency > self.settings.decision_timeout:
                self.status.counters.decision_timeouts += 1
                self._decider.abandon()
                self._submitted = False
                self._retry(f"decision exceeded decision_timeout {self.settings.decision_timeout:g} s", now)
            return
        self._submitted = False
        self.status.decision_latency_ms = 1000.0 * latency
        if call.error is not None:  # a policy bug or a model failure must not kill the node
            self.status.counters.policy_errors += 1
            self._retry(f"policy error: {type(call.error).__name__}: {call.error}", now)
            return
        self._handle_text(call.value, now)

    def _record(self, text: str, plan: list[Primitive], accepted: bool) -> None:
        self._handled.append(Decision(text, tuple(p.name for p in plan), self._sample_indices,
                                      tuple(self._executed), accepted))

    def _handle_text(self, text: Any, now: float) -> None:
        s = self.settings
        shown = text if isinstance(text, str) else repr(text)
        try:
            plan = parse_action(text, s.space, max_primitives=s.limits.max_primitives)
        except ActionParseError as exc:
            self.status.counters.parse_failures += 1
            if self._fallback is None:
                self._record(shown, [], False)
                self._retry(f"unparseable model output ({exc.reason}): {shown[:80]!r}", now)
                return
            plan = [self._fallback]
        # At the step limit the plan is cut, not refused (a refusal would re-ask the same frames and
        # abort); _motion_done then force-stops, as the AirVLN benchmark ends an episode.
        plan = plan[:max(1, s.limits.max_episode_steps - self.status.episode_step)]
        pose = self.odom or self._pose
        refusal = check_plan(self._origin, pose, plan, s.limits, self.status.episode_step)
        if refusal:
            self.status.counters.geofence_refusals += 1
            self._record(shown, [], False)
            self._retry(refusal, now)
            return
        self._record(shown, plan, True)
        self._invalid_streak = 0
        self.status.counters.decisions += 1
        self.status.last_action = shown[:200]
        self.status.set(NavState.NAVIGATING)
        self._plan = plan
        self._pose = pose
        self._motion = PrimitiveExecutor(primitives_to_segments(plan, s.speeds))
        latency = s.fixed_decision_latency
        # Fixed latency: the timeline hangs on the observed frame's stamp alone, even when the decision
        # came late (the late part of the first primitive is not flown), so a replay picks the same frames.
        self._motion_start = self._observed_at + latency if latency > 0 else now
        if now > self._motion_start:
            self.status.counters.latency_overruns += 1
            self._log("warning", f"decision took {now - self._observed_at:.2f} s > fixed_decision_latency "
                                 f"{latency:g} s: {now - self._motion_start:.2f} s of motion not flown; raise "
                                 "fixed_decision_latency")
        self._motion.start(self._motion_start)
        # Planned, not noticed, end: the tick that sees the motion over may come late.
        self._observe_after(self.motion_end + s.settle_time)
        self._boundaries = [] if s.keyframe_selection else [t for _, t in self.primitive_ends()[:-1]]
        self.status.phase = Phase.MOVING
        if self._motion.done:  # a bare "stop" has no motion
            self._motion_done()

    def _retry(self, reason: str, now: float) -> None:
        """Hold and decide again on the same frames, at most `max_decision_retries` times."""
        self._invalid_streak += 1
        self._log("warning", f"holding: {reason} (attempt {self._invalid_streak})")
        if self._invalid_streak > self.settings.max_decision_retries:
            self._end(NavState.ABORTED, f"{self._invalid_streak} failed decisions; last: {reason}")
            return
        self.status.set(NavState.HOLDING, reason)
        self._submit(now)

    def _motion_done(self) -> None:
        moving = []
        for primitive in self._plan:
            if primitive.name == "stop":
                break
            moving.append(primitive)
            self._pose = predict(self._pose, primitive)
        self._motion = None
        self._boundaries = []
        self.status.episode_step += len(moving)
        if moving:  # as training's `previous` records it, so the prompt matches training's
            self._executed.append(action_text(moving[0].name, len(moving), self.settings.space))
        if len(moving) < len(self._plan):
            self._end(NavState.STOPPED, POLICY_STOP)
            return
        limit = self.settings.limits.max_episode_steps
        forced = self._repetition.update([p.name for p in moving])
        if not forced and self.status.episode_step >= limit:
            forced = f"reached max_episode_steps {limit}"
        if forced:
            self.status.counters.forced_stops += 1
            self._end(NavState.STOPPED, f"forced stop: {forced}")
            return
        self.status.phase = Phase.WAIT_FRAME

    def _end(self, state: NavState, reason: str) -> None:
        self._decider.abandon()
        self._submitted = False
        self._motion = None
        self._boundaries = []
        self.status.phase = Phase.IDLE
        self.status.set(state, reason)
        level = "info" if state is NavState.STOPPED else "warning"
        self._log(level, f"episode {self.status.episode_id} {state.value}: {reason} after "
                         f"{self.status.episode_step} steps")

