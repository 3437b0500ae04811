"""MAVLink output under load and link loss, measured from the vehicle side: a real navigator
node streams to the sim's MAVLink vehicle endpoint (sim_bridge.mavlink_vehicle) over UDP on
127.0.0.1 while a slow, CPU-bound (~300 ms, GIL-holding) policy decides; then the vehicle goes
silent past the link timeout and comes back."""
from __future__ import annotations

from collections.abc import Sequence

import threading
import time
from typing import Any

import numpy as np
import pytest

from sim_bridge.mavlink_vehicle import MavlinkVehicle
from sim_bridge.uav import UAVState

ROS_DOMAINS = range(180, 220)
RATE_HZ = 20.0
LINK_TIMEOUT = 2.0  # two missed 1 Hz vehicle heartbeats


class SlowPolicy:
    """~300 ms of pure-Python work per decision (holds the GIL, unlike a sleeping stub)."""

    def __init__(self) -> None:
        self.decisions = 0

    def reset(self) -> None:
        """Stateless."""

    def decide(self, frames: list, instruction: str, previous: Sequence[str] = ()) -> str:
        end = time.perf_counter() + 0.3
        while time.perf_counter() < end:
            sum(range(2000))
        self.decisions += 1
        return "The next action is turn left 15 degrees."


class Vehicle:
    """The sim's vehicle endpoint on its own thread, recording when each setpoint arrived."""

    def __init__(self, url: str) -> None:
        self.arrivals: list[tuple[float, float]] = []  # (monotonic s, yaw rate)
        outer = self

        class Recording(MavlinkVehicle):
            def _on_setpoint(self, msg: Any, state: UAVState) -> None:
                super()._on_setpoint(msg, state)
                outer.arrivals.append((time.monotonic(), msg.yaw_rate))

        self.vehicle = Recording(url)
        self.silent = threading.Event()  # set: no heartbeats out, nothing read (link down)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        state = UAVState(np.zeros(3), 0.0)
        while not self._stop.wait(0.002):
            if not self.silent.is_set():
                self.vehicle.update(state)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.vehicle.close()


@pytest.mark.timeout(60)
def test_setpoint_stream_holds_its_rate_while_deciding_and_survives_link_loss(harness: Any,
                                                                              ros_env: dict[str, str]) -> None:
    port = 14600 + int(ros_env["ROS_DOMAIN_ID"])
    vehicle = Vehicle(f"udpin:127.0.0.1:{port}")
    policy = SlowPolicy()
    try:
        h = harness(policy, output="mavlink", mavlink_url=f"udpout:127.0.0.1:{port}", mavlink_rate=RATE_HZ,
                    mavlink_link_timeout=LINK_TIMEOUT, repeat_stop_turns=0, repeat_stop_identical=0,
                    camera_timeout=2.0)
        h.instruct("keep turning")
        h.until(lambda: h.nav.status.counters.decisions >= 2, "decisions over MAVLink")

        window, t0, decided = 3.0, time.monotonic(), policy.decisions
        h.until(lambda: time.monotonic() > t0 + window, "the measuring window")
        times = np.array([t for t, _ in vehicle.arrivals if t0 <= t <= t0 + window])
        gaps = np.diff(times)
        rate = (len(times) - 1) / (times[-1] - times[0])
        assert policy.decisions - decided >= 5  # the policy was busy through the window
        assert rate >= 0.9 * RATE_HZ, f"{rate:.1f} Hz at the vehicle"
        assert gaps.max() < 4.0 / RATE_HZ, f"longest setpoint gap {gaps.max() * 1000:.0f} ms"
        assert any(abs(yaw) > 0 for t, yaw in vehicle.arrivals if t >= t0)  # the turns were flown

        vehicle.silent.set()
        h.until(lambda: h.probe.states and h.probe.state == "HOLDING", "the link-loss hold", timeout=LINK_TIMEOUT + 5)
        state = h.probe.states[-1]
        assert state["reason"] == "vehicle link lost" and state["counters"]["link_losses"] == 1
        decisions_lost = h.nav.status.counters.decisions
        h.until(lambda: time.monotonic() > t0 + window + LINK_TIMEOUT + 1.5, "a while without the vehicle")
        assert h.nav.output.streamer.last_sent == ((0.0, 0.0, 0.0), 0.0)  # zero while the link is down
        assert h.nav.status.counters.decisions == decisions_lost  # the decision in flight was abandoned

        vehicle.silent.clear()
        h.until(lambda: h.probe.state == "NAVIGATING", "the reconnect")
        h.until(lambda: h.nav.status.counters.decisions >= decisions_lost + 3, "decisions after the reconnect")
        assert h.nav.status.counters.link_losses == 1
    finally:
        vehicle.close()
