"""Fuzz: > 1000 randomized malformed Image / CompressedImage messages, interleaved with valid
frames, into two real navigators (raw and compressed transport) over loopback DDS. Neither dies,
RSS stays bounded, both keep deciding on the valid frames only, and every reject is counted."""
from __future__ import annotations

from collections.abc import Sequence

import io
import struct
from typing import Any, Callable

import cv2
import numpy as np
import pytest
from conftest import FAST, make_navigator, spin_until

from msg_adapters.image import ImageError, compressed_to_rgb, image_to_rgb

ROS_DOMAINS = range(180, 220)
SHAPE = (32, 48, 3)
BATCH = 4  # below the sensor-data QoS depth (5): nothing is dropped between spins


def rss_mb() -> float:
    with open("/proc/self/status") as status:
        line = next(line for line in status if line.startswith("VmRSS:"))
    return int(line.split()[1]) / 1024.0


def jpeg(rgb: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".jpg", rgb[:, :, ::-1])
    assert ok
    return data.tobytes()


def with_sof_size(data: bytes, height: int, width: int) -> bytes:
    """A JPEG whose frame header claims another size (a decompression bomb, or a lie)."""
    at = data.index(b"\xff\xc0") + 5  # SOF0: marker, length (2), precision (1), then height, width
    return data[:at] + struct.pack(">HH", height, width) + data[at + 4:]


def png_claiming(width: int, height: int) -> bytes:
    from PIL import Image as PILImage

    buffer = io.BytesIO()
    PILImage.new("RGB", (4, 4)).save(buffer, format="PNG")
    data = bytearray(buffer.getvalue())
    data[16:24] = struct.pack(">II", width, height)  # IHDR width/height (CRC now wrong too)
    return bytes(data)


class Fuzzer:
    """Randomized malformed messages (and valid ones) for both transports."""

    ENCODINGS = ["yuv422", "bayer_rggb8", "", "RGB8 ", "16UC1", "32FC1", "rgb 8", "jpeg", "\u00e9ncoding"]

    def __init__(self, seed: int = 0) -> None:
        from sensor_msgs.msg import CompressedImage, Image

        self.rng = np.random.default_rng(seed)
        self.Image, self.CompressedImage = Image, CompressedImage
        self.valid_jpeg = jpeg(self.frame())

    def frame(self) -> np.ndarray:
        return self.rng.integers(0, 255, SHAPE, dtype=np.uint8)

    def valid_raw(self) -> Any:
        h, w, _ = SHAPE
        return self.Image(height=h, width=w, encoding="rgb8", step=w * 3, data=self.frame().tobytes())

    def valid_compressed(self) -> Any:
        return self.CompressedImage(format="jpeg", data=jpeg(self.frame()))

    def bad_raw(self) -> Any:
        rng = self.rng
        h, w = int(rng.integers(1, 64)), int(rng.integers(1, 64))
        kind = int(rng.integers(0, 7))
        enc, bpp = [("rgb8", 3), ("bgr8", 3), ("rgba8", 4), ("mono8", 1), ("mono16", 2)][int(rng.integers(0, 5))]
        if kind == 0:  # step shorter than a row
            step = int(rng.integers(0, w * bpp))
            return self.Image(height=h, width=w, encoding=enc, step=step, data=bytes(step * h))
        if kind == 1:  # height x step does not match the data
            size = int(rng.integers(0, 2 * h * w * bpp + 2))
            size += size == h * w * bpp
            return self.Image(height=h, width=w, encoding=enc, step=w * bpp, data=bytes(size))
        if kind == 2:  # unknown encoding
            encoding = self.ENCODINGS[int(rng.integers(0, len(self.ENCODINGS)))]
            return self.Image(height=h, width=w, encoding=encoding, step=w * 3, data=bytes(h * w * 3))
        if kind == 3:  # empty data
            return self.Image(height=h, width=w, encoding=enc, step=w * bpp, data=b"")
        if kind == 4:  # huge dimensions, little data (uint32 fields up to 2^32 - 1)
            big = int(rng.integers(9000, 2**32))
            return self.Image(height=big, width=int(rng.integers(1, 2**32)), encoding=enc, step=big, data=bytes(16))
        if kind == 5:  # zero dimensions
            return self.Image(height=0, width=w, encoding=enc, step=w * bpp, data=bytes(w * bpp))
        # a consistent header whose step*height overflows 32 bits
        return self.Image(height=2**16, width=2**16 - 1, encoding="rgb8", step=2**17, data=bytes(64))

    def bad_compressed(self) -> Any:
        rng = self.rng
        kind = int(rng.integers(0, 6))
        good = self.valid_jpeg
        if kind == 0:
            data = b""
        elif kind == 1:
            data = rng.integers(0, 256, int(rng.integers(1, 2000)), dtype=np.uint8).tobytes()
        elif kind == 2:  # truncated JPEG
            data = good[:int(rng.integers(2, len(good) - 2))]
        elif kind == 3:  # JPEG claiming a huge frame
            data = with_sof_size(good, int(rng.integers(8193, 65536)), int(rng.integers(8193, 65536)))
        elif kind == 4:  # PNG claiming a huge frame
            data = png_claiming(int(rng.integers(8193, 2**31)), int(rng.integers(8193, 2**31)))
        else:  # random bytes behind a JPEG start-of-image marker, with an end marker
            data = b"\xff\xd8" + rng.integers(0, 256, int(rng.integers(10, 500)), dtype=np.uint8).tobytes() + b"\xff\xd9"
        return self.CompressedImage(format=["jpeg", "png", "", "bmp"][int(rng.integers(0, 4))], data=data)


