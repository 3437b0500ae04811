"""Any local transformers image-text-to-text VLM (Qwen2-VL / Qwen2.5-VL family) as a Policy.

The model sees the same navigation prompt and K keyframes as AeroAct: the prompt's `<image>`
markers become image items of one user chat message, rendered by the model's chat template.
Decoding is greedy; with `constrained=True` a prefix trie over the action-label token sequences
masks the logits at every step (through `generate(prefix_allowed_tokens_fn=...)`), so the text
is always one of `action_candidates(space)`.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from PIL import Image
from transformers import AutoImageProcessor, AutoModelForImageTextToText, AutoProcessor, AutoTokenizer

from aeroact_ros.policy import Policy
from aeroact_ros.policy.decoding import action_candidates, token_trie, trie_allowed
from aeroact_ros.policy.processing import FrameError, check_frame
from aeroact_ros.prompts import IMAGE_TOKEN, navigation_prompt, spatial_prompt, trajectory_prompt

#: Placeholder the Qwen2-VL family expands per image (one per merged vision patch).
QWEN_IMAGE_PAD = "<|image_pad|>"


def chat_messages(prompt: str) -> list[dict[str, Any]]:
    """One user message whose content interleaves image items where the prompt has `<image>`."""
    content: list[dict[str, str]] = []
    for i, piece in enumerate(prompt.split(IMAGE_TOKEN)):
        if i:
            content.append({"type": "image"})
        if piece:
            content.append({"type": "text", "text": piece})
    return [{"role": "user", "content": content}]


class QwenVLInputs:
    """Qwen2-VL-family inputs from the tokenizer and image processor alone.

    transformers builds `Qwen2VLProcessor` only when torchvision is installed (its video
    processor needs it); this does the image part of that processor's job: each image pad token
    repeats once per merged patch, and `mm_token_type_ids` marks them for M-RoPE.
    """

    def __init__(self, tokenizer: Any, image_processor: Any) -> None:
        self.tokenizer = tokenizer
        self.image_processor = image_processor
        self.image_token_id = tokenizer.convert_tokens_to_ids(QWEN_IMAGE_PAD)

    def apply_chat_template(self, messages: list[dict[str, Any]], **kwargs: Any) -> str:
        return self.tokenizer.apply_chat_template(messages, **kwargs)

    def __call__(self, text: Sequence[str], images: Sequence[Image.Image], return_tensors: str = "pt"
                 ) -> dict[str, torch.Tensor]:
        """Same call shape as a transformers processor, for one text (batch of 1)."""
        if len(text) != 1 or return_tensors != "pt":
            raise ValueError("QwenVLInputs handles one text and returns torch tensors")
        vision = self.image_processor(images=list(images), return_tensors="pt")
        per_image = (vision["image_grid_thw"].prod(dim=-1) // self.image_processor.merge_size**2).tolist()
        ids = self.tokenizer(text[0], add_special_tokens=False)["input_ids"]
        if ids.count(self.image_token_id) != len(per_image):
            raise ValueError(f"chat text has {ids.count(self.image_token_id)} image pads for {len(per_image)} images")
        expanded: list[int] = []
        counts = iter(per_image)
        for tok in ids:
            expanded.extend([tok] * next(counts) if tok == self.image_token_id else [tok])
        input_ids = torch.tensor([expanded])
        return {
            "input_ids": input_ids,
            "attention_mask": torch.ones_like(input_ids),
            "mm_token_type_ids": (input_ids == self.image_token_id).int(),
            **vision,
        }


def load_processor(path: Path) -> Any:
    """The model's own processor, or `QwenVLInputs` where transformers cannot build it."""
    try:
        return AutoProcessor.from_pretrained(path)
    except (ImportError, ValueError, TypeError, AttributeError, OSError):
        tokenizer = AutoTokenizer.from_pretrained(path)
        if tokenizer.convert_tokens_to_ids(QWEN_IMAGE_PAD) in (None, tokenizer.unk_token_id):
            raise
        return QwenVLInputs(tokenizer, AutoImageProcessor.from_pretrained(path))


class HFVisionLanguagePolicy(Policy):
    """Policy over a transformers image-text-to-text checkpoint directory.

    `model_kwargs` pass straight to `from_pretrained`, e.g. `dtype=torch.bfloat16`,
    `device_map="auto"`, or `quantization_config=BitsAndBytesConfig(load_in_8bit=True)` on GPU.
    """

    def __init__(self, path: str | Path, constrained: bool = False, space: str = "aerialvln",
                 max_new_tokens: int = 32, **model_kwargs: Any) -> None:
        path = Path(path)
        self.processor = load_processor(path)
        self.tokenizer = self.processor.tokenizer
        self.model = AutoModelForImageTextToText.from_pretrained(path, **model_kwargs).eval()
        self.constrained = constrained
        self.max_new_tokens = max_new_tokens
        self.candidates = action_candidates(space)
        eos = self.model.generation_config.eos_token_id
        self.eos_id = eos[0] if isinstance(eos, list) else (eos if eos is not None else self.tokenizer.eos_token_id)
        sequences = [[*self.tokenizer(text, add_special_tokens=False)["input_ids"], self.eos_id]
                     for text in self.candidates]
        self.trie = token_trie(sequences)
        self.max_candidate_tokens = max(len(seq) for seq in sequences)

    def reset(self) -> None:
        """Stateless: every decision sees its frames and instruction afresh."""

    def decide(self, frames: Sequence[np.ndarray], instruction: str, previous: Sequence[str] = ()) -> str:
        return self._generate(frames, lambda n: navigation_prompt(instruction, n), self.constrained)

    def answer(self, frame: np.ndarray, question: str) -> str:
        return self._generate([frame], lambda n: spatial_prompt(question), constrained=False)

    def progress(self, frames: Sequence[np.ndarray], instruction: str) -> str:
        return self._generate(frames, lambda n: trajectory_prompt(n, instruction), constrained=False)

    def _generate(self, frames: Sequence[np.ndarray], prompt_for: Callable[[int], str], constrained: bool) -> str:
        """Greedy text for the prompt `prompt_for(len(frames))` over `frames` (checked first: no frame
        is a FrameError, never a prompt error); `constrained`: only action label texts."""
        if not frames:
            raise FrameError("the model needs at least one frame (the current view)")
        images = [Image.fromarray(check_frame(f)) for f in frames]
        text = self.processor.apply_chat_template(chat_messages(prompt_for(len(images))), add_generation_prompt=True,
                                                  tokenize=False)
        inputs = self.processor(text=[text], images=images, return_tensors="pt")
        inputs = {k: v.to(self.model.device) for k, v in inputs.items()}
        n_prompt = inputs["input_ids"].shape[1]
        allowed = None
        if constrained:
            def allowed(_: int, ids: torch.Tensor) -> list[int]:
                return trie_allowed(self.trie, ids[n_prompt:].tolist(), self.eos_id)
        max_new = self.max_candidate_tokens if constrained else self.max_new_tokens
        with torch.inference_mode():
            out = self.model.generate(**inputs, max_new_tokens=max_new, do_sample=False,
                                      prefix_allowed_tokens_fn=allowed, eos_token_id=self.eos_id,
                                      pad_token_id=self.tokenizer.pad_token_id)
        return self.tokenizer.decode(out[0, n_prompt:], skip_special_tokens=True).strip()

