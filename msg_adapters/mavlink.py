"""Body velocity commands -> MAVLink (PX4 / ArduPilot offboard control) with pymavlink.

The only place that speaks NED/FRD: callers pass body FLU velocities (m/s) and a CCW-positive
yaw rate (rad/s), exactly what `aeroact_ros.executor` produces.

- `velocity_setpoint` / `heartbeat` / `set_mode_command` / `arm_command`: single messages.
- `MavlinkLink`: a connection (udpout/udpin/udp/tcp/tcpin or a serial device) plus tracking of
  the vehicle's heartbeat, mode and arming state.
- `SetpointStreamer`: a thread that streams the latest velocity at a fixed rate (PX4 leaves
  OFFBOARD below 2 Hz), a 1 Hz onboard-controller heartbeat, and optional mode/arm requests.
  Callers only store a command; nothing they do can stall the stream.

Link and stream timing use the monotonic wall clock on purpose: the autopilot's own failsafe
timeouts are wall time, whatever the ROS clock (sim or bag time) is doing.
"""
from __future__ import annotations

import logging
import math
import numbers
import threading
import time
from dataclasses import dataclass
from typing import Any

from pymavlink import mavutil

from msg_adapters.frames import (  # re-exported: the MAVLink side's frame helpers
    enu_to_ned,
    flu_to_frd,
    frd_to_flu,
    ned_to_enu,
    yaw_enu_to_ned,
    yaw_ned_to_enu,
    yaw_rate_flu_to_frd,
    yaw_rate_frd_to_flu,
)

__all__ = [
    "TYPE_MASK_VELOCITY", "TYPE_MASK_VELOCITY_YAW_RATE", "MODE_REQUESTS", "MavlinkError", "MavlinkLink",
    "SetpointStreamer", "VehicleState", "arm_command", "heartbeat", "mode_matches", "set_mode_command",
    "velocity_setpoint", "enu_to_ned", "ned_to_enu",
    "flu_to_frd", "frd_to_flu", "yaw_enu_to_ned", "yaw_ned_to_enu", "yaw_rate_flu_to_frd", "yaw_rate_frd_to_flu",
]

_log = logging.getLogger(__name__)
mavlink = mavutil.mavlink
Vec3 = tuple[float, float, float]

_IGNORE_POSITION = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
                    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)
