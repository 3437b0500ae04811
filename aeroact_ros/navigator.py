"""The `navigator` node: camera + instruction -> AeroAct policy -> primitives -> cmd_vel / MAVLink.

Execution follows the paper: one decision (one model call), its primitives flown open loop,
then the first frame stamped after the motion ended (plus `settle_time`) is the next
observation and the next keyframe. Subscription callbacks only decode and copy; the policy
runs in a worker thread; a fixed-rate control timer on the node clock publishes the motion
and a zero-velocity hold whenever the node is not flying a decision.
"""
from __future__ import annotations

import enum
import json
import sys
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import Empty, String

from aeroact_ros.actions import ActionParseError, action_text, get_space, parse_action
from aeroact_ros.executor import PrimitiveExecutor, Speeds, primitives_to_segments
from aeroact_ros.instruction import InstructionError, decode_instruction
from aeroact_ros.interface import (
    ACTION,
    ANSWER,
    CANCEL,
    DIAGNOSTICS,
    INSTRUCTION,
    LATCHED_QOS,
    PROGRESS,
    QUERY,
    STATE,
    node_seconds,
    run_node,
    subscribe_latched_or_plain,
)
from aeroact_ros.keyframes import KeyframeBuffer
from aeroact_ros.policy import Policy, load_policy, read_provenance
from aeroact_ros.queries import DeskSettings, QueryDesk
from aeroact_ros.safety import (
    NO_CLOCK,
    Limits,
    Pose,
    RepetitionRule,
    Watchdog,
    check_plan,
    clamp_command,
    clamp_speeds,
    clock_mismatch,
    fence_violation,
    flown_so_far,
    predict,
)
from aeroact_ros.state import NavigatorStatus, NavState
from aeroact_ros.worker import Call, DecisionWorker
from msg_adapters.frames import quaternion_to_yaw
from msg_adapters.image import ImageError, compressed_to_rgb, downscale, image_to_rgb
from msg_adapters.mavlink import MODE_REQUESTS, MavlinkLink, SetpointStreamer, mode_matches
from msg_adapters.stamps import stamp_seconds
from msg_adapters.twist import segment_to_twist

Vec3 = tuple[float, float, float]
LINK_LOST = "vehicle link lost"
NOT_ARMED = "vehicle not armed in the requested mode yet"
OUTPUT_NOT_READY = (LINK_LOST, NOT_ARMED)


class Phase(enum.Enum):
    """Where the decide -> fly -> observe cycle is (finer than the published NavState)."""

    IDLE = "idle"  # no active episode
    WAIT_FRAME = "wait_frame"  # need a frame stamped at or after `_frame_after`
    DECIDING = "deciding"  # the worker is running the policy
    MOVING = "moving"  # flying the accepted primitives


@dataclass(frozen=True)
class Frame:
    rgb: np.ndarray
    stamp: float  # seconds on the node clock (header stamp, or receipt time when unset)


