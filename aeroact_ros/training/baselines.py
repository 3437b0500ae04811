"""The paper's two reference baselines (Table: "Random Sampling", "Action Sampling").

Both answer in the same action-text format as the model, so evaluation parses them exactly
like model output.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from aeroact_ros.actions import ACTION_SPACES, action_text


class BaselineError(ValueError):
    """A baseline was configured with nothing to sample from."""


class RandomPolicy:
    """Uniform over the primitives of the action space (stop included, as the paper's baseline)."""

    def __init__(self, seed: int = 0, space: str = "aerialvln") -> None:
        self.space = space
        self.names = ACTION_SPACES[space].names
        self.rng = np.random.default_rng(seed)

    def decide(self, frames: Sequence[np.ndarray], instruction: str, previous: Sequence[str] = ()) -> str:
        return action_text(str(self.rng.choice(self.names)), 1, space=self.space)

    def reset(self) -> None:
        """Stateless between episodes; the random stream simply continues."""


class ActionSamplingPolicy:
    """Samples an action text from the training label distribution (after action merging)."""

    def __init__(self, label_counts: Mapping[str, float], seed: int = 0) -> None:
        labels = [k for k, v in label_counts.items() if v > 0]
        if not labels:
            raise BaselineError("action sampling needs a non-empty training label distribution")
        counts = np.array([float(label_counts[k]) for k in labels])
        self.labels = labels
        self.probs = counts / counts.sum()
        self.rng = np.random.default_rng(seed)

    def decide(self, frames: Sequence[np.ndarray], instruction: str, previous: Sequence[str] = ()) -> str:
        return self.labels[int(self.rng.choice(len(self.labels), p=self.probs))]

    def reset(self) -> None:
        """Stateless between episodes; the random stream simply continues."""
