"""Soak: the navigator deciding for minutes under a 30 Hz 640x480 camera; is anything growing?

    .venv/bin/python bench/soak.py [--minutes 10] [--fps 30] [--width 640 --height 480]
                                   [--policy random|embedded|DIR] [--threads 1] [--domain 200]

The camera runs in its own process (rclpy publisher, rgb8, stamped at publication) over
loopback DDS; the navigator (real node, the AeroAct policy in its worker thread) runs here.
Every second the script samples this process's RSS and the navigator's counters; per minute it
prints RSS, decisions and their mean latency, frames received per second (vs published), and
the age of frames when the navigator receives them (node clock minus header stamp: this is
where a growing executor/subscription backlog would show). When an episode ends the
instruction is re-sent at once so the navigator keeps deciding.

`--policy random` (default while no embedded checkpoint exists) is the real architecture with
random weights: its latency and memory are the real model's, but it answers "stop" every time.
So that the soak exercises the whole decide -> fly -> observe cycle, `--keep-flying` (default)
flies a 15-degree turn in place of a "stop" (counted and printed; the model still runs for every
decision). This is a load generator, not navigation.
"""
from __future__ import annotations

from collections.abc import Sequence

import argparse
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from aeroact_ros.actions import parse_action

INSTRUCTION = "fly forward along the road, turn left at the blue building and stop above the water tank"
# Wide limits and fast primitives: the soak measures the loop, not the fence.
NAV_PARAMS = {"control_rate": 20.0, "linear_speed": 10.0, "vertical_speed": 4.0, "yaw_rate_deg": 120.0,
              "max_linear_speed": 10.0, "max_vertical_speed": 4.0, "max_yaw_rate_deg": 120.0, "odom_topic": "",
              "start_altitude": 100.0, "max_altitude": 10000.0, "max_distance": 1e6,
              "repeat_stop_identical": 0, "repeat_stop_turns": 0, "decision_timeout": 120.0}


