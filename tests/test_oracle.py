"""Perception oracle: the episodes can be solved from what the camera shows plus one's own actions."""
from dataclasses import replace

import numpy as np
import pytest

from aeroact_ros.policy import load_policy
from aeroact_ros.training.evaluate import EvalConfig, policy_factory, run_episode
from sim_bridge.env import NavEnv
from sim_bridge.episodes import generate_episodes


@pytest.fixture(scope="module")
def episodes():
    return generate_episodes("val_unseen", 6, 5)


def _fly(env, episode, shown):
    """Fly `episode` with the oracle, which is handed `shown` as its episode."""
    policy = load_policy("perception-oracle", situation=lambda: (env.renderer(episode.scene_seed), env.scene,
                                                                 shown, env.uav.state))
    return run_episode(episode, policy, env, EvalConfig(max_steps=300))


def test_oracle_reaches_the_goals_without_collisions(episodes):
    env = NavEnv(split="val_unseen", image_size=128)
    cfg = EvalConfig(split="val_unseen", max_steps=300)
    make = policy_factory("perception-oracle", cfg)
    results = [run_episode(e, make(env, i), env, cfg) for i, e in enumerate(episodes)]
    assert sum(r["success"] for r in results) >= 5
    assert not any(r["collision"] for r in results)
    assert {r["difficulty"] for r in results} == {"easy", "moderate", "hard"}


def test_oracle_reads_no_route_geometry(episodes):
    """Scrambling everything but the text (waypoints, goal, reference) changes none of its actions."""
    env = NavEnv(split="val_unseen", image_size=128)
    for episode in episodes[:3]:
        n = len(episode.reference_path)
        scrambled = replace(episode, waypoints=[(0.0, 0.0, 0.0)] * len(episode.waypoints), goal=(0.0, 0.0, 0.0),
                            reference_path=[(0.0, 0.0, 0.0)] * n, reference_yaw=[0.0] * n, actions=["stop"] * n,
                            start_position=(1e3, 1e3, 0.0))
        honest = _fly(env, episode, episode)
        assert [d["text"] for d in _fly(env, episode, scrambled)["actions"]] == [d["text"] for d in honest["actions"]]


def test_oracle_looks_for_an_unseen_landmark_on_the_named_side(episodes):
    env = NavEnv(split="val_unseen", image_size=128)
    episode = next(e for e in episodes if e.sub_instructions[0].spec["turn"]["side"])
    spec = episode.sub_instructions[0].spec
    hidden = replace(episode, sub_instructions=[replace(episode.sub_instructions[0],
                                                        spec={**spec, "landmark": "no such landmark", "altitude": None})])
    policy = load_policy("perception-oracle", situation=lambda: (env.renderer(episode.scene_seed), env.scene,
                                                                 hidden, env.uav.state))
    env.reset(episode)
    assert policy.decide([np.zeros((8, 8, 3), np.uint8)], episode.instruction).endswith(
        f"turn {spec['turn']['side']} 15 degrees.")


def test_a_coarse_grid_sees_one_point_per_cell_and_loses_what_covers_less_than_its_cover():
    from sim_bridge.oracle import cell_rays, perceive
    from sim_bridge.render import Camera, Renderer
    from sim_bridge.world import Box, Landmark, Scene

    # Looking east from 10 m: a wide red tower 30 m ahead, a small water tank 100 m away on the right.
    boxes = [Box((35.0, 0.0), (10.0, 32.0), 0.0, 100.0, "red", "tower", "the tall red tower"),
             Box((100.0, -60.0), (6.0, 6.0), 0.0, 12.0, "orange", "water_tank", "the orange water tank")]
    landmarks = [Landmark("the tall red tower", "tower", "red", (35.0, 0.0), 100.0, [0], []),
                 Landmark("the orange water tank", "water_tank", "orange", (100.0, -60.0), 12.0, [1], [])]
    scene = Scene(0, (-200.0, -200.0, 200.0, 200.0), boxes, [], landmarks)
    renderer, pos = Renderer(scene, Camera(64, 64)), np.array([0.0, 0.0, 10.0])
    names = ["the orange water tank", "the tall red tower"]
    pixels = perceive(renderer, scene, pos, 0.0, names, reach=5.0)
    cells = perceive(renderer, scene, pos, 0.0, names, reach=5.0, grid=4)
    assert set(pixels.points) == set(names) and set(cells.points) == {"the tall red tower"}
    tower = cells.points["the tall red tower"]
    assert 2 <= len(tower) <= 6 < len(pixels.points["the tall red tower"])
    # Each cell's point is at the range of the surface filling it (median depth), the tower's face, not
    # behind it, and on the cell centre's ray: a token says how far, not where inside its patch.
    assert np.all((tower[:, 0] >= 29.5) & (tower[:, 0] <= 31.0))
    directions = tower / np.linalg.norm(tower, axis=1, keepdims=True)
    assert np.abs(directions @ cell_rays(4).T).max(axis=1) == pytest.approx(np.ones(len(tower)))
    # With any pixel counting, the tank's sliver of a cell is seen, at its own range, not the ground's.
    slivers = perceive(renderer, scene, pos, 0.0, names, reach=5.0, grid=4, cover=0.0)
    tank = slivers.points["the orange water tank"]
    assert len(tank) >= 1 and np.all(np.abs(np.linalg.norm(tank, axis=1) - np.hypot(97.0, 57.0)) < 8.0)
    from aeroact_ros.training.evaluate import EvalError

    with pytest.raises(EvalError, match="oracle_grid"):
        EvalConfig(oracle_grid=-1)
