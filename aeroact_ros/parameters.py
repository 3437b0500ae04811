"""The navigator's parameters: name -> (default, description), their ranges, their descriptors.

docs/ros.md lists them for users; `episode.episode_settings` reads the ones the episode loop
uses by these names, so the node and `aeroact-eval` configure the loop the same way.
"""
from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

# name -> (default, description); the type comes from the default.
PARAMETERS: dict[str, tuple[Any, str]] = {
    "policy": ("embedded", "Policy spec for aeroact_ros.policy.load_policy: 'embedded', a model directory, "
                           "the baselines 'random' / 'action-sampling', or 'expert' (privileged sim planner, "
                           "tests only; needs odom and expert_* parameters)"),
    "action_space": ("aerialvln", "Action space the model's text is parsed in: aerialvln | openfly"),
    "num_frames": (0, "K: keyframes per decision; 0 = the checkpoint's (its PROVENANCE.json), 8 without one"),
    "history": ("", "Which keyframes a decision sees: uniform (AeroAct: K sampled, first and current kept) | fifo "
                    "(the last K) | current; '' = the checkpoint's (its PROVENANCE.json), uniform without one"),
    "keyframes": ("", "Which frames join the history: decisions (AeroAct's keyframe selection: the observation of "
                      "each decision) | primitives (also the frame after every primitive, the KS ablation); '' = "
                      "the checkpoint's (its PROVENANCE.json), decisions without one"),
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
    "fixed_decision_latency": (0.0, "If > 0: motion starts this many s after the observed frame's stamp, also when "
                                    "the decision took longer (that much motion is then not flown, and counted in "
                                    "latency_overruns), so timing depends on stamps only and replays are reproducible"),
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


def descriptor(name: str, default: Any, description: str, ranges: dict[str, tuple[float, float]] = RANGES,
               read_only: bool = True) -> ParameterDescriptor:
    """Read-only (read once at start) unless said otherwise, with the parameter's range when it is
    numeric (rclpy then refuses a value outside it, naming the parameter)."""
    d = ParameterDescriptor(description=description, read_only=read_only)
    if name in ranges:
        lo, hi = ranges[name]
        if isinstance(default, int) and not isinstance(default, bool):
            d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    return d