def rss_mb(pid: int | str = "self") -> float:
    with open(f"/proc/{pid}/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith("VmRSS:")) / 1024.0


def camera_main(fps: float, width: int, height: int) -> None:
    """The camera process: pre-rendered sim views, cycled at `fps`, stamped when published."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    from bench_model import flight_frames
    from msg_adapters.image import rgb_to_image

    frames = flight_frames(30, size=(width, height))
    rclpy.init()
    node = Node("soak_camera")
    pub = node.create_publisher(Image, "camera/image_raw", qos_profile_sensor_data)
    count = 0

    def publish() -> None:
        nonlocal count
        pub.publish(rgb_to_image(frames[count % len(frames)], node.get_clock().now().to_msg()))
        count += 1

    node.create_timer(1.0 / fps, publish)
    started = time.monotonic()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        print(f"camera published {count} frames in {time.monotonic() - started:.1f} s", flush=True)
        node.destroy_node()
        rclpy.try_shutdown()


class KeepFlying:
    """The policy's real call, with "stop" replaced by a turn so the episode never ends."""

    TURN = "The next action is turn left 15 degrees."

    def __init__(self, policy: object) -> None:
        self.policy = policy
        self.replaced = 0

    def reset(self) -> None:
        self.policy.reset()

    def decide(self, frames: list, instruction: str, previous: Sequence[str] = ()) -> str:
        text = self.policy.decide(frames, instruction)
        if parse_action(text)[0].name != "stop":
            return text
        self.replaced += 1
        return self.TURN


@dataclass
class Minute:
    rss: list[float] = field(default_factory=list)
    ages: list[float] = field(default_factory=list)
    latencies: list[float] = field(default_factory=list)
    decisions: int = 0
    frames: int = 0
    episodes: int = 0


def summarize(minutes: list[Minute], fps: float) -> None:
    print(f"\n{'min':>3} {'RSS MB':>7} {'dec/min':>7} {'lat ms':>7} {'frames/s':>8} "
          f"{'recv %':>6} {'age p50':>7} {'age p95':>7} {'age max':>7} {'episodes':>8}")
    for i, m in enumerate(minutes, 1):
        ages = np.array(m.ages) if m.ages else np.zeros(1)
        lat = float(np.mean(m.latencies)) if m.latencies else float("nan")
        fps_in = m.frames / len(m.rss)  # one sample per second
        print(f"{i:>3} {np.mean(m.rss):>7.1f} {m.decisions:>7d} {lat:>7.0f} {fps_in:>8.1f} "
              f"{100 * fps_in / fps:>6.1f} {np.percentile(ages, 50):>7.1f} {np.percentile(ages, 95):>7.1f} "
              f"{ages.max():>7.1f} {m.episodes:>8d}")
    if len(minutes) >= 2:
        first, last = minutes[0], minutes[-1]
        rates = np.array([m.decisions for m in minutes], dtype=float)
        print(f"\nRSS growth first->last minute: {np.mean(last.rss) - np.mean(first.rss):+.1f} MB "
              f"(start {first.rss[0]:.1f} MB, end {last.rss[-1]:.1f} MB)")
        print(f"decision rate last/first: {rates[-1] / max(rates[0], 1):.2f}x; "
              f"per-minute CV {rates.std() / max(rates.mean(), 1e-9):.2f}")
        print(f"frame age p95 last/first: {np.percentile(last.ages, 95) / max(np.percentile(first.ages, 95), 1e-9):.2f}x")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=10.0, help="soak duration (default 10)")
    parser.add_argument("--fps", type=float, default=30.0, help="camera rate, Hz (default 30)")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--policy", default=None, help="random | embedded | checkpoint dir (default: embedded if "
                                                       "present, else random)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads for the policy (default 1)")
    parser.add_argument("--domain", type=int, default=200, help="ROS_DOMAIN_ID (default 200)")
    parser.add_argument("--episode-steps", type=int, default=500,
                        help="max_episode_steps (default 500, the navigator's): the keyframe buffer holds every "
                             "keyframe of an episode, so this bounds its memory")
    parser.add_argument("--keep-flying", action=argparse.BooleanOptionalAction, default=True,
                        help="fly a turn where the model says stop, so the loop keeps flying (default on)")
    parser.add_argument("--camera", action="store_true", help=argparse.SUPPRESS)  # the child process role
    args = parser.parse_args(argv)
    os.environ["ROS_DOMAIN_ID"] = str(args.domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if args.camera:
        camera_main(args.fps, args.width, args.height)
        return

    import rclpy
    import torch
    from rclpy.parameter import Parameter

    from aeroact_ros.commander import Commander
    from aeroact_ros.navigator import Navigator
    from aeroact_ros.policy import load_policy
    from bench_model import default_policy_spec, resolve_checkpoint

    torch.set_num_threads(args.threads)
    directory, description = resolve_checkpoint(args.policy or default_policy_spec())
    print(f"policy: {description}")
    model = load_policy(str(directory))
    policy = KeepFlying(model) if args.keep_flying else model
    camera = subprocess.Popen([sys.executable, __file__, "--camera", "--fps", str(args.fps), "--width",
                               str(args.width), "--height", str(args.height), "--domain", str(args.domain)],
                              env={**os.environ, "OMP_NUM_THREADS": "1"})
    rclpy.init()
    params = {**NAV_PARAMS, "max_episode_steps": args.episode_steps}
    nav = Navigator(policy=policy, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    commander = Commander(nodes=[nav])
    executor = commander.executor
    minutes: list[Minute] = []
    counters = nav.status.counters
    try:
        commander.fly(INSTRUCTION)
        seconds = int(args.minutes * 60)
        last_decisions, last_frames, episode = counters.decisions, counters.frames, nav.status.episode_id
        t_next = time.monotonic() + 1.0
        for second in tqdm(range(seconds), desc="soak", unit="s"):
            if second % 60 == 0:
                minutes.append(Minute())
            while time.monotonic() < t_next:
                executor.spin_once(timeout_sec=max(0.0, min(0.05, t_next - time.monotonic())))
                if nav.status.terminal:  # the episode ended (stop, refusal): keep the navigator deciding
                    commander.fly(INSTRUCTION)
            t_next += 1.0
            m = minutes[-1]
            m.rss.append(rss_mb())
            m.ages.append(nav.status.camera_age_ms)
            if counters.decisions > last_decisions:
                m.latencies.append(nav.status.decision_latency_ms)
            m.decisions += counters.decisions - last_decisions
            m.frames += counters.frames - last_frames
            last_decisions, last_frames = counters.decisions, counters.frames
            if nav.status.episode_id != episode:
                m.episodes += 1
                episode = nav.status.episode_id
        if camera.poll() is not None:
            raise SystemExit(f"camera process died (rc {camera.returncode})")
    finally:
        camera.send_signal(signal.SIGINT)
        camera.wait(10)
        commander.close()
        nav.destroy_node()
        rclpy.try_shutdown()
    print(f"counters: {vars(counters)}")
    if isinstance(policy, KeepFlying):
        print(f"keep-flying: {policy.replaced} of {counters.decisions} 'stop' answers flown as a turn")
    summarize(minutes, args.fps)


if __name__ == "__main__":
    main()
