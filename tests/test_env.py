"""NavEnv: reset/step/metrics over generated episodes with small rendered frames."""
import numpy as np
import pytest

from aeroact_ros.actions import ACTION_SPACES
from sim_bridge.env import EnvError, NavEnv
from sim_bridge.episodes import generate_episodes


@pytest.fixture(scope="module")
def episode():
    return generate_episodes("train", 1, 21)[0]


def test_reference_actions_succeed(episode):
    env = NavEnv(image_size=32)
    obs = env.reset(episode)
    assert obs.rgb.shape == (32, 32, 3) and obs.rgb.dtype == np.uint8
    assert obs.position == pytest.approx(episode.start_position) and not obs.done
    for i, name in enumerate(episode.actions):
        assert obs.position == pytest.approx(episode.reference_path[i])
        obs = env.step(name)
    assert obs.done and obs.info["stopped"] and not obs.info["collision"]
    m = env.metrics()
    assert m["success"] == 1.0 and m["ne"] < 4.0 and m["collision"] == 0.0
    assert m["steps"] == len(episode.actions) and m["ndtw"] > 0.9


def test_primitive_objects_and_step_limit(episode):
    env = NavEnv(image_size=16, max_steps=3)
    env.reset(episode)
    for _ in range(3):
        obs = env.step(ACTION_SPACES["aerialvln"].primitive("turn_left"))
    assert obs.done and not obs.info["stopped"]
    with pytest.raises(EnvError):
        env.step("forward")
    assert env.metrics()["steps"] == 3 and env.metrics()["success"] == 0.0


def test_collision_ends_episode(episode):
    env = NavEnv(image_size=16)
    env.reset(episode)
    obs = env.step("descend")  # starts 1.5 m above the street
    assert obs.done and obs.info["collision"]
    assert env.metrics()["collision"] == 1.0


def test_bad_use_raises(episode):
    with pytest.raises(EnvError):
        NavEnv().step("forward")
    env = NavEnv(image_size=16)
    env.reset(episode)
    with pytest.raises(EnvError):
        env.step("fly_to_the_moon")
    with pytest.raises(EnvError):
        NavEnv(scene_seed=episode.scene_seed + 1).reset(episode)
    with pytest.raises(EnvError):
        NavEnv(space="airsim")
