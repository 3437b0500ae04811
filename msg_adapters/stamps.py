"""builtin_interfaces/Time <-> seconds, for every node and tool of the package.

builtin_interfaces is imported lazily, as in the other adapters, so the conversions import (and
their validation is tested) without the ROS wheels.
"""
from __future__ import annotations

import math
from typing import Any

NS = 1_000_000_000


def stamp_seconds(stamp: Any) -> float:
    """builtin_interfaces/Time (or rosgraph Clock's) -> float seconds."""
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def time_from_ns(ns: int) -> Any:
    """Integer nanoseconds (>= 0) -> builtin_interfaces/Time, exactly (bag timestamps)."""
    from builtin_interfaces.msg import Time

    if ns < 0:
        raise ValueError(f"a stamp must be non-negative, got {ns} ns")
    return Time(sec=ns // NS, nanosec=ns % NS)


def time_msg(stamp: Any) -> Any:
    """Float seconds (finite, >= 0) -> builtin_interfaces/Time; a Time passes through."""
    from builtin_interfaces.msg import Time

    if isinstance(stamp, Time):
        return stamp
    seconds = float(stamp)
    if not math.isfinite(seconds) or seconds < 0:
        raise ValueError(f"stamp must be a finite non-negative time in seconds, got {stamp!r}")
    return time_from_ns(int(round(seconds * NS)))
