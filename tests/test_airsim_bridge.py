"""The AirSim bridge without Unreal: conversions, the msgpack-RPC client against a stand-in server
over real TCP (refused, timeout, error, restart, bad images), the node's frames, and one episode of
our city flown navigator -> airsim_bridge -> stand-in with the same metrics as through sim_bridge."""
from __future__ import annotations

import math
import socket
from typing import Any

import numpy as np
import pytest
from airsim_standin import StandInAirSim
from conftest import spin_until
from test_closed_loop import SIM, expert_navigator, fly_episode

from msg_adapters.airsim import AirSimFormatError, pose_from_airsim, pose_to_airsim, rgb_to_scene, scene_to_rgb
from sim_bridge.airsim_rpc import AirSimClient, AirSimError
from sim_bridge.episodes import load_episode
from sim_bridge.render import Camera, Renderer


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def standin() -> Any:
    scene, _ = load_episode(SIM["split"], SIM["seed"], 1)
    server = StandInAirSim(scene, Camera(224, 224, 90.0))
    server.start()
    yield server
    server.stop()


def test_ned_pose_conversions() -> None:
    pose = pose_to_airsim((1.0, 2.0, 3.0), 0.0)  # ENU: 3 m up, facing east
    assert pose["position"] == {"x_val": 2.0, "y_val": 1.0, "z_val": -3.0}
    q = pose["orientation"]  # NED yaw +90 deg (east)
    assert (q["w_val"], q["z_val"]) == pytest.approx((math.cos(math.pi / 4), math.sin(math.pi / 4)))
    for yaw in (-3.0, -1.0, 0.0, 0.5, 2.5):
        position, back = pose_from_airsim(pose_to_airsim((5.0, -7.0, 12.0), yaw))
        assert position == pytest.approx((5.0, -7.0, 12.0)) and math.remainder(back - yaw, 2 * math.pi) == pytest.approx(0.0)
    with pytest.raises(AirSimFormatError):
        pose_from_airsim({"position": {"x_val": 1.0}})


def test_scene_images_in_either_channel_order() -> None:
    rgb = np.random.default_rng(0).integers(0, 255, (4, 6, 3), dtype=np.uint8)
    for order in ("bgr", "rgb"):
        assert np.array_equal(scene_to_rgb(rgb_to_scene(rgb, order), order), rgb)
    assert np.array_equal(scene_to_rgb(rgb_to_scene(rgb, "bgr"), "rgb"), rgb[:, :, ::-1])  # the wrong setting shows
    rgba = np.concatenate([rgb, np.full((4, 6, 1), 255, np.uint8)], axis=2)
    assert np.array_equal(scene_to_rgb({**rgb_to_scene(rgb, "rgb"), "image_data_uint8": rgba.tobytes()}, "rgb"), rgb)
    with pytest.raises(AirSimFormatError, match="camera name"):
        scene_to_rgb({**rgb_to_scene(rgb, "rgb"), "image_data_uint8": b"", "width": 0}, "rgb")
    with pytest.raises(AirSimFormatError, match="3 or 4 channels"):
        scene_to_rgb({**rgb_to_scene(rgb, "rgb"), "image_data_uint8": rgb.tobytes()[:-5]}, "rgb")


def test_client_over_tcp_names_every_failure(standin: StandInAirSim) -> None:
    client = AirSimClient(port=standin.port, timeout=0.5)
    assert client.ping()
    client.set_pose((10.0, 20.0, 30.0), 1.0, "Drone_1")
    position, yaw = pose_from_airsim(client.pose("Drone_1"))
    assert position == pytest.approx((10.0, 20.0, 30.0)) and yaw == pytest.approx(1.0)
    standin.fault = "error"
    with pytest.raises(AirSimError, match="not found"):
        client.ping()
    standin.fault = "stall"
    with pytest.raises(AirSimError, match="timed out"):
        client.ping()
    standin.fault = ""
    assert client.ping()  # a fresh connection after the timeout
    port = standin.port
    standin.stop()
    with pytest.raises(AirSimError):
        client.ping()
    standin.start(port)  # the server restarts on its port: the next call reconnects
    assert client.ping()
    with pytest.raises(AirSimError, match="connection refused"):
        AirSimClient(port=_free_port(), timeout=0.5).ping()


