"""Frames + prompt (+ answer) -> model tensors for AeroAct, and batch collation.

Each `<image>` in the prompt becomes `tokens_per_image` placeholder ids, one per visual token
the model writes there. The answer is tokenised separately and closed with eos, so training
labels and the decoder's candidate continuations are the very same token sequences.
"""
from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from transformers import AutoTokenizer, PreTrainedTokenizerBase

from aeroact_ros.prompts import IMAGE_TOKEN, PromptError, navigation_prompt, trajectory_prompt

PROCESSOR_FILE = "aeroact_processor.json"
IGNORE_INDEX = -100
# SigLIP's normalisation: [0, 1] -> [-1, 1].
IMAGE_MEAN = (0.5, 0.5, 0.5)
IMAGE_STD = (0.5, 0.5, 0.5)


class FrameError(ValueError):
    """A frame is not an H x W x 3 uint8 RGB array."""


def check_frame(frame: Any) -> np.ndarray:
    """Return `frame` if it is a non-empty H x W x 3 uint8 array, else raise FrameError."""
    if not isinstance(frame, np.ndarray):
        raise FrameError(f"frame must be a numpy array, got {type(frame).__name__}")
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.shape[0] == 0 or frame.shape[1] == 0:
        raise FrameError(f"frame must be H x W x 3, got shape {frame.shape}")
    if frame.dtype != np.uint8:
        raise FrameError(f"frame must be uint8, got {frame.dtype}")
    return frame


def preprocess_frames(frames: Sequence[np.ndarray], image_size: int) -> torch.Tensor:
    """RGB uint8 frames -> (K, 3, S, S) float32, resized (area filter) and SigLIP-normalised."""
    out = np.empty((len(frames), image_size, image_size, 3), dtype=np.float32)
    for i, frame in enumerate(frames):
        frame = check_frame(frame)
        if frame.shape[:2] != (image_size, image_size):
            frame = cv2.resize(frame, (image_size, image_size), interpolation=cv2.INTER_AREA)
        out[i] = frame
    out = (out / 255.0 - np.asarray(IMAGE_MEAN, np.float32)) / np.asarray(IMAGE_STD, np.float32)
    return torch.from_numpy(out).permute(0, 3, 1, 2).contiguous()


