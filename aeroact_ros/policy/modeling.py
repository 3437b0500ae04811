"""The AeroAct VLM: SigLIP vision tower -> Spatial Token Compression -> MLP projector -> Qwen2.

Visual tokens of the K keyframes replace the `<image>` placeholder positions of the prompt
(the processor expands each `<image>` to `config.tokens_per_image` placeholders), then the
language model predicts the answer text (paper, Framework Overview, Eqs. 1-5).
"""
from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn
from transformers import (
    AutoConfig,
    AutoModelForCausalLM,
    PreTrainedModel,
    Qwen2ForCausalLM,
    SiglipVisionModel,
)
from transformers.activations import ACT2FN
from transformers.modeling_outputs import CausalLMOutputWithPast

from aeroact_ros.policy.configuration import AeroActConfig


class ImageTokenMismatch(ValueError):
    """The number of `<image>` placeholders does not match the visual tokens of the frames."""


def spatial_token_compression(tokens: torch.Tensor, grid_hw: tuple[int, int], g: int) -> torch.Tensor:
    """STC (Eq. 2): (M, h*w, C) patch tokens -> (M, ceil(h/g)*ceil(w/g), C*g*g).

    Tokens are laid out as an h x w map, zero-padded at the bottom/right to multiples of g, and
    each g x g cell is concatenated on channels in row-major order.
    """
    m, n, c = tokens.shape
    h, w = grid_hw
    if n != h * w:
        raise ValueError(f"STC got {n} tokens, expected an {h}x{w} patch map")
    x = tokens.reshape(m, h, w, c)
    pad_h, pad_w = (-h) % g, (-w) % g
    if pad_h or pad_w:
        x = F.pad(x, (0, 0, 0, pad_w, 0, pad_h))  # pads C (none), then W, then H
    hg, wg = (h + pad_h) // g, (w + pad_w) // g
    x = x.reshape(m, hg, g, wg, g, c).permute(0, 1, 3, 2, 4, 5)
    return x.reshape(m, hg * wg, g * g * c)


class SpatialTokenCompression(nn.Module):
    """Parameter-free module wrapper of `spatial_token_compression` for a fixed patch grid."""

    def __init__(self, grid_hw: tuple[int, int], g: int) -> None:
        super().__init__()
        self.grid_hw = grid_hw
        self.g = g

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        return spatial_token_compression(tokens, self.grid_hw, self.g)


class MultiModalProjector(nn.Module):
    """Two-layer MLP (Eq. 3): STC features (C*g^2) -> LLM embedding width D."""

    def __init__(self, in_features: int, out_features: int, act: str = "gelu") -> None:
        super().__init__()
        self.linear_1 = nn.Linear(in_features, out_features)
        self.act = ACT2FN[act]
        self.linear_2 = nn.Linear(out_features, out_features)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.linear_2(self.act(self.linear_1(x)))


class AeroActPreTrainedModel(PreTrainedModel):
    config_class = AeroActConfig
    config: AeroActConfig
    base_model_prefix = "aeroact"
    main_input_name = "input_ids"
    supports_gradient_checkpointing = True
    _supports_sdpa = True
    _no_split_modules = ["SiglipEncoderLayer", "Qwen2DecoderLayer"]


