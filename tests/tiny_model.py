"""A tiny random AeroAct model and frames for policy tests (fast on one CPU thread)."""
from __future__ import annotations

import numpy as np
import torch

from aeroact_ros.policy.configuration import config_for_tokenizer
from aeroact_ros.policy.decoding import action_candidates
from aeroact_ros.policy.modeling import AeroActForCausalLM
from aeroact_ros.policy.processing import AeroActProcessor
from aeroact_ros.policy.tokenizer import build_tokenizer
from aeroact_ros.prompts import navigation_prompt


def tiny_model(instruction: str, seed: int) -> tuple[AeroActForCausalLM, AeroActProcessor]:
    """A 'tiny'-preset model (eval mode) and its processor, with a tokenizer that knows `instruction`."""
    torch.manual_seed(seed)
    tok = build_tokenizer([navigation_prompt(instruction, 8), *action_candidates()] * 3, vocab_size=400)
    config = config_for_tokenizer(tok, "tiny")
    return AeroActForCausalLM(config).eval(), AeroActProcessor.for_config(tok, config)


def random_frames(k: int, height: int = 48, width: int = 48) -> list[np.ndarray]:
    rng = np.random.default_rng(k)
    return [rng.integers(0, 256, (height, width, 3), dtype=np.uint8) for _ in range(k)]
