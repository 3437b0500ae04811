"""The `sim_bridge` node: a kinematic UAV in a procedural city, flown by cmd_vel or MAVLink.

It owns simulated time: a wall-clock timer advances the sim by `1 / physics_rate` seconds per
tick, `real_time_factor` times faster than real time, and publishes `/clock`, so nodes on
`use_sim_time` (the navigator) see a consistent, faster-than-real-time world. Each tick it
integrates the latest velocity command with `UAV.integrate`; at `camera_rate` (sim Hz) it renders
and publishes the camera; the episode ends on the navigator's stop (its `/aeroact/state` turns
STOPPED or ABORTED), a collision, or `max_duration`, and the result goes to `/aeroact/sim/episode`.
"""
from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image
from std_msgs.msg import String

from aeroact_ros.interface import INSTRUCTION, LATCHED_QOS, SIM_EPISODE, SIM_PATH, STATE, run_node
from aeroact_ros.metrics import episode_metrics
from aeroact_ros.parameters import descriptor
from msg_adapters.frames import yaw_to_quaternion
from msg_adapters.image import rgb_to_image
from msg_adapters.stamps import stamp_seconds, time_msg
from msg_adapters.twist import twist_to_command
from sim_bridge.episodes import Episode, load_episode
from sim_bridge.render import Camera, Renderer
from sim_bridge.uav import UAV, CollisionWorld, UAVState
from sim_bridge.world import Scene

Vec3 = tuple[float, float, float]
_ZERO: tuple[Vec3, float] = ((0.0, 0.0, 0.0), 0.0)
#: ROS treats time 0 as "unset": sim time starts here.
SIM_T0 = 1.0

#: Parameters that can change at run time: setting one loads that episode.
RELOADABLE = ("split", "seed", "episode_index")
PARAMETERS: dict[str, tuple[Any, str]] = {
    "split": ("val_unseen", "Episode split: train | val_seen | val_unseen"),
    "seed": (0, "Episode generation seed"),
    "episode_index": (0, "Index of the episode in (split, seed); setting it at runtime loads that episode"),
    "publish_instruction": (True, "Publish the episode instruction on /aeroact/instruction (latched)"),
    "mavlink_url": ("", "MAVLink vehicle endpoint, e.g. udpin:127.0.0.1:14550 ('' = off, fly cmd_vel)"),
    "mavlink_require_offboard": (False, "The MAVLink vehicle follows setpoints only when armed and in OFFBOARD"),
    "real_time_factor": (1.0, "Sim seconds per wall second (the sim runs slower if the CPU cannot keep up)"),
    "physics_rate": (20.0, "Sim Hz of integration and /clock"),
    "camera_rate": (5.0, "Sim Hz of camera/image_raw"),
    "odom_rate": (10.0, "Sim Hz of odom and /aeroact/sim/path"),
    "image_width": (224, "Camera width in pixels"),
    "image_height": (224, "Camera height in pixels"),
    "hfov_deg": (90.0, "Camera horizontal field of view"),
    "uav_radius": (1.0, "Collision radius of the UAV, m"),
    "cmd_timeout": (0.5, "Sim s after the last velocity command before the UAV holds"),
    "lockstep": (False, "Advance sim time only once a cmd_vel stamped at the current sim time arrived (a navigator "
                        "with use_sim_time and control_rate = physics_rate answers every /clock tick): the closed "
                        "loop is then deterministic, whatever the CPU load, and flies exactly what aeroact-eval "
                        "flies; real_time_factor becomes an upper bound"),
    "lockstep_timeout": (2.0, "Wall s a lockstep tick waits for its cmd_vel before it goes on with the last command "
                              "(no navigator yet, or a stalled one; counted in the log)"),
    "max_duration": (900.0, "Sim s after which the episode ends as a timeout"),
    "path_spacing": (5.0, "m between recorded path points while moving (rest poses are always recorded)"),
    "success_radius": (20.0, "Success radius for the episode metrics, m"),
}

