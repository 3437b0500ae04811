"""The climb-note reader: the height a part of the instruction states, read from its words.

A checkpoint trained with climb notes (`data.climb_note: height`) writes the height of the climb
it flies before its action ("The river is not in view. Up 10 m. The next action is ascend 6
units.") and stops the climb at it: after a right note, the climb ends at the right height 96 %
of the time (docs/learner.md, "Climbing on"). But the small LM does not copy the number from the
instruction: it writes the commonest note. This reader does the copy, as the sight head places
the landmark: two linear read-outs of hashed word n-grams, trained on the export's instructions
(`python -m aeroact_ros.training.note_reader`). One says whether the text states a height to climb
by ("Up"), to climb to ("To"), or none; the other points at the number in the text that is that
height, from the words around each number, so a height it never saw is read too.
"""
from __future__ import annotations

import json
import re
import zlib
from collections.abc import Sequence
from itertools import accumulate
from pathlib import Path

import torch
from torch import nn

READER_FILE, READER_CONFIG = "note_reader.safetensors", "note_reader.json"
KINDS = ("", "Up", "To")  # no stated height, a height to climb by, a height to climb to
_WORD = re.compile(r"[a-z]+|\d+")


def words_of(text: str) -> list[str]:
    return _WORD.findall(text.lower())


def _hash(feature: str, buckets: int) -> int:
    return zlib.crc32(feature.encode()) % buckets


def kind_features(words: Sequence[str], buckets: int) -> list[int]:
    """Hashed 1- to 3-grams of the words, numbers as <n>."""
    w = ["<n>" if t.isdigit() else t for t in words]
    grams = [" ".join(w[i:i + n]) for n in (1, 2, 3) for i in range(len(w) - n + 1)]
    return [_hash(g, buckets) for g in grams] or [_hash("<empty>", buckets)]


def number_features(words: Sequence[str], i: int, buckets: int) -> list[int]:
    """Hashed features of the number at `i`: the words at each offset around it and the 1- to
    3-grams just before it."""
    near = [f"{d}:{words[i + d]}" for d in range(-4, 3) if d and 0 <= i + d < len(words)]
    before = [" ".join(words[max(0, i - n):i]) for n in (1, 2, 3)]
    return [_hash(f, buckets) for f in (*near, *(f"<{b}" for b in before))]


class NoteReader(nn.Module):
    """Text -> (logits over `KINDS`, one score per number in the text)."""

    def __init__(self, buckets: int = 1 << 15) -> None:
        super().__init__()
        self.buckets = buckets
        self.kind = nn.EmbeddingBag(buckets, len(KINDS), mode="sum")
        self.number = nn.EmbeddingBag(buckets, 1, mode="sum")

    def forward(self, words: Sequence[str]) -> tuple[torch.Tensor, list[int], torch.Tensor]:
        """(kind logits, the numbers' positions, their scores) of one text's words."""
        kind = self.kind(torch.tensor([kind_features(words, self.buckets)]))[0]
        at = [i for i, t in enumerate(words) if t.isdigit()]
        if not at:
            return kind, at, torch.zeros(0)
        feats = [number_features(words, i, self.buckets) for i in at]
        offsets = torch.tensor([0, *accumulate(len(f) for f in feats[:-1])])
        scores = self.number(torch.tensor([x for f in feats for x in f]), offsets)[:, 0]
        return kind, at, scores

    @torch.no_grad()
    def read(self, text: str) -> str:
        """The climb note of `text` ("Up 10 m." / "To 20 m."), "" when it states no height."""
        words = words_of(text)
        kind, at, scores = self(words)
        said = KINDS[int(kind.argmax())]
        if not said or not at:
            return ""
        return f"{said} {int(words[at[int(scores.argmax())]])} m."

    def save(self, directory: str | Path) -> None:
        from safetensors.torch import save_file

        directory = Path(directory)
        save_file({k: v.contiguous() for k, v in self.state_dict().items()}, str(directory / READER_FILE))
        (directory / READER_CONFIG).write_text(json.dumps({"buckets": self.buckets, "kinds": list(KINDS)}))

    @classmethod
    def load(cls, directory: str | Path) -> NoteReader | None:
        """The reader saved beside a checkpoint, or None when it has none."""
        from safetensors.torch import load_file

        directory = Path(directory)
        if not (directory / READER_CONFIG).is_file():
            return None
        reader = cls(json.loads((directory / READER_CONFIG).read_text())["buckets"])
        reader.load_state_dict(load_file(str(directory / READER_FILE)))
        return reader.eval()