class AeroActProcessor:
    """Turns (prompt, frames, answer) into input_ids / attention_mask / pixel_values / labels."""

    def __init__(self, tokenizer: PreTrainedTokenizerBase, image_size: int = 96, patch_size: int = 16,
                 stc_grid: int = 2, prompt_style: str = "paper", action_history: int | None = None,
                 trajectory_instruction: bool = False, sight: bool = False, climb_note: str = "",
                 parts: bool = False, part_odometry: bool = False, takeoff_height: float | None = None) -> None:
        """prompt_style / action_history: the navigation prompt the model was trained on
        (`prompts.navigation_prompt`; action_history None = the paper's prompt without the
        drone's own actions); trajectory_instruction: its trajectory-reasoning prompts quoted the
        instruction (`prompts.trajectory_prompt`); sight: its navigation answers start with what the
        frame shows of the landmark flown to (`DataConfig.sight`); climb_note: its climbs' answers
        first copy the height the instruction states (`DataConfig.climb_note`, its style; "": none).
        Either way its navigation answers are decoded free. parts: its navigation prompt quotes the
        part of the instruction being flown, and it says "Done." when that part is (`DataConfig.parts`);
        part_odometry: its prompt also says how much it has climbed in that part (`DataConfig.part_odometry`);
        takeoff_height: and how far it is from the height the part states (`DataConfig.takeoff_height`)."""
        self.tokenizer = tokenizer
        self.image_size = image_size
        self.patch_size = patch_size
        self.stc_grid = stc_grid
        self.prompt_style = prompt_style
        self.action_history = action_history
        self.trajectory_instruction = trajectory_instruction
        self.sight = sight
        self.climb_note = climb_note
        self.parts = parts
        self.part_odometry = part_odometry
        self.takeoff_height = takeoff_height
        self.image_token_id = tokenizer.convert_tokens_to_ids(IMAGE_TOKEN)
        if self.image_token_id is None or self.image_token_id == tokenizer.unk_token_id:
            raise ValueError(f"tokenizer has no {IMAGE_TOKEN!r} token; build it with build_tokenizer")
        if tokenizer.eos_token_id is None or tokenizer.pad_token_id is None:
            raise ValueError("tokenizer needs eos and pad tokens")
        # SigLIP's stride-p convolution gives floor(S/p) patches a side; STC pads that up to g.
        side = math.ceil((image_size // patch_size) / stc_grid)
        self.tokens_per_image = side * side

    @classmethod
    def for_config(cls, tokenizer: PreTrainedTokenizerBase, config: Any) -> AeroActProcessor:
        """A processor matching an `AeroActConfig` (frame size, patch size, STC grid)."""
        vision = config.vision_config
        return cls(tokenizer, vision.image_size, vision.patch_size, config.stc_grid)

    @property
    def states_height_gap(self) -> bool:
        """Whether its navigation prompt says how far the part's stated height is (`prompts.height_gap`)."""
        return self.action_history is not None and self.parts and self.part_odometry and self.takeoff_height is not None

    def navigation_prompt(self, instruction: str, num_frames: int, previous: Sequence[str] = (), part: int = 0) -> str:
        """The navigation prompt in this model's training format; `previous` are the merged
        actions executed so far this episode (ignored by a model trained without them), `part` the
        pointer into the instruction's parts (ignored by a model trained without parts)."""
        if self.action_history is None:
            return navigation_prompt(instruction, num_frames, style=self.prompt_style)
        return navigation_prompt(instruction, num_frames, list(previous), self.prompt_style, self.action_history,
                                 part if self.parts else None, self.part_odometry, self.takeoff_height)

    def trajectory_prompt(self, instruction: str, num_frames: int) -> str:
        """The trajectory-reasoning prompt ("which sub-instruction has been completed?") as trained."""
        return trajectory_prompt(num_frames, instruction if self.trajectory_instruction else None)

    def encode_answer(self, answer: str) -> list[int]:
        """Answer token ids as supervised (and as scored by constrained decoding): text + eos."""
        ids = self.tokenizer(answer, add_special_tokens=False)["input_ids"]
        return [*ids, self.tokenizer.eos_token_id]

    def encode_prompt(self, prompt: str, num_frames: int) -> list[int]:
        """Prompt token ids with each `<image>` expanded to `tokens_per_image` placeholders."""
        ids = self.tokenizer(prompt, add_special_tokens=False)["input_ids"]
        n_images = ids.count(self.image_token_id)
        if n_images != num_frames:
            raise PromptError(f"prompt has {n_images} {IMAGE_TOKEN} tokens but {num_frames} frames were given")
        out: list[int] = []
        for tok in ids:
            out.extend([tok] * self.tokens_per_image if tok == self.image_token_id else [tok])
        return out

    def __call__(self, prompt: str, frames: Sequence[np.ndarray], answer: str | None = None) -> dict[str, torch.Tensor]:
        """One unbatched sample: input_ids (L,), attention_mask (L,), pixel_values (K, 3, S, S),
        and labels (L,) with -100 over the prompt when `answer` is given."""
        prompt_ids = self.encode_prompt(prompt, len(frames))
        answer_ids = self.encode_answer(answer) if answer is not None else []
        ids = torch.tensor(prompt_ids + answer_ids, dtype=torch.long)
        sample = {
            "input_ids": ids,
            "attention_mask": torch.ones_like(ids),
            "pixel_values": preprocess_frames(frames, self.image_size),
        }
        if answer is not None:
            sample["labels"] = torch.tensor([IGNORE_INDEX] * len(prompt_ids) + answer_ids, dtype=torch.long)
        return sample

    def collate(self, samples: Sequence[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
        """Right-pad token tensors and zero-pad frames to a batch; image_mask (B, K) marks real frames."""
        if not samples:
            raise ValueError("collate needs at least one sample")
        length = max(s["input_ids"].shape[0] for s in samples)
        k_max = max(s["pixel_values"].shape[0] for s in samples)
        b, size = len(samples), self.image_size
        batch = {
            "input_ids": torch.full((b, length), self.tokenizer.pad_token_id, dtype=torch.long),
            "attention_mask": torch.zeros((b, length), dtype=torch.long),
            "pixel_values": torch.zeros((b, k_max, 3, size, size), dtype=torch.float32),
            "image_mask": torch.zeros((b, k_max), dtype=torch.bool),
        }
        with_labels = all("labels" in s for s in samples)
        if with_labels:
            batch["labels"] = torch.full((b, length), IGNORE_INDEX, dtype=torch.long)
        for i, s in enumerate(samples):
            n, k = s["input_ids"].shape[0], s["pixel_values"].shape[0]
            batch["input_ids"][i, :n] = s["input_ids"]
            batch["attention_mask"][i, :n] = s["attention_mask"]
            batch["pixel_values"][i, :k] = s["pixel_values"]
            batch["image_mask"][i, :k] = True
            if with_labels:
                batch["labels"][i, :n] = s["labels"]
        return batch

    def save_pretrained(self, directory: str | Path) -> None:
        """Write the tokenizer (tokenizer.json) and the frame settings next to a model."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        self.tokenizer.save_pretrained(directory)
        settings = {"image_size": self.image_size, "patch_size": self.patch_size, "stc_grid": self.stc_grid,
                    "prompt_style": self.prompt_style, "action_history": self.action_history,
                    "trajectory_instruction": self.trajectory_instruction, "sight": self.sight,
                    "climb_note": self.climb_note, "parts": self.parts, "part_odometry": self.part_odometry,
                    "takeoff_height": self.takeoff_height}
        (directory / PROCESSOR_FILE).write_text(json.dumps(settings, indent=2) + "\n")

    @classmethod
    def from_pretrained(cls, directory: str | Path) -> AeroActProcessor:
        directory = Path(directory)
        settings_path = directory / PROCESSOR_FILE
        if not settings_path.is_file():
            raise FileNotFoundError(f"{settings_path} not found: save the processor with save_pretrained")
        settings = json.loads(settings_path.read_text())
        return cls(AutoTokenizer.from_pretrained(directory), **settings)