#: Ranges of the numeric parameters (node and AirSim bridge).
RANGES: dict[str, tuple[float, float]] = {
    "seed": (0, 1 << 30), "episode_index": (0, 1 << 30), "real_time_factor": (0.01, 1000.0),
    "physics_rate": (1.0, 1000.0), "camera_rate": (0.1, 1000.0), "odom_rate": (0.1, 1000.0),
    "image_width": (8, 4096), "image_height": (8, 4096), "hfov_deg": (10.0, 160.0), "uav_radius": (0.0, 100.0),
    "cmd_timeout": (0.0, 1e9), "lockstep_timeout": (0.01, 3600.0), "max_duration": (1.0, 1e7),
    "path_spacing": (0.01, 1000.0), "success_radius": (0.1, 10000.0), "airsim_port": (1, 65535),
    "airsim_timeout": (0.01, 600.0),
}


@dataclass
class Command:
    linear: Vec3
    yaw_rate: float
    t: float  # sim time it arrived
    stamp: float = 0.0  # its header stamp (sim time the sender computed it for)


class EpisodeRun:
    """One flown episode: the UAV, its recorded path and how it ended (pure, no ROS)."""

    def __init__(self, world: CollisionWorld, episode: Episode, radius: float, path_spacing: float, t0: float) -> None:
        """world: what the UAV collides with (the scene; nothing when the simulator reports collisions)."""
        self.episode = episode
        self.uav = UAV(world, UAVState(np.array(episode.start_position, dtype=float), episode.start_yaw), radius)
        self.path: list[tuple[float, float, float]] = [self.position]
        self.path_spacing = path_spacing
        self.t0 = t0
        self.end_reason = ""  # "" while running, then stop | aborted | collision | timeout
        self.end_detail = ""
        self._moving = False

    @property
    def position(self) -> tuple[float, float, float]:
        x, y, z = self.uav.state.position
        return float(x), float(y), float(z)

    @property
    def done(self) -> bool:
        return bool(self.end_reason)

    def step(self, linear: Vec3, yaw_rate: float, dt: float) -> None:
        """Integrate one tick and record the path: rest poses, and every `path_spacing` metres."""
        moving = any(abs(v) > 1e-9 for v in (*linear, yaw_rate))
        if moving:
            if self.uav.integrate(linear, yaw_rate, dt):
                self.end("collision", f"collided at {self.position}")
            elif math.dist(self.position, self.path[-1]) >= self.path_spacing:
                self.path.append(self.position)
        elif self._moving:
            self.path.append(self.position)  # motion just ended: the pose the step led to
        self._moving = moving

    def end(self, reason: str, detail: str = "") -> None:
        if not self.done:
            self.end_reason, self.end_detail = reason, detail
            if self.path[-1] != self.position:
                self.path.append(self.position)

    def result(self, t_now: float, success_radius: float) -> dict[str, Any]:
        metrics = episode_metrics(self.path, self.episode.reference_path, self.episode.goal, success_radius)
        metrics["collision"] = float(self.uav.collided)
        return {
            "episode_id": self.episode.episode_id, "split": self.episode.split,
            "instruction": self.episode.instruction, "end_reason": self.end_reason, "detail": self.end_detail,
            "sim_duration": t_now - self.t0, "metrics": metrics, "path": self.path,
            "reference_path": [list(p) for p in self.episode.reference_path], "goal": list(self.episode.goal),
        }