# name -> (default, description); the type comes from the default.
PARAMETERS: dict[str, tuple[Any, str]] = {
    "policy": ("embedded", "Policy spec for aeroact_ros.policy.load_policy: 'embedded', a model directory, "
                           "the baselines 'random' / 'action-sampling', or 'expert' (privileged sim planner, "
                           "tests only; needs odom and expert_* parameters)"),
    "action_space": ("aerialvln", "Action space the model's text is parsed in: aerialvln | openfly"),
    "num_frames": (0, "K: keyframes per decision; 0 = the checkpoint's (its PROVENANCE.json), 8 without one"),
    "history": ("", "Which keyframes a decision sees: uniform (AeroAct: K sampled, first and current kept) | fifo "
                    "(the last K) | current; '' = the checkpoint's (its PROVENANCE.json), uniform without one"),
    "num_threads": (1, "torch threads for inference (0 = torch's default). 1: measured on 2 cores, an embedded "
                       "decision took p50 44 ms idle, 1.5 s with 2 threads next to two busy processes, 65 ms "
                       "with 1 thread under the same load (a companion computer is rarely idle)"),
    "output": ("twist", "Motion output: twist (TwistStamped on cmd_vel) | mavlink (setpoints to mavlink_url)"),
    "mavlink_url": ("udpout:127.0.0.1:14550", "pymavlink connection string of the vehicle when output=mavlink"),
    "mavlink_rate": (20.0, "Hz (wall) of the MAVLink setpoint stream; >= 2 for PX4"),
    "mavlink_mode": ("none", "none | px4_offboard | ardupilot_guided: ask the vehicle for that mode and arm it, and "
                             "hold until it is in it ('none', the default: the pilot switches modes)"),
    "mavlink_link_timeout": (3.0, "s (wall) without a vehicle heartbeat before the link counts as lost (keep it "
                                  "above 1 s: vehicles beat at 1 Hz): motion stops, the plan in flight is dropped "
                                  "and re-decided once the vehicle is back"),
    "image_topic": ("camera/image_raw", "Camera topic (sensor_msgs/Image, sensor-data QoS)"),
    "image_transport": ("raw", "raw | compressed (subscribes to <image_topic>/compressed)"),
    "odom_topic": ("odom", "nav_msgs/Odometry used for the geofence and the expert; '' = dead reckoning only"),
    "control_rate": (20.0, "Hz of the control timer that publishes motion or the zero-velocity hold"),
    "linear_speed": (2.5, "m/s for forward/left/right primitives"),
    "vertical_speed": (1.0, "m/s for ascend/descend primitives"),
    "yaw_rate_deg": (30.0, "deg/s for turn primitives"),
    "settle_time": (0.0, "s to wait after a motion ends before the next frame counts as the observation"),
    "fixed_decision_latency": (0.0, "If > 0: motion starts this many s after the observed frame's stamp (at once if "
                                    "the decision took longer), so timing does not depend on inference jitter and "
                                    "replays are reproducible"),
    "camera_timeout": (2.0, "s without a valid frame before holding in WAITING_FOR_CAMERA (also mid-primitive: "
                            "motion stops and the rest of the plan is re-decided when frames return)"),
    "max_clock_skew": (5.0, "s a frame stamp may differ from the node clock, either way (0 = no check). Further "
                            "off (sim-time frames on a wall-clock node, a camera on another clock), frames are "
                            "not used: the node holds and names the fix in /aeroact/state and /diagnostics"),
    "keyframe_size": (224, "Keyframes are stored with their longer side shrunk to this many pixels (0 = camera "
                           "resolution): bounds memory, e.g. 500 keyframes of 224x224 = 75 MB instead of 460 MB "
                           "at 640x480; keep it >= the policy's input size (embedded: 96)"),
    "max_image_pixels": (4096 * 4096, "Images with more pixels (height x width) are rejected before decoding "
                                      "(compressed: from the header)"),
    "decision_timeout": (60.0, "s (node clock) a decision may take before it is abandoned (its late result is "
                               "discarded) and retried"),
    "max_decision_retries": (3, "Re-decisions after unparseable output / policy errors / refusals before ABORTED"),
    "parse_failure_fallback": ("", "Primitive flown on unparseable output instead of re-deciding "
                                   "('turn_right' reproduces the paper's benchmark rule); '' = re-decide"),
    "max_instruction_chars": (20000, "Longer instructions are rejected, never truncated"),
    "start_altitude": (0.0, "Assumed ENU z (m) at episode start when no odometry has arrived"),
    "min_altitude": (0.0, "Geofence floor, ENU z in m"),
    "max_altitude": (120.0, "Geofence ceiling, ENU z in m"),
    "max_distance": (500.0, "Geofence radius: horizontal m from the episode start"),
    "fence_tolerance": (2.0, "m odometry may stray beyond the fence during motion before the motion is stopped "
                             "and the episode aborted"),
    "max_linear_speed": (5.0, "Clamp on the horizontal speed, m/s (a faster linear_speed is lowered to it)"),
    "max_vertical_speed": (2.0, "Clamp on the vertical speed, m/s (a faster vertical_speed is lowered to it)"),
    "max_yaw_rate_deg": (60.0, "Clamp on the yaw rate, deg/s (a faster yaw_rate_deg is lowered to it)"),
    "max_primitives": (12, "Most primitives one decision may fly (longer requests are clipped)"),
    "max_episode_steps": (500, "Primitive steps after which the episode is force-stopped"),
    "queries_enabled": (True, "Answer questions on /aeroact/query about the current view on /aeroact/answer "
                              "(the model's spatial-perception task), between navigation decisions"),
    "query_min_period": (1.0, "s (node clock): questions closer together are refused (rate limit)"),
    "query_max_frame_age": (1.0, "s: a question is refused when the newest camera frame is older"),
    "progress_enabled": (True, "After decisions, publish on /aeroact/progress which part of the instruction is "
                               "done (the model's trajectory-reasoning task over the keyframes), while flying"),
    "progress_min_period": (0.0, "s (node clock) between progress reports (0 = after every decision)"),
    "repeat_stop_identical": (40, "Force stop after this many identical primitives in a row (0 = off)"),
    "repeat_stop_turns": (30, "Force stop after this many turns in a row (0 = off)"),
    "state_rate": (2.0, "Hz of the periodic /aeroact/state and /diagnostics publication"),
    "expert_split": ("val_unseen", "Episode split for policy=expert (must match sim_bridge)"),
    "expert_seed": (0, "Episode seed for policy=expert (must match sim_bridge)"),
    "expert_episode_index": (0, "Episode index for policy=expert (must match sim_bridge)"),
}


