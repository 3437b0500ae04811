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


def fitted_model(answers: dict[str, str], steps: int = 80, sight: bool = False
                 ) -> tuple[AeroActForCausalLM, AeroActProcessor, list[np.ndarray]]:
    """A 'tiny' model fitted to write `answers[instruction]` to each instruction over the same two
    random frames (a trained model whose greedy answers are known), its processor and the frames."""
    torch.manual_seed(0)
    texts = [t for pair in answers.items() for t in (navigation_prompt(pair[0], 2), pair[1])]
    tok = build_tokenizer([*texts, *action_candidates()] * 3, vocab_size=400)
    config = config_for_tokenizer(tok, "tiny")
    model, proc = AeroActForCausalLM(config), AeroActProcessor.for_config(tok, config)
    proc.sight = sight
    size = config.vision_config.image_size
    frames = random_frames(2, size, size)
    batch = proc.collate([proc(proc.navigation_prompt(i, 2), frames, a) for i, a in answers.items()])
    opt = torch.optim.Adam(model.parameters(), 3e-3)
    for _ in range(steps):
        loss = model(**batch).loss
        opt.zero_grad()
        loss.backward()
        opt.step()
    return model.eval(), proc, frames
