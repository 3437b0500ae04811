"""The navigator's observable state: the `/aeroact/state` JSON model and its error counters.

Pure Python (no rclpy): the node owns one `NavigatorStatus`, mutates it, and publishes
`to_json()`; tests and tools read it back with `NavigatorStatus.from_json`.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from enum import Enum
from typing import Any


class NavState(str, Enum):
    """Top-level navigator state (docs/ros.md: `/aeroact/state` key `state`)."""

    IDLE = "IDLE"  # no instruction yet, or the last episode was cancelled/finished and cleared
    NAVIGATING = "NAVIGATING"  # deciding or flying primitives
    HOLDING = "HOLDING"  # zero velocity while it cannot decide (bad output, refused motion, slow policy)
    WAITING_FOR_CAMERA = "WAITING_FOR_CAMERA"  # camera watchdog expired: holding until frames return
    STOPPED = "STOPPED"  # the policy said stop (or the repetition rule forced it): episode over
    ABORTED = "ABORTED"  # episode ended by the navigator: cancel, repeated failures, limits


class Phase(str, Enum):
    """Where the decide -> fly -> observe cycle is (finer than `NavState`; key `phase`)."""

    IDLE = "idle"  # no active episode
    WAIT_FRAME = "wait_frame"  # needs a frame stamped after the last motion (plus settle_time)
    DECIDING = "deciding"  # the policy is running
    MOVING = "moving"  # flying the accepted primitives


#: States after which the episode is over and only a new instruction starts motion again.
TERMINAL_STATES = frozenset({NavState.STOPPED, NavState.ABORTED})


@dataclass
class Counters:
    """Monotonic error/event counters since node start (never reset by a new episode)."""

    rejected_images: int = 0  # malformed Image/CompressedImage messages
    rejected_instructions: int = 0  # empty, whitespace-only, non-UTF-8 or oversized instructions
    parse_failures: int = 0  # model text that parse_action could not read
    policy_errors: int = 0  # exceptions raised by Policy.decide
    decision_timeouts: int = 0  # decisions slower than decision_timeout
    late_decisions: int = 0  # abandoned (timed-out) policy calls that returned later; result discarded
    latency_overruns: int = 0  # decisions slower than fixed_decision_latency (that much motion not flown)
    geofence_refusals: int = 0  # decisions refused because a primitive would leave the fence
    fence_breaches: int = 0  # odometry left the fence during motion (motion stopped, episode aborted)
    camera_timeouts: int = 0  # times the camera watchdog expired
    link_losses: int = 0  # times the MAVLink vehicle heartbeat was lost
    cancels: int = 0  # /aeroact/cancel requests that stopped an episode
    forced_stops: int = 0  # stops forced by the repetition rule or the step limit
    decisions: int = 0  # completed (parsed and accepted) decisions
    frames: int = 0  # valid camera frames received
    queries_answered: int = 0  # /aeroact/query questions answered
    queries_refused: int = 0  # questions refused (off, busy, rate limited, no recent frame, bad text, policy error)
    progress_reports: int = 0  # /aeroact/progress reports published
    clock_mismatches: int = 0  # times camera stamps went further than max_clock_skew from the node clock
    clearance_climbs: int = 0  # forward moves the policy's clearance head saw blocked and flew as a climb step
    capped_climbs: int = 0  # climbs and descents the policy cut where they would pass the part's stated height


@dataclass
class NavigatorStatus:
    """Everything published on `/aeroact/state`.

    `episode_step` counts primitives flown in the current episode (AirVLN steps);
    `decision_latency_ms` is the last decision's latency on the node clock (sim time when
    `use_sim_time` is set, so it is what the vehicle waited, not CPU time).
    """

    state: NavState = NavState.IDLE
    phase: Phase = Phase.IDLE
    episode_id: int = 0  # increments with every accepted instruction
    episode_step: int = 0
    last_action: str = ""
    decision_latency_ms: float = 0.0
    reason: str = ""  # why the node holds, stopped or aborted ("" while all is well)
    instruction: str = ""  # first 200 characters of the current instruction
    last_rejection: str = ""  # why the last instruction or image was rejected
    camera_age_ms: float = 0.0  # node clock minus the stamp of the last valid frame, at its receipt
    stamp: float = 0.0  # node-clock seconds at publication
    counters: Counters = field(default_factory=Counters)

    #: Fields that change without anything happening; they never trigger a publication by themselves.
    VOLATILE = ("camera_age_ms", "stamp")

    def set(self, state: NavState, reason: str = "") -> None:
        self.state = state
        self.reason = reason

    def new_episode(self, instruction: str) -> None:
        self.episode_id += 1
        self.episode_step = 0
        self.last_action = ""
        self.decision_latency_ms = 0.0
        self.instruction = instruction[:200]
        self.set(NavState.NAVIGATING)

    @property
    def terminal(self) -> bool:
        return self.state in TERMINAL_STATES

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["state"] = self.state.value
        out["phase"] = self.phase.value
        return out

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    def signature(self) -> str:
        """JSON without the volatile fields: it changes exactly when something happened."""
        data = self.to_dict()
        for name in self.VOLATILE:
            del data[name]
        return json.dumps(data, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "NavigatorStatus":
        """Parse a published state; raises ValueError on malformed JSON or unknown keys/states."""
        try:
            data = json.loads(text)
            counters = Counters(**data.pop("counters"))
            data["state"] = NavState(data["state"])
            data["phase"] = Phase(data.get("phase", Phase.IDLE.value))
            known = {f.name for f in fields(cls)}
            unknown = set(data) - known
            if unknown:
                raise ValueError(f"unknown state keys {sorted(unknown)}")
            return cls(counters=counters, **data)
        except (KeyError, TypeError, json.JSONDecodeError) as exc:
            raise ValueError(f"not a navigator state message: {exc}") from exc
