"""Closed-loop privileged expert: the next primitive from any pose near an episode's route.

A route is a list of waypoints; leg k flies from waypoint k-1 to waypoint k by first fixing
the altitude to waypoint k's, then turning to face it (within 0.6 of a turn step), then moving
forward. The same greedy step produces the reference path at generation time, so flying the
expert from the start reproduces the reference; from other poses it rejoins the route at the
leg whose L-shaped (vertical, then horizontal) segment is nearest.
"""
from __future__ import annotations

import math
from typing import Callable, Protocol, Sequence

import numpy as np

from aeroact_ros.actions import ACTION_SPACES, ActionSpace, action_text
from sim_bridge.uav import UAV, CollisionWorld, UAVState, wrap_angle

class Route(Protocol):
    """What the expert needs from an `Episode`."""

    start_position: Sequence[float]
    waypoints: Sequence[Sequence[float]]
    space: str


def tolerances(space: ActionSpace) -> tuple[float, float]:
    """(horizontal, vertical) distance at which a waypoint counts as reached.

    0.8 of a forward step horizontally: `greedy_action` flies forward while the waypoint is within
    half a step of the heading line, and then one of its forward steps always lands within
    sqrt(0.5^2 + 0.5^2) = 0.71 of a step of it (no turn-forward-turn zigzag near the point).
    """
    return 0.8 * space.steps["forward"], 0.5 * space.steps["ascend"]


def reached(position: np.ndarray, waypoint: np.ndarray, space: ActionSpace) -> bool:
    tol_h, tol_v = tolerances(space)
    return bool(np.hypot(*(waypoint[:2] - position[:2])) <= tol_h and abs(waypoint[2] - position[2]) <= tol_v)


def greedy_action(position: np.ndarray, yaw: float, waypoint: np.ndarray, space: ActionSpace,
                  altitude: bool = True) -> str | None:
    """Altitude (unless `altitude` is False), then heading, then forward towards `waypoint`;
    None once it is reached."""
    if reached(position, waypoint, space):
        return None
    dz = waypoint[2] - position[2]
    if altitude and abs(dz) > tolerances(space)[1]:
        return "ascend" if dz > 0 else "descend"
    if np.hypot(*(waypoint[:2] - position[:2])) <= tolerances(space)[0]:
        return "ascend" if dz > 0 else "descend"
    dx, dy = waypoint[0] - position[0], waypoint[1] - position[1]
    err = wrap_angle(math.atan2(dy, dx) - yaw)
    ahead = dx * math.cos(yaw) + dy * math.sin(yaw)
    lateral = -dx * math.sin(yaw) + dy * math.cos(yaw)
    on_line = ahead > 0 and abs(lateral) <= 0.5 * space.steps["forward"]
    # 0.6 (not 0.5) of a turn step: the bands of neighbouring headings overlap, so a target
    # bearing halfway between two of them does not make the expert zigzag; near the waypoint a
    # large bearing error with a small lateral miss is flown through, not turned for.
    if not on_line and abs(math.degrees(err)) > 0.6 * space.steps["turn_left"]:
        return "turn_left" if err > 0 else "turn_right"
    return "forward"


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    denom = float(ab @ ab)
    t = 0.0 if denom == 0 else min(1.0, max(0.0, float((p - a) @ ab) / denom))
    return float(np.linalg.norm(p - (a + t * ab)))


def route_nodes(route: Route) -> np.ndarray:
    """(start, waypoint_0, ..., waypoint_n) as an (n+2, 3) array."""
    return np.array([list(route.start_position), *map(list, route.waypoints)], dtype=float)


def _passed(nodes: np.ndarray, k: int, position: np.ndarray, space: ActionSpace) -> bool:
    """Waypoint k is done: within reach horizontally and between its altitude and the next
    leg's (climbing away from a reached waypoint still counts as past it)."""
    tol_h, tol_v = tolerances(space)
    z_next = nodes[k + 1][2] if k + 1 < len(nodes) else nodes[k][2]
    lo, hi = sorted((nodes[k][2], z_next))
    return bool(np.hypot(*(nodes[k][:2] - position[:2])) <= tol_h and lo - tol_v <= position[2] <= hi + tol_v)


