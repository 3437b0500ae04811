"""The `navigator` node: camera + instruction -> AeroAct policy -> primitives -> cmd_vel / MAVLink.

A thin ROS shell over `episode.EpisodeController`, the loop `aeroact-eval` flies too:
callbacks decode and hand over, the policy runs on one worker thread, and a fixed-rate control
timer on the node clock ticks the controller and publishes its command, or a zero-velocity
hold whenever it is not flying a decision.
"""
from __future__ import annotations

import json
import sys
from typing import Any, Callable, Sequence

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import Empty, String

from aeroact_ros.episode import EpisodeController, episode_settings
from aeroact_ros.executor import Speeds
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
from aeroact_ros.outputs import make_output
from aeroact_ros.parameters import PARAMETERS, descriptor
from aeroact_ros.policy import Policy, load_policy, read_provenance
from aeroact_ros.queries import DeskSettings, QueryDesk
from aeroact_ros.safety import Pose, clamp_command
from aeroact_ros.state import NavState
from aeroact_ros.worker import DecisionWorker, ThreadDecider
from msg_adapters.frames import quaternion_to_yaw
from msg_adapters.image import ImageError, compressed_to_rgb, image_to_rgb
from msg_adapters.stamps import stamp_seconds

LEVELS = {NavState.ABORTED: DiagnosticStatus.ERROR, NavState.HOLDING: DiagnosticStatus.WARN,
          NavState.WAITING_FOR_CAMERA: DiagnosticStatus.WARN}


def odom_pose(msg: Odometry) -> Pose:
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    return Pose(float(p.x), float(p.y), float(p.z), quaternion_to_yaw((q.w, q.x, q.y, q.z)))


