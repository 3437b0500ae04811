"""Primitives -> timed open-loop motion segments, and a clock-driven executor for them.

Pure Python: times are floats (seconds) read by the caller from the node clock, so the same
code runs on wall time, simulated time faster than real time, or replayed bag time.
Velocities are body FLU (x forward, y left, z up); yaw rate is about body up, CCW positive.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Iterable, Sequence

from aeroact_ros.actions import TRANSLATIONS, TURN_SIGNS, Primitive

Vec3 = tuple[float, float, float]

# Unit body-FLU direction and speed kind of each translation; stop has no motion.
_LINEAR_DIRECTIONS: dict[str, tuple[Vec3, str]] = {
    name: (unit, "vertical" if unit[2] else "linear") for name, unit in TRANSLATIONS.items()
}
_ZERO: Vec3 = (0.0, 0.0, 0.0)


def _is_real(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


class ExecutorError(ValueError):
    """A primitive or speed setting that cannot be turned into motion."""


@dataclass(frozen=True)
class Speeds:
    """Cruise speeds used to time primitives: horizontal m/s, vertical m/s, yaw deg/s.

    These are the planned speeds, not safety clamps; they must be finite and positive.
    """

    linear: float = 2.5
    vertical: float = 1.0
    yaw_rate_deg: float = 30.0

    def __post_init__(self) -> None:
        for field in ("linear", "vertical", "yaw_rate_deg"):
            value = getattr(self, field)
            if not _is_real(value) or not math.isfinite(value) or value <= 0:
                raise ExecutorError(f"Speeds.{field} must be a finite positive number, got {value!r}")

    @property
    def yaw_rate(self) -> float:
        """Yaw rate in rad/s."""
        return math.radians(self.yaw_rate_deg)


@dataclass(frozen=True)
class MotionSegment:
    """Constant body-FLU velocity and yaw rate held for `duration` seconds.

    `primitive` carries the total amount flown (e.g. forward 15 m for three merged 5 m steps);
    `count` is how many parsed primitives were merged into it.
    """

    primitive: Primitive
    linear: Vec3
    yaw_rate: float
    duration: float
    count: int = 1


def _segment(primitive: Primitive, speeds: Speeds, count: int) -> MotionSegment | None:
    amount = primitive.amount
    if not _is_real(amount) or not math.isfinite(amount) or amount < 0:
        raise ExecutorError(f"primitive {primitive.name!r} has invalid amount {amount!r} (need finite >= 0)")
    if amount == 0:
        return None
    if primitive.name in _LINEAR_DIRECTIONS:
        direction, kind = _LINEAR_DIRECTIONS[primitive.name]
        speed = speeds.linear if kind == "linear" else speeds.vertical
        linear = (direction[0] * speed, direction[1] * speed, direction[2] * speed)
        return MotionSegment(primitive, linear, 0.0, amount / speed, count)
    if primitive.name in TURN_SIGNS:
        yaw_rate = TURN_SIGNS[primitive.name] * speeds.yaw_rate
        return MotionSegment(primitive, _ZERO, yaw_rate, amount / speeds.yaw_rate_deg, count)
    raise ExecutorError(f"unknown primitive {primitive.name!r}")


def primitives_to_segments(
    primitives: Iterable[Primitive], speeds: Speeds = Speeds(), merge: bool = True
) -> list[MotionSegment]:
    """Time each primitive at `speeds`; merge runs of the same primitive so flight is smooth.

    Forward 5 m at 2.5 m/s lasts 2 s; turn_left 15 deg at 30 deg/s lasts 0.5 s at +yaw rate.
    "stop" ends the plan: primitives after it are not flown (the navigator ends the episode).
    Zero-amount primitives produce no segment. Raises ExecutorError on unknown names or bad amounts.
    """
    merged: list[tuple[str, float, int]] = []  # (name, total amount, count)
    for primitive in primitives:
        if primitive.name == "stop":
            break
        if merge and merged and merged[-1][0] == primitive.name:
            name, total, count = merged[-1]
            merged[-1] = (name, total + primitive.amount, count + 1)
        else:
            merged.append((primitive.name, primitive.amount, 1))
    segments = (_segment(Primitive(name, amount), speeds, count) for name, amount, count in merged)
    return [segment for segment in segments if segment is not None]


class PrimitiveExecutor:
    """Plays segments back to back from `start(t)`; `command(t)` says what to fly now.

    Commands are (linear FLU m/s, yaw_rate rad/s); None once every segment has elapsed or after
    `cancel()`. A clock that steps backwards (sim restart, bag loop) is treated as the start time.
    """

    def __init__(self, segments: Sequence[MotionSegment]) -> None:
        self.segments: tuple[MotionSegment, ...] = tuple(segments)
        self._ends: list[float] = []
        elapsed = 0.0
        for segment in self.segments:
            elapsed += segment.duration
            self._ends.append(elapsed)
        self.total_duration: float = elapsed
        self._t0: float | None = None
        self._cancelled = False
        self._finished = not self.segments

    @property
    def started(self) -> bool:
        return self._t0 is not None

    @property
    def done(self) -> bool:
        """True once cancelled or once `command` has seen the time pass the last segment."""
        return self._cancelled or self._finished

    def start(self, t_now: float) -> None:
        if not math.isfinite(t_now):
            raise ExecutorError(f"start time must be finite, got {t_now!r}")
        self._t0 = float(t_now)

    def cancel(self) -> None:
        self._cancelled = True

    def _elapsed(self, t_now: float) -> float:
        if self._t0 is None:
            raise RuntimeError("PrimitiveExecutor.start(t) must be called before command()/remaining()")
        return max(0.0, float(t_now) - self._t0)

    def remaining(self, t_now: float) -> float:
        """Seconds of planned motion left at `t_now` (0 when done)."""
        if self.done:
            return 0.0
        return max(0.0, self.total_duration - self._elapsed(t_now))

    def segment_index(self, t_now: float) -> int | None:
        """Index of the segment active at `t_now`, None when none is."""
        if self.done:
            return None
        elapsed = self._elapsed(t_now)
        for index, end in enumerate(self._ends):
            if elapsed < end:
                return index
        return None

    def command(self, t_now: float, period: float | None = None) -> tuple[Vec3, float] | None:
        """Velocity command at `t_now`, or None when the plan is over.

        With `period` (the caller's control period), returns the mean command over
        [t_now, t_now + period]: a receiver that holds each command for one period then flies
        exactly the planned distances and angles instead of rounding segments to whole ticks.
        """
        if self.done:
            return None
        elapsed = self._elapsed(t_now)
        if elapsed >= self.total_duration:
            self._finished = True
            return None
        if period is None or period <= 0:
            index = self.segment_index(t_now)
            assert index is not None  # elapsed < total_duration, so some segment is active
            segment = self.segments[index]
            return segment.linear, segment.yaw_rate
        return self._mean_command(elapsed, elapsed + period, period)

    def _mean_command(self, t_from: float, t_to: float, period: float) -> tuple[Vec3, float]:
        linear = [0.0, 0.0, 0.0]
        yaw_rate = 0.0
        begin = 0.0
        for segment, end in zip(self.segments, self._ends):
            overlap = min(end, t_to) - max(begin, t_from)
            if overlap > 0:
                weight = overlap / period
                for axis in range(3):
                    linear[axis] += weight * segment.linear[axis]
                yaw_rate += weight * segment.yaw_rate
            begin = end
        return (linear[0], linear[1], linear[2]), yaw_rate