def current_leg(nodes: np.ndarray, position: np.ndarray, space: ActionSpace) -> int:
    """Index (into `nodes`) of the waypoint to fly to next; len(nodes) when the goal is reached.

    The nearest leg (earliest on ties: a pose at a waypoint is on both legs), then past every
    waypoint already passed.
    """
    dists = []
    for k in range(1, len(nodes)):
        corner = np.array([nodes[k - 1][0], nodes[k - 1][1], nodes[k][2]])
        dists.append(min(_segment_distance(position, nodes[k - 1], corner),
                         _segment_distance(position, corner, nodes[k])))
    k = 1 + int(np.argmin(dists))
    while k < len(nodes) and _passed(nodes, k, position, space):
        k += 1
    return k


def collides(scene: CollisionWorld, state: UAVState, name: str, space: ActionSpace, radius: float) -> bool:
    """Whether primitive `name` from `state` would collide (the state itself is not moved)."""
    return UAV(scene, state, radius).apply(space.primitive(name))


def safe_action(scene: CollisionWorld, state: UAVState, name: str, space: ActionSpace, radius: float) -> str:
    """`name`, or the first of ascend / turn_left that does not collide (climbing clears most obstacles)."""
    for candidate in (name, "ascend", "turn_left"):
        if not collides(scene, state, candidate, space, radius):
            return candidate
    return name


def _descent_blocked(scene: CollisionWorld, state: UAVState, waypoint: np.ndarray, space: ActionSpace,
                     radius: float) -> bool:
    """Descending here would put a forward step towards the waypoint into an obstacle (the
    expert has just climbed over something off the reference): hold altitude and move on."""
    lower = state.position - np.array([0.0, 0.0, space.steps["descend"]])
    bearing = math.atan2(waypoint[1] - lower[1], waypoint[0] - lower[0])
    ahead = lower + space.steps["forward"] * np.array([math.cos(bearing), math.sin(bearing), 0.0])
    return scene.segment_collides(lower, ahead, radius)


def expert_action(scene: CollisionWorld, episode: Route, state: UAVState, radius: float = 1.0) -> str:
    """The next primitive name for `state` on `episode`'s route ("stop" at the goal)."""
    space = ACTION_SPACES[episode.space]
    nodes = route_nodes(episode)
    k = current_leg(nodes, state.position, space)
    if k >= len(nodes):
        return "stop"
    name = greedy_action(state.position, state.yaw, nodes[k], space)
    if name == "descend" and _descent_blocked(scene, state, nodes[k], space, radius):
        name = greedy_action(state.position, state.yaw, nodes[k], space, altitude=False)
    return safe_action(scene, state, name, space, radius) if name else "stop"


def fly_leg(uav: UAV, waypoint: Sequence[float], space: ActionSpace, max_steps: int) -> list[tuple[str, UAVState]] | None:
    """Fly `uav` greedily to `waypoint`: (primitive name, state before it) per step, or None on
    collision / step limit."""
    target = np.asarray(waypoint, dtype=float)
    steps: list[tuple[str, UAVState]] = []
    while (name := greedy_action(uav.state.position, uav.state.yaw, target, space)) is not None:
        before = uav.state.copy()
        if len(steps) >= max_steps or uav.apply(space.primitive(name)):
            return None
        steps.append((name, before))
    return steps


class ExpertPolicy:
    """The expert behind the `Policy` interface (`load_policy("expert", ...)`; tests and evaluation only).

    It ignores the frames: `situation()` returns the scene, the episode and the true UAV state
    (the env's in `aeroact-eval`, odometry in the navigator), or None while they are unknown.
    """

    def __init__(self, situation: Callable[[], tuple[CollisionWorld, Route, UAVState] | None],
                 space: str = "aerialvln") -> None:
        self._situation = situation
        self._space = space

    def decide(self, frames: Sequence[np.ndarray], instruction: str, previous: Sequence[str] = ()) -> str:
        known = self._situation()
        if known is None:
            raise RuntimeError("expert policy has no UAV state yet (no odometry received)")
        return action_text(expert_action(*known), 1, self._space)

    def reset(self) -> None:
        """Stateless: the expert plans from the current state at every decision."""


def expert_on_pose(split: str, seed: int, episode_index: int,
                   pose: Callable[[], tuple[float, float, float, float] | None], space: str = "aerialvln") -> ExpertPolicy:
    """The expert of a sim_bridge episode flown through ROS: the episode is regenerated from the
    same (split, seed, index) sim_bridge got, `pose()` is the true (x, y, z, yaw) from odometry."""
    from sim_bridge.episodes import load_episode

    scene, episode = load_episode(split, seed, episode_index)

    def situation() -> tuple[CollisionWorld, Route, UAVState] | None:
        known = pose()
        return None if known is None else (scene, episode, UAVState(np.array(known[:3]), known[3]))

    return ExpertPolicy(situation, space)
