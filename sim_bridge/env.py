"""Discrete navigation environment (AirVLN style): one primitive per step, rendered RGB frames.

The episode ends on "stop", on a collision (as in AirVLN) or after `max_steps` primitives.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from aeroact_ros.actions import ACTION_SPACES, Primitive
from aeroact_ros.metrics import episode_metrics
from sim_bridge.episodes import RADIUS, Episode, scene_for
from sim_bridge.render import Camera, Renderer
from sim_bridge.uav import UAV, CollisionWorld, UAVState
from sim_bridge.world import Scene


class EnvError(RuntimeError):
    """The environment was used out of order (step before reset, after done) or with a bad action."""


@dataclass
class Observation:
    rgb: np.ndarray
    position: tuple[float, float, float]
    yaw: float
    done: bool
    info: dict[str, Any] = field(default_factory=dict)


class NavEnv:
    """`scene_seed` pins the scene (episodes from another scene are refused); None follows each episode."""

    def __init__(self, scene_seed: int | None = None, split: str = "train", max_steps: int = 500,
                 image_size: int = 224, space: str = "aerialvln", radius: float = RADIUS) -> None:
        if space not in ACTION_SPACES:
            raise EnvError(f"unknown action space {space!r}; expected one of {sorted(ACTION_SPACES)}")
        if max_steps < 1 or image_size < 8:
            raise EnvError(f"max_steps must be >= 1 and image_size >= 8, got {max_steps}, {image_size}")
        self.scene_seed, self.split, self.max_steps = scene_seed, split, max_steps
        self.camera = Camera(width=image_size, height=image_size)
        self.space = ACTION_SPACES[space]
        self.radius = radius
        self._renderers: dict[int, Renderer] = {}
        self.episode: Episode | None = None
        self.uav: UAV | None = None
        self.path: list[tuple[float, float, float]] = []
        self.steps = 0
        self.stopped = False

    @property
    def scene(self) -> Scene:
        if self.episode is None:
            raise EnvError("call reset(episode) first")
        return scene_for(self.episode.scene_seed)

    @property
    def done(self) -> bool:
        return self.uav is not None and (self.stopped or self.uav.collided or self.steps >= self.max_steps)

    def renderer(self, seed: int) -> Renderer:
        """One renderer per scene: building its ground texture and tables is the slow part."""
        if seed not in self._renderers:
            self._renderers[seed] = Renderer(scene_for(seed), self.camera)
        return self._renderers[seed]

    def reset(self, episode: Episode) -> Observation:
        if self.scene_seed is not None and episode.scene_seed != self.scene_seed:
            raise EnvError(f"episode {episode.episode_id} is in scene {episode.scene_seed}, env is pinned to {self.scene_seed}")
        self.episode = episode
        self.uav = UAV(self._collision_world(), UAVState(np.array(episode.start_position), episode.start_yaw),
                       self.radius)
        self.path = [tuple(episode.start_position)]
        self.steps = 0
        self.stopped = False
        self._moved()
        return self.observe()

    def step(self, action: str | Primitive) -> Observation:
        if self.uav is None:
            raise EnvError("call reset(episode) first")
        if self.done:
            raise EnvError("episode is done; call reset(episode)")
        if isinstance(action, str):
            try:
                action = self.space.primitive(action)
            except KeyError as exc:
                raise EnvError(str(exc)) from exc
        self.steps += 1
        if action.name == "stop":
            self.stopped = True
        else:
            self.uav.apply(action)
            self._moved()
            self.path.append(tuple(float(v) for v in self.uav.state.position))
        return self.observe()

    def observe(self) -> Observation:
        if self.uav is None or self.episode is None:
            raise EnvError("call reset(episode) first")
        state = self.uav.state
        rgb = self._frame(state)
        info = {"episode_id": self.episode.episode_id, "step": self.steps,
                "collision": self.uav.collided, "stopped": self.stopped}
        return Observation(rgb, tuple(float(v) for v in state.position), state.yaw, self.done, info)

    # ---------------------------------------------------------------- the world (hooks)

    def _collision_world(self) -> CollisionWorld:
        return self.scene

    def _moved(self) -> None:
        """The UAV is at a new pose (the episode start, or after a primitive)."""

    def _frame(self, state: UAVState) -> np.ndarray:
        assert self.episode is not None
        return self.renderer(self.episode.scene_seed).render(state.position, state.yaw)

    def metrics(self) -> dict[str, float]:
        if self.episode is None:
            raise EnvError("call reset(episode) first")
        out = episode_metrics(self.path, self.episode.reference_path, self.episode.goal)
        out["collision"] = float(self.uav is not None and self.uav.collided)
        out["steps"] = self.steps
        return out
