"""The `airsim_bridge` node: the navigator flies an AirSim world (AerialVLN's simulator) over ROS.

It is `sim_bridge` with the world moved into an AirSim RPC server (`pip install .[airsim]`):
the same episode bookkeeping, `/clock`, `odom` (ENU), `/aeroact/sim/episode` metrics and
navigator-state handling, but each camera frame is the server's uncompressed Scene image and
collisions are the server's.

- `airsim_mode: teleport` (AerialVLN's own evaluation): the bridge integrates the body velocity
  exactly as sim_bridge does and places the vehicle with `simSetVehiclePose(..., ignore_collision)`
  every physics tick; a collision is `simGetCollisionInfo().has_collided`.
- `airsim_mode: velocity`: a physics run; each tick sends `moveByVelocityBodyFrame` for two
  ticks' duration and reads the pose back from the server.

A server that fails (refused, timeout, wrong image, restart) never moves anything: the call is
logged (throttled), the tick holds, the frame is skipped — the navigator's camera watchdog then
holds the drone — and the next tick tries again on a fresh connection.
"""
from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

from aeroact_ros.interface import run_node
from msg_adapters.airsim import CHANNEL_ORDERS, AirSimFormatError, pose_from_airsim, scene_to_rgb
from msg_adapters.frames import flu_to_frd, yaw_rate_flu_to_frd
from sim_bridge.airsim_rpc import AirSimClient, AirSimError
from sim_bridge.node import PARAMETERS, EpisodeRun, SimBridge
from sim_bridge.uav import CollisionWorld, NoObstacles, UAVState
from sim_bridge.world import Scene

MODES = ("teleport", "velocity")

AIRSIM_PARAMETERS: dict[str, tuple[Any, str]] = {
    "airsim_host": ("127.0.0.1", "AirSim RPC server address"),
    "airsim_port": (41451, "AirSim RPC port (AirSim's settings.json ApiServerPort)"),
    "airsim_vehicle": ("Drone_1", "Vehicle name (AerialVLN: Drone_1)"),
    "airsim_camera": ("front_0", "Camera name (AerialVLN: front_0)"),
    "airsim_channel_order": ("bgr", "Byte order of uncompressed Scene images: bgr (most AirSim builds) | rgb; "
                                    "check one frame, AerialVLN's client warns that builds differ"),
    "airsim_mode": ("teleport", "teleport: integrate cmd_vel here and place the vehicle (AerialVLN's evaluation) | "
                                "velocity: moveByVelocityBodyFrame, pose read back (a physics run)"),
    "airsim_timeout": (2.0, "s an RPC call may take before it counts as failed"),
}


class AirSimBridge(SimBridge):
    NODE_NAME = "airsim_bridge"
    PARAMETERS = {**PARAMETERS, **AIRSIM_PARAMETERS}

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(**node_kwargs)
        p = self.p
        if p["airsim_mode"] not in MODES or p["airsim_channel_order"] not in CHANNEL_ORDERS:
            raise ValueError(f"airsim_mode must be one of {MODES} and airsim_channel_order one of {CHANNEL_ORDERS}")
        self.client = AirSimClient(p["airsim_host"], p["airsim_port"], p["airsim_timeout"])
        self.vehicle_name = p["airsim_vehicle"]
        self.rpc_failures = 0
        self._in_control = False

    def _rpc(self, what: str, fn: Any, *args: Any) -> tuple[bool, Any]:
        """(True, `fn(*args)`), or (False, None) after logging why (the caller then holds).
        `fn` may also convert the answer: a malformed one is a failure like a lost call."""
        try:
            if not self._in_control and self.p["airsim_mode"] == "velocity":
                self.client.take_control(self.vehicle_name)
                self._in_control = True
            return True, fn(*args)
        except (AirSimError, AirSimFormatError) as exc:
            self.rpc_failures += 1
            if isinstance(exc, AirSimError):  # the connection was dropped: take control again on the next one
                self._in_control = False
            self.get_logger().error(f"{what}: {exc}", throttle_duration_sec=5.0)
            return False, None

    # ---------------------------------------------------------------- sim_bridge's world hooks

    def _world(self, scene: Scene) -> CollisionWorld:
        return NoObstacles()  # collisions come from the server

    def _started(self, run: EpisodeRun) -> None:
        self._place(run)

    def _place(self, run: EpisodeRun) -> bool:
        state = run.uav.state
        return self._rpc("simSetVehiclePose", self.client.set_pose, tuple(state.position), state.yaw,
                         self.vehicle_name)[0]

    def _moved(self, run: EpisodeRun) -> None:
        if self.p["airsim_mode"] == "teleport":
            if not self._place(run):
                return
        else:
            self._follow_server(run)
        if not run.done and self._rpc("simGetCollisionInfo", self.client.collided, self.vehicle_name)[1]:
            run.uav.collided = True
            run.end("collision", f"AirSim reported a collision at {run.position}")

    def _follow_server(self, run: EpisodeRun) -> None:
        """Velocity mode: command the server, and take its pose as the UAV's."""
        linear, yaw_rate = self._current_command() if not run.done else ((0.0, 0.0, 0.0), 0.0)
        moved, _ = self._rpc("moveByVelocityBodyFrame", self.client.move_body_velocity, flu_to_frd(linear),
                             math.degrees(yaw_rate_flu_to_frd(yaw_rate)), 2 * self.dt, self.vehicle_name)
        read, pose = self._rpc("simGetVehiclePose", lambda: pose_from_airsim(self.client.pose(self.vehicle_name))) \
            if moved else (False, None)
        if read:
            position, yaw = pose
            run.uav.state = UAVState(np.array(position), yaw)

    def _frame(self, state: UAVState) -> np.ndarray | None:
        _, rgb = self._rpc("simGetImages", lambda: scene_to_rgb(
            self.client.scene_image(self.p["airsim_camera"], self.vehicle_name), self.p["airsim_channel_order"]))
        return rgb

    def destroy_node(self) -> None:
        self.client.close()
        super().destroy_node()


def main(args: Sequence[str] | None = None) -> None:
    """Entry point `airsim_bridge` (e.g. --ros-args -p airsim_port:=41451 -p use_sim_time:=false)."""
    run_node(AirSimBridge, args)


if __name__ == "__main__":
    main(sys.argv)