@pytest.mark.parametrize("server_order, bridge_order", [("bgr", "bgr"), ("rgb", "rgb"), ("bgr", "rgb")])
def test_bridge_frames_are_the_servers_view(ros_context: Any, standin: StandInAirSim, server_order: str,
                                            bridge_order: str) -> None:
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from sim_bridge.airsim_bridge import AirSimBridge

    standin.channel_order = server_order
    params = {**SIM, "episode_index": 1, "airsim_port": standin.port, "airsim_channel_order": bridge_order,
              "publish_instruction": False}
    bridge = AirSimBridge(context=ros_context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(bridge)
    frames: list[np.ndarray] = []
    bridge._image_pub.publish = lambda msg: frames.append(np.frombuffer(bytes(msg.data), np.uint8).reshape(224, 224, 3))
    try:
        spin_until(executor, lambda: frames, 10, "a frame")
    finally:
        executor.shutdown()
        bridge.destroy_node()
    _, episode = load_episode(SIM["split"], SIM["seed"], 1)
    expected = Renderer(standin.scene, Camera(224, 224, 90.0)).render(np.array(episode.start_position), episode.start_yaw)
    assert standin.position == pytest.approx(tuple(episode.start_position))  # the bridge placed the vehicle
    assert np.array_equal(frames[0], expected if server_order == bridge_order else expected[:, :, ::-1])


def test_bad_server_answers_hold_and_never_crash(ros_context: Any, standin: StandInAirSim) -> None:
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from sim_bridge.airsim_bridge import AirSimBridge

    params = {**SIM, "episode_index": 1, "airsim_port": standin.port, "airsim_timeout": 0.3,
              "publish_instruction": False}
    bridge = AirSimBridge(context=ros_context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(bridge)
    frames: list[Any] = []
    bridge._image_pub.publish = frames.append
    try:
        for fault in ("empty_image", "wrong_size", "error", "stall"):
            standin.fault = fault
            before = bridge.rpc_failures
            spin_until(executor, lambda: bridge.rpc_failures >= before + 2, 10, f"failures on {fault}")
            assert not frames  # no frame from a bad answer
        standin.fault = ""
        spin_until(executor, lambda: frames, 10, "frames once the server is well again")
        assert not bridge.run.done  # a misbehaving server never ends (or moves) the episode
    finally:
        executor.shutdown()
        bridge.destroy_node()


@pytest.mark.timeout(180)
def test_an_episode_through_airsim_bridge_scores_as_through_sim_bridge(ros_context: Any, launch: Any,
                                                                      standin: StandInAirSim) -> None:
    # lockstep: sim time waits for each tick's command, so both runs fly the same commands exactly
    _, through_sim, sim, nav = fly_episode(ros_context, launch, {**SIM, "episode_index": 1, "lockstep": True},
                                           expert_navigator(1), 90)
    sim.stop(), nav.stop()  # their latched result must not answer for the second run
    standin.position, standin.yaw, standin.collided = (0.0, 0.0, 0.0), 0.0, False
    bridge_params = {**SIM, "episode_index": 1, "airsim_port": standin.port, "lockstep": True}
    _, through_airsim, bridge, _ = fly_episode(ros_context, launch, bridge_params, expert_navigator(1), 90,
                                          sim_module="sim_bridge.airsim_bridge")
    a, b = through_sim["metrics"], through_airsim["metrics"]
    assert (a["success"], a["oracle_success"], a["collision"]) == (b["success"], b["oracle_success"], b["collision"]) == (1, 1, 0)
    # Same renderer, same integration, same commands: the same path (AirSim's pose round trip is float32)
    assert b["ne"] == pytest.approx(a["ne"], abs=1e-3) and b["ndtw"] == pytest.approx(a["ndtw"], abs=1e-3)
    assert {"simSetVehiclePose", "simGetImages", "simGetCollisionInfo"} <= set(standin.calls), bridge.output()


def test_config_yaml_matches_declared_parameters() -> None:
    from pathlib import Path

    import yaml

    from sim_bridge.airsim_bridge import AirSimBridge

    config = Path(__file__).resolve().parents[1] / "config" / "airsim_bridge.yaml"
    declared = yaml.safe_load(config.read_text())["airsim_bridge"]["ros__parameters"]
    assert declared == {name: default for name, (default, _) in AirSimBridge.PARAMETERS.items()}


def test_aeroact_eval_flies_aerialvln_episode_files_on_airsim_as_on_our_city(tmp_path, standin: StandInAirSim) -> None:
    """An AerialVLN-format file (NED) of three of our episodes, flown by `aeroact-eval --env airsim`
    on the stand-in, gives the same decisions and metrics as `NavEnv` on our city."""
    import json

    from conftest import ImagePolicy

    from aeroact_ros.policy import register_policy
    from aeroact_ros.training.evaluate import EvalConfig, evaluate, run_episode
    from msg_adapters.frames import enu_to_ned, yaw_enu_to_ned, yaw_to_quaternion
    from sim_bridge.env import NavEnv
    from sim_bridge.episodes import generate_episodes, scene_for

    episodes = [e for e in generate_episodes("val_unseen", 6, 0) if e.scene_seed == 1003]  # one scene: one server
    assert len(episodes) == 3

    def ned(p):
        return list(enu_to_ned(tuple(p)))

    entries = [{"episode_id": e.episode_id, "scene_id": e.scene_seed, "instruction": {"instruction_text": e.instruction},
                "start_position": ned(e.start_position), "start_rotation": list(yaw_to_quaternion(yaw_enu_to_ned(e.start_yaw))),
                "goals": [{"position": ned(e.goal)}], "reference_path": [ned(p) for p in e.reference_path]}
               for e in episodes]
    (tmp_path / "val_unseen.json").write_text(json.dumps({"episodes": entries}))
    standin.scene = scene_for(1003)
    standin.renderer = Renderer(standin.scene, Camera(width=64, height=64))
    standin.reset()
    register_policy("test-image-policy", lambda **_: ImagePolicy(stop_after=6))
    cfg = EvalConfig(episodes=3, image_size=64, max_steps=80, env="airsim", episodes_file=str(tmp_path / "val_unseen.json"),
                     airsim=f"127.0.0.1:{standin.port}")
    summary = evaluate("test-image-policy", cfg, tmp_path / "airsim")
    env = NavEnv(split="val_unseen", max_steps=80, image_size=64)
    for episode in episodes:
        ours = run_episode(episode, ImagePolicy(stop_after=6), env, EvalConfig(image_size=64, max_steps=80))
        theirs = json.loads((tmp_path / "airsim" / "episodes" / f"{episode.episode_id}.json").read_text())
        assert [a["text"] for a in theirs["actions"]] == [a["text"] for a in ours["actions"]]
        for key in ("ne", "success", "oracle_success", "ndtw", "spl", "collision", "steps"):
            assert theirs[key] == pytest.approx(ours[key], abs=1e-6), key
    assert summary["episodes"] == 3 and set(summary["airvln_compat"]) >= {"sr", "ne", "ndtw"}


def test_velocity_mode_commands_the_server_and_follows_its_pose(ros_context: Any, standin: StandInAirSim) -> None:
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from sim_bridge.airsim_bridge import AirSimBridge
    from sim_bridge.node import Command

    params = {**SIM, "episode_index": 1, "airsim_port": standin.port, "airsim_mode": "velocity",
              "publish_instruction": False, "cmd_timeout": 1e9}
    bridge = AirSimBridge(context=ros_context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(bridge)
    try:
        spin_until(executor, lambda: bridge.run is not None, 10, "the episode")
        start = np.array(bridge.run.episode.start_position)
        bridge._command = Command((0.0, 0.0, 2.0), 0.0, bridge.sim_t)  # climb at 2 m/s
        spin_until(executor, lambda: standin.position[2] > start[2] + 1.0, 10, "the server's vehicle to climb")
        assert {"enableApiControl", "armDisarm", "moveByVelocityBodyFrame"} <= set(standin.calls)
        assert bridge.run.uav.state.position == pytest.approx(np.array(standin.position), abs=0.5)  # the server's pose
        assert standin.position[:2] == pytest.approx(tuple(start[:2]), abs=1e-6)  # straight up, in ENU
    finally:
        executor.shutdown()
        bridge.destroy_node()