#: Ranges of the numeric parameters (descriptor ranges: rclpy refuses a value outside them).
RANGES: dict[str, tuple[float, float]] = {
    "num_frames": (0, 64), "num_threads": (0, 256), "mavlink_rate": (2.0, 1000.0), "mavlink_link_timeout": (0.5, 60.0),
    "control_rate": (1.0, 1000.0), "linear_speed": (0.0, 50.0), "vertical_speed": (0.0, 20.0),
    "yaw_rate_deg": (0.0, 360.0), "settle_time": (0.0, 60.0), "fixed_decision_latency": (0.0, 60.0),
    "camera_timeout": (0.05, 600.0), "max_clock_skew": (0.0, 1e9), "keyframe_size": (0, 4096),
    "max_image_pixels": (1, 1 << 30), "decision_timeout": (0.1, 3600.0), "max_decision_retries": (0, 100),
    "max_instruction_chars": (1, 1_000_000), "start_altitude": (-1000.0, 10000.0), "min_altitude": (-1000.0, 10000.0),
    "max_altitude": (-1000.0, 10000.0), "max_distance": (0.0, 1e6), "fence_tolerance": (0.0, 1000.0),
    "max_linear_speed": (0.0, 50.0), "max_vertical_speed": (0.0, 20.0), "max_yaw_rate_deg": (0.0, 360.0),
    "max_primitives": (1, 1000), "max_episode_steps": (1, 1_000_000), "query_min_period": (0.0, 3600.0),
    "query_max_frame_age": (0.0, 3600.0), "progress_min_period": (0.0, 3600.0), "repeat_stop_identical": (0, 10000),
    "repeat_stop_turns": (0, 10000), "state_rate": (0.1, 100.0), "expert_seed": (0, 1 << 30),
    "expert_episode_index": (0, 1 << 30),
}


def descriptor(name: str, default: Any, description: str) -> ParameterDescriptor:
    """Read-only (read once at start), with the parameter's range when it is numeric."""
    d = ParameterDescriptor(description=description, read_only=True)
    if name in RANGES:
        lo, hi = RANGES[name]
        if isinstance(default, int) and not isinstance(default, bool):
            d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    return d


def odom_pose(msg: Odometry) -> Pose:
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    return Pose(float(p.x), float(p.y), float(p.z), quaternion_to_yaw((q.w, q.x, q.y, q.z)))


class TwistOutput:
    """cmd_vel publisher (body FLU TwistStamped)."""

    def __init__(self, node: Node) -> None:
        self._pub = node.create_publisher(TwistStamped, "cmd_vel", 10)

    def send(self, linear: Vec3, yaw_rate: float, stamp: Any) -> None:
        self._pub.publish(segment_to_twist(linear, yaw_rate, stamp))

    def not_ready(self) -> str:
        return ""

    def close(self) -> None:
        """Publisher is destroyed with the node."""


class MavlinkOutput:
    """Velocity setpoints to a MAVLink vehicle, streamed by msg_adapters' own thread."""

    def __init__(self, url: str, rate_hz: float, mode: str, link_timeout: float) -> None:
        if mode != "none" and mode not in MODE_REQUESTS:
            raise ValueError(f"mavlink_mode must be none or one of {MODE_REQUESTS}, got {mode!r}")
        self._mode = None if mode == "none" else mode
        self._link = MavlinkLink(url, link_timeout=link_timeout)
        self._streamer = SetpointStreamer(self._link, rate_hz=rate_hz, request_mode=self._mode,
                                          arm=self._mode is not None).start()

    def send(self, linear: Vec3, yaw_rate: float, stamp: Any) -> None:
        self._streamer.set_velocity(linear, yaw_rate)

    @property
    def streamer(self) -> SetpointStreamer:
        return self._streamer

    def not_ready(self) -> str:
        if self._streamer.link_lost:
            return LINK_LOST
        vehicle = self._link.vehicle
        if self._mode and vehicle is not None and not (
                vehicle.armed and mode_matches(self._mode, vehicle.base_mode, vehicle.custom_mode)):
            return NOT_ARMED
        return ""

    def close(self) -> None:
        self._streamer.stop()
        self._link.close()


