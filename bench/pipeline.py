"""Cost of the camera path and the navigator's CPU share.

    .venv/bin/python bench/pipeline.py [--frames 300] [--navigator-seconds 10] [--no-navigator]

Part 1 (no ROS graph): sensor_msgs Image / CompressedImage -> RGB ndarray (msg_adapters.image)
-> KeyframeBuffer.add, for 224x224 and 640x480 as rgb8, bgr8 and jpeg; median per-frame wall and
CPU (thread) ms, and the share of one core that costs at a 30 Hz camera. Target <= 2 ms per 640x480 frame.

Part 2: CPU time (utime+stime from /proc/<pid>/stat, all threads) of a `navigator` process over
N seconds with a 30 Hz 224x224 camera on loopback DDS, first idle (no instruction), then with an
instruction (deciding + flying; an episode the policy ends is restarted at once, so it keeps
deciding; the count of decisions made is printed). The policy is --policy
(default: embedded if present, else a random 'embedded'-preset checkpoint).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from aeroact_ros.keyframes import KeyframeBuffer
from bench_model import INSTRUCTION, default_policy_spec, flight_frames, resolve_checkpoint
from msg_adapters.image import compressed_to_rgb, image_to_rgb, rgb_to_compressed, rgb_to_image

CAMERA_HZ = 30.0
SIZES = ((224, 224), (640, 480))
ENCODINGS = ("rgb8", "bgr8", "jpeg")
DOMAIN_ID = 171
REPO = Path(__file__).resolve().parents[1]


def messages(frames: list[np.ndarray], encoding: str) -> list:
    if encoding == "jpeg":
        return [rgb_to_compressed(f, fmt="jpeg", quality=90) for f in frames]
    return [rgb_to_image(f, encoding=encoding) for f in frames]


def image_path_costs(frames: list[np.ndarray], k: int = 8) -> dict[str, tuple[float, float]]:
    """encoding -> median (wall ms, CPU ms) per frame of decode + KeyframeBuffer.add, the encodings
    interleaved frame by frame (rotating order) so load and allocator state hit all alike, and
    medians so preemption by other processes does not count."""
    msgs = {encoding: messages(frames, encoding) for encoding in ENCODINGS}
    decoders = {encoding: compressed_to_rgb if encoding == "jpeg" else image_to_rgb for encoding in ENCODINGS}
    # A long episode's steady state, memory bounded (the navigator adds one keyframe per decision).
    buffers = {encoding: KeyframeBuffer(k, max_frames=64) for encoding in ENCODINGS}
    samples: dict[str, list[tuple[float, float]]] = {encoding: [] for encoding in ENCODINGS}
    for i in range(len(frames)):
        for encoding in ENCODINGS[i % 3:] + ENCODINGS[: i % 3]:
            wall, cpu = time.perf_counter(), time.thread_time()
            buffers[encoding].add(decoders[encoding](msgs[encoding][i]), i / CAMERA_HZ)
            samples[encoding].append((time.perf_counter() - wall, time.thread_time() - cpu))
    return {encoding: tuple(np.median(np.asarray(t) * 1e3, axis=0)) for encoding, t in samples.items()}


def proc_cpu_seconds(pid: int) -> float:
    """utime + stime of process `pid` (all its threads), from /proc/<pid>/stat."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def navigator_cpu(policy_dir: Path, seconds: float, log: Path) -> dict[str, float]:
    """CPU share of a navigator process idle and with an instruction, fed by a 30 Hz camera."""
    os.environ.update(ROS_DOMAIN_ID=str(DOMAIN_ID), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    import rclpy  # only this part needs a ROS graph

    from aeroact_ros.commander import Commander

    cmd = [sys.executable, "-m", "aeroact_ros.navigator", "--ros-args", "-p", f"policy:={policy_dir}",
           "-p", "odom_topic:=''"]
    with open(log, "w") as out:
        proc = subprocess.Popen(cmd, cwd=REPO, env=dict(os.environ), stdout=out, stderr=subprocess.STDOUT)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN_ID)
    commander = Commander(context=context, name="pipeline_bench")
    try:
        frame = rgb_to_image(flight_frames(1)[0])
        camera = commander.node.create_publisher(type(frame), "camera/image_raw", 10)
        instructed = False

        def stream(duration: float) -> None:
            end, tick = time.monotonic() + duration, time.monotonic()
            while time.monotonic() < end:
                if proc.poll() is not None:
                    raise SystemExit(f"navigator exited with {proc.returncode}; see {log}")
                camera.publish(frame)
                tick += 1.0 / CAMERA_HZ
                commander.executor.spin_once(timeout_sec=max(0.0, tick - time.monotonic()))
                # An episode the policy ended (a random model often says stop at once) is restarted,
                # so the instructed phase keeps deciding for the whole window.
                if instructed and commander.feedback().terminal:
                    commander.fly(INSTRUCTION)

        deadline = time.monotonic() + 120.0
        while not commander.states:  # model loaded and node up
            if time.monotonic() > deadline:
                raise SystemExit(f"navigator published no state within 120 s; see {log}")
            stream(0.5)
        stream(2.0)
        result = {}
        for phase in ("idle", "instructed"):
            if phase == "instructed":
                instructed = True
                commander.fly(INSTRUCTION)
            before, t0 = proc_cpu_seconds(proc.pid), time.monotonic()
            n_actions = len(commander.actions)
            stream(seconds)
            result[phase] = (proc_cpu_seconds(proc.pid) - before) / (time.monotonic() - t0)
            result[f"{phase}_decisions"] = len(commander.actions) - n_actions
        return result
    finally:
        commander.close()
        rclpy.try_shutdown(context=context)
        proc.terminate()
        proc.wait(timeout=10)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=300, help="frames per (size, encoding)")
    ap.add_argument("--navigator-seconds", type=float, default=10.0, help="measuring window per navigator phase")
    ap.add_argument("--no-navigator", action="store_true", help="skip part 2 (no ROS graph)")
    ap.add_argument("--policy", default=default_policy_spec(), help="embedded | random | checkpoint dir")
    args = ap.parse_args()

    print(f"load average {'/'.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} CPUs")
    print(f"{'frame':>9s} {'encoding':>8s} {'wall ms':>8s} {'CPU ms':>7s} {'core @30Hz':>10s}")
    for width, height in SIZES:
        # A few distinct views repeated: decode cost does not depend on which view.
        views = flight_frames(10, (width, height))
        frames = [views[i % len(views)] for i in range(args.frames)]
        for encoding, (wall_ms, cpu_ms) in image_path_costs(frames).items():
            print(f"{width:>4d}x{height:<4d} {encoding:>8s} {wall_ms:8.3f} {cpu_ms:7.3f} {cpu_ms * CAMERA_HZ / 10:9.1f}%")
    if args.no_navigator:
        print("navigator CPU share: skipped (--no-navigator)")
        return
    directory, description = resolve_checkpoint(args.policy)
    print(f"navigator policy: {description}")
    share = navigator_cpu(directory, args.navigator_seconds, Path("/tmp/aeroact_pipeline_navigator.log"))
    print(f"navigator CPU share (30 Hz 224x224 rgb8 camera, {args.navigator_seconds:.0f} s each, % of one core): "
          f"idle {share['idle'] * 100:.1f}%, instructed {share['instructed'] * 100:.1f}% "
          f"({share['instructed_decisions']} decisions in the window)")


if __name__ == "__main__":
    main()
