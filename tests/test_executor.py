"""Timing, signs and merging of primitives -> motion segments, and the clock-driven executor."""
import math

import pytest

from aeroact_ros.actions import ACTION_SPACES, Primitive
from aeroact_ros.executor import ExecutorError, MotionSegment, PrimitiveExecutor, Speeds, primitives_to_segments

SPACE = ACTION_SPACES["aerialvln"]


def test_forward_five_metres_takes_two_seconds():
    [segment] = primitives_to_segments([SPACE.primitive("forward")], Speeds())
    assert segment.linear == (2.5, 0.0, 0.0)
    assert segment.yaw_rate == 0.0
    assert segment.duration == pytest.approx(2.0)


def test_turn_left_is_ccw_positive_and_half_a_second():
    [segment] = primitives_to_segments([SPACE.primitive("turn_left")], Speeds())
    assert segment.duration == pytest.approx(0.5)
    assert segment.yaw_rate == pytest.approx(math.radians(30.0))
    [right] = primitives_to_segments([SPACE.primitive("turn_right")], Speeds())
    assert right.yaw_rate == pytest.approx(-math.radians(30.0))


@pytest.mark.parametrize(
    "name, linear, duration",
    [("left", (0.0, 2.5, 0.0), 2.0), ("right", (0.0, -2.5, 0.0), 2.0),
     ("ascend", (0.0, 0.0, 1.0), 2.0), ("descend", (0.0, 0.0, -1.0), 2.0)],
)
def test_translation_directions_are_body_flu(name, linear, duration):
    [segment] = primitives_to_segments([SPACE.primitive(name)], Speeds())
    assert segment.linear == linear
    assert segment.duration == pytest.approx(duration)


def test_consecutive_identical_primitives_merge_into_one_segment():
    plan = [SPACE.primitive(n) for n in ("forward", "forward", "forward", "turn_left", "forward")]
    segments = primitives_to_segments(plan, Speeds())
    assert [(s.primitive.name, s.primitive.amount, s.count) for s in segments] == [
        ("forward", 15.0, 3), ("turn_left", 15.0, 1), ("forward", 5.0, 1)]
    assert segments[0].duration == pytest.approx(6.0)
    unmerged = primitives_to_segments(plan, Speeds(), merge=False)
    assert len(unmerged) == 5


def test_stop_ends_the_plan_and_zero_amounts_are_skipped():
    plan = [SPACE.primitive("forward"), Primitive("left", 0.0), SPACE.primitive("stop"), SPACE.primitive("ascend")]
    assert [s.primitive.name for s in primitives_to_segments(plan)] == ["forward"]
    assert primitives_to_segments([SPACE.primitive("stop")]) == []


@pytest.mark.parametrize("primitive", [Primitive("forward", -5.0), Primitive("forward", float("nan")),
                                       Primitive("backflip", 1.0), Primitive("turn_left", float("inf"))])
def test_bad_primitives_raise(primitive):
    with pytest.raises(ExecutorError):
        primitives_to_segments([primitive])


@pytest.mark.parametrize("kwargs", [{"linear": 0.0}, {"vertical": -1.0}, {"yaw_rate_deg": float("nan")},
                                    {"linear": True}, {"linear": "fast"}])
def test_speeds_reject_non_positive_or_non_numbers(kwargs):
    with pytest.raises(ExecutorError):
        Speeds(**kwargs)


def test_speeds_scale_durations():
    [segment] = primitives_to_segments([SPACE.primitive("turn_left")], Speeds(yaw_rate_deg=15.0))
    assert segment.duration == pytest.approx(1.0)


def test_executor_plays_segments_in_order_on_the_given_clock():
    plan = [SPACE.primitive("forward"), SPACE.primitive("turn_left")]  # 2.0 s then 0.5 s
    executor = PrimitiveExecutor(primitives_to_segments(plan))
    executor.start(100.0)
    assert executor.command(100.0) == ((2.5, 0.0, 0.0), 0.0)
    assert executor.command(101.99)[0] == (2.5, 0.0, 0.0)
    linear, yaw_rate = executor.command(102.1)
    assert linear == (0.0, 0.0, 0.0) and yaw_rate == pytest.approx(math.radians(30.0))
    assert executor.remaining(102.1) == pytest.approx(0.4)
    assert not executor.done
    assert executor.command(102.5) is None
    assert executor.done and executor.remaining(103.0) == 0.0


def test_clock_stepping_backwards_is_treated_as_start():
    executor = PrimitiveExecutor(primitives_to_segments([SPACE.primitive("forward")]))
    executor.start(50.0)
    assert executor.command(10.0) == ((2.5, 0.0, 0.0), 0.0)
    assert executor.remaining(10.0) == pytest.approx(2.0)


def test_cancel_stops_immediately():
    executor = PrimitiveExecutor(primitives_to_segments([SPACE.primitive("forward")]))
    executor.start(0.0)
    executor.cancel()
    assert executor.done and executor.command(0.5) is None and executor.segment_index(0.5) is None


def test_empty_plan_is_done_and_command_before_start_is_an_error():
    assert PrimitiveExecutor([]).done
    executor = PrimitiveExecutor(primitives_to_segments([SPACE.primitive("forward")]))
    with pytest.raises(RuntimeError):
        executor.command(0.0)


@pytest.mark.parametrize("period, start", [(0.1, 0.0), (0.1, 0.037), (0.3, 0.0), (0.07, 1.234)])
def test_period_averaged_commands_integrate_to_the_exact_plan(period, start):
    """A receiver holding each command for one period flies exactly the planned amounts."""
    plan = [SPACE.primitive(n) for n in ("forward", "turn_left", "turn_left", "ascend", "right")]
    executor = PrimitiveExecutor(primitives_to_segments(plan))
    executor.start(start)
    travelled, turned, t = [0.0, 0.0, 0.0], 0.0, start
    while (command := executor.command(t, period)) is not None:
        linear, yaw_rate = command
        travelled = [a + v * period for a, v in zip(travelled, linear)]
        turned += yaw_rate * period
        t += period
    assert travelled == pytest.approx([5.0, -5.0, 2.0])
    assert math.degrees(turned) == pytest.approx(30.0)


def test_motion_segment_is_a_frozen_record():
    segment = MotionSegment(Primitive("forward", 5.0), (2.5, 0.0, 0.0), 0.0, 2.0)
    assert segment.count == 1
    with pytest.raises(AttributeError):
        segment.duration = 1.0
