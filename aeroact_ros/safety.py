"""Safety limits as pure code: geofence, velocity clamps, watchdog, the repetition stop rule.

The navigator consults these before and while flying; nothing here knows about ROS. Poses are
ENU metres + yaw (rad, CCW from east); commands are body FLU (m/s) + yaw rate (rad/s).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from aeroact_ros.actions import TRANSLATIONS, TURN_SIGNS, Primitive
from msg_adapters.frames import flu_to_enu, wrap_angle
from aeroact_ros.executor import MotionSegment, Speeds

Vec3 = tuple[float, float, float]



class SafetyError(ValueError):
    """Limits that make no sense (non-finite, floor above ceiling, non-positive speeds)."""


@dataclass(frozen=True)
class Pose:
    """ENU position (m) and yaw (rad)."""

    x: float
    y: float
    z: float
    yaw: float


@dataclass(frozen=True)
class Limits:
    """Hard limits; a plan or command outside them is refused or clamped.

    Altitudes are ENU z (m); `max_distance` is horizontal, from the episode's start pose.
    """

    min_altitude: float = 0.0
    max_altitude: float = 120.0
    max_distance: float = 500.0
    max_linear_speed: float = 5.0
    max_vertical_speed: float = 2.0
    max_yaw_rate_deg: float = 60.0
    max_primitives: int = 12
    max_episode_steps: int = 500

    def __post_init__(self) -> None:
        values = {f: getattr(self, f) for f in self.__dataclass_fields__}
        if not all(math.isfinite(v) for v in values.values()):
            raise SafetyError(f"limits must be finite: {values}")
        if self.min_altitude >= self.max_altitude:
            raise SafetyError(f"min_altitude {self.min_altitude} must be below max_altitude {self.max_altitude}")
        for name in ("max_distance", "max_linear_speed", "max_vertical_speed", "max_yaw_rate_deg",
                     "max_primitives", "max_episode_steps"):
            if values[name] <= 0:
                raise SafetyError(f"{name} must be positive, got {values[name]}")


def predict(pose: Pose, primitive: Primitive) -> Pose:
    """Dead-reckoned pose after flying `primitive` exactly (open loop, no drift)."""
    if primitive.name in TRANSLATIONS:
        step = tuple(primitive.amount * c for c in TRANSLATIONS[primitive.name])
        dx, dy, dz = flu_to_enu(step, pose.yaw)
        return Pose(pose.x + dx, pose.y + dy, pose.z + dz, pose.yaw)
    if primitive.name in TURN_SIGNS:
        yaw = pose.yaw + TURN_SIGNS[primitive.name] * math.radians(primitive.amount)
        return Pose(pose.x, pose.y, pose.z, wrap_angle(yaw))
    return pose  # stop (and zero-motion primitives) leave the pose unchanged


def fence_violation(origin: Pose, pose: Pose, limits: Limits, tolerance: float = 0.0) -> str:
    """Why `pose` is outside the fence around `origin` (widened by `tolerance` m), or "" when inside."""
    if pose.z < limits.min_altitude - tolerance:
        return f"altitude {pose.z:.1f} m below floor {limits.min_altitude:.1f} m"
    if pose.z > limits.max_altitude + tolerance:
        return f"altitude {pose.z:.1f} m above ceiling {limits.max_altitude:.1f} m"
    distance = math.hypot(pose.x - origin.x, pose.y - origin.y)
    if distance > limits.max_distance + tolerance:
        return f"distance {distance:.1f} m from start exceeds {limits.max_distance:.1f} m"
    return ""


def check_plan(origin: Pose, pose: Pose, primitives: Sequence[Primitive], limits: Limits,
               episode_step: int) -> str:
    """Why the plan must be refused ("" when it may be flown).

    Every intermediate pose is checked, so a plan cannot leave the fence and come back.
    """
    if len(primitives) > limits.max_primitives:
        return f"{len(primitives)} primitives exceed max_primitives {limits.max_primitives}"
    moving = [p for p in primitives if p.name != "stop"]
    if episode_step + len(moving) > limits.max_episode_steps:
        return f"plan would exceed max_episode_steps {limits.max_episode_steps}"
    for primitive in moving:
        pose = predict(pose, primitive)
        reason = fence_violation(origin, pose, limits)
        if reason:
            return f"{primitive.name} {primitive.amount:g} refused: {reason}"
    return ""


def clamp_speeds(speeds: Speeds, limits: Limits) -> Speeds:
    """Cruise speeds capped at the clamps, so primitives are *timed* at what will really be flown
    (clamping only the command would silently shorten every open-loop primitive)."""
    return Speeds(min(speeds.linear, limits.max_linear_speed), min(speeds.vertical, limits.max_vertical_speed),
                  min(speeds.yaw_rate_deg, limits.max_yaw_rate_deg))


def flown_so_far(segments: Sequence[MotionSegment], elapsed: float) -> tuple[list[Primitive], list[str]]:
    """What an interrupted plan flew in `elapsed` s: the primitives with the amounts actually
    covered (the last one partial, for dead reckoning) and the names of the *whole* primitives
    completed (AirVLN steps)."""
    flown: list[Primitive] = []
    steps: list[str] = []
    for segment in segments:
        if elapsed <= 0:
            break
        fraction = min(1.0, elapsed / segment.duration)
        name = segment.primitive.name
        flown.append(Primitive(name, segment.primitive.amount * fraction))
        steps += [name] * (segment.count if fraction >= 1.0 else math.floor(fraction * segment.count))
        elapsed -= segment.duration
    return flown, steps


def clamp_command(linear: Vec3, yaw_rate: float, limits: Limits) -> tuple[Vec3, float]:
    """Scale the horizontal and vertical velocity and the yaw rate into their limits.

    Non-finite inputs become a hold (zero): a NaN must never reach a flight controller.
    """
    if not all(math.isfinite(v) for v in (*linear, yaw_rate)):
        return (0.0, 0.0, 0.0), 0.0
    vx, vy, vz = linear
    horizontal = math.hypot(vx, vy)
    if horizontal > limits.max_linear_speed:
        scale = limits.max_linear_speed / horizontal
        vx, vy = vx * scale, vy * scale
    vz = max(-limits.max_vertical_speed, min(limits.max_vertical_speed, vz))
    max_rate = math.radians(limits.max_yaw_rate_deg)
    return (vx, vy, vz), max(-max_rate, min(max_rate, yaw_rate))


#: Stamps below this are not wall time (2001-09-09): a sim or boot clock.
_WALL_EPOCH = 1e9
NO_CLOCK = ("the node clock is 0: use_sim_time is set but nothing publishes /clock "
            "(start the simulator or replay the bag with its clock)")


def clock_mismatch(now: float, stamp: float, max_skew: float) -> str:
    """Why a frame stamped `stamp` cannot be used at node time `now`, with the fix; "" if it can.

    A frame further than `max_skew` seconds from the node clock (either way) can never satisfy
    "the first frame stamped after the motion ended", so the navigator would wait forever.
    """
    skew = now - stamp
    if max_skew <= 0 or abs(skew) <= max_skew:
        return ""
    if now == 0.0:
        return NO_CLOCK
    if skew > 0:
        hint = ("they look like sim time: start the navigator with use_sim_time:=true"
                if stamp < _WALL_EPOCH <= now else "fix the camera driver's clock (chrony / PTP) or its stamps")
        return f"camera stamps are {skew:.0f} s behind the node clock: {hint}"
    hint = ("the node runs on sim time but the camera stamps wall time: start without use_sim_time, "
            "or stamp frames on /clock" if now < _WALL_EPOCH <= stamp
            else "fix the camera driver's clock (chrony / PTP) or its stamps")
    return f"camera stamps are {-skew:.0f} s ahead of the node clock: {hint}"


class Watchdog:
    """Expires when `feed` has not been called for `timeout` seconds of the caller's clock."""

    def __init__(self, timeout: float) -> None:
        if not math.isfinite(timeout) or timeout <= 0:
            raise SafetyError(f"watchdog timeout must be positive, got {timeout}")
        self.timeout = timeout
        self.last: float | None = None

    def feed(self, t_now: float) -> None:
        self.last = t_now

    def arm(self, t_now: float) -> None:
        """Start the countdown without having seen anything yet (e.g. at episode start)."""
        if self.last is None:
            self.last = t_now

    def expired(self, t_now: float) -> bool:
        """True once armed/fed and silent for longer than the timeout; a clock jump back resets it."""
        if self.last is None:
            return False
        if t_now < self.last:
            self.last = t_now
        return t_now - self.last > self.timeout


class RepetitionRule:
    """AirVLN's evaluation rule: force stop after N identical primitives or M turns in a row.

    0 disables a bound. Counts flown primitives (not decisions), as the benchmark does.
    """

    def __init__(self, max_identical: int = 40, max_turns: int = 30) -> None:
        self.max_identical = max_identical
        self.max_turns = max_turns
        self.reset()

    def reset(self) -> None:
        self._last = ""
        self._identical = 0
        self._turns = 0

    def update(self, names: Sequence[str]) -> str:
        """Feed the primitives just flown; returns the reason to force a stop, or ""."""
        for name in names:
            self._identical = self._identical + 1 if name == self._last else 1
            self._last = name
            self._turns = self._turns + 1 if name in TURN_SIGNS else 0
        if self.max_identical and self._identical >= self.max_identical:
            return f"{self._identical} identical {self._last} primitives in a row"
        if self.max_turns and self._turns >= self.max_turns:
            return f"{self._turns} turns in a row"
        return ""
