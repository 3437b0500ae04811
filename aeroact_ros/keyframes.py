"""Keyframe sampling (AeroAct's sampler) and a buffer that keeps only frames it may still need.

AeroAct samples K of the n keyframes seen so far: `linspace(0, n-1, K-1, endpoint=False)`
truncated to int, plus the current frame n-1 (so the first and current are always kept).

Memory: for n >= K, sample j >= 1 selects floor(j(n-1)/(K-1)), which never decreases as n grows
and moves by less than one index per new frame, so it passes through every later index. Hence
at time n the frames that some future sample can still select are exactly frame 0 and the
indices >= floor((n-1)/(K-1)): about n(K-2)/(K-1) frames. Exact bounded storage is therefore
impossible for this sampler; the buffer drops the frames that can never be selected again
(the rest is provably needed) and offers an optional `max_frames` cap that trades exactness
for a hard bound (see `KeyframeBuffer`).
"""
from __future__ import annotations

import bisect
import math
from collections.abc import Sequence

import numpy as np

#: Which of the keyframes so far a decision sees: AeroAct's K uniformly sampled (first and current
#: kept), the last K (a FIFO, the ablation), or only the current one.
HISTORY_STRATEGIES = ("uniform", "fifo", "current")


def sample_keyframe_indices(n: int, k: int = 8) -> list[int]:
    """Indices of the K keyframes to use out of n: all of them when n < K, else AeroAct's sampler."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise ValueError(f"n must be a non-negative int, got {n!r}")
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise ValueError(f"k must be a positive int, got {k!r}")
    n, k = int(n), int(k)
    if n < k:
        return list(range(n))
    # Exactly the released code's expression (float linspace, then truncation), kept numpy-for-numpy.
    return np.linspace(0, n - 1, k - 1, endpoint=False).astype(int).tolist() + [n - 1]


def history_indices(n: int, strategy: str, k: int) -> list[int]:
    """Indices (of n keyframes so far, the last one current) that a decision sees under `strategy`."""
    if strategy == "uniform":
        return sample_keyframe_indices(n, k)
    if strategy not in HISTORY_STRATEGIES:
        raise ValueError(f"history must be one of {HISTORY_STRATEGIES}, got {strategy!r}")
    if n < 1:
        raise ValueError("history pool is empty")
    return list(range(max(0, n - k), n)) if strategy == "fifo" else [n - 1]


def select_history(pool: Sequence[int], strategy: str, k: int) -> list[int]:
    """The frames (items of `pool`, the keyframes so far, last = current) a decision sees."""
    if not pool:
        raise ValueError("history pool is empty")
    return [pool[i] for i in history_indices(len(pool), strategy, k)]


class KeyframeBuffer:
    """Keyframes of one episode, with their stamps; `sample()` is AeroAct's K-frame selection.

    Frames are copied on `add` (callers reuse their buffers). Without `max_frames` the sample
    always equals the sample over all frames ever added, and only frames that can never be
    selected again are dropped: at most 2 + (n-1) - floor((n-1)/(K-1)) frames are held.
    With `max_frames`, at most that many are held: when over the cap the interior frame in the
    densest stretch is evicted, and a sampled index whose frame is gone uses the nearest held one
    (ties: the earlier). `exact` says whether every sample so far was served exactly.
    """

    def __init__(self, k: int = 8, max_frames: int | None = None, strategy: str = "uniform") -> None:
        """strategy: `HISTORY_STRATEGIES` (fifo / current keep only the frames they can still show)."""
        if isinstance(k, bool) or not isinstance(k, int) or k < 2:
            raise ValueError(f"k must be an int >= 2 (first and current frame), got {k!r}")
        if strategy not in HISTORY_STRATEGIES:
            raise ValueError(f"history must be one of {HISTORY_STRATEGIES}, got {strategy!r}")
        self.strategy = strategy
        if max_frames is not None and (isinstance(max_frames, bool) or not isinstance(max_frames, int)
                                       or max_frames < k):
            raise ValueError(f"max_frames must be an int >= k={k} or None, got {max_frames!r}")
        self.k = k
        self.max_frames = max_frames
        self.clear()

    def clear(self) -> None:
        """Forget the episode."""
        self._frames: dict[int, tuple[np.ndarray, float]] = {}
        self._held: list[int] = []  # sorted indices present in _frames
        self._count = 0
        self._last_stamp = -math.inf
        self.exact = True

    def __len__(self) -> int:
        """Number of keyframes added since the last `clear()`."""
        return self._count

    @property
    def stored(self) -> int:
        """Number of frames currently held."""
        return len(self._held)

    @property
    def nbytes(self) -> int:
        """Pixel memory currently held, in bytes."""
        return sum(frame.nbytes for frame, _ in self._frames.values())

    def add(self, frame: np.ndarray, stamp: float) -> None:
        """Append the keyframe observed at `stamp` (seconds, node clock; must not go backwards)."""
        if not isinstance(frame, np.ndarray) or frame.size == 0:
            raise ValueError(f"frame must be a non-empty ndarray, got {type(frame).__name__}")
        stamp = float(stamp)
        if not math.isfinite(stamp) or stamp < self._last_stamp:
            raise ValueError(f"stamp {stamp} is not finite or goes back before {self._last_stamp}")
        index = self._count
        stored = frame.copy()
        # Read-only: nobody can mutate a held keyframe, and the policy's visual-token cache
        # may hash it once per object instead of once per decision.
        stored.flags.writeable = False
        self._frames[index] = (stored, stamp)
        self._held.append(index)
        self._count += 1
        self._last_stamp = stamp
        self._drop_unselectable()
        if self.max_frames is not None and len(self._held) > self.max_frames:
            self._evict_densest()

    def _drop_unselectable(self) -> None:
        n = self._count
        if self.strategy != "uniform":  # fifo / current: only the newest frames can be shown again
            keep = self.k if self.strategy == "fifo" else 1
            while len(self._held) > keep:
                del self._frames[self._held.pop(0)]
            return
        # Sample 1 (j = 1) is the smallest non-first index any sample from now on can pick.
        if n < self.k:
            return
        lowest = sample_keyframe_indices(n, self.k)[1]
        while len(self._held) > 1 and 0 < self._held[1] < lowest:
            del self._frames[self._held.pop(1)]

    def _evict_densest(self) -> None:
        # Drop the interior frame whose neighbours are closest, so held frames stay spread out.
        held = self._held
        victim = min(range(1, len(held) - 1), key=lambda i: (held[i + 1] - held[i - 1], i))
        del self._frames[held.pop(victim)]

    def sampled_indices(self) -> list[int]:
        """Indices (into all frames added) that `sample()` returns frames for."""
        return history_indices(self._count, self.strategy, self.k)

    def _resolve(self, index: int) -> int:
        if index in self._frames:
            return index
        self.exact = False
        pos = bisect.bisect_left(self._held, index)
        before, after = self._held[pos - 1], self._held[min(pos, len(self._held) - 1)]
        return before if index - before <= after - index else after

    def sample_with_stamps(self) -> tuple[list[np.ndarray], list[float]]:
        """The sampled frames and their stamps, oldest first."""
        picked = [self._frames[self._resolve(i)] for i in self.sampled_indices()]
        return [frame for frame, _ in picked], [stamp for _, stamp in picked]

    def sample(self) -> list[np.ndarray]:
        """The sampled frames, oldest first (first and current always included)."""
        return self.sample_with_stamps()[0]
