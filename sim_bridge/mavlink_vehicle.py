"""The simulated UAV as a MAVLink vehicle, so the navigator's MAVLink output flies the sim.

It behaves like a small PX4 quadrotor on the link: a 1 Hz HEARTBEAT (MAV_TYPE_QUADROTOR,
MAV_AUTOPILOT_PX4, PX4 custom modes), LOCAL_POSITION_NED and ATTITUDE at `telemetry_hz`,
COMMAND_ACKs for MAV_CMD_COMPONENT_ARM_DISARM and MAV_CMD_DO_SET_MODE, and it follows
SET_POSITION_TARGET_LOCAL_NED velocity setpoints (MAV_FRAME_BODY_NED or MAV_FRAME_LOCAL_NED),
holding position when they stop for `setpoint_timeout` seconds. With `require_offboard` it
only follows setpoints while armed and in OFFBOARD, as PX4 does.

Setpoint and telemetry timing use the monotonic wall clock, like a real autopilot's failsafes;
the pose it reports is the sim's. Local NED is relative to the episode start (PX4's origin).
"""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from pymavlink import mavutil

from msg_adapters.mavlink import (
    TYPE_MASK_VELOCITY,
    TYPE_MASK_VELOCITY_YAW_RATE,
    enu_to_ned,
    frd_to_flu,
    yaw_enu_to_ned,
    yaw_rate_frd_to_flu,
)
from msg_adapters.frames import flu_to_enu
from sim_bridge.uav import UAVState

mavlink = mavutil.mavlink
Vec3 = tuple[float, float, float]
_ZERO: tuple[Vec3, float] = ((0.0, 0.0, 0.0), 0.0)
PX4_MAIN_MODE_POSCTL = 3
PX4_MAIN_MODE_OFFBOARD = 6
_VELOCITY_MASKS = {TYPE_MASK_VELOCITY, TYPE_MASK_VELOCITY_YAW_RATE}


class MavlinkVehicle:
    """A PX4-like MAVLink endpoint for the kinematic UAV (system 1, component 1)."""

    def __init__(self, url: str, logger: Any = None, setpoint_timeout: float = 0.5, telemetry_hz: float = 10.0,
                 require_offboard: bool = False) -> None:
        self.connection = mavutil.mavlink_connection(url, source_system=1, source_component=1)
        self.logger = logger
        self.setpoint_timeout = setpoint_timeout
        self.telemetry_period = 1.0 / telemetry_hz
        self.require_offboard = require_offboard
        self.armed = False
        self.main_mode = PX4_MAIN_MODE_POSCTL
        self.setpoints = 0  # accepted velocity setpoints
        self.rejected = 0  # setpoints with a frame or mask we do not follow
        self._setpoint: tuple[Vec3, float] = _ZERO
        self._setpoint_at: float | None = None
        self._origin = np.zeros(3)
        self._t0 = time.monotonic()
        self._next_heartbeat = 0.0
        self._next_telemetry = 0.0

    @property
    def offboard(self) -> bool:
        return self.main_mode == PX4_MAIN_MODE_OFFBOARD

    def reset(self, state: UAVState) -> None:
        """A new episode: the local NED origin moves to the start pose; the vehicle disarms."""
        self._origin = state.position.copy()
        self._setpoint_at = None
        self.armed = False
        self.main_mode = PX4_MAIN_MODE_POSCTL

    # ---------------------------------------------------------------- driven by the sim tick

    def command(self) -> tuple[Vec3, float]:
        """Body FLU velocity + yaw rate to integrate now (zero = hold)."""
        fresh = self._setpoint_at is not None and time.monotonic() - self._setpoint_at <= self.setpoint_timeout
        allowed = not self.require_offboard or (self.armed and self.offboard)
        return self._setpoint if fresh and allowed else _ZERO

    def update(self, state: UAVState) -> None:
        """Handle what arrived and send due telemetry; never blocks."""
        for _ in range(200):  # bounded: a flood cannot stall the sim
            msg = self.connection.recv_msg()
            if msg is None:
                break
            self._handle(msg, state)
        now = time.monotonic()
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + 1.0
            self._send_heartbeat()
        if now >= self._next_telemetry:
            self._next_telemetry = now + self.telemetry_period
            self._send_telemetry(state)

    # ---------------------------------------------------------------- MAVLink in

    def _handle(self, msg: Any, state: UAVState) -> None:
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._on_setpoint(msg, state)
        elif kind == "COMMAND_LONG":
            self._on_command(msg)

    def _on_setpoint(self, msg: Any, state: UAVState) -> None:
        velocity = (msg.vx, msg.vy, msg.vz)
        if msg.type_mask not in _VELOCITY_MASKS or not all(math.isfinite(v) for v in (*velocity, msg.yaw_rate)):
            self.rejected += 1
            return
        if msg.coordinate_frame == mavlink.MAV_FRAME_BODY_NED:
            linear = frd_to_flu(velocity)
        elif msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED:
            north, east, down = velocity  # world NED -> body FLU through the vehicle's yaw
            yaw_ned = yaw_enu_to_ned(state.yaw)
            c, s = math.cos(yaw_ned), math.sin(yaw_ned)
            linear = frd_to_flu((c * north + s * east, -s * north + c * east, down))
        else:
            self.rejected += 1
            return
        yaw_rate = yaw_rate_frd_to_flu(msg.yaw_rate) if msg.type_mask == TYPE_MASK_VELOCITY_YAW_RATE else 0.0
        self._setpoint = (linear, yaw_rate)
        self._setpoint_at = time.monotonic()
        self.setpoints += 1

    def _on_command(self, msg: Any) -> None:
        result = mavlink.MAV_RESULT_ACCEPTED
        if msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = msg.param1 >= 0.5
        elif msg.command == mavlink.MAV_CMD_DO_SET_MODE and int(msg.param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.main_mode = int(msg.param2)
        else:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        if self.logger is not None:
            self.logger.info(f"MAVLink command {msg.command}: armed={self.armed} main_mode={self.main_mode}")
        self.connection.mav.command_ack_send(msg.command, result)

    # ---------------------------------------------------------------- MAVLink out

    def _boot_ms(self) -> int:
        return int((time.monotonic() - self._t0) * 1000.0) & 0xFFFFFFFF

    def _send_heartbeat(self) -> None:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self.connection.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base,
                                           self.main_mode << 16,
                                           mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY)

    def _send_telemetry(self, state: UAVState) -> None:
        x, y, z = enu_to_ned(tuple(state.position - self._origin))
        linear, _ = self.command()
        vx, vy, vz = enu_to_ned(flu_to_enu(linear, state.yaw))
        self.connection.mav.local_position_ned_send(self._boot_ms(), x, y, z, vx, vy, vz)
        self.connection.mav.attitude_send(self._boot_ms(), 0.0, 0.0, yaw_enu_to_ned(state.yaw), 0.0, 0.0, 0.0)

    def close(self) -> None:
        self.connection.close()
