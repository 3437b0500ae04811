"""One episode loop: the embedded model flies a val_unseen episode through ROS (sim_bridge in
lockstep, navigator on sim time, real DDS) and offline (`aeroact-eval`'s `run_episode`), and
both make the same decisions and reach the same place."""
from __future__ import annotations

from dataclasses import replace
from typing import Any

import pytest
from conftest import TopicProbe, spin_until

SPLIT, SEED, INDEX, STEPS = "val_unseen", 0, 0, 60  # episode 0 of the split is Easy; fixed, not chosen by outcome


def offline() -> dict[str, Any]:
    from aeroact_ros.policy import load_policy, read_provenance
    from aeroact_ros.training.evaluate import EvalConfig, config_from_training, run_episode
    from sim_bridge.env import NavEnv
    from sim_bridge.episodes import generate_episodes

    cfg = replace(config_from_training(EvalConfig(split=SPLIT, seed=SEED), read_provenance("embedded")),
                  fallback="hold", max_steps=STEPS)
    env = NavEnv(split=SPLIT, max_steps=STEPS, image_size=cfg.image_size)
    episode = generate_episodes(SPLIT, INDEX + 1, SEED)[INDEX]
    return run_episode(episode, load_policy("embedded"), env, cfg)


@pytest.mark.timeout(300)
def test_the_embedded_model_flies_the_same_episode_through_ros_and_offline(ros_context: Any, launch: Any) -> None:
    from rclpy.executors import SingleThreadedExecutor

    from aeroact_ros.policy import read_provenance

    ours = offline()
    size = read_provenance("embedded")["config"]["export"]["image_size"]  # NavEnv's frames, at the camera
    probe = TopicProbe(ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(probe.node)
    sim = launch("sim_bridge.node", {"split": SPLIT, "seed": SEED, "episode_index": INDEX, "lockstep": True,
                                     "real_time_factor": 50.0, "image_width": size, "image_height": size,
                                     "max_duration": 3600.0})
    nav = launch("aeroact_ros.navigator", {"use_sim_time": True, "policy": "embedded", "max_episode_steps": STEPS,
                                           "control_rate": 20.0, "num_threads": 1})
    try:
        spin_until(executor, lambda: probe.result is not None or not (sim.alive() and nav.alive()), 240,
                   "the episode result")
    finally:
        executor.shutdown()
    assert sim.alive() and nav.alive(), sim.output()[-2000:] + nav.output()[-2000:]
    result = probe.result
    assert result is not None
    assert probe.actions == [a["text"] for a in ours["actions"]], nav.output()[-3000:]
    metrics = result["metrics"]
    for key in ("success", "oracle_success", "collision"):
        assert metrics[key] == ours[key], key
    for key in ("ne", "path_length"):
        assert metrics[key] == pytest.approx(ours[key], abs=1e-3), key
    # Same poses; the sim records its path every path_spacing m and at rest, the env after each
    # primitive (a 45 degree turn: three equal points), so DTW sums differ slightly.
    assert metrics["ndtw"] == pytest.approx(ours["ndtw"], abs=0.05)
