"""The sight head: where the named landmark is in the current frame, read from the vision tower.

A sight checkpoint (`data.sight`) writes what the frame shows of the landmark it flies to before
its action ("The red tower is slightly to your left, about 40 metres away."), and acts on those
words. Told the true sentence it flies far better than with its own (docs/learner.md, "Told what
it sees"): the small LM names the landmark well but places it badly. This head places it: a
language-conditioned read-out of the frozen tower's patch tokens of the current frame, trained on
the export's sight sentences (`python -m aeroact_ros.training.sight_head`). The LM still names the
landmark; the head writes where it is and how far, and the LM writes the action after it.

Each patch token, with its own position (the tower keeps little of the column), is scored against
the name (a colour vector plus a kind vector, so an unseen colour-kind pair is still read); the
scores are an attention over the patches and a "nothing" slot, and the attended features give
the place (`SIGHT_WHERE`) and the distance (one of the sentences' rounded distances).
"""
from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import torch
from torch import nn

from aeroact_ros.policy.head_files import load_head, save_head
from aeroact_ros.prompts import SIGHT_WHERE, parse_sight, sight_sentence

HEAD_FILE, HEAD_CONFIG = "sight_head.safetensors", "sight_head.json"
_UNPLACED = re.compile(r"\bthe [a-z]+ $", re.IGNORECASE)  # "the green " before "tower"
NONE_COLOUR = "none"


def landmark_words(name: str, colours: Sequence[str]) -> tuple[str, str]:
    """(colour or "none", kind) of a landmark name: "The tall red tower" -> ("red", "tower")."""
    words = name.lower().removeprefix("the ").split()
    colour = next((w for w in words if w in colours), NONE_COLOUR)
    return colour, " ".join(w for w in words if w != colour and w != "tall")


class SightHead(nn.Module):
    """Patch tokens (B, P, hidden) and a name's colour / kind ids -> place and distance logits."""

    def __init__(self, hidden: int, patches: int, colours: Sequence[str], kinds: Sequence[str],
                 metres: Sequence[int], width: int = 64) -> None:
        super().__init__()
        self.colours, self.kinds, self.metres = [NONE_COLOUR, *colours], list(kinds), list(metres)
        self.dims = {"hidden": hidden, "patches": patches, "width": width}
        self.colour = nn.Embedding(len(self.colours), width)
        self.kind = nn.Embedding(len(self.kinds), width)
        self.patch = nn.Linear(hidden, width)
        self.position = nn.Parameter(torch.randn(patches, width) * 0.5)
        self.mix = nn.Sequential(nn.Linear(3 * width, 2 * width), nn.GELU(), nn.Linear(2 * width, width + 1))
        self.nothing = nn.Linear(width, width + 1)  # the "no patch shows it" slot: a score and a value
        self.where = nn.Sequential(nn.Linear(2 * width + 1, width), nn.GELU(), nn.Linear(width, len(SIGHT_WHERE)))
        self.distance = nn.Sequential(nn.Linear(2 * width + 1, width), nn.GELU(), nn.Linear(width, len(self.metres)))

    def forward(self, tokens: torch.Tensor, colour: torch.Tensor, kind: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        query = self.colour(colour) + self.kind(kind)  # (B, W)
        p = self.patch(tokens) + self.position  # (B, P, W)
        q = query[:, None].expand_as(p)
        mixed = self.mix(torch.cat([p, q, p * q], -1))  # (B, P, W + 1)
        slots = torch.cat([mixed, self.nothing(query)[:, None]], 1)  # (B, P + 1, W + 1)
        attention = slots[..., 0].softmax(-1)
        pooled = (attention[..., None] * slots[..., 1:]).sum(1)
        features = torch.cat([pooled, query, attention[:, -1:]], -1)
        return self.where(features), self.distance(features)

    def ids(self, name: str) -> tuple[int, int] | None:
        """The (colour, kind) ids of a landmark name, None for a kind this head never saw."""
        colour, kind = landmark_words(name, self.colours[1:])
        return (self.colours.index(colour), self.kinds.index(kind)) if kind in self.kinds else None

    def names_in(self, text: str) -> list[str]:
        """The landmark names of `text` this head can place, as an answer opens with them, in order
        of first mention: "Fly past the tall red tower to the river." -> ["The tall red tower", "The river"].
        The article may be missing, as people write ("proceed towards yellow building" -> "The
        yellow building"): an instruction that names none leaves the answer's opening undecoded.
        A name the head cannot place is not cut down to one it can ("the green tower" with no green)."""
        kinds = "|".join(re.escape(k) for k in sorted(self.kinds, key=len, reverse=True))
        colours = "|".join(re.escape(c) for c in self.colours[1:])
        found = re.finditer(rf"\b(the )?((?:(?:tall|low) )?(?:(?:{colours}) )?(?:{kinds}))\b", text, re.IGNORECASE)
        names = dict.fromkeys("The " + m.group(2).lower() for m in found
                              if m.group(1) or not _UNPLACED.search(text, 0, m.start()))
        return [name for name in names if self.ids(name) is not None]

    @torch.no_grad()
    def read(self, tokens: torch.Tensor, name: str) -> str | None:
        """The sight sentence of `name` in the frame whose patch tokens are `tokens` (P, hidden);
        None when the name's kind is unknown to the head."""
        ids = self.ids(name)
        if ids is None:
            return None
        where, distance = self(tokens[None], torch.tensor([ids[0]]), torch.tensor([ids[1]]))
        return sight_sentence(name, SIGHT_WHERE[int(where.argmax())], self.metres[int(distance.argmax())])

    def save(self, directory: str | Path) -> None:
        save_head(self, directory, HEAD_FILE, HEAD_CONFIG,
                  {**self.dims, "colours": self.colours[1:], "kinds": self.kinds, "metres": self.metres})

    @classmethod
    def load(cls, directory: str | Path) -> SightHead | None:
        """The head saved beside a checkpoint, or None when it has none."""
        return load_head(directory, HEAD_FILE, HEAD_CONFIG,
                         lambda c: cls(c["hidden"], c["patches"], c["colours"], c["kinds"], c["metres"], c["width"]))


def sight_labels(sentence: str, head: SightHead) -> tuple[int, int, int, int] | None:
    """(colour id, kind id, place index, distance index or -1) of a sight sentence the head can
    learn; None for a name of a kind it does not know."""
    parts = parse_sight(sentence)
    ids = head.ids(parts[0]) if parts else None
    if ids is None:
        return None
    metres = parts[2]
    return (*ids, SIGHT_WHERE.index(parts[1]), head.metres.index(metres) if metres is not None else -1)
