"""MAVLink output over real UDP on 127.0.0.1, with a second pymavlink connection as the vehicle."""
import math
import socket
import threading
import time

import pytest
from pymavlink import mavutil

from msg_adapters import frames
from msg_adapters.mavlink import (
    TYPE_MASK_VELOCITY,
    TYPE_MASK_VELOCITY_YAW_RATE,
    MavlinkError,
    MavlinkLink,
    SetpointStreamer,
    velocity_setpoint,
)

mavlink = mavutil.mavlink
PX4_OFFBOARD = 6 << 16  # PX4 custom_mode with main mode OFFBOARD


def free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class FakeVehicle:
    """A PX4-like vehicle endpoint: heartbeats at 4 Hz, records what it receives, obeys mode/arm if asked."""

    def __init__(self, obey_commands=True):
        self.port = free_udp_port()
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.port}", source_system=1, source_component=1)
        self.received = []  # (monotonic time, message)
        self.base_mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        self.custom_mode = 0
        self.obey_commands = obey_commands
        self.beating = threading.Event()
        self.beating.set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        next_beat = 0.0
        while not self._stop.is_set():
            msg = self.conn.recv_match(blocking=True, timeout=0.02)
            now = time.monotonic()
            if msg is not None and msg.get_type() != "BAD_DATA":
                self.received.append((now, msg))
                if msg.get_type() == "COMMAND_LONG" and self.obey_commands:
                    self._obey(msg)
            if self.beating.is_set() and now >= next_beat and self.conn.clients:
                self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, self.base_mode,
                                             self.custom_mode, mavlink.MAV_STATE_ACTIVE)
                next_beat = now + 0.25

    def _obey(self, msg):
        if msg.command == mavlink.MAV_CMD_DO_SET_MODE:
            self.custom_mode = int(msg.param2) << 16
        elif msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and msg.param1 == 1.0:
            self.base_mode |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        self.conn.mav.command_ack_send(msg.command, mavlink.MAV_RESULT_ACCEPTED)

    def messages(self, kind, since=0.0):
        return [(t, m) for t, m in list(self.received) if m.get_type() == kind and t >= since]

    def close(self):
        self._stop.set()
        self._thread.join(2.0)
        self.conn.close()


@pytest.fixture
def vehicle():
    v = FakeVehicle()
    yield v
    v.close()


def connect(vehicle, **streamer_kw):
    link = MavlinkLink(f"udpout:127.0.0.1:{vehicle.port}", link_timeout=streamer_kw.pop("link_timeout", 1.0))
    return link, SetpointStreamer(link, **streamer_kw)


