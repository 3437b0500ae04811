"""The clearance head: how far a forward move can fly, read from the vision tower's patch tokens of
the current frame, and the reflex that climbs instead of flying into what it sees.

The model's collisions are forward moves into buildings it does not steer around. The simulator's
depth says whether anything is within a forward move's corridor (the perception oracle climbs over
it: `sim_bridge.oracle.corridor_distance`); flown with that rule as a bound (`aeroact-eval
--given-clearance`), the shipped model's collisions nearly vanish (docs/learner.md, "The head's flips and the
model's collisions"). This head learns the same test from the frozen tower's tokens of the
frame the policy already encoded: the nearest obstacle in the corridor within 5, 10 or 15 m, or
farther (`python -m aeroact_ros.training.clearance_head`). When it says a forward move would reach
something, the policy flies one climb step instead, as the oracle does, and decides again.
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch
from torch import nn

from aeroact_ros.policy.head_files import load_head, save_head

CLEARANCE_FILE, CLEARANCE_CONFIG = "clearance_head.safetensors", "clearance_head.json"
REACHES = (5.0, 10.0, 15.0)  # one, two and three forward steps of the AerialVLN space


def reach_class(clear: float, reaches: Sequence[float] = REACHES) -> int:
    """The class of a corridor distance: the first reach it is within, len(reaches) beyond them all."""
    return next((i for i, r in enumerate(reaches) if clear <= r), len(reaches))


class ClearanceHead(nn.Module):
    """Patch tokens (B, P, hidden) -> logits of the nearest obstacle in the forward corridor being
    within each of `reaches`, or beyond them all. Each patch keeps its position (the corridor is
    the middle of the view near by and a few patches far away)."""

    def __init__(self, hidden: int, patches: int, reaches: Sequence[float] = REACHES, width: int = 32,
                 threshold: float = 0.5) -> None:
        super().__init__()
        self.reaches, self.threshold = list(reaches), threshold
        self.dims = {"hidden": hidden, "patches": patches, "width": width}
        self.patch = nn.Linear(hidden, width)
        self.position = nn.Parameter(torch.randn(patches, width) * 0.5)
        self.out = nn.Sequential(nn.GELU(), nn.Flatten(), nn.Linear(patches * width, 4 * width), nn.GELU(),
                                 nn.Linear(4 * width, len(self.reaches) + 1))

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        return self.out(self.patch(tokens) + self.position)

    @torch.no_grad()
    def blocked(self, tokens: torch.Tensor, metres: float) -> bool:
        """Whether a forward move of `metres` from the frame whose patch tokens are `tokens` (P, hidden)
        would come within the margin of something: the head's probability that the nearest obstacle
        is within the first reach that covers the move (the last one for a longer move) is at least
        `threshold`."""
        p = self(tokens[None].float()).softmax(-1)[0]
        return float(p[:min(reach_class(metres, self.reaches), len(self.reaches) - 1) + 1].sum()) >= self.threshold

    def save(self, directory: str | Path) -> None:
        save_head(self, directory, CLEARANCE_FILE, CLEARANCE_CONFIG,
                  {**self.dims, "reaches": self.reaches, "threshold": self.threshold})

    @classmethod
    def load(cls, directory: str | Path) -> ClearanceHead | None:
        """The head saved beside a checkpoint, or None when it has none."""
        return load_head(directory, CLEARANCE_FILE, CLEARANCE_CONFIG,
                         lambda c: cls(c["hidden"], c["patches"], c["reaches"], c["width"], c["threshold"]))
