"""Closed loop over real DDS: sim_bridge and navigator in separate processes, sim time at
`real_time_factor` x real time, the privileged expert as the policy (checks timing, frames and
frames of reference independently of the model)."""
from __future__ import annotations

import json
from typing import Any

import pytest
from conftest import spin_until

from aeroact_ros.actions import parse_action

RTF = 10.0
SIM = {"split": "val_unseen", "seed": 0, "real_time_factor": RTF, "camera_rate": 4.0}


def navigator_params(episode_index: int, **extra: Any) -> dict[str, Any]:
    return {"use_sim_time": True, "policy": "expert", "expert_split": SIM["split"], "expert_seed": SIM["seed"],
            "expert_episode_index": episode_index, **extra}


class EpisodeProbe:
    """Collects the navigator's actions and the sim's episode result."""

    def __init__(self, context: Any) -> None:
        from rclpy.node import Node
        from std_msgs.msg import String

        from aeroact_ros.navigator import LATCHED_QOS

        self.node = Node("probe", context=context)
        self.actions: list[str] = []
        self.result: dict[str, Any] | None = None
        self.node.create_subscription(String, "/aeroact/action", lambda m: self.actions.append(m.data), 100)
        self.node.create_subscription(String, "/aeroact/sim/episode", self._on_episode, LATCHED_QOS)

    def _on_episode(self, msg: Any) -> None:
        self.result = json.loads(msg.data)


@pytest.mark.timeout(120)
def test_expert_reaches_goal_through_ros(ros_context: Any, launch: Any) -> None:
    from rclpy.executors import SingleThreadedExecutor

    probe = EpisodeProbe(ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(probe.node)
    sim = launch("sim_bridge.node", {**SIM, "episode_index": 1})
    nav = launch("aeroact_ros.navigator", navigator_params(1))
    try:
        spin_until(executor, lambda: probe.result is not None or not (sim.alive() and nav.alive()), 90,
                   "the episode result")
    finally:
        executor.shutdown()
    assert sim.alive() and nav.alive(), sim.output() + nav.output()
    result = probe.result
    assert result is not None
    assert result["end_reason"] == "stop", result["detail"]
    assert result["metrics"]["success"] == 1.0, (result["metrics"], nav.output()[-2000:])
    assert result["metrics"]["collision"] == 0.0
    assert probe.actions and all(parse_action(a) for a in probe.actions)
    assert parse_action(probe.actions[-1])[0].name == "stop"
