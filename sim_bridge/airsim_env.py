"""`NavEnv` on an AirSim server, and AerialVLN's episode files: `aeroact-eval --env airsim`.

AerialVLN evaluates by teleporting: each primitive moves the vehicle exactly (AirVLN's step sizes)
with `simSetVehiclePose(..., ignore_collision=True)`, and the server says whether it collided.
`AirSimEnv` does the same with the package's UAV kinematics, so `aeroact-eval` flies AerialVLN
episodes through the same loop (`training.evaluate.run_episode`) as our city, and reports both
metric conventions: ours and AirVLN's (`airvln_compat`).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from aeroact_ros.metrics import difficulty, episode_metrics
from msg_adapters.airsim import EPISODE_FRAMES, scene_to_rgb
from msg_adapters.frames import ned_to_enu, quaternion_to_yaw, yaw_ned_to_enu
from sim_bridge.airsim_rpc import AirSimClient
from sim_bridge.env import EnvError, NavEnv
from sim_bridge.uav import NoObstacles, UAVState



@dataclass(frozen=True)
class AerialVLNEpisode:
    """What an AerialVLN episode entry gives a flight (positions ENU m, yaw ENU rad)."""

    episode_id: str
    scene_id: Any
    instruction: str
    start_position: tuple[float, float, float]
    start_yaw: float
    goal: tuple[float, float, float]
    reference_path: list[tuple[float, float, float]] = field(default_factory=list)

    @property
    def difficulty(self) -> str:
        """The paper's level, by the reference's length in AirVLN forward steps (5 m)."""
        length = sum(math.dist(a, b) for a, b in zip(self.reference_path, self.reference_path[1:]))
        return difficulty(int(round(length / 5.0)))


def load_aerialvln_episodes(path: str | Path, frame: str = "ned") -> list[AerialVLNEpisode]:
    """Episodes of an AerialVLN JSON file ({"episodes": [...]}: episode_id, scene_id,
    instruction.instruction_text, start_position, start_rotation [w, x, y, z], goals[0].position,
    reference_path). frame "ned": positions are AirSim world coordinates, as in AerialVLN's files;
    "enu": this package's exports (`aeroact-sim-export`)."""
    if frame not in EPISODE_FRAMES:
        raise EnvError(f"episode frame must be one of {EPISODE_FRAMES}, got {frame!r}")
    try:
        entries = json.loads(Path(path).read_text())["episodes"]
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as exc:
        raise EnvError(f"{path} is not an AerialVLN episode file ({{'episodes': [...]}}): {exc}") from exc

    def point(v: Any) -> tuple[float, float, float]:
        p = tuple(float(c) for c in list(v)[:3])
        return ned_to_enu(p) if frame == "ned" else p

    out = []
    for e in entries:
        try:
            yaw = quaternion_to_yaw(tuple(float(c) for c in e["start_rotation"]))
            out.append(AerialVLNEpisode(
                episode_id=str(e["episode_id"]), scene_id=e.get("scene_id"),
                instruction=str(e["instruction"]["instruction_text"]), start_position=point(e["start_position"]),
                start_yaw=yaw_ned_to_enu(yaw) if frame == "ned" else yaw, goal=point(e["goals"][0]["position"]),
                reference_path=[point(p) for p in e.get("reference_path", [])] or [point(e["start_position"])]))
        except (KeyError, IndexError, TypeError, ValueError) as exc:
            raise EnvError(f"{path}: episode {e.get('episode_id', '?') if isinstance(e, dict) else '?'} "
                           f"lacks a field: {exc!r}") from exc
    return out


class AirSimEnv(NavEnv):
    """`NavEnv` with the world on an AirSim server: frames and collisions are the server's; the
    package's kinematics move the vehicle one primitive at a time and place it there."""

    def __init__(self, client: AirSimClient, vehicle: str = "Drone_1", camera: str = "front_0",
                 channel_order: str = "bgr", max_steps: int = 500, space: str = "aerialvln",
                 radius: float = 1.0, success_radius: float = 20.0) -> None:
        super().__init__(max_steps=max_steps, space=space, radius=radius)
        self.client, self.vehicle, self.camera_name, self.channel_order = client, vehicle, camera, channel_order
        self.success_radius = success_radius

    def _collision_world(self) -> NoObstacles:
        return NoObstacles()  # the server reports collisions

    def _moved(self) -> None:
        assert self.uav is not None
        state = self.uav.state
        self.client.set_pose(tuple(float(v) for v in state.position), state.yaw, self.vehicle)
        self.uav.collided = self.uav.collided or self.client.collided(self.vehicle)

    def _frame(self, state: UAVState) -> np.ndarray:
        return scene_to_rgb(self.client.scene_image(self.camera_name, self.vehicle), self.channel_order)

    def metrics(self) -> dict[str, Any]:
        """Ours, plus AirVLN's convention under "airvln" (XY success, FastDTW), as published tables use."""
        out: dict[str, Any] = super().metrics()
        assert self.episode is not None
        compat = episode_metrics(self.path, self.episode.reference_path, self.episode.goal, self.success_radius,
                                 airvln_compat=True)
        out["airvln"] = {**compat, "collision": out["collision"]}
        return out