class Navigator(Node):
    """AeroAct navigator. `policy` overrides the `policy` parameter (tests inject scripted ones)."""

    def __init__(self, policy: Policy | None = None, **node_kwargs: Any) -> None:
        super().__init__("navigator", **node_kwargs)
        # All read once here: read_only, so `ros2 param set` is refused rather than ignored.
        for name, (default, description) in PARAMETERS.items():
            self.declare_parameter(name, default, descriptor(name, default, description))
        p = {name: self.get_parameter(name).value for name in PARAMETERS}
        self.settings = episode_settings(p, read_provenance(p["policy"]))
        self.limits = self.settings.limits
        if self.settings.speeds != (requested := Speeds(p["linear_speed"], p["vertical_speed"], p["yaw_rate_deg"])):
            self.get_logger().warning(f"speeds {requested} exceed the clamps; flying {self.settings.speeds}")
        self.max_instruction_chars = p["max_instruction_chars"]
        self.max_image_pixels = p["max_image_pixels"]

        self._worker = DecisionWorker()
        self.policy = policy if policy is not None else self._load_policy(p)
        self.controller = EpisodeController(self.settings, ThreadDecider(self._worker, self.policy), log=self._log)
        self.status = self.controller.status
        self._desk = QueryDesk(DeskSettings(p["queries_enabled"], p["query_min_period"], p["query_max_frame_age"],
                                            progress=p["progress_enabled"],
                                            progress_min_period=p["progress_min_period"]), self.policy)
        self.output = make_output(self, p)
        self._last_signature = ""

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
            self.create_subscription(Odometry, p["odom_topic"], lambda m: self.controller.on_odom(odom_pose(m)), 10)
        self._action_pub = self.create_publisher(String, ACTION, 10)
        self._state_pub = self.create_publisher(String, STATE, LATCHED_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, 10)
        self._desk_pubs = {"answer": self.create_publisher(String, ANSWER, 10),
                           "progress": self.create_publisher(String, PROGRESS, 10)}
        self.create_timer(self.settings.control_period, self._control_tick)
        # Reports on the steady clock: under use_sim_time without /clock the node clock stands
        # still and node-clock timers never fire, and then the state is what says why.
        self.create_timer(1.0 / p["state_rate"], self._report, clock=Clock(clock_type=ClockType.STEADY_TIME))
        shown = p["policy"] if policy is None else type(policy).__name__
        self.get_logger().info(f"navigator ready: policy={shown!r} space={self.settings.space} output={p['output']}"
                               f" K={self.settings.num_frames} history={self.settings.history}")

    def _load_policy(self, p: dict[str, Any]) -> Policy:
        import torch

        if p["num_threads"] > 0:
            torch.set_num_threads(p["num_threads"])
        if p["policy"] == "expert":
            # Tests/evaluation only: the sim's planner on the true pose from odom, so a closed
            # loop through ROS is checked (timing, frames of reference) independently of a model.
            def pose() -> tuple[float, float, float, float] | None:
                odom = self.controller.odom
                return None if odom is None else (odom.x, odom.y, odom.z, odom.yaw)

            return load_policy("expert", split=p["expert_split"], seed=p["expert_seed"],
                               episode_index=p["expert_episode_index"], space=self.settings.space, pose=pose)
        return load_policy(p["policy"], space=self.settings.space)

    def now(self) -> float:
        return node_seconds(self)

    def _log(self, level: str, message: str, repeats: bool = False) -> None:
        # One call per severity: rclpy fixes a call site's severity and filters on first use.
        logger = self.get_logger()
        if repeats:  # e.g. a looping bag's stamps going back, at camera rate
            logger.warning(message, throttle_duration_sec=5.0)
        elif level == "error":
            logger.error(message)
        elif level == "warning":
            logger.warning(message)
        else:
            logger.info(message)

    # ---------------------------------------------------------------- callbacks (decode and hand over)

    def _decode_raw(self, msg: Image) -> np.ndarray:
        return image_to_rgb(msg, self.max_image_pixels)

    def _decode_compressed(self, msg: CompressedImage) -> np.ndarray:
        return compressed_to_rgb(msg, self.max_image_pixels)

    def _on_image(self, msg: Any, decode: Callable[[Any], np.ndarray]) -> None:
        try:
            rgb = decode(msg)
        except ImageError as exc:
            self._reject("image", str(exc))
            return
        except Exception as exc:  # a decoder bug on hostile bytes must not kill the node either
            self._reject("image", f"decoder failed: {type(exc).__name__}: {exc}")
            return
        self.controller.on_frame(rgb, stamp_seconds(msg.header.stamp), self.now())

    def _reject(self, kind: str, reason: str) -> None:
        self.controller.reject(kind, reason)
        if kind == "image":  # a broken camera can flood: throttled (rclpy fixes a call site's filters)
            self.get_logger().warning(f"rejected image: {reason}", throttle_duration_sec=5.0)
        else:
            self.get_logger().warning(f"rejected instruction: {reason}")

    def _on_instruction(self, raw: bytes) -> None:
        try:
            text = decode_instruction(bytes(raw), self.max_instruction_chars)
        except InstructionError as exc:
            self._reject("instruction", str(exc))
            return
        self.controller.start(text, self.now())
        self._hold_now()
        self._desk.drop_progress()
        self._report()

    def _on_cancel(self, _msg: Empty) -> None:
        if self.controller.cancel(self.now()):
            self._hold_now()
            self._report()

    def _on_query(self, msg: String) -> None:
        frame = self.controller.frame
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

    def _hold_now(self) -> None:
        """Zero velocity right away, not at the next control tick."""
        self.output.send((0.0, 0.0, 0.0), 0.0, self.get_clock().now().to_msg())

    # ---------------------------------------------------------------- the control loop

    def _control_tick(self) -> None:
        now = self.now()
        self._publish_desk(self._desk.collect(self._worker, now))
        tick = self.controller.tick(now, self.output.not_ready())
        for decision in tick.decisions:
            self._action_pub.publish(String(data=decision.text[:2000]))
            self._count_climbs()
            if decision.accepted:
                self._desk.report_progress(self.controller.sample, self.controller.instruction,
                                           self.status.episode_id, self.status.episode_step, now)
        self._desk.dispatch(self._worker)  # after navigation had its turn at the policy thread
        linear, yaw_rate = clamp_command(*tick.command, self.limits) if tick.command else ((0.0, 0.0, 0.0), 0.0)
        self.output.send(linear, yaw_rate, self.get_clock().now().to_msg())
        if self.status.signature() != self._last_signature:
            self._report()

    def _count_climbs(self) -> None:
        """Mirror the policy's own changes to the model's moves in the counters, with a log line for each:
        the clearance head's climbs (`AeroActPolicy.climbs_instead`) and the climbs cut at the part's
        stated height (`AeroActPolicy.climbs_capped`). The action published is the changed one."""
        self._mirror("clearance_climbs", getattr(self.policy, "climbs_instead", 0), "warning",
                     "clearance head: the model's forward move is blocked ahead; climbing one step instead")
        self._mirror("capped_climbs", getattr(self.policy, "climbs_capped", 0), "info",
                     "height cap: the model's climb or descent would pass the height the instruction states; "
                     "flying to that height instead")

    def _mirror(self, counter: str, count: int, level: str, what: str) -> None:
        """Set `counter` to the policy's `count` when it has grown, logging `what` once for the change."""
        if count > getattr(self.status.counters, counter):
            self._log(level, f"{what} ({count} so far)")
            setattr(self.status.counters, counter, count)

    # ---------------------------------------------------------------- reporting

    def _report(self) -> None:
        self.status.stamp = self.now()
        self.controller.on_clock(self.status.stamp)
        self._last_signature = self.status.signature()
        self._state_pub.publish(String(data=self.status.to_json()))
        problem = self.controller.clock_problem
        level = max(LEVELS.get(self.status.state, DiagnosticStatus.OK),
                    DiagnosticStatus.WARN if problem else DiagnosticStatus.OK)
        values = [KeyValue(key=k, value=str(v)) for k, v in vars(self.status.counters).items()]
        values += [KeyValue(key="episode_step", value=str(self.status.episode_step)),
                   KeyValue(key="decision_latency_ms", value=f"{self.status.decision_latency_ms:.1f}"),
                   KeyValue(key="camera_age_ms", value=f"{self.status.camera_age_ms:.1f}"),
                   KeyValue(key="clock", value=problem or "ok")]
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
