"""Kinematic UAV: ENU position + yaw, discrete primitives (AirVLN style) and velocity integration.

Collision is checked along the motion, not only at its end, so a 5 m step cannot tunnel
through a thin tower (`Scene.segment_collides` samples finer than the radius); on a hit the
move is replayed in sub-steps of one radius and the UAV stops at the last free one.
As in AirVLN, a collision ends the flight: once `collided` is set, commands do not move it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol, Sequence

import numpy as np

from aeroact_ros.actions import TRANSLATIONS, TURN_SIGNS, Primitive
from msg_adapters.frames import flu_to_enu, wrap_angle


class CollisionWorld(Protocol):
    """What the UAV needs from `sim_bridge.world.Scene`."""

    def collides(self, p: tuple[float, float, float], radius: float) -> bool: ...

    def segment_collides(self, a: Sequence[float], b: Sequence[float], radius: float) -> bool: ...


class NoObstacles:
    """A world with nothing to hit: dead reckoning, or a simulator that reports collisions itself."""

    def collides(self, p: Any, radius: float) -> bool:
        return False

    def segment_collides(self, a: Any, b: Any, radius: float) -> bool:
        return False


class UAVError(ValueError):
    """A command the UAV cannot execute (unknown primitive, non-finite value)."""


@dataclass
class UAVState:
    """ENU position in metres and yaw in radians (0 = east, counter-clockwise positive)."""

    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0

    def __post_init__(self) -> None:
        self.position = np.asarray(self.position, dtype=float).reshape(3)
        self.yaw = wrap_angle(float(self.yaw))

    def copy(self) -> "UAVState":
        return UAVState(self.position.copy(), self.yaw)





class UAV:
    """A point-mass UAV with a spherical collision body of `radius` metres."""

    def __init__(self, scene: CollisionWorld, state: UAVState, radius: float = 1.0) -> None:
        if radius <= 0:
            raise UAVError(f"radius must be positive, got {radius}")
        self.scene = scene
        self.state = state.copy()
        self.radius = float(radius)
        self.collided = False

    def apply(self, primitive: Primitive) -> bool:
        """Execute one discrete primitive; returns True when the UAV collided (now or before)."""
        name, amount = primitive.name, float(primitive.amount)
        if not math.isfinite(amount) or amount < 0:
            raise UAVError(f"primitive amount must be finite and >= 0, got {primitive}")
        if self.collided or name == "stop":
            return self.collided
        if name in TURN_SIGNS:
            self.state.yaw = wrap_angle(self.state.yaw + TURN_SIGNS[name] * math.radians(amount))
            return False
        if name not in TRANSLATIONS:
            raise UAVError(f"unknown primitive {name!r}")
        unit = np.array(TRANSLATIONS[name]) * amount
        return self._move(np.array(flu_to_enu(unit, self.state.yaw)))

    def integrate(self, v_body_flu: Sequence[float], yaw_rate: float, dt: float) -> bool:
        """Fly body velocity `v_body_flu` (m/s) and `yaw_rate` (rad/s, CCW+) for `dt` seconds.

        The yaw changes linearly over dt, so the displacement is integrated in sub-steps
        along the turning heading. Returns True when the UAV collided.
        """
        values = [*map(float, v_body_flu), float(yaw_rate), float(dt)]
        if len(values) != 5 or not all(math.isfinite(v) for v in values) or dt < 0:
            raise UAVError(f"bad velocity command v={v_body_flu} yaw_rate={yaw_rate} dt={dt}")
        if self.collided or dt == 0:
            return self.collided
        speed = math.sqrt(sum(v * v for v in values[:3]))
        n = max(1, math.ceil(speed * dt / self._substep()), math.ceil(abs(yaw_rate) * dt / 0.1))
        h = dt / n
        for _ in range(n):
            mid_yaw = self.state.yaw + 0.5 * yaw_rate * h
            if self._move(np.array(flu_to_enu(values[:3], mid_yaw)) * h):
                return True
            self.state.yaw = wrap_angle(self.state.yaw + yaw_rate * h)
        return False

    def _substep(self) -> float:
        return self.radius

    def _move(self, delta: np.ndarray) -> bool:
        """Move by `delta` (ENU); on a collision along the way, stop at the last free sub-step."""
        start = self.state.position
        if not self.scene.segment_collides(start, start + delta, self.radius):
            self.state.position = start + delta
            return False
        self.collided = True
        n = max(1, math.ceil(float(np.linalg.norm(delta)) / self._substep()))
        for i in range(1, n + 1):
            p = start + delta * (i / n)
            if self.scene.collides((float(p[0]), float(p[1]), float(p[2])), self.radius):
                break
            self.state.position = p
        return True
