"""Shared by the bench scripts: which AeroAct checkpoint to measure, and frames to feed it.

`--policy embedded` uses the shipped checkpoint; `--policy random` (the default while no
embedded checkpoint exists) saves a randomly initialised model of the same preset, with a
tokenizer trained on our prompts and answers, so latency is that of the real architecture.
"""
from __future__ import annotations

import atexit
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch

from aeroact_ros.policy import EMBEDDED_DIR
from aeroact_ros.policy.configuration import config_for_tokenizer
from aeroact_ros.policy.decoding import action_candidates
from aeroact_ros.policy.modeling import AeroActForCausalLM
from aeroact_ros.policy.processing import AeroActProcessor
from aeroact_ros.policy.tokenizer import build_tokenizer
from aeroact_ros.prompts import navigation_prompt

INSTRUCTION = ("take off, fly forward along the road past the tall red tower, turn left at the blue "
               "building and land on the roof of the water tank")


def default_policy_spec() -> str:
    return "embedded" if (EMBEDDED_DIR / "config.json").is_file() else "random"


def random_checkpoint(directory: Path, preset: str = "embedded", seed: int = 0) -> Path:
    """Save a random `preset` model + tokenizer (vocabulary trained on prompts/answers) to `directory`."""
    torch.manual_seed(seed)
    corpus = [navigation_prompt(INSTRUCTION, k) for k in range(1, 9)] + action_candidates() * 4
    tokenizer = build_tokenizer(corpus * 2, vocab_size=2048)
    config = config_for_tokenizer(tokenizer, preset)
    AeroActForCausalLM(config).save_pretrained(directory)
    AeroActProcessor.for_config(tokenizer, config).save_pretrained(directory)
    return directory


def resolve_checkpoint(spec: str, preset: str = "embedded") -> tuple[Path, str]:
    """(checkpoint directory, description to print) for `--policy`: embedded | random | a directory."""
    if spec == "random":
        directory = random_checkpoint(Path(tempfile.mkdtemp(prefix="aeroact_bench_")), preset)
        atexit.register(shutil.rmtree, directory, ignore_errors=True)
        return directory, f"RANDOMLY INITIALISED '{preset}'-preset model (no trained checkpoint) in {directory}"
    if spec == "embedded":
        if not (EMBEDDED_DIR / "config.json").is_file():
            raise SystemExit(f"no embedded checkpoint in {EMBEDDED_DIR}; use --policy random")
        return EMBEDDED_DIR, f"embedded checkpoint {EMBEDDED_DIR}"
    directory = Path(spec)
    if not (directory / "config.json").is_file():
        raise SystemExit(f"--policy {spec!r}: not embedded, random, or a checkpoint directory")
    return directory, f"checkpoint {directory}"


def flight_frames(n: int, size: tuple[int, int] = (224, 224), seed: int = 0) -> list[np.ndarray]:
    """n simulator views along a straight climbing flight (what the camera would stream)."""
    from sim_bridge.render import Camera, Renderer
    from sim_bridge.world import generate_scene

    scene = generate_scene(seed)
    renderer = Renderer(scene, Camera(width=size[0], height=size[1]))
    return [renderer.render((-60.0 + 4.0 * i, 10.0, 8.0 + 0.5 * i), 0.05 * i) for i in range(n)]
