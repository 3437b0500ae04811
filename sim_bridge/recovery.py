"""Recovery flights: the expert's demonstration with mistakes in it, and the expert's way back.

A learner shown only the expert's own states never sees the ones its mistakes lead to: a turn
gone 30 degrees past the landmark ("the river is to your left" after turning right). In closed
loop it then carries on turning the way it was (docs/learner.md, "Recovery flights"). A recovery
flight (noise injection on the expert's demonstrations, as DART, Laskey et al. 2017) flies the
same route with the expert, but lets some of its turns run 1-3 primitives past where the expert
ends them; the expert flies on from wherever that left it. The injected primitives stay in the
flight, so they are in its history as a learner's own mistakes are in its prompt; `noise` marks
them, and they are never trained as labels (`aeroact_ros.training.dataset`).
"""
from __future__ import annotations

import re
import zlib

import numpy as np

from aeroact_ros.actions import ACTION_SPACES
from sim_bridge.episodes import MAX_STEPS, RADIUS, Episode, flown_episode, scene_for
from sim_bridge.expert import collides, greedy_action
from sim_bridge.uav import UAV, UAVState

OVERSHOOT = 0.5  # the chance that a run of `OVERSHOT` the expert ends goes on for 1-3 primitives more
# Turns only, and no random primitives, by default: with climbs overshot too and 3 % random turns
# or climbs, the model learnt to undo whatever it had just done and flew up and down, left and right,
# until a forced stop (docs/learner.md, "Recovery flights"). A turn gone past the landmark shows in
# the frame (the landmark is on the other side), a climb gone past a stated height does not.
OVERSHOT = ("turn_left", "turn_right")
RUNS = ("turn_left", "turn_right", "ascend", "descend")  # what a random injection flies


def demonstration_of(episode_id: str) -> str:
    """The id of the episode a recovery flight's id "<id>-r<k>" flies (any other id: itself)."""
    return re.sub(r"-r\d+$", "", episode_id)


def recovery_flight(episode: Episode, k: int, overshoot: float = OVERSHOOT, random: float = 0.0,
                    overshot: tuple[str, ...] = OVERSHOT) -> tuple[Episode, list[bool]] | None:
    """Recovery flight `k` of `episode` (deterministic in its id and k): the flown episode, with id
    "<id>-r<k>" and its own path and segment ranges, and per primitive whether it was injected;
    None when the flight would collide or runs past twice the step limit. `random`: the chance,
    before each of the expert's primitives, of 1-3 random `RUNS` instead."""
    scene, space = scene_for(episode.scene_seed), ACTION_SPACES[episode.space]
    rng = np.random.default_rng([zlib.crc32(episode.episode_id.encode()), k])
    uav = UAV(scene, UAVState(np.array(episode.start_position, float), episode.start_yaw), RADIUS)
    names: list[str] = []
    states: list[UAVState] = []
    noise: list[bool] = []

    def fly(name: str, injected: bool) -> bool:
        """Fly `name` unless it would collide; whether it was flown."""
        if collides(scene, uav.state, name, space, RADIUS):
            return False
        states.append(uav.state.copy())
        uav.apply(space.primitive(name))
        names.append(name)
        noise.append(injected)
        return True

    starts = []
    for waypoint in episode.waypoints:
        starts.append(len(names))
        target, last = np.asarray(waypoint, float), None
        while (name := greedy_action(uav.state.position, uav.state.yaw, target, space)) is not None:
            if len(names) >= 2 * MAX_STEPS:
                return None
            wrong = (last if last in overshot and name != last and rng.random() < overshoot
                     else str(rng.choice(RUNS)) if rng.random() < random else None)
            if wrong is not None:
                for _ in range(int(rng.integers(1, 4))):
                    if not fly(wrong, True):
                        break
                last = None  # the expert's way back is not overshot in turn
                continue
            if not fly(name, False):
                return None
            last = name
    states.append(uav.state.copy())
    names.append("stop")
    noise.append(False)
    return flown_episode(episode, f"r{k}", names, states, starts), noise