_IGNORE_ACCEL = (mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
                 | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
#: Use vx, vy, vz only (0x0DC7): position, acceleration, yaw and yaw rate ignored.
TYPE_MASK_VELOCITY = (_IGNORE_POSITION | _IGNORE_ACCEL | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
                      | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
#: Use vx, vy, vz and yaw_rate (0x05C7): as above but the yaw rate bit cleared.
TYPE_MASK_VELOCITY_YAW_RATE = _IGNORE_POSITION | _IGNORE_ACCEL | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE

# Autopilot custom modes for offboard velocity control.
_PX4_CUSTOM_MAIN_MODE_OFFBOARD = 6  # PX4 packs main mode into bits 16..23 of custom_mode
_ARDUCOPTER_MODE_GUIDED = 4
MODE_REQUESTS = ("px4_offboard", "ardupilot_guided")

# Heartbeats from these types are ground stations or companions like us, never the vehicle.
_NON_VEHICLE_TYPES = {mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER}
_URL_PREFIXES = ("udpin:", "udpout:", "udp:", "udpbcast:", "tcp:", "tcpin:", "/dev/", "com")


class MavlinkError(ValueError):
    """A MAVLink URL, command or setting that cannot be used."""


def _finite(values: tuple[float, ...], what: str) -> None:
    if not all(isinstance(v, numbers.Real) and math.isfinite(v) for v in values):
        raise MavlinkError(f"{what} must be finite numbers, got {values!r}")


def velocity_setpoint(
    mav: Any,
    linear_flu: Vec3,
    yaw_rate: float,
    time_boot_ms: int = 0,
    target_system: int = 1,
    target_component: int = 1,
    use_yaw_rate: bool = True,
) -> Any:
    """SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_BODY_NED (velocities are body FRD there).

    With `use_yaw_rate` False the velocity-only mask is used and `yaw_rate` is not sent.
    `mav` is a pymavlink MAVLink instance (`connection.mav`); returns the message to `mav.send`.
    """
    _finite((*linear_flu, yaw_rate), "velocity setpoint")
    vx, vy, vz = flu_to_frd(linear_flu)
    return mav.set_position_target_local_ned_encode(
        int(time_boot_ms) & 0xFFFFFFFF, target_system, target_component, mavlink.MAV_FRAME_BODY_NED,
        TYPE_MASK_VELOCITY_YAW_RATE if use_yaw_rate else TYPE_MASK_VELOCITY,
        0.0, 0.0, 0.0, vx, vy, vz, 0.0, 0.0, 0.0, 0.0,
        yaw_rate_flu_to_frd(yaw_rate) if use_yaw_rate else 0.0,
    )


def heartbeat(mav: Any) -> Any:
    """Our 1 Hz HEARTBEAT: an onboard controller, not an autopilot."""
    return mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                mavlink.MAV_STATE_ACTIVE)


def set_mode_command(mav: Any, request: str, target_system: int = 1, target_component: int = 1) -> Any:
    """COMMAND_LONG MAV_CMD_DO_SET_MODE for PX4 OFFBOARD or ArduPilot (Copter) GUIDED."""
    if request == "px4_offboard":
        custom_main, custom_sub = _PX4_CUSTOM_MAIN_MODE_OFFBOARD, 0
    elif request == "ardupilot_guided":
        custom_main, custom_sub = _ARDUCOPTER_MODE_GUIDED, 0
    else:
        raise MavlinkError(f"unknown mode request {request!r}; expected one of {MODE_REQUESTS}")
    return mav.command_long_encode(target_system, target_component, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                   mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_main, custom_sub, 0, 0, 0, 0)


def arm_command(mav: Any, arm: bool = True, target_system: int = 1, target_component: int = 1) -> Any:
    """COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM."""
    return mav.command_long_encode(target_system, target_component, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                   1.0 if arm else 0.0, 0, 0, 0, 0, 0, 0)


def mode_matches(request: str, base_mode: int, custom_mode: int) -> bool:
    """Whether a vehicle heartbeat's modes show `request` in effect."""
    if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return False
    if request == "px4_offboard":
        return (custom_mode >> 16) & 0xFF == _PX4_CUSTOM_MAIN_MODE_OFFBOARD
    return custom_mode == _ARDUCOPTER_MODE_GUIDED


@dataclass
class VehicleState:
    """What the last vehicle heartbeat said, and when (monotonic seconds) it came."""

    system: int
    component: int
    type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    received_at: float

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


class MavlinkLink:
    """A pymavlink connection plus vehicle heartbeat tracking; thread-safe send and poll.

    `url`: "udpout:127.0.0.1:14540" (we send first; PX4 SITL offboard port), "udpin:0.0.0.0:14550"
    (we listen; replies go to whoever spoke), "tcp:host:port", or a serial device ("/dev/ttyACM0").
    `target_system` 0 means "learn it from the first vehicle heartbeat".
    """

    def __init__(
        self,
        url: str,
        source_system: int = 1,
        source_component: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER,
        link_timeout: float = 3.0,
        target_system: int = 0,
        target_component: int = 1,
        baud: int = 57600,
    ) -> None:
        if not isinstance(url, str) or not url.lower().startswith(_URL_PREFIXES):
            raise MavlinkError(f"unsupported MAVLink URL {url!r}; use udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT "
                               "or a serial device path")
        if not (1 <= source_system <= 255 and 0 <= source_component <= 255):
            raise MavlinkError(f"source system/component out of range: {source_system}/{source_component}")
        if not (math.isfinite(link_timeout) and link_timeout > 0):
            raise MavlinkError(f"link_timeout must be positive, got {link_timeout!r}")
        try:
            self.connection = mavutil.mavlink_connection(url, baud=baud, source_system=source_system,
                                                         source_component=source_component)
        except (OSError, ValueError) as exc:
            raise MavlinkError(f"cannot open MAVLink connection {url!r}: {exc}") from exc
        self.url = url
        self.source = (source_system, source_component)
        self.link_timeout = float(link_timeout)
        self._fixed_target = target_system != 0
        self.target_system = target_system or 1
        self.target_component = target_component
        self.vehicle: VehicleState | None = None
        self.acks: dict[int, int] = {}  # command id -> last MAV_RESULT from COMMAND_ACK
        self._lock = threading.Lock()
        self._t0 = time.monotonic()

    @property
    def mav(self) -> Any:
        return self.connection.mav

    def time_boot_ms(self) -> int:
        return int((time.monotonic() - self._t0) * 1000.0)

    def send(self, msg: Any) -> None:
        with self._lock:
            self.connection.mav.send(msg)

    def poll(self, max_messages: int = 200) -> list[Any]:
        """Read what has arrived without blocking (at most `max_messages`, so a flood can't stall us)."""
        received = []
        with self._lock:
            for _ in range(max_messages):
                msg = self.connection.recv_msg()
                if msg is None:
                    break
                received.append(msg)
        for msg in received:
            self._track(msg)
        return received

    def _track(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            source = (msg.get_srcSystem(), msg.get_srcComponent())
            is_vehicle = (msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID and msg.type not in _NON_VEHICLE_TYPES
                          and source != self.source)
            if is_vehicle and (not self._fixed_target or source[0] == self.target_system):
                if not self._fixed_target:
                    self.target_system, self.target_component = source
                self.vehicle = VehicleState(source[0], source[1], msg.type, msg.autopilot, msg.base_mode,
                                            msg.custom_mode, time.monotonic())
        elif kind == "COMMAND_ACK":
            self.acks[msg.command] = msg.result

    @property
    def seconds_since_vehicle_heartbeat(self) -> float | None:
        """None until a vehicle heartbeat has been seen."""
        vehicle = self.vehicle
        return None if vehicle is None else time.monotonic() - vehicle.received_at

    @property
    def link_lost(self) -> bool:
        """True until the vehicle has been heard, and whenever its heartbeat is older than link_timeout."""
        age = self.seconds_since_vehicle_heartbeat
        return age is None or age > self.link_timeout

    def close(self) -> None:
        with self._lock:
            self.connection.close()


class _Request:
    """A mode or arm request retried at 1 Hz until the vehicle's heartbeat confirms it.

    Bounded attempts and never re-sent after success: if a pilot later disarms or switches mode,
    the streamer must not fight them.
    """

    def __init__(self, name: str, max_attempts: int) -> None:
        self.name = name
        self.max_attempts = max_attempts
        self.attempts = 0
        self.state = "pending"  # pending | confirmed | failed
        self.next_at = 0.0


class SetpointStreamer:
    """Streams the latest body velocity to the vehicle from its own thread.

    `set_velocity` only stores the command. Each tick (`rate_hz`, default 20) reads incoming
    messages without blocking, then sends a setpoint: the latest command, or zero velocity (hold)
    when none was set within `command_timeout` seconds or the vehicle link is lost. A HEARTBEAT
    goes out at `heartbeat_hz`. With `request_mode` ("px4_offboard" | "ardupilot_guided") and/or
    `arm`, those commands are sent once setpoints have streamed for `request_delay` seconds
    (PX4 refuses OFFBOARD without a prior setpoint stream) and retried at 1 Hz until confirmed.
    """

    def __init__(
        self,
        link: MavlinkLink,
        rate_hz: float = 20.0,
        heartbeat_hz: float = 1.0,
        command_timeout: float | None = 1.0,
        use_yaw_rate: bool = True,
        request_mode: str | None = None,
        arm: bool = False,
        request_delay: float = 1.0,
        max_request_attempts: int = 5,
    ) -> None:
        if not (math.isfinite(rate_hz) and 2.0 <= rate_hz <= 200.0):
            raise MavlinkError(f"rate_hz must be in [2, 200] (PX4 needs >= 2 Hz), got {rate_hz!r}")
        if not (math.isfinite(heartbeat_hz) and 0.2 <= heartbeat_hz <= rate_hz):
            raise MavlinkError(f"heartbeat_hz must be in [0.2, rate_hz], got {heartbeat_hz!r}")
        if request_mode is not None and request_mode not in MODE_REQUESTS:
            raise MavlinkError(f"unknown request_mode {request_mode!r}; expected one of {MODE_REQUESTS}")
        self.link = link
        self.period = 1.0 / rate_hz
        self.heartbeat_period = 1.0 / heartbeat_hz
        self.command_timeout = command_timeout
        self.use_yaw_rate = use_yaw_rate
        self.request_delay = request_delay
        self.mode_request = _Request(request_mode, max_request_attempts) if request_mode else None
        self.arm_request = _Request("arm", max_request_attempts) if arm else None
        self.sent_setpoints = 0
        self.sent_heartbeats = 0
        self.errors = 0
        self.last_sent: tuple[Vec3, float] = ((0.0, 0.0, 0.0), 0.0)
        self._command: tuple[Vec3, float] = ((0.0, 0.0, 0.0), 0.0)
        self._command_at: float | None = None
        self._command_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._started_at = 0.0

    # -- caller side: never blocks on I/O ---------------------------------------------------
    def set_velocity(self, linear_flu: Vec3, yaw_rate: float) -> None:
        """Store the command to stream (body FLU m/s, yaw rate rad/s CCW+)."""
        _finite((*linear_flu, yaw_rate), "velocity command")
        with self._command_lock:
            self._command = ((float(linear_flu[0]), float(linear_flu[1]), float(linear_flu[2])), float(yaw_rate))
            self._command_at = time.monotonic()

    def hold(self) -> None:
        """Stream zero velocity (hover in place) until the next `set_velocity`."""
        self.set_velocity((0.0, 0.0, 0.0), 0.0)

    @property
    def link_lost(self) -> bool:
        return self.link.link_lost

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> SetpointStreamer:
        if self.running:
            return self
        self._stop.clear()
        self._started_at = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="mavlink-setpoints", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def __enter__(self) -> SetpointStreamer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- streaming thread -------------------------------------------------------------------
    def _run(self) -> None:
        next_tick = time.monotonic()
        next_heartbeat = next_tick
        while not self._stop.wait(max(0.0, next_tick - time.monotonic())):
            now = time.monotonic()
            try:
                self.link.poll()
                self._send_setpoint(now)
                if now >= next_heartbeat:
                    self.link.send(heartbeat(self.link.mav))
                    self.sent_heartbeats += 1
                    next_heartbeat += self.heartbeat_period
                    if next_heartbeat < now:
                        next_heartbeat = now + self.heartbeat_period
                self._service_requests(now)
            except Exception:  # a broken socket must not end the stream; log, count, retry next tick
                self.errors += 1
                _log.exception("MAVLink stream tick failed (%d so far)", self.errors)
            next_tick += self.period
            if next_tick < now:  # after a stall, resume the cadence instead of bursting to catch up
                next_tick = now + self.period

    def _current_command(self, now: float) -> tuple[Vec3, float]:
        with self._command_lock:
            command, stamped = self._command, self._command_at
        stale = stamped is None or (self.command_timeout is not None and now - stamped > self.command_timeout)
        if stale or self.link.link_lost:
            return (0.0, 0.0, 0.0), 0.0
        return command

    def _send_setpoint(self, now: float) -> None:
        linear, yaw_rate = self._current_command(now)
        link = self.link
        link.send(velocity_setpoint(link.mav, linear, yaw_rate, link.time_boot_ms(), link.target_system,
                                    link.target_component, self.use_yaw_rate))
        self.sent_setpoints += 1
        self.last_sent = (linear, yaw_rate)

    def _service_requests(self, now: float) -> None:
        vehicle = self.link.vehicle
        if vehicle is None or self.link.link_lost or now - self._started_at < self.request_delay:
            return
        mode = self.mode_request
        if mode is not None and mode.state != "confirmed":
            if mode_matches(mode.name, vehicle.base_mode, vehicle.custom_mode):
                mode.state = "confirmed"
            elif mode.state == "pending":
                self._attempt(mode, now, set_mode_command(self.link.mav, mode.name, self.link.target_system,
                                                          self.link.target_component))
            if mode.state != "confirmed":
                return  # arm only once the mode is in (PX4: OFFBOARD, then arm); never after a refusal
        arm = self.arm_request
        if arm is not None and arm.state == "pending":
            if vehicle.armed:
                arm.state = "confirmed"
            else:
                self._attempt(arm, now, arm_command(self.link.mav, True, self.link.target_system,
                                                    self.link.target_component))

    def _attempt(self, request: _Request, now: float, msg: Any) -> None:
        if now < request.next_at:
            return
        if request.attempts >= request.max_attempts:
            request.state = "failed"
            _log.warning("vehicle did not confirm %s after %d attempts", request.name, request.attempts)
            return
        self.link.send(msg)
        request.attempts += 1
        request.next_at = now + 1.0