class SimBridge(Node):
    """Our city: the UAV integrates cmd_vel (or MAVLink setpoints) against the scene, frames come
    from `Renderer`. `airsim_bridge.AirSimBridge` keeps all of it but asks an AirSim server for
    the frames and collisions (the `_world`, `_started`, `_moved` and `_frame` hooks)."""

    NODE_NAME = "sim_bridge"
    PARAMETERS = PARAMETERS

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(self.NODE_NAME, **node_kwargs)
        for name, (default, description) in self.PARAMETERS.items():
            self.declare_parameter(name, default, descriptor(name, default, description, RANGES,
                                                             read_only=name not in RELOADABLE))
        p = {name: self.get_parameter(name).value for name in self.PARAMETERS}
        self.p = p
        self.dt = 1.0 / p["physics_rate"]
        self.sim_t = SIM_T0
        self._ticks = 0  # sim_t = SIM_T0 + ticks * dt exactly, so /clock lands on the navigator's timer
        self._waiting_since: float | None = None  # wall time a lockstep tick began to wait
        self.lockstep_misses = 0
        self._camera = Camera(p["image_width"], p["image_height"], p["hfov_deg"])
        self._next_camera = self.sim_t
        self._next_odom = self.sim_t
        self._command: Command | None = None
        self._navigator_active = False
        self._reload = True
        self.run: EpisodeRun | None = None
        self._renderer: Renderer | None = None
        self._scene: Scene | None = None

        self._clock_pub = self.create_publisher(Clock, "/clock", 10)
        self._image_pub = self.create_publisher(Image, "camera/image_raw", qos_profile_sensor_data)
        self._odom_pub = self.create_publisher(Odometry, "odom", 10)
        self._path_pub = self.create_publisher(Path, SIM_PATH, 10)
        self._episode_pub = self.create_publisher(String, SIM_EPISODE, LATCHED_QOS)
        self._instruction_pub = self.create_publisher(String, INSTRUCTION, LATCHED_QOS)
        self.create_subscription(TwistStamped, "cmd_vel", self._on_cmd_vel, 10)
        self.create_subscription(String, STATE, self._on_navigator_state, 10)
        self.vehicle = self._make_vehicle(p["mavlink_url"], p["mavlink_require_offboard"])
        self.add_on_set_parameters_callback(self._on_set_parameters)
        # Wall-clock timer: this node is the clock source, so it must not follow /clock itself.
        self.create_timer(self.dt / p["real_time_factor"], self._tick)

    def _make_vehicle(self, url: str, require_offboard: bool) -> Any:
        if not url:
            return None
        from sim_bridge.mavlink_vehicle import MavlinkVehicle

        return MavlinkVehicle(url, self.get_logger(), require_offboard=require_offboard)

    # ---------------------------------------------------------------- inputs

    def _on_cmd_vel(self, msg: TwistStamped) -> None:
        linear, yaw_rate = twist_to_command(msg)
        if all(math.isfinite(v) for v in (*linear, yaw_rate)):
            self._command = Command(linear, yaw_rate, self.sim_t, stamp_seconds(msg.header.stamp))
        else:
            self.get_logger().warning("ignored non-finite cmd_vel", throttle_duration_sec=5.0)

    def _on_navigator_state(self, msg: String) -> None:
        """The navigator's STOPPED/ABORTED ends the episode: it is the one explicit end signal that
        works for every output (twist or MAVLink), unlike inferring a stop from zero velocity."""
        try:
            state = json.loads(msg.data)["state"]
        except (ValueError, KeyError, TypeError):
            self.get_logger().warning("unreadable /aeroact/state message", throttle_duration_sec=5.0)
            return
        if self.run is None or self.run.done:
            return
        if state in ("NAVIGATING", "HOLDING", "WAITING_FOR_CAMERA"):
            self._navigator_active = True  # a latched STOPPED from an earlier episode must not end this one
        elif state in ("STOPPED", "ABORTED") and self._navigator_active:
            self._finish("stop" if state == "STOPPED" else "aborted", state)

    def _on_set_parameters(self, params: list) -> SetParametersResult:
        """The episode selection loads that episode; the other parameters are read_only (read once
        at start), so rclpy refuses to change them instead of this node silently ignoring them."""
        for param in params:
            if param.name in RELOADABLE:
                self.p[param.name] = param.value
                self._reload = True
        return SetParametersResult(successful=True)

    # ---------------------------------------------------------------- the sim loop

    def _load(self) -> None:
        self._reload = False
        scene, episode = load_episode(self.p["split"], self.p["seed"], self.p["episode_index"])
        self._scene = scene
        self.run = EpisodeRun(self._world(scene), episode, self.p["uav_radius"], self.p["path_spacing"], self.sim_t)
        self._started(self.run)
        self._command = None
        self._navigator_active = False
        self._next_camera = self.sim_t
        if self.vehicle is not None:
            self.vehicle.reset(self.run.uav.state)
        self.get_logger().info(f"episode {episode.episode_id}: {episode.instruction[:100]!r}")
        if self.p["publish_instruction"]:
            self._instruction_pub.publish(String(data=episode.instruction))

    def _current_command(self) -> tuple[Vec3, float]:
        if self.vehicle is not None:
            return self.vehicle.command()
        command = self._command
        if command is None or self.sim_t - command.t > self.p["cmd_timeout"]:
            return _ZERO
        return command.linear, command.yaw_rate

    def _lockstep_wait(self) -> bool:
        """True while this tick's cmd_vel (stamped at the current sim time) has not arrived yet."""
        command = self._command
        if command is not None and abs(command.stamp - self.sim_t) < 0.5 * self.dt:
            self._waiting_since = None
            return False
        now = time.monotonic()
        if self._waiting_since is None:
            self._waiting_since = now
        if now - self._waiting_since < self.p["lockstep_timeout"]:
            return True
        self._waiting_since = None
        self.lockstep_misses += 1
        self.get_logger().warning(f"lockstep: no cmd_vel for sim time {self.sim_t:.2f} within "
                                  f"{self.p['lockstep_timeout']:g} s wall ({self.lockstep_misses} so far)",
                                  throttle_duration_sec=5.0)
        return False

    def _tick(self) -> None:
        if self._reload:
            self._load()
        run = self.run
        assert run is not None
        if self.p["lockstep"] and not run.done and self._lockstep_wait():
            return
        self._ticks += 1
        self.sim_t = SIM_T0 + self._ticks * self.dt
        stamp = time_msg(self.sim_t)
        self._clock_pub.publish(Clock(clock=stamp))
        linear, yaw_rate = self._current_command() if not run.done else _ZERO
        if not run.done:
            run.step(linear, yaw_rate, self.dt)
            self._moved(run)
            if run.done:
                self._publish_result()
            elif self.sim_t - run.t0 > self.p["max_duration"]:
                self._finish("timeout", f"after {self.p['max_duration']:g} s")
        if self.vehicle is not None:
            self.vehicle.update(run.uav.state)
        if self.sim_t >= self._next_odom:
            self._next_odom += 1.0 / self.p["odom_rate"]
            self._publish_odom(stamp, linear, yaw_rate)
        if self.sim_t >= self._next_camera:
            self._next_camera += 1.0 / self.p["camera_rate"]
            frame = self._frame(run.uav.state)
            if frame is not None:
                self._image_pub.publish(rgb_to_image(frame, stamp, "camera"))

    # ---------------------------------------------------------------- the world (hooks)

    def _world(self, scene: Scene) -> CollisionWorld:
        """What the UAV collides with while it integrates the commands."""
        return scene

    def _started(self, run: EpisodeRun) -> None:
        """The episode was loaded: the UAV is at its start."""

    def _moved(self, run: EpisodeRun) -> None:
        """After each integration step."""

    def _frame(self, state: UAVState) -> np.ndarray | None:
        """The camera frame at `state` (None: none this tick)."""
        if self._renderer is None or self._renderer.scene is not self._scene:
            self._renderer = Renderer(self._scene, self._camera)
        return self._renderer.render(state.position, state.yaw)

    def _finish(self, reason: str, detail: str) -> None:
        assert self.run is not None
        self.run.end(reason, detail)
        self._publish_result()

    def _publish_result(self) -> None:
        assert self.run is not None
        result = self.run.result(self.sim_t, self.p["success_radius"])
        m = result["metrics"]
        self.get_logger().info(f"episode {result['episode_id']} ended ({result['end_reason']}): "
                               f"ne={m['ne']:.1f} m success={m['success']:.0f} ndtw={m['ndtw']:.2f}")
        self._episode_pub.publish(String(data=json.dumps(result)))

    def _publish_odom(self, stamp: Any, linear: Vec3, yaw_rate: float) -> None:
        assert self.run is not None
        state = self.run.uav.state
        odom = Odometry()
        odom.header.stamp, odom.header.frame_id, odom.child_frame_id = stamp, "map", "base_link"
        pose = odom.pose.pose
        pose.position.x, pose.position.y, pose.position.z = (float(v) for v in state.position)
        q = pose.orientation
        q.w, q.x, q.y, q.z = yaw_to_quaternion(state.yaw)
        odom.twist.twist.linear.x, odom.twist.twist.linear.y, odom.twist.twist.linear.z = linear
        odom.twist.twist.angular.z = yaw_rate
        self._odom_pub.publish(odom)
        path = Path()
        path.header.stamp, path.header.frame_id = stamp, "map"
        for x, y, z in [*self.run.path, self.run.position]:
            ps = PoseStamped()
            ps.header = path.header
            ps.pose.position.x, ps.pose.position.y, ps.pose.position.z = x, y, z
            path.poses.append(ps)
        self._path_pub.publish(path)

    def destroy_node(self) -> None:
        if self.vehicle is not None:
            self.vehicle.close()
        super().destroy_node()


def main(args: Sequence[str] | None = None) -> None:
    """Entry point `sim_bridge` (e.g. --ros-args --params-file config/sim_bridge.yaml)."""
    run_node(SimBridge, args)


if __name__ == "__main__":
    main(sys.argv)
