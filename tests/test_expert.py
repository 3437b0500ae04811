"""Closed-loop expert: reaches the goal from the start and from perturbed poses."""
import math
from types import SimpleNamespace

import numpy as np
import pytest

from aeroact_ros.actions import ACTION_SPACES, action_text
from aeroact_ros.policy import load_policy
from sim_bridge.episodes import RADIUS, generate_episodes, scene_for
from sim_bridge.expert import expert_action, greedy_action
from sim_bridge.uav import UAV, UAVState
from sim_bridge.world import Box, Scene


def fly(scene, route, state, max_steps=500):
    """(success within 20 m after stop, collided, names) of flying the expert closed loop."""
    space = ACTION_SPACES[route.space]
    uav = UAV(scene, state, RADIUS)
    names = []
    for _ in range(max_steps):
        names.append(expert_action(scene, route, uav.state))
        if names[-1] == "stop":
            break
        if uav.apply(space.primitive(names[-1])):
            return False, True, names
    near = np.linalg.norm(uav.state.position - np.array(route.goal)) <= 20.0
    return bool(near and names[-1] == "stop"), False, names


@pytest.fixture(scope="module")
def episodes():
    return [e for split in ("train", "val_seen", "val_unseen") for e in generate_episodes(split, 70, 0)]


def test_expert_from_start_reaches_goal_on_99_percent(episodes):
    assert len(episodes) >= 200
    results = [fly(scene_for(e.scene_seed), e, UAVState(np.array(e.start_position), e.start_yaw)) for e in episodes]
    assert sum(r[0] for r in results) >= 0.99 * len(episodes)
    assert not any(r[1] for r in results)
    # On the reference the closed-loop expert is the reference.
    assert sum(r[2] == e.actions for r, e in zip(results, episodes)) >= 0.99 * len(episodes)


def test_expert_rejoins_from_perturbed_poses(episodes):
    rng = np.random.default_rng(0)
    ok = 0
    for e in episodes:
        i = int(rng.integers(len(e.actions)))
        pos = np.array(e.reference_path[i]) + np.r_[rng.uniform(-3, 3, 2), rng.uniform(-1.5, 1.5)]
        yaw = e.reference_yaw[i] + math.radians(rng.uniform(-20, 20))
        ok += fly(scene_for(e.scene_seed), e, UAVState(pos, yaw))[0]
    assert ok >= 0.9 * len(episodes)


def test_openfly_expert():
    e = generate_episodes("train", 3, 4, space="openfly")[2]
    success, collided, names = fly(scene_for(e.scene_seed), e, UAVState(np.array(e.start_position), e.start_yaw))
    assert success and not collided and names == e.actions


def route(waypoints, start=(0.0, 0.0, 20.0)):
    return SimpleNamespace(start_position=start, waypoints=waypoints, space="aerialvln", goal=waypoints[-1])


def test_greedy_order_altitude_then_heading_then_forward():
    space = ACTION_SPACES["aerialvln"]
    p = np.array([0.0, 0.0, 10.0])
    assert greedy_action(p, 0.0, np.array([50.0, 50.0, 20.0]), space) == "ascend"
    assert greedy_action(p, 0.0, np.array([50.0, 50.0, 10.0]), space) == "turn_left"
    assert greedy_action(p, 0.0, np.array([50.0, -50.0, 10.0]), space) == "turn_right"
    assert greedy_action(p, 0.1, np.array([50.0, 0.0, 10.0]), space) == "forward"
    assert greedy_action(p, 0.0, np.array([2.0, 1.0, 10.5]), space) is None


def test_expert_climbs_over_an_unexpected_obstacle_and_stops_at_goal():
    wall = Box((10.0, 0.0), (2.0, 40.0), 0.0, 24.0, "grey", "building")
    scene = Scene(0, (-500, -500, 500, 500), [wall], [], [])
    r = route([(60.0, 0.0, 20.0)])
    assert expert_action(scene, r, UAVState(np.array([4.0, 0.0, 20.0]), 0.0)) == "ascend"
    assert expert_action(scene, r, UAVState(np.array([59.0, 1.0, 20.5]), 2.0)) == "stop"
    success, collided, _ = fly(scene, r, UAVState(np.array([0.0, 0.0, 20.0]), 0.0))
    assert success and not collided


def test_expert_targets_the_leg_it_is_on():
    r = route([(0.0, 100.0, 20.0), (100.0, 100.0, 30.0)])
    # Half-way along leg 1, facing along it: keep going.
    empty = Scene(0, (-500, -500, 500, 500), [], [], [])
    assert expert_action(empty, r, UAVState(np.array([1.0, 50.0, 20.0]), math.pi / 2)) == "forward"
    # At waypoint 1: climb for leg 2, and keep climbing while above it.
    for z in (20.0, 24.0):
        assert expert_action(empty, r, UAVState(np.array([1.0, 99.0, z]), math.pi / 2)) == "ascend"


def test_load_policy_expert_decides_from_the_situation_it_is_given() -> None:
    episode = generate_episodes("val_unseen", 1, seed=3)[0]
    scene = scene_for(episode.scene_seed)
    start = UAVState(np.array(episode.start_position, dtype=float), episode.start_yaw)
    situation: list = [None]
    policy = load_policy("expert", situation=lambda: situation[0])
    with pytest.raises(RuntimeError, match="no UAV state"):
        policy.decide([], episode.instruction)
    situation[0] = (scene, episode, start)
    assert policy.decide([], episode.instruction) == action_text(episode.actions[0])
