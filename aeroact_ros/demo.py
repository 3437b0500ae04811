"""`python -m aeroact_ros.demo` (run by `make demo`): one episode end to end over ROS 2.

Starts `sim_bridge` and `navigator` as separate processes on loopback DDS (sim time faster
than real time), watches the camera, the actions and the episode result from this process,
then writes to --out: trajectory.png (executed vs reference, top-down + altitude),
egocentric.png (8 camera frames with the action being flown), egocentric.mp4 (the camera with
the action text overlaid), result.json, and prints a summary.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any, Sequence

import cv2
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image
from std_msgs.msg import String
from tqdm import tqdm

from aeroact_ros.interface import ACTION, LATCHED_QOS, PROGRESS, SIM_EPISODE
from msg_adapters.image import ImageError, image_to_rgb
from msg_adapters.stamps import stamp_seconds


class Watcher(Node):
    """Collects camera frames (captioned with the latest action and progress report) and the episode result."""

    def __init__(self) -> None:
        super().__init__("aeroact_demo")
        self.frames: list[tuple[np.ndarray, str, str]] = []
        self.action = ""
        self.progress = ""
        self.result: dict[str, Any] | None = None
        self.sim_time = 0.0
        self.create_subscription(Image, "camera/image_raw", self._on_image, qos_profile_sensor_data)
        self.create_subscription(String, ACTION, self._on_action, 10)
        self.create_subscription(String, PROGRESS, self._on_progress, 10)
        self.create_subscription(String, SIM_EPISODE, self._on_result, LATCHED_QOS)

    def _on_image(self, msg: Image) -> None:
        try:
            self.frames.append((image_to_rgb(msg), self.action, self.progress))
        except ImageError as exc:
            self.get_logger().warning(f"demo skipped a frame: {exc}")
        self.sim_time = stamp_seconds(msg.header.stamp)

    def _on_action(self, msg: String) -> None:
        self.action = msg.data

    def _on_progress(self, msg: String) -> None:
        self.progress = json.loads(msg.data).get("completed", "")

    def _on_result(self, msg: String) -> None:
        self.result = json.loads(msg.data)


def write_video(frames: Sequence[tuple[np.ndarray, str, str]], path: Path, fps: float, scale: int = 2) -> Path:
    """MP4 of the frames, upscaled, with the caption drawn along the bottom."""
    if not frames:
        raise ValueError("no camera frames were received")
    h, w = frames[0][0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w * scale, h * scale))
    for rgb, caption, _ in frames:
        bgr = cv2.resize(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
        text = caption.removeprefix("The next action is ").rstrip(".") or "(deciding)"
        cv2.rectangle(bgr, (0, h * scale - 28), (w * scale, h * scale), (0, 0, 0), -1)
        cv2.putText(bgr, text[:60], (6, h * scale - 9), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        writer.write(bgr)
    writer.release()
    return path


def node_command(module: str, params: dict[str, Any]) -> list[str]:
    args = [sys.executable, "-m", module, "--ros-args"]
    for name, value in params.items():
        args += ["-p", f"{name}:={json.dumps(value) if isinstance(value, (bool, str)) else value}"]
    return args


def run(args: argparse.Namespace) -> int:
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(args.domain_id),
           "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "2")}
    os.environ.update(env)
    episode = {"split": args.split, "seed": args.seed, "episode_index": args.episode_index}
    sim_params = {**episode, "real_time_factor": args.rtf, "camera_rate": args.camera_rate}
    nav_params = {"use_sim_time": True, "policy": args.policy}
    if args.policy == "expert":
        nav_params |= {"expert_split": args.split, "expert_seed": args.seed, "expert_episode_index": args.episode_index}
    logs = {name: open(out / f"{name}.log", "w") for name in ("sim_bridge", "navigator")}
    # The navigator first: it loads the model while the sim waits for nothing (instruction is latched).
    procs = {
        "navigator": subprocess.Popen(node_command("aeroact_ros.navigator", nav_params), env=env,
                                      stdout=logs["navigator"], stderr=subprocess.STDOUT),
        "sim_bridge": subprocess.Popen(node_command("sim_bridge.node", sim_params), env=env,
                                       stdout=logs["sim_bridge"], stderr=subprocess.STDOUT),
    }
    rclpy.init()
    watcher = Watcher()
    executor = SingleThreadedExecutor()
    executor.add_node(watcher)
    deadline = time.monotonic() + args.timeout
    try:
        with tqdm(desc="sim time", unit="s", bar_format="{desc}: {n:.0f} s [{elapsed}]", disable=None,
                  mininterval=1.0) as bar:
            while watcher.result is None and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.1)
                bar.n = watcher.sim_time
                bar.refresh()
                dead = [name for name, p in procs.items() if p.poll() is not None]
                if dead:
                    break
    finally:
        executor.shutdown()
        watcher.destroy_node()
        rclpy.try_shutdown()
        for proc in procs.values():
            if proc.poll() is None:
                proc.send_signal(2)
        for proc in procs.values():
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
        for log in logs.values():
            log.close()
    result = watcher.result
    if result is None:
        for name in procs:
            tail = (out / f"{name}.log").read_text()[-1500:]
            print(f"--- {name} log (tail) ---\n{tail}", file=sys.stderr)
        print("demo: the episode did not finish (see the logs above)", file=sys.stderr)
        return 1
    return report(result, watcher.frames, out, args)


def caption(action: str, progress: str) -> str:
    """A strip caption: the action chosen last, and what the model last said is done."""
    text = action.removeprefix("The next action is ") or "(deciding)"
    return f"{text}\ndone: {textwrap.shorten(progress, 100)}" if progress else text


def report(result: dict[str, Any], frames: list[tuple[np.ndarray, str, str]], out: Path,
           args: argparse.Namespace) -> int:
    from sim_bridge.episodes import load_episode
    from sim_bridge.plot import frames_strip, plot_episode_record

    _, episode = load_episode(args.split, args.seed, args.episode_index)
    (out / "result.json").write_text(json.dumps(result, indent=2))
    png = plot_episode_record(episode, result["path"], out / "trajectory.png")
    mp4 = write_video(frames, out / "egocentric.mp4", fps=args.camera_rate * 2)
    picks = np.linspace(0, len(frames) - 1, min(8, len(frames))).astype(int)
    strip = frames_strip([frames[i][0] for i in picks],
                         [caption(*frames[i][1:]) for i in picks],
                         out / "egocentric.png", title=result["instruction"])
    m = result["metrics"]
    print(f"episode {result['episode_id']} ({args.policy} policy) ended: {result['end_reason']}")
    print(f"  instruction: {result['instruction']}")
    print(f"  NE {m['ne']:.1f} m | success {m['success']:.0f} | oracle {m['oracle_success']:.0f} | "
          f"nDTW {m['ndtw']:.3f} | SDTW {m['sdtw']:.3f} | SPL {m['spl']:.3f} | collision {m['collision']:.0f} | "
          f"sim {result['sim_duration']:.0f} s")
    print(f"  wrote {png}, {strip}, {mp4}, {out / 'result.json'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m aeroact_ros.demo", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", default="embedded", help="navigator policy spec (embedded | model dir | expert)")
    parser.add_argument("--split", default="val_unseen", help="episode split")
    parser.add_argument("--seed", type=int, default=0, help="episode seed")
    parser.add_argument("--episode-index", type=int, default=0, help="episode index in (split, seed)")
    parser.add_argument("--rtf", type=float, default=5.0, help="sim real_time_factor")
    parser.add_argument("--camera-rate", type=float, default=5.0, help="camera Hz (sim time)")
    parser.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "42")),
                        help="ROS_DOMAIN_ID for all three processes")
    parser.add_argument("--timeout", type=float, default=900.0, help="wall seconds before giving up")
    parser.add_argument("--out", type=Path, default=Path("demo_out"), help="output directory")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not 0 <= args.domain_id <= 232:  # Fast DDS derives UDP ports from it; above 232 they overflow
        parser.error(f"--domain-id must be in 0..232, got {args.domain_id}")
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
