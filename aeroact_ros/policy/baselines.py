"""The paper's two reference baselines (Table: "Random Sampling", "Action Sampling").

Both answer in the same action-text format as the model, so evaluation parses them exactly
like model output. `load_policy("random", seed=, space=)` and `load_policy("action-sampling",
label_counts=, seed=)` build them, so every entry point (node, `aeroact-eval`, demo) knows them.
"""
from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from aeroact_ros.actions import ACTION_SPACES, action_text
from aeroact_ros.policy import EMBEDDED_DIR, PROVENANCE, Policy


class BaselineError(ValueError):
    """A baseline was configured with nothing to sample from."""


def load_label_counts(path: str | Path) -> dict[str, float]:
    """Training label distribution from a PROVENANCE.json (key label_counts) or a plain {label: count}."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise BaselineError(f"cannot read label counts from {path}: {exc}") from exc
    counts = data.get("label_counts", data) if isinstance(data, dict) else data
    if not isinstance(counts, dict) or not all(isinstance(v, (int, float)) for v in counts.values()):
        raise BaselineError(f"{path} holds no {{label: count}} mapping")
    return counts


class RandomPolicy(Policy):
    """Uniform over the primitives of the action space (stop included, as the paper's baseline)."""

    def __init__(self, seed: int = 0, space: str = "aerialvln") -> None:
        self.space = space
        self.names = ACTION_SPACES[space].names
        self.rng = np.random.default_rng(seed)

    def decide(self, frames: Sequence[np.ndarray], instruction: str, previous: Sequence[str] = ()) -> str:
        return action_text(str(self.rng.choice(self.names)), 1, space=self.space)

    def reset(self) -> None:
        """Stateless between episodes; the random stream simply continues."""


class ActionSamplingPolicy(Policy):
    """Samples an action text from the training label distribution (after action merging)."""

    def __init__(self, label_counts: Mapping[str, float] | str | Path | None = None, seed: int = 0,
                 space: str = "aerialvln") -> None:
        """label_counts: the mapping, or a PROVENANCE.json / {label: count} JSON to read it from;
        None: the shipped embedded model's training labels. (`space` is accepted like every
        policy's; the labels already are texts of one space.)"""
        if label_counts is None:
            label_counts = EMBEDDED_DIR / PROVENANCE
        if isinstance(label_counts, (str, Path)):
            label_counts = load_label_counts(label_counts)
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