class Navigator(Node):
    """AeroAct navigator. `policy` overrides the `policy` parameter (tests inject scripted ones)."""

    def __init__(self, policy: Policy | None = None, **node_kwargs: Any) -> None:
        super().__init__("navigator", **node_kwargs)
        # All read once here: read_only, so `ros2 param set` is refused rather than ignored.
        for name, (default, description) in PARAMETERS.items():
            self.declare_parameter(name, default, descriptor(name, default, description))
        p = {name: self.get_parameter(name).value for name in PARAMETERS}
        self.space = get_space(p["action_space"]).name
        self.limits = Limits(p["min_altitude"], p["max_altitude"], p["max_distance"], p["max_linear_speed"],
                             p["max_vertical_speed"], p["max_yaw_rate_deg"], p["max_primitives"],
                             p["max_episode_steps"])
        requested = Speeds(p["linear_speed"], p["vertical_speed"], p["yaw_rate_deg"])
        self.speeds = clamp_speeds(requested, self.limits)
        if self.speeds != requested:
            self.get_logger().warning(f"speeds {requested} exceed the clamps; flying {self.speeds}")
        self.period = 1.0 / p["control_rate"]
        self.settle_time = p["settle_time"]
        self.fixed_latency = p["fixed_decision_latency"]
        self.decision_timeout = p["decision_timeout"]
        self.max_retries = p["max_decision_retries"]
        self.fallback = get_space(self.space).primitive(p["parse_failure_fallback"]) if p["parse_failure_fallback"] else None
        self.max_instruction_chars = p["max_instruction_chars"]
        self.max_image_pixels = p["max_image_pixels"]
        self.max_clock_skew = p["max_clock_skew"]
        self._clock_problem = ""  # clock_mismatch() of the last frame ("" = its stamp was usable)
        self.keyframe_size = p["keyframe_size"]
        self.fence_tolerance = p["fence_tolerance"]
        self.start_altitude = p["start_altitude"]

        self.status = NavigatorStatus()
        k, strategy = self._history(p)
        self._buffer = KeyframeBuffer(k=k, strategy=strategy)
        self._camera_watchdog = Watchdog(p["camera_timeout"])
        self._repetition = RepetitionRule(p["repeat_stop_identical"], p["repeat_stop_turns"])
        self._phase = Phase.IDLE
        self._frame: Frame | None = None
        self._frame_after = 0.0
        self._instruction = ""
        self._odom: Pose | None = None
        self._pose = Pose(0.0, 0.0, self.start_altitude, 0.0)
        self._origin = self._pose
        self._origin_from_odom = False  # the fence origin still waits for the first odometry
        self._plan: list = []
        self._executed: list[str] = []  # merged actions flown this episode: the policy's `previous`
        self._motion: PrimitiveExecutor | None = None
        self._call: Call | None = None  # the policy call whose result the pending decision waits for
        self._reset_pending = False  # run policy.reset() before the next decide (on the worker thread)
        self._frames: list[np.ndarray] = []  # the sample the pending decision (and its retries) uses
        self._decision_started = 0.0
        self._observed_at = 0.0  # stamp of the frame the pending decision observes
        self._motion_start = 0.0
        self._invalid_streak = 0
        self._last_signature = ""
        self._output_problem = ""  # what output.not_ready() said last ("" = ready)
        self._output_was_ready = False

        self._worker = DecisionWorker()
        self.policy = policy if policy is not None else self._load_policy(p)
        self._desk = QueryDesk(DeskSettings(p["queries_enabled"], p["query_min_period"], p["query_max_frame_age"],
                                            progress=p["progress_enabled"],
                                            progress_min_period=p["progress_min_period"]), self.policy)
        self.output = self._make_output(p)

        if p["image_transport"] == "compressed":
            self.create_subscription(CompressedImage, p["image_topic"] + "/compressed",
                                     lambda m: self._on_image(m, self._decode_compressed), qos_profile_sensor_data)
        elif p["image_transport"] == "raw":
            self.create_subscription(Image, p["image_topic"], lambda m: self._on_image(m, self._decode_raw),
                                     qos_profile_sensor_data)
        else:
            raise ValueError(f"image_transport must be raw or compressed, got {p['image_transport']!r}")
        # Raw bytes: rclpy would turn invalid UTF-8 into U+FFFD silently (aeroact_ros.instruction).
        subscribe_latched_or_plain(self, String, INSTRUCTION, self._on_instruction)
        self.create_subscription(Empty, CANCEL, self._on_cancel, 10)
        self.create_subscription(String, QUERY, self._on_query, 10)
        if p["odom_topic"]:
            self.create_subscription(Odometry, p["odom_topic"], self._on_odom, 10)
        self._action_pub = self.create_publisher(String, ACTION, 10)
        self._state_pub = self.create_publisher(String, STATE, LATCHED_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, 10)
        self._desk_pubs = {"answer": self.create_publisher(String, ANSWER, 10),
                           "progress": self.create_publisher(String, PROGRESS, 10)}
        self.create_timer(self.period, self._control_tick)
        # Reports on the steady clock: under use_sim_time without /clock the node clock stands
        # still and node-clock timers never fire, and then the state is what says why.
        self.create_timer(1.0 / p["state_rate"], self._report, clock=Clock(clock_type=ClockType.STEADY_TIME))
        shown = p["policy"] if policy is None else type(policy).__name__
        self.get_logger().info(f"navigator ready: policy={shown!r} space={self.space} output={p['output']}")

    # ---------------------------------------------------------------- construction helpers

    def _history(self, p: dict[str, Any]) -> tuple[int, str]:
        """K and the history strategy: the parameters, else the checkpoint's training settings, so
        a model flies under ROS with the history it was trained (and `aeroact-eval` flies it) with."""
        data = read_provenance(p["policy"]).get("config", {}).get("data", {})
        k = p["num_frames"] or int(data.get("num_frames", 8))
        strategy = p["history"] or data.get("history", "uniform")
        if data.get("keyframe_selection") is False:
            self.get_logger().warning("the checkpoint was trained with every frame as a keyframe "
                                      "(keyframe_selection false); the node keeps one keyframe per decision")
        return max(k, 2), strategy

    def _load_policy(self, p: dict[str, Any]) -> Policy:
        import torch

        if p["num_threads"] > 0:
            torch.set_num_threads(p["num_threads"])
        if p["policy"] == "expert":
            # Tests/evaluation only: the sim's planner on the true pose from odom, so a closed
            # loop through ROS is checked (timing, frames of reference) independently of a model.
            return load_policy("expert", split=p["expert_split"], seed=p["expert_seed"],
                               episode_index=p["expert_episode_index"], space=self.space,
                               pose=lambda: None if self._odom is None else
                               (self._odom.x, self._odom.y, self._odom.z, self._odom.yaw))
        return load_policy(p["policy"], space=self.space)

    def _make_output(self, p: dict[str, Any]) -> Any:
        if p["output"] == "twist":
            return TwistOutput(self)
        if p["output"] == "mavlink":
            return MavlinkOutput(p["mavlink_url"], p["mavlink_rate"], p["mavlink_mode"],
                                 p["mavlink_link_timeout"])
        raise ValueError(f"output must be twist or mavlink, got {p['output']!r}")

    def now(self) -> float:
        return node_seconds(self)

    # ---------------------------------------------------------------- callbacks (copy only)

    def _decode_raw(self, msg: Image) -> np.ndarray:
        return image_to_rgb(msg, self.max_image_pixels)

    def _decode_compressed(self, msg: CompressedImage) -> np.ndarray:
        return compressed_to_rgb(msg, self.max_image_pixels)

    def _on_image(self, msg: Any, decode: Callable[[Any], np.ndarray]) -> None:
        now = self.now()
        try:
            rgb = decode(msg)
        except ImageError as exc:
            self._reject("image", str(exc))
            return
        except Exception as exc:  # a decoder bug on hostile bytes must not kill the node either
            self._reject("image", f"decoder failed: {type(exc).__name__}: {exc}")
            return
        stamp = stamp_seconds(msg.header.stamp)
        if stamp > 0:
            self.status.camera_age_ms = 1000.0 * (now - stamp)
        if self._clock_check(clock_mismatch(now, stamp, self.max_clock_skew) if stamp > 0 else ""):
            return  # never usable as an observation: the camera watchdog is not fed
        self._frame = Frame(rgb, stamp if stamp > 0 else now)
        self.status.counters.frames += 1
        self._camera_watchdog.feed(now)

    def _clock_check(self, problem: str) -> bool:
        """Track the frame clock; True while frames are unusable (the reason is then shown)."""
        if problem and not self._clock_problem:
            self.status.counters.clock_mismatches += 1
            self.get_logger().error(f"frames not used: {problem}")
        elif self._clock_problem and not problem:
            self.get_logger().info("camera stamps match the node clock again")
            if self.status.reason == self._clock_problem:
                self.status.reason = ""
        self._clock_problem = problem
        if problem and self.status.state in (NavState.IDLE, NavState.WAITING_FOR_CAMERA):
            self.status.reason = problem  # what an operator sees before sending, or while held
        return bool(problem)

    def _on_query(self, msg: String) -> None:
        frame = self._frame
        refusal = self._desk.ask(msg.data, self.now(), None if frame is None else frame.rgb,
                                 0.0 if frame is None else frame.stamp)
        if refusal is not None:
            self.get_logger().info(f"question refused: {refusal['refused']}")
            self._publish_desk(("answer", refusal))

    def _publish_desk(self, message: tuple[str, dict[str, Any]] | None) -> None:
        if message is not None:
            kind, body = message
            self._desk_pubs[kind].publish(String(data=json.dumps(body)))
        c = self.status.counters
        c.queries_answered, c.queries_refused, c.progress_reports = (self._desk.answered, self._desk.refused,
                                                                     self._desk.reports)

    def _on_instruction(self, raw: bytes) -> None:
        try:
            text = decode_instruction(bytes(raw), self.max_instruction_chars)
        except InstructionError as exc:
            self._reject("instruction", str(exc))
            return
        self._start_episode(text)

    def _reject(self, kind: str, reason: str) -> None:
        counters = self.status.counters
        if kind == "image":
            counters.rejected_images += 1
        else:
            counters.rejected_instructions += 1
        self.status.last_rejection = f"{kind}: {reason}"[:300]
        if kind == "image":  # a broken camera can flood: throttled (rclpy fixes a call site's filters)
            self.get_logger().warning(f"rejected image: {reason}", throttle_duration_sec=5.0)
        else:
            self.get_logger().warning(f"rejected instruction: {reason}")

    def _on_cancel(self, _msg: Empty) -> None:
        if self._phase is not Phase.IDLE:
            self.status.counters.cancels += 1
            self._end_episode(NavState.ABORTED, "cancelled")

    def _on_odom(self, msg: Odometry) -> None:
        self._odom = odom_pose(msg)
        if not self._origin_from_odom and self._phase is not Phase.IDLE:
            self._origin = self._odom  # odometry arrived after the episode began: fence around where we are
            self._origin_from_odom = True

    # ---------------------------------------------------------------- episode life cycle

    def _start_episode(self, instruction: str) -> None:
        """A new instruction always starts a clean episode, even mid-flight (motion stops at once)."""
        self._worker.abandon()
        self._call = None
        self._motion = None
        self._hold_now()
        self._buffer.clear()
        self._repetition.reset()
        self._reset_pending = True
        self._executed = []
        self._instruction = instruction
        self._invalid_streak = 0
        self._pose = self._odom or Pose(0.0, 0.0, self.start_altitude, 0.0)
        self._origin = self._pose
        self._origin_from_odom = self._odom is not None
        now = self.now()
        self._frame_after = now
        self._camera_watchdog.last = None
        self._camera_watchdog.arm(now)
        self._phase = Phase.WAIT_FRAME
        self.status.new_episode(instruction)
        self._desk.drop_progress()
        self.get_logger().info(f"episode {self.status.episode_id}: {instruction[:120]!r}")
        self._report()

    def _end_episode(self, state: NavState, reason: str) -> None:
        self._worker.abandon()
        self._call = None
        self._motion = None
        self._hold_now()
        self._phase = Phase.IDLE
        self.status.set(state, reason)
        log = self.get_logger().info if state is NavState.STOPPED else self.get_logger().warning
        log(f"episode {self.status.episode_id} {state.value}: {reason} after {self.status.episode_step} steps")
        self._report()

    def _hold_now(self) -> None:
        """Zero velocity right away, not at the next control tick."""
        self.output.send((0.0, 0.0, 0.0), 0.0, self.get_clock().now().to_msg())

    def _interrupt(self, now: float) -> None:
        """Stop whatever the episode is doing (motion, decision) and wait for a fresh frame.

        A plan cut short is accounted as far as it was flown (dead-reckoned pose, whole steps)
        and the rest is discarded: the next decision is made on a frame taken after this moment.
        """
        if self._motion is not None:
            flown, steps = flown_so_far(self._motion.segments, max(0.0, now - self._motion_start))
            for primitive in flown:
                self._pose = predict(self._pose, primitive)
            self.status.episode_step += len(steps)
            self._repetition.update(steps)
            self._motion = None
            self._hold_now()
        if self._phase is Phase.DECIDING:
            self._worker.abandon()
            self._call = None
        if self._phase is not Phase.IDLE:
            self._phase = Phase.WAIT_FRAME
            self._frame_after = now

    # ---------------------------------------------------------------- the control loop

    def _control_tick(self) -> None:
        now = self.now()
        self.status.counters.late_decisions = self._worker.late_results
        self._publish_desk(self._desk.collect(self._worker, now))
        command: tuple[Vec3, float] | None = None
        if not self._output_ready(now):
            pass
        elif self._phase is not Phase.IDLE and self._camera_lost(now):
            pass
        elif self._phase is Phase.MOVING:
            command = self._fly(now)
        elif self._phase is Phase.WAIT_FRAME:
            self._await_frame(now)
        elif self._phase is Phase.DECIDING:
            self._poll_decision(now)
        self._desk.dispatch(self._worker)  # after navigation had its turn at the policy thread
        linear, yaw_rate = clamp_command(*command, self.limits) if command else ((0.0, 0.0, 0.0), 0.0)
        self.output.send(linear, yaw_rate, self.get_clock().now().to_msg())
        if self.status.signature() != self._last_signature:
            self._report()

    def _output_ready(self, now: float) -> bool:
        """False while the vehicle cannot be commanded (no heartbeat, or not armed in OFFBOARD):
        nothing moves, and a plan in flight is dropped — open-loop timing no longer holds — and
        re-decided from a frame taken after the vehicle is back."""
        problem = self.output.not_ready()
        if problem == self._output_problem:
            return not problem
        previous, self._output_problem = self._output_problem, problem
        if problem:
            if problem == LINK_LOST and self._output_was_ready:  # not counted before the vehicle was first heard
                self.status.counters.link_losses += 1
            self.get_logger().warning(f"{problem}: holding")
            self._interrupt(now)
            if not self.status.terminal:
                self.status.set(NavState.HOLDING, problem)
            return False
        self._output_was_ready = True
        self.get_logger().info(f"vehicle ready again ({previous} cleared)")
        if self.status.reason == previous:
            self.status.set(NavState.NAVIGATING if self._phase is not Phase.IDLE else NavState.IDLE)
        self._frame_after = now
        return True

    def _camera_lost(self, now: float) -> bool:
        if not self._camera_watchdog.expired(now):
            return False
        if self.status.state is not NavState.WAITING_FOR_CAMERA:
            self.status.counters.camera_timeouts += 1
            self._interrupt(now)
            self.status.set(NavState.WAITING_FOR_CAMERA, self._clock_problem or
                            f"no valid camera frame for {self._camera_watchdog.timeout:g} s")
            self.get_logger().warning("camera watchdog expired: holding")
        return True

    def _fly(self, now: float) -> tuple[Vec3, float] | None:
        assert self._motion is not None
        if now < self._motion_start:
            return None  # holding until the fixed decision latency has passed
        breach = fence_violation(self._origin, self._odom, self.limits, self.fence_tolerance) if self._odom else ""
        if breach:
            self.status.counters.fence_breaches += 1
            self._end_episode(NavState.ABORTED, f"geofence breached in flight: {breach}")
            return None
        command = self._motion.command(now, self.period)
        if command is None:
            self._motion_done(now)
        return command

    def _await_frame(self, now: float) -> None:
        frame = self._frame
        if frame is None or frame.stamp < self._frame_after:
            return
        if self.status.state is NavState.WAITING_FOR_CAMERA:
            self.status.set(NavState.NAVIGATING)
        try:
            self._buffer.add(downscale(frame.rgb, self.keyframe_size), frame.stamp)
        except ValueError as exc:  # stamp went backwards (clock reset, bag loop): wait for a newer one
            self.get_logger().warning(f"frame not used: {exc}", throttle_duration_sec=5.0)
            self._frame_after = now
            return
        self._frames = self._buffer.sample()
        self._observed_at = frame.stamp
        self._submit(now)

    def _submit(self, now: float) -> None:
        self._decision_started = now
        self._phase = Phase.DECIDING
        self._start_call()

    def _start_call(self) -> None:
        """Hand the decision to the worker; it stays pending while an abandoned call still runs."""
        self._call = self._worker.submit(self._decide, self._frames, self._instruction, list(self._executed),
                                         self._reset_pending)
        if self._call is not None:
            self._reset_pending = False

    def _decide(self, frames: list[np.ndarray], instruction: str, previous: list[str], reset: bool) -> Any:
        """Runs on the worker thread: reset and decide can never overlap."""
        if reset:
            self.policy.reset()
        return self.policy.decide(frames, instruction, previous)

    def _poll_decision(self, now: float) -> None:
        if self._call is None:
            self._start_call()
        call = self._call
        latency = now - self._decision_started
        if call is None or not call.done.is_set():
            if latency > self.decision_timeout:
                self.status.counters.decision_timeouts += 1
                self._worker.abandon()
                self._call = None
                self._retry(f"decision exceeded decision_timeout {self.decision_timeout:g} s", now)
            return
        self._worker.take()
        self._call = None
        self.status.decision_latency_ms = 1000.0 * latency
        if call.error is not None:  # a policy bug or a model failure must not kill the node
            self.status.counters.policy_errors += 1
            self._retry(f"policy error: {type(call.error).__name__}: {call.error}", now)
            return
        self._handle_text(call.value, now)

    def _handle_text(self, text: Any, now: float) -> None:
        shown = text if isinstance(text, str) else repr(text)
        self._action_pub.publish(String(data=shown[:2000]))
        try:
            plan = parse_action(text, self.space, max_primitives=self.limits.max_primitives)
        except ActionParseError as exc:
            self.status.counters.parse_failures += 1
            if self.fallback is None:
                self._retry(f"unparseable model output ({exc.reason}): {shown[:80]!r}", now)
                return
            plan = [self.fallback]
        # At the step limit the plan is cut, not refused (a refusal would re-ask the same frames and
        # abort); _motion_done then force-stops, as the AirVLN benchmark ends an episode.
        plan = plan[:max(1, self.limits.max_episode_steps - self.status.episode_step)]
        pose = self._odom or self._pose
        refusal = check_plan(self._origin, pose, plan, self.limits, self.status.episode_step)
        if refusal:
            self.status.counters.geofence_refusals += 1
            self._retry(refusal, now)
            return
        self._invalid_streak = 0
        self.status.counters.decisions += 1
        self._desk.report_progress(self._frames, self._instruction, self.status.episode_id,
                                   self.status.episode_step, now)
        self.status.last_action = shown[:200]
        self.status.set(NavState.NAVIGATING)
        self._plan = plan
        self._pose = pose
        self._motion = PrimitiveExecutor(primitives_to_segments(plan, self.speeds))
        self._motion_start = max(now, self._observed_at + self.fixed_latency) if self.fixed_latency > 0 else now
        self._motion.start(self._motion_start)
        self._phase = Phase.MOVING
        if self._motion.done:  # a bare "stop" has no motion
            self._motion_done(now)

    def _retry(self, reason: str, now: float) -> None:
        """Hold and decide again on the same frames, at most `max_decision_retries` times."""
        self._invalid_streak += 1
        self.get_logger().warning(f"holding: {reason} (attempt {self._invalid_streak})")
        if self._invalid_streak > self.max_retries:
            self._end_episode(NavState.ABORTED, f"{self._invalid_streak} failed decisions; last: {reason}")
            return
        self.status.set(NavState.HOLDING, reason)
        self._submit(now)

    def _motion_done(self, now: float) -> None:
        moving = []
        for primitive in self._plan:
            if primitive.name == "stop":
                break
            moving.append(primitive)
            self._pose = predict(self._pose, primitive)
        self._motion = None
        self.status.episode_step += len(moving)
        if moving:  # as `aeroact-eval` records it, so the prompt matches training's
            self._executed.append(action_text(moving[0].name, len(moving), self.space))
        if len(moving) < len(self._plan):
            self._end_episode(NavState.STOPPED, "policy chose stop")
            return
        forced = self._repetition.update([p.name for p in moving])
        if not forced and self.status.episode_step >= self.limits.max_episode_steps:
            forced = f"reached max_episode_steps {self.limits.max_episode_steps}"
        if forced:
            self.status.counters.forced_stops += 1
            self._end_episode(NavState.STOPPED, f"forced stop: {forced}")
            return
        self._frame_after = now + self.settle_time
        self._phase = Phase.WAIT_FRAME

    # ---------------------------------------------------------------- reporting

    def _report(self) -> None:
        self.status.stamp = self.now()
        if self.status.stamp == 0.0:
            self._clock_check(NO_CLOCK)
        elif self._clock_problem == NO_CLOCK:
            self._clock_check("")
        self._last_signature = self.status.signature()
        self._state_pub.publish(String(data=self.status.to_json()))
        level = {NavState.ABORTED: DiagnosticStatus.ERROR, NavState.HOLDING: DiagnosticStatus.WARN,
                 NavState.WAITING_FOR_CAMERA: DiagnosticStatus.WARN}.get(self.status.state, DiagnosticStatus.OK)
        if self._clock_problem:
            level = max(level, DiagnosticStatus.WARN)
        values = [KeyValue(key=k, value=str(v)) for k, v in vars(self.status.counters).items()]
        values += [KeyValue(key="episode_step", value=str(self.status.episode_step)),
                   KeyValue(key="decision_latency_ms", value=f"{self.status.decision_latency_ms:.1f}"),
                   KeyValue(key="camera_age_ms", value=f"{self.status.camera_age_ms:.1f}"),
                   KeyValue(key="clock", value=self._clock_problem or "ok")]
        diag = DiagnosticArray()
        diag.header.stamp = self.get_clock().now().to_msg()
        diag.status = [DiagnosticStatus(level=level, name="aeroact_ros: navigator", hardware_id="aeroact",
                                        message=f"{self.status.state.value} {self.status.reason}".strip(),
                                        values=values)]
        self._diag_pub.publish(diag)

    def destroy_node(self) -> None:
        self._worker.shutdown()
        self.output.close()
        super().destroy_node()


def main(args: Sequence[str] | None = None) -> None:
    """Entry point `navigator` (ROS arguments, e.g. --ros-args --params-file config/navigator.yaml)."""
    run_node(Navigator, args)


if __name__ == "__main__":
    main(sys.argv)
