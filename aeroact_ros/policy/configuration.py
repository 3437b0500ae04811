"""AeroAct model configuration and size presets.

A composite config (like LLaVA's): a SigLIP vision config, a Qwen2 text config, and the
connector settings (STC grid, projector activation, the `<image>` token id). Written in the
classic `__init__` style so it loads under transformers 4.x and 5.x alike.
"""
from __future__ import annotations

import math
from typing import Any

from transformers import PretrainedConfig, Qwen2Config, SiglipVisionConfig

from aeroact_ros.prompts import IMAGE_TOKEN


class AeroActConfig(PretrainedConfig):
    """Configuration of `AeroActForCausalLM` (model_type "aeroact")."""

    model_type = "aeroact"
    sub_configs = {"vision_config": SiglipVisionConfig, "text_config": Qwen2Config}

    def __init__(
        self,
        vision_config: SiglipVisionConfig | dict | None = None,
        text_config: Qwen2Config | dict | None = None,
        stc_grid: int = 2,
        projector_hidden_act: str = "gelu",
        image_token_id: int = 2,
        image_positions: bool = False,
        **kwargs: Any,
    ) -> None:
        if isinstance(vision_config, dict):
            vision_config = SiglipVisionConfig(**vision_config)
        if isinstance(text_config, dict):
            text_config = Qwen2Config(**text_config)
        self.vision_config = vision_config if vision_config is not None else SiglipVisionConfig()
        self.text_config = text_config if text_config is not None else Qwen2Config()
        if stc_grid < 1:
            raise ValueError(f"stc_grid must be >= 1, got {stc_grid}")
        self.stc_grid = stc_grid
        self.projector_hidden_act = projector_hidden_act
        self.image_token_id = image_token_id
        # A learned embedding per visual-token slot of a frame, added after the projector: where in
        # the frame a token lies. Dense pre-training makes the tower's features all but blind to the
        # patch column (a red tower on the left has the targets of one on the right), so without it
        # the LM can tell left from right only by counting RoPE offsets from the frame's start.
        self.image_positions = image_positions
        kwargs.setdefault("pad_token_id", self.text_config.pad_token_id)
        kwargs.setdefault("eos_token_id", self.text_config.eos_token_id)
        super().__init__(**kwargs)

    @property
    def patch_grid(self) -> tuple[int, int]:
        """Rows and columns of SigLIP patch tokens for one frame."""
        side = self.vision_config.image_size // self.vision_config.patch_size
        return side, side

    @property
    def tokens_per_image(self) -> int:
        """Visual tokens per frame after STC: ceil(h/g) * ceil(w/g) (zero padding, Eq. 2)."""
        h, w = self.patch_grid
        return math.ceil(h / self.stc_grid) * math.ceil(w / self.stc_grid)


def _vision(hidden: int, layers: int, heads: int, mlp: int, image: int, patch: int) -> dict:
    return dict(hidden_size=hidden, num_hidden_layers=layers, num_attention_heads=heads,
                intermediate_size=mlp, image_size=image, patch_size=patch)


def _text(hidden: int, layers: int, heads: int, kv_heads: int, mlp: int, vocab: int, tie: bool) -> dict:
    return dict(hidden_size=hidden, num_hidden_layers=layers, num_attention_heads=heads,
                num_key_value_heads=kv_heads, intermediate_size=mlp, vocab_size=vocab,
                tie_word_embeddings=tie, max_position_embeddings=4096 if hidden < 1024 else 32768)


#: Size presets. "tiny" is for unit tests (48 px frames: a 3x3 patch map, zero-padded by STC to
#: 2x2 tokens); "embedded" is the shipped CPU model (~7M parameters with a 2k vocabulary);
#: the "paper-*" ones follow NVILA-lite (SigLIP so400m at 448 px / patch 14 + Qwen2-1.5B / 7B).
PRESETS: dict[str, dict[str, Any]] = {
    "tiny": dict(
        vision=_vision(hidden=32, layers=1, heads=2, mlp=64, image=48, patch=16),
        text=_text(hidden=32, layers=2, heads=2, kv_heads=1, mlp=64, vocab=512, tie=True),
        stc_grid=2,
    ),
    "embedded": dict(
        vision=_vision(hidden=192, layers=4, heads=3, mlp=768, image=96, patch=16),
        text=_text(hidden=256, layers=4, heads=4, kv_heads=2, mlp=1024, vocab=2048, tie=True),
        stc_grid=2,
    ),
    "paper-2b": dict(
        vision=_vision(hidden=1152, layers=27, heads=16, mlp=4304, image=448, patch=14),
        text=_text(hidden=1536, layers=28, heads=12, kv_heads=2, mlp=8960, vocab=151936, tie=True),
        stc_grid=2,
    ),
    "paper-8b": dict(
        vision=_vision(hidden=1152, layers=27, heads=16, mlp=4304, image=448, patch=14),
        text=_text(hidden=3584, layers=28, heads=28, kv_heads=4, mlp=18944, vocab=152064, tie=False),
        stc_grid=2,
    ),
}


def make_config(
    preset: str = "embedded",
    vocab_size: int | None = None,
    pad_token_id: int = 0,
    eos_token_id: int = 1,
    image_token_id: int = 2,
    **overrides: Any,
) -> AeroActConfig:
    """Build an `AeroActConfig` from a preset; token ids come from the tokenizer.

    `overrides` may hold `vision` / `text` dicts (merged into the preset's) and any top-level
    field such as `stc_grid`.
    """
    if preset not in PRESETS:
        raise KeyError(f"unknown AeroAct preset {preset!r}; choose from {sorted(PRESETS)}")
    spec = PRESETS[preset]
    vision = {**spec["vision"], **overrides.pop("vision", {})}
    text = {**spec["text"], **overrides.pop("text", {})}
    if vocab_size is not None:
        text["vocab_size"] = vocab_size
    text.update(pad_token_id=pad_token_id, eos_token_id=eos_token_id, bos_token_id=None)
    return AeroActConfig(
        vision_config=SiglipVisionConfig(**vision),
        text_config=Qwen2Config(**text),
        stc_grid=overrides.pop("stc_grid", spec["stc_grid"]),
        image_token_id=image_token_id,
        **overrides,
    )


def config_for_tokenizer(tokenizer: Any, preset: str = "embedded", **overrides: Any) -> AeroActConfig:
    """`make_config` with vocabulary size and special-token ids read from `tokenizer`."""
    return make_config(
        preset,
        vocab_size=len(tokenizer),
        pad_token_id=tokenizer.pad_token_id,
        eos_token_id=tokenizer.eos_token_id,
        image_token_id=tokenizer.convert_tokens_to_ids(IMAGE_TOKEN),
        **overrides,
    )
