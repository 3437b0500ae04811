#!/usr/bin/env python3
"""Build the committed test bag tests/data/aerialvln_demo_bag from real AerialVLN frames.

Every `--every`-th frame of <data>/rgb/frame_XXX.jpg goes in unchanged (its original JPEG
bytes, RGB) as sensor_msgs/CompressedImage on camera/image_raw/compressed, one per `--period`
seconds; the episode's sub-instructions from labeled_segments.json, joined, go once on
/aeroact/instruction (latched QoS) just before the first frame. Stamps start at 1 s (ROS treats
0 as unset) and header stamps equal bag stamps, so `aeroact-bag play --clock` replays a
consistent timeline. Needs only rosbags (no rclpy).
"""
from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Writer
from tqdm import tqdm

from aeroact_ros.bag import STORAGES, TYPESTORE, bag_qos

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "aerialvln_demo"
OUT = Path(__file__).resolve().parents[1] / "tests" / "data" / "aerialvln_demo_bag"
T0_NS = 1_000_000_000


def instruction_text(labeled_segments: Path) -> tuple[str, str]:
    """(episode id, its sub-instructions joined in segment order)."""
    episodes = json.loads(labeled_segments.read_text())
    episode_id, segments = next(iter(episodes.items()))
    ordered = sorted(segments, key=lambda s: s["seg_id"])
    return episode_id, " ".join(s["sub_instruction"].strip() for s in ordered)


def stamp(ns: int):  # noqa: ANN201 - a rosbags builtin_interfaces/msg/Time
    time_type = TYPESTORE.types["builtin_interfaces/msg/Time"]
    return time_type(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def build(data: Path, out: Path, every: int, period: float, storage: str) -> dict[str, int]:
    frames = sorted((data / "rgb").glob("frame_*.jpg"))[::every]
    if not frames:
        raise SystemExit(f"no frames in {data / 'rgb'}")
    episode_id, instruction = instruction_text(data / "labeled_segments.json")
    string_type = TYPESTORE.types["std_msgs/msg/String"]
    header_type = TYPESTORE.types["std_msgs/msg/Header"]
    image_type = TYPESTORE.types["sensor_msgs/msg/CompressedImage"]
    if out.exists():
        shutil.rmtree(out)
    with Writer(out, version=9, storage_plugin=STORAGES[storage]) as writer:
        text_conn = writer.add_connection("/aeroact/instruction", "std_msgs/msg/String", typestore=TYPESTORE,
                                          offered_qos_profiles=[bag_qos(reliable=True, latched=True)])
        image_conn = writer.add_connection("camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage",
                                           typestore=TYPESTORE,
                                           offered_qos_profiles=[bag_qos(reliable=False, latched=False)])
        writer.write(text_conn, T0_NS, TYPESTORE.serialize_cdr(string_type(data=instruction), "std_msgs/msg/String"))
        for i, path in enumerate(tqdm(frames, desc="frames", unit="frame")):
            ns = T0_NS + int((i + 0.5) * period * 1e9)
            msg = image_type(header=header_type(stamp=stamp(ns), frame_id=f"camera/{episode_id}/{path.stem}"),
                             format="jpeg", data=np.frombuffer(path.read_bytes(), dtype=np.uint8))
            writer.write(image_conn, ns, TYPESTORE.serialize_cdr(msg, "sensor_msgs/msg/CompressedImage"))
    return {"frames": len(frames), "instruction_chars": len(instruction)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=DATA, help="AerialVLN demo data directory")
    parser.add_argument("--out", type=Path, default=OUT, help="bag directory to (re)create")
    parser.add_argument("--every", type=int, default=4, help="keep every N-th frame")
    parser.add_argument("--period", type=float, default=0.5, help="seconds between kept frames")
    parser.add_argument("--storage", choices=sorted(STORAGES), default="sqlite3")
    args = parser.parse_args()
    summary = build(args.data, args.out, args.every, args.period, args.storage)
    size = sum(f.stat().st_size for f in args.out.rglob("*") if f.is_file())
    print(f"wrote {args.out}: {summary}, {size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
