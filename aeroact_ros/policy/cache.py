"""Per-policy caches that make a decision cost one new frame, not K.

AeroAct's sampler keeps the first and the current keyframe and moves the others by at most one
index per decision, so most of the K frames of a decision were already in the previous one.
`VisualTokenCache` keeps each frame's visual tokens (vision tower -> STC -> projector) keyed by a
content hash, so only frames not seen before are encoded. `PrefixKVCache` keeps the language
model's KV cache of the prompt up to the end of the first frame (constant preamble + the
episode's first keyframe, which the sampler always keeps): causal attention makes that prefix's
keys and values independent of everything after it, so they are computed once per episode.
"""
from __future__ import annotations

import copy
import hashlib
import weakref
from collections import OrderedDict
from collections.abc import Hashable, Sequence
from typing import Any

import numpy as np
import torch

from aeroact_ros.policy.processing import check_frame, preprocess_frames

DEFAULT_MAX_FRAMES = 2048


def frame_key(frame: np.ndarray) -> bytes:
    """Content hash of a frame (shape, dtype and pixels): equal keys mean equal frames.

    blake2b reads ~1 GB/s: ~0.2 ms for a 224x224 RGB frame, ~1 ms for 640x480
    (bench/decision_latency.py prints it).
    """
    digest = hashlib.blake2b(digest_size=16)
    digest.update(repr((frame.shape, frame.dtype.str)).encode())
    digest.update(np.ascontiguousarray(frame).data)
    return digest.digest()


class _LRU:
    """A bounded mapping that forgets the least recently used entry first."""

    def __init__(self, max_entries: int) -> None:
        if isinstance(max_entries, bool) or not isinstance(max_entries, int) or max_entries < 1:
            raise ValueError(f"max_entries must be a positive int, got {max_entries!r}")
        self.max_entries = max_entries
        self._items: OrderedDict[Hashable, Any] = OrderedDict()
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._items)

    def clear(self) -> None:
        self._items.clear()

    def get(self, key: Hashable) -> Any:
        value = self._items.get(key)
        if value is None:
            self.misses += 1
        else:
            self.hits += 1
            self._items.move_to_end(key)
        return value

    def put(self, key: Hashable, value: Any) -> None:
        self._items[key] = value
        self._items.move_to_end(key)
        while len(self._items) > self.max_entries:
            self._items.popitem(last=False)


class FrozenTowerCache(_LRU):
    """Training with a frozen vision tower (`vision.freeze`): each frame's tower -> STC features,
    keyed by the pixels. The frozen tower's output depends only on the frame, so a training frame
    goes through it once per run rather than once per sample that shows it (K = 8 frames a sample,
    most shared with the episode's other samples); the projector after it still trains.

    Valid only while the tower's weights do not change: `features` refuses a tower with gradients.
    """

    def __init__(self, model: Any, max_entries: int = 200_000) -> None:
        super().__init__(max_entries)
        self.model = model

    def features(self, frames: torch.Tensor) -> torch.Tensor:
        """(M, 3, H, W) normalised frames -> (M, tokens_per_image, C) STC features."""
        if any(p.requires_grad for p in self.model.vision_tower.parameters()):
            raise RuntimeError("FrozenTowerCache needs a frozen vision tower (vision.freeze: true)")
        keys = [frame_key(f) for f in frames.detach().cpu().numpy()]
        first = {k: i for i, k in reversed(list(enumerate(keys)))}  # one forward per distinct frame
        missing = [k for k in first if self.get(k) is None]
        if missing:
            with torch.no_grad():
                patches = self.model.vision_tower(pixel_values=frames[[first[k] for k in missing]]).last_hidden_state
                for k, feature in zip(missing, self.model.stc(patches)):
                    self.put(k, feature)
        return torch.stack([self._items[k] for k in keys])


def tower_patches(model: Any, frames: Sequence[np.ndarray], image_size: int) -> torch.Tensor:
    """(N, P, hidden) vision-tower patch tokens of `frames`, on the model's device and dtype."""
    param = next(model.parameters())
    pixels = preprocess_frames(frames, image_size).to(param.device, param.dtype)
    with torch.inference_mode():
        return model.vision_tower(pixel_values=pixels).last_hidden_state


#: Tower patch tokens kept of the most recently encoded frames (the sight head reads the current one).
RECENT_PATCHES = 8


class VisualTokenCache(_LRU):
    """Visual tokens of the frames `model` has seen, at most `max_entries` frames (LRU), and the
    vision tower's patch tokens of the last `RECENT_PATCHES` encoded ones (`patch_tokens`).

    Bound to one model: its tokens are only valid for those weights (build a new cache after
    changing or quantizing the model).
    """

    def __init__(self, model: Any, image_size: int, max_entries: int = DEFAULT_MAX_FRAMES) -> None:
        super().__init__(max_entries)
        self.model = model
        self.image_size = image_size
        self._memo: dict[int, tuple[weakref.ref, bytes]] = {}
        self._patches = _LRU(RECENT_PATCHES)

    def clear(self) -> None:
        super().clear()
        self._patches.clear()

    def keys_for(self, frames: Sequence[np.ndarray]) -> list[bytes]:
        """Validated content keys of `frames` (raises FrameError on a bad frame)."""
        return [self._key(check_frame(frame)) for frame in frames]

    def _key(self, frame: np.ndarray) -> bytes:
        # A read-only array that owns its pixels cannot change, so its key is remembered by
        # identity while it lives (a keyframe is hashed once, not once per decision it is in).
        if frame.flags.writeable or frame.base is not None:
            return frame_key(frame)
        memo = self._memo.get(id(frame))
        if memo is not None and memo[0]() is frame:
            return memo[1]
        key = frame_key(frame)
        self._memo[id(frame)] = (weakref.ref(frame, lambda _, i=id(frame): self._memo.pop(i, None)), key)
        return key

    def tokens(self, frames: Sequence[np.ndarray], keys: Sequence[bytes] | None = None) -> torch.Tensor:
        """(K, tokens_per_image, D) visual tokens of `frames`, encoding only the unseen ones (in one batch)."""
        keys = self.keys_for(frames) if keys is None else keys
        found = {key: self.get(key) for key in dict.fromkeys(keys)}
        missing = [key for key, value in found.items() if value is None]
        if missing:
            by_key = dict(zip(keys, frames))
            patches = tower_patches(self.model, [by_key[key] for key in missing], self.image_size)
            with torch.inference_mode():
                encoded = self.model.encode_patches(patches)
            for key, value, patch in zip(missing, encoded, patches):
                found[key] = value
                self.put(key, value)
                self._patches.put(key, patch)
        return torch.stack([found[key] for key in keys])

    def patch_tokens(self, frame: np.ndarray) -> torch.Tensor:
        """(P, hidden) vision-tower patch tokens of `frame`: kept from its encoding when it is one of
        the last frames `tokens` encoded (a decision's current frame), else computed."""
        key = self._key(check_frame(frame))
        patch = self._patches.get(key)
        return tower_patches(self.model, [frame], self.image_size)[0] if patch is None else patch


class PrefixKVCache(_LRU):
    """Language-model KV caches of prompt prefixes, keyed by (prefix token ids, first frame key).

    `get` hands out a deep copy because decoding extends (and batch-repeats) the cache in place.
    """

    def __init__(self, max_entries: int = 8) -> None:
        super().__init__(max_entries)

    def get(self, key: Hashable) -> Any:
        value = super().get(key)
        return None if value is None else copy.deepcopy(value)

    def put(self, key: Hashable, value: Any) -> None:
        super().put(key, copy.deepcopy(value))
