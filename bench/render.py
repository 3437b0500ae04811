"""Renderer throughput on one core: frames/s at 224x224 and 640x480 over a varied flight path.

    .venv/bin/python bench/render.py [--seed 0] [--frames 200]

Prints fps per resolution and the ratio to the 100 fps target (torch is not involved).
"""
from __future__ import annotations

import argparse
import math
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402

from sim_bridge.render import Camera, Renderer  # noqa: E402
from sim_bridge.world import generate_scene  # noqa: E402

TARGET_FPS = 100.0


def flight_path(n: int) -> list[tuple[tuple[float, float, float], float]]:
    """A climbing spiral over the city: low street level to above the roofs, all headings."""
    poses = []
    for i in range(n):
        s = i / max(n - 1, 1)
        r = 40.0 + 120.0 * s
        a = 6.0 * math.pi * s
        poses.append(((r * math.cos(a), r * math.sin(a), 4.0 + 86.0 * s), a + math.pi / 2 + 0.3 * math.sin(7 * a)))
    return poses


def fps(renderer: Renderer, poses: list, scene) -> float:
    poses = [(p, y) for p, y in poses if not scene.collides(p, 0.5)]
    renderer.render(*poses[0])  # warm the per-pitch ray cache
    t0 = time.perf_counter()
    for p, y in poses:
        renderer.render(p, y)
    return len(poses) / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=0, help="scene seed")
    ap.add_argument("--frames", type=int, default=200, help="poses along the flight path")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    scene = generate_scene(args.seed)
    poses = flight_path(args.frames)
    print(f"scene {args.seed}: {len(scene.boxes)} boxes, {len(scene.patches)} patches; {args.frames} poses, 1 thread")
    print(f"{'resolution':>12} {'fps':>8} {'ms/frame':>9} {'vs target':>10}")
    for w, h in ((224, 224), (640, 480)):
        f = fps(Renderer(scene, Camera(w, h)), poses, scene)
        print(f"{f'{w}x{h}':>12} {f:8.1f} {1000 / f:9.2f} {f / TARGET_FPS:9.2f}x")


if __name__ == "__main__":
    main()