def wait_for(predicate, timeout=3.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


def test_type_masks_follow_pymavlink_bit_definitions():
    assert (TYPE_MASK_VELOCITY, TYPE_MASK_VELOCITY_YAW_RATE) == (0x0DC7, 0x05C7)
    used = {name: bit for bit, entry in mavlink.enums["POSITION_TARGET_TYPEMASK"].items()
            for name in [entry.name.removeprefix("POSITION_TARGET_TYPEMASK_")]}
    for mask in (TYPE_MASK_VELOCITY, TYPE_MASK_VELOCITY_YAW_RATE):
        assert not mask & (used["VX_IGNORE"] | used["VY_IGNORE"] | used["VZ_IGNORE"] | used["FORCE_SET"])
        assert mask & used["X_IGNORE"] and mask & used["AZ_IGNORE"] and mask & used["YAW_IGNORE"]
    assert TYPE_MASK_VELOCITY & used["YAW_RATE_IGNORE"]
    assert not TYPE_MASK_VELOCITY_YAW_RATE & used["YAW_RATE_IGNORE"]


def test_frame_conversions():
    assert frames.enu_to_ned((1.0, 2.0, 3.0)) == (2.0, 1.0, -3.0)  # east, north, up -> north, east, down
    assert frames.ned_to_enu(frames.enu_to_ned((1.0, 2.0, 3.0))) == (1.0, 2.0, 3.0)
    assert frames.flu_to_frd((1.0, 2.0, 3.0)) == (1.0, -2.0, -3.0)
    assert frames.frd_to_flu(frames.flu_to_frd((1.0, 2.0, 3.0))) == (1.0, 2.0, 3.0)
    assert frames.yaw_rate_flu_to_frd(0.5) == -0.5 and frames.yaw_rate_frd_to_flu(-0.5) == 0.5
    assert frames.yaw_enu_to_ned(0.0) == pytest.approx(math.pi / 2)  # facing east
    assert frames.yaw_enu_to_ned(math.pi / 2) == pytest.approx(0.0)  # facing north
    assert frames.yaw_ned_to_enu(frames.yaw_enu_to_ned(2.5)) == pytest.approx(2.5)


def test_velocity_setpoint_bytes_decode_with_frd_signs():
    sender = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    msg = velocity_setpoint(sender, (2.5, 1.0, 0.5), 0.3, time_boot_ms=1234, target_system=7, target_component=1)
    decoded = mavlink.MAVLink(None).parse_char(msg.pack(sender))
    assert decoded.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert decoded.coordinate_frame == mavlink.MAV_FRAME_BODY_NED == 8
    assert decoded.type_mask == 0x05C7 and decoded.target_system == 7 and decoded.time_boot_ms == 1234
    assert (decoded.vx, decoded.vy, decoded.vz) == pytest.approx((2.5, -1.0, -0.5))  # left -> -y, up -> -z
    assert decoded.yaw_rate == pytest.approx(-0.3)  # CCW about up = negative about down
    no_yaw = velocity_setpoint(sender, (1.0, 0.0, 0.0), 0.3, use_yaw_rate=False)
    assert no_yaw.type_mask == 0x0DC7 and no_yaw.yaw_rate == 0.0
    with pytest.raises(MavlinkError):
        velocity_setpoint(sender, (float("nan"), 0.0, 0.0), 0.0)


def test_bad_urls_and_settings_are_refused():
    with pytest.raises(MavlinkError):
        MavlinkLink("not-a-url")
    with pytest.raises(MavlinkError):
        MavlinkLink("udpout:127.0.0.1:1", source_system=0)
    link = MavlinkLink(f"udpout:127.0.0.1:{free_udp_port()}")
    try:
        with pytest.raises(MavlinkError):
            SetpointStreamer(link, rate_hz=1.0)
        with pytest.raises(MavlinkError):
            SetpointStreamer(link, request_mode="stabilize")
        with pytest.raises(MavlinkError):
            SetpointStreamer(link).set_velocity((0.0, float("inf"), 0.0), 0.0)
    finally:
        link.close()


def test_stream_rate_signs_heartbeat_and_no_mode_requests_by_default(vehicle):
    link, streamer = connect(vehicle, rate_hz=20.0)
    with streamer:
        assert wait_for(lambda: not link.link_lost), "vehicle heartbeat never arrived"
        streamer.set_velocity((2.5, 1.0, 0.5), 0.3)
        window_start = time.monotonic() + 0.1  # let the new command reach the wire
        while time.monotonic() < window_start + 1.5:  # the navigator's 10 Hz control timer
            streamer.set_velocity((2.5, 1.0, 0.5), 0.3)
            time.sleep(0.1)
        setpoints = vehicle.messages("SET_POSITION_TARGET_LOCAL_NED", since=window_start)
        heartbeats = vehicle.messages("HEARTBEAT")
    link.close()
    span = setpoints[-1][0] - setpoints[0][0]
    rate = (len(setpoints) - 1) / span
    assert span > 1.2 and rate >= 8.0, f"{len(setpoints)} setpoints over {span:.2f} s = {rate:.1f} Hz"
    for _, sp in setpoints:
        assert sp.coordinate_frame == mavlink.MAV_FRAME_BODY_NED and sp.type_mask == 0x05C7
        assert (sp.vx, sp.vy, sp.vz, sp.yaw_rate) == pytest.approx((2.5, -1.0, -0.5, -0.3))
        assert (sp.get_srcSystem(), sp.get_srcComponent()) == (1, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)
        assert (sp.target_system, sp.target_component) == (1, 1)
    assert 1 <= len(heartbeats) <= 3, "heartbeat is not ~1 Hz"
    assert all(hb.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
                              and hb.autopilot == mavlink.MAV_AUTOPILOT_INVALID for _, hb in heartbeats)
    assert not vehicle.messages("COMMAND_LONG")


def test_link_loss_holds_and_reconnect_resumes(vehicle):
    link, streamer = connect(vehicle, link_timeout=0.5, command_timeout=None)
    streamer.set_velocity((2.0, 0.0, 0.0), 0.0)
    with streamer:
        assert wait_for(lambda: not link.link_lost)
        assert wait_for(lambda: streamer.last_sent[0] == (2.0, 0.0, 0.0))
        vehicle.beating.clear()
        assert wait_for(lambda: link.link_lost, timeout=2.0), "silence was not detected"
        assert link.seconds_since_vehicle_heartbeat > 0.5
        lost_at = time.monotonic() + 0.1
        time.sleep(0.3)
        held = vehicle.messages("SET_POSITION_TARGET_LOCAL_NED", since=lost_at)
        assert held and all((m.vx, m.vy, m.vz) == (0.0, 0.0, 0.0) for _, m in held), "kept commanding motion"
        vehicle.beating.set()
        assert wait_for(lambda: not link.link_lost), "reconnect not detected"
        assert wait_for(lambda: streamer.last_sent[0] == (2.0, 0.0, 0.0))
    link.close()


def test_stale_command_decays_to_hold(vehicle):
    link, streamer = connect(vehicle, command_timeout=0.3)
    with streamer:
        assert wait_for(lambda: not link.link_lost)
        streamer.set_velocity((1.0, 0.0, 0.0), 0.0)
        assert wait_for(lambda: streamer.last_sent[0] == (1.0, 0.0, 0.0), timeout=0.25)
        assert wait_for(lambda: streamer.last_sent[0] == (0.0, 0.0, 0.0), timeout=1.0)
        streamer.hold()
        assert streamer.last_sent == ((0.0, 0.0, 0.0), 0.0)
    link.close()


def test_offboard_then_arm_requests_are_confirmed_from_vehicle_heartbeats(vehicle):
    link, streamer = connect(vehicle, request_mode="px4_offboard", arm=True, request_delay=0.2)
    with streamer:
        assert wait_for(lambda: streamer.arm_request.state == "confirmed", timeout=4.0)
        assert streamer.mode_request.state == "confirmed"
    link.close()
    commands = [m for _, m in vehicle.messages("COMMAND_LONG")]
    assert [m.command for m in commands] == [mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    assert commands[0].param2 == 6 and commands[1].param1 == 1.0
    assert link.acks[mavlink.MAV_CMD_COMPONENT_ARM_DISARM] == mavlink.MAV_RESULT_ACCEPTED
    assert vehicle.custom_mode == PX4_OFFBOARD


def test_refused_mode_is_given_up_and_never_followed_by_arming():
    vehicle = FakeVehicle(obey_commands=False)
    try:
        link, streamer = connect(vehicle, request_mode="px4_offboard", arm=True, request_delay=0.0,
                                 max_request_attempts=2)
        with streamer:
            assert wait_for(lambda: streamer.mode_request.state == "failed", timeout=4.0)
        link.close()
        commands = [m.command for _, m in vehicle.messages("COMMAND_LONG")]
        assert commands == [mavlink.MAV_CMD_DO_SET_MODE] * 2
        assert streamer.arm_request.state == "pending"
    finally:
        vehicle.close()
