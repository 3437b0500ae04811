"""Closed loop over real DDS: sim_bridge and navigator in separate processes, sim time at
`real_time_factor` x real time, the privileged expert as the policy (checks timing, frames and
frames of reference independently of the model)."""
from __future__ import annotations

from typing import Any

import pytest
from conftest import TopicProbe, spin_until

from aeroact_ros.actions import parse_action

SIM = {"split": "val_unseen", "seed": 0, "real_time_factor": 10.0, "camera_rate": 4.0}


def expert_navigator(episode_index: int, **extra: Any) -> dict[str, Any]:
    return {"use_sim_time": True, "policy": "expert", "expert_split": SIM["split"], "expert_seed": SIM["seed"],
            "expert_episode_index": episode_index, **extra}


def fly_episode(ros_context: Any, launch: Any, sim_params: dict[str, Any], nav_params: dict[str, Any],
                timeout: float, sim_module: str = "sim_bridge.node") -> tuple[Any, dict[str, Any], Any, Any]:
    """Launch the simulator node (sim_bridge, or another that publishes the same topics) and the
    navigator, watch until the episode result; (probe, result, sim, nav)."""
    from rclpy.executors import SingleThreadedExecutor

    probe = TopicProbe(ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(probe.node)
    sim = launch(sim_module, sim_params)
    nav = launch("aeroact_ros.navigator", nav_params)
    try:
        spin_until(executor, lambda: probe.result is not None or not (sim.alive() and nav.alive()), timeout,
                   "the episode result")
    finally:
        executor.shutdown()
    assert sim.alive() and nav.alive(), sim.output() + nav.output()
    assert probe.result is not None
    assert probe.result["end_reason"] == "stop", (probe.result, nav.output()[-2000:])
    assert probe.result["metrics"]["success"] == 1.0, (probe.result["metrics"], nav.output()[-2000:])
    return probe, probe.result, sim, nav


@pytest.mark.timeout(120)
def test_expert_reaches_goal_through_ros(ros_context: Any, launch: Any) -> None:
    probe, result, _, _ = fly_episode(ros_context, launch, {**SIM, "episode_index": 1}, expert_navigator(1), 90)
    assert result["metrics"]["collision"] == 0.0
    assert probe.actions and all(parse_action(a) for a in probe.actions)
    assert parse_action(probe.actions[-1])[0].name == "stop"
    assert probe.state == "STOPPED"
    assert any(v[0] > 0 for v in probe.cmd_vel) and any(v[3] != 0 for v in probe.cmd_vel)


@pytest.mark.timeout(120)
def test_expert_reaches_goal_through_mavlink(ros_context: Any, ros_env: dict[str, str], launch: Any) -> None:
    """Same loop with the navigator's MAVLink output flying the sim's MAVLink vehicle (armed into
    OFFBOARD by the navigator, as on PX4); setpoints are wall-clock streamed, so a lower RTF."""
    port = 14600 + int(ros_env["ROS_DOMAIN_ID"])
    sim_params = {**SIM, "episode_index": 1, "real_time_factor": 4.0,
                  "mavlink_url": f"udpin:127.0.0.1:{port}", "mavlink_require_offboard": True}
    nav_params = expert_navigator(1, output="mavlink", mavlink_url=f"udpout:127.0.0.1:{port}",
                                  mavlink_rate=100.0, mavlink_mode="px4_offboard")
    probe, _, sim, _ = fly_episode(ros_context, launch, sim_params, nav_params, 100)
    assert not probe.cmd_vel  # motion went over MAVLink only
    assert "armed=True main_mode=6" in sim.output()