class AeroActForCausalLM(AeroActPreTrainedModel):
    """Multi-frame VLM producing text; `forward` returns `CausalLMOutputWithPast` with logits."""

    def __init__(self, config: AeroActConfig) -> None:
        super().__init__(config)
        self.vision_tower = SiglipVisionModel(config.vision_config)
        self.stc = SpatialTokenCompression(config.patch_grid, config.stc_grid)
        self.projector = MultiModalProjector(
            config.vision_config.hidden_size * config.stc_grid**2,
            config.text_config.hidden_size,
            config.projector_hidden_act,
        )
        # Unit normal, i.e. of the visual tokens' own scale: the projector's outputs have norms ~25 times
        # a word embedding's, so positions at an embedding's scale vanish under the LM's RMSNorm.
        self.image_positions = (nn.Parameter(torch.randn(config.tokens_per_image, config.text_config.hidden_size))
                                if config.image_positions else None)
        self.language_model = Qwen2ForCausalLM(config.text_config)
        self.post_init()

    def get_input_embeddings(self) -> nn.Module:
        return self.language_model.get_input_embeddings()

    def set_input_embeddings(self, value: nn.Module) -> None:
        self.language_model.set_input_embeddings(value)

    def get_output_embeddings(self) -> nn.Module:
        return self.language_model.get_output_embeddings()

    #: Set by training with a frozen tower (`policy.cache.FrozenTowerCache`): tower -> STC features
    #: are then looked up by frame instead of recomputed.
    tower_cache: Any = None

    def encode_images(self, pixel_values: torch.Tensor) -> torch.Tensor:
        """(M, 3, H, W) normalised frames -> (M, tokens_per_image, D) visual tokens (Eqs. 1-3)."""
        if self.tower_cache is not None:
            return self.project(self.tower_cache.features(pixel_values))
        return self.encode_patches(self.vision_tower(pixel_values=pixel_values).last_hidden_state)

    def encode_patches(self, patches: torch.Tensor) -> torch.Tensor:
        """(M, P, hidden) vision-tower patch tokens -> (M, tokens_per_image, D) visual tokens: STC and
        the projector, for a caller that keeps the patches too (the sight head reads them)."""
        return self.project(self.stc(patches))

    def project(self, features: torch.Tensor) -> torch.Tensor:
        """(M, tokens_per_image, C*g^2) STC features -> visual tokens: the projector, plus the slot
        positions when the config has them."""
        tokens = self.projector(features)
        return tokens if self.image_positions is None else tokens + self.image_positions

    def embed_inputs(
        self,
        input_ids: torch.LongTensor,
        pixel_values: torch.Tensor | None = None,
        image_mask: torch.Tensor | None = None,
        image_features: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Token embeddings with each frame's visual tokens written over its placeholders.

        pixel_values is (B, K, 3, H, W); image_mask (B, K) marks real frames when samples in a
        batch have different K. Frames fill the placeholders in prompt order, sample by sample.
        image_features (M, tokens_per_image, D), the `encode_images` output of the M real frames,
        replaces pixel_values when the caller already has them (the visual-token cache).
        """
        embeds = self.get_input_embeddings()(input_ids)
        placeholders = input_ids == self.config.image_token_id
        n_slots = int(placeholders.sum())
        if image_features is not None:
            if image_features.ndim != 3 or image_features.shape[0] * image_features.shape[1] != n_slots:
                raise ImageTokenMismatch(
                    f"image_features of shape {tuple(image_features.shape)} for {n_slots} image placeholders"
                )
            return embeds.masked_scatter(placeholders.unsqueeze(-1), image_features.to(embeds.dtype))
        if pixel_values is None:
            if n_slots:
                raise ImageTokenMismatch(f"{n_slots} image placeholders but no pixel_values")
            return embeds
        if pixel_values.ndim != 5:
            raise ValueError(f"pixel_values must be (B, K, 3, H, W), got shape {tuple(pixel_values.shape)}")
        if image_mask is None:
            frames = pixel_values.flatten(0, 1)
        else:
            frames = pixel_values[image_mask.to(torch.bool)]
        n_features = frames.shape[0] * self.config.tokens_per_image
        if n_features != n_slots:
            raise ImageTokenMismatch(
                f"{frames.shape[0]} frames give {n_features} visual tokens but the prompt has {n_slots} "
                f"placeholders ({self.config.tokens_per_image} per <image>)"
            )
        if n_slots == 0:
            return embeds
        visual = self.encode_images(frames.to(embeds.dtype)).reshape(-1, embeds.shape[-1])
        return embeds.masked_scatter(placeholders.unsqueeze(-1), visual)

    def forward(
        self,
        input_ids: torch.LongTensor | None = None,
        attention_mask: torch.Tensor | None = None,
        pixel_values: torch.Tensor | None = None,
        image_mask: torch.Tensor | None = None,
        labels: torch.LongTensor | None = None,
        inputs_embeds: torch.Tensor | None = None,
        position_ids: torch.LongTensor | None = None,
        cache: Any = None,
        use_cache: bool | None = None,
        logits_to_keep: int | torch.Tensor = 0,
        image_features: torch.Tensor | None = None,
        **kwargs: Any,
    ) -> CausalLMOutputWithPast:
        """Logits over the vocabulary; `loss` (mean token CE, labels -100 ignored) when labels given.

        `cache` is the language model's KV cache: the prompt is encoded once and candidate or
        generated tokens are fed on top of it (see `decoding`). `image_features` stands in for
        pixel_values as in `embed_inputs`.
        """
        if (input_ids is None) == (inputs_embeds is None):
            raise ValueError("pass exactly one of input_ids or inputs_embeds")
        if inputs_embeds is None:
            inputs_embeds = self.embed_inputs(input_ids, pixel_values, image_mask, image_features)
        return self.language_model(
            inputs_embeds=inputs_embeds,
            attention_mask=attention_mask,
            position_ids=position_ids,
            cache=cache,
            use_cache=use_cache,
            labels=labels,
            logits_to_keep=logits_to_keep,
            **kwargs,
        )


def count_parameters(config: AeroActConfig) -> int:
    """Parameter count of the model `config` describes, built on the meta device (no memory)."""
    with torch.device("meta"):
        model = AeroActForCausalLM(config)
    return sum(p.numel() for p in model.parameters())


AutoConfig.register(AeroActConfig.model_type, AeroActConfig, exist_ok=True)
AutoModelForCausalLM.register(AeroActConfig, AeroActForCausalLM, exist_ok=True)