def adapter_rejects(decode: Callable[[Any], np.ndarray], msg: Any) -> bool:
    try:
        decode(msg)
    except ImageError:
        return True
    return False


class Deciding:
    """Turns 15 degrees each decision and checks it is only ever shown valid frames."""

    def __init__(self) -> None:
        self.decisions = 0
        self.bad_frames = 0

    def reset(self) -> None:
        """Stateless."""

    def decide(self, frames: list, instruction: str, previous: Sequence[str] = ()) -> str:
        self.decisions += 1
        self.bad_frames += sum(f.shape != SHAPE or f.dtype != np.uint8 for f in frames)
        return "The next action is turn left 15 degrees."


@pytest.mark.timeout(90)
def test_fuzzed_images_never_kill_leak_or_stop_the_navigator(ros_context: Any) -> None:
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import CompressedImage, Image
    from std_msgs.msg import String

    from aeroact_ros.interface import LATCHED_QOS

    fuzz = Fuzzer(seed=7)
    loose = {**FAST, "repeat_stop_turns": 0, "repeat_stop_identical": 0, "max_episode_steps": 100000,
             "camera_timeout": 5.0}
    policies = {"raw": Deciding(), "jpeg": Deciding()}
    navs = {"raw": make_navigator(ros_context, policies["raw"], **loose),
            "jpeg": make_navigator(ros_context, policies["jpeg"], image_transport="compressed", **loose)}
    publisher = Node("fuzzer", context=ros_context)
    pubs = {"raw": publisher.create_publisher(Image, "camera/image_raw", 10),
            "jpeg": publisher.create_publisher(CompressedImage, "camera/image_raw/compressed", 10)}
    instruction = publisher.create_publisher(String, "/aeroact/instruction", LATCHED_QOS)
    executor = SingleThreadedExecutor(context=ros_context)
    for node in (*navs.values(), publisher):
        executor.add_node(node)
    make = {"raw": (fuzz.bad_raw, fuzz.valid_raw, image_to_rgb),
            "jpeg": (fuzz.bad_compressed, fuzz.valid_compressed, compressed_to_rgb)}
    sent = {"raw": 0, "jpeg": 0}
    expected_rejects = {"raw": 0, "jpeg": 0}
    start = {name: nav.status.counters.decisions for name, nav in navs.items()}

    def accounted(name: str) -> int:
        counters = navs[name].status.counters
        return counters.rejected_images + counters.frames

    try:
        spin_until(executor, lambda: all(p.get_subscription_count() for p in pubs.values())
                   # two navigators, each subscribed twice (volatile and latched: aeroact_ros.interface)
                   and instruction.get_subscription_count() == 4, 10, "the subscriptions")
        instruction.publish(String(data="keep turning"))
        rss_start = 0.0
        for batch in range(200):
            for name, (bad, valid, decode) in make.items():
                for i in range(BATCH):
                    msg = valid() if i == 0 else bad()  # 3 malformed per valid frame
                    expected_rejects[name] += adapter_rejects(decode, msg)
                    pubs[name].publish(msg)
                    sent[name] += 1
            spin_until(executor, lambda: all(accounted(n) == sent[n] for n in sent), 5, f"batch {batch} accounted")
            executor.spin_once(timeout_sec=0.02)  # ~50 valid frames/s: time for the decide-fly-observe cycle
            if batch == 30:
                rss_start = rss_mb()
        rss_growth = rss_mb() - rss_start
        # real oversized frames: valid data beyond max_image_pixels, rejected before decoding. The
        # first one grows RSS (DDS keeps the last sample in its histories); more must not.
        h, w = 4200, 4200
        rss_oversized = []
        for _ in range(4):
            pubs["raw"].publish(Image(height=h, width=w, encoding="mono8", step=w, data=bytes(h * w)))
            sent["raw"] += 1
            expected_rejects["raw"] += 1
            spin_until(executor, lambda: accounted("raw") == sent["raw"], 10, "the oversized frame")
            rss_oversized.append(rss_mb())
    finally:
        executor.shutdown()
        for node in (*navs.values(), publisher):
            node.destroy_node()
    total_bad = sum(expected_rejects.values())
    assert sum(sent.values()) >= 1200 and total_bad >= 1000
    for name, nav in navs.items():
        counters = nav.status.counters
        assert counters.rejected_images == expected_rejects[name], name
        assert policies[name].bad_frames == 0 and counters.decisions - start[name] >= 15, counters
        assert nav.status.state.value == "NAVIGATING" and "image" in nav.status.last_rejection
    assert rss_growth < 10.0, f"RSS grew {rss_growth:.1f} MB over the fuzz"
    assert rss_oversized[-1] - rss_oversized[0] < 25.0, f"RSS after each oversized frame: {rss_oversized}"
