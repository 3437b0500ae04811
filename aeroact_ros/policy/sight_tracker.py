"""The sight tracker: the sight head's sentences checked against each other while the drone turns in place.

The head reads each frame on its own. At the edge of the view it errs both ways, about as often and
as confidently (docs/learner.md, "The head's flips and the model's collisions"): it places a
landmark that is not in view, or calls one "not in view" that is. Either error can start a
two-step cycle that ends the episode by the forced stop: "to your left" (turn left), "not in view"
(turn the way the instruction names), "to your left" again, and so on.

Turning in place moves a landmark across the view by the turn, so two sentences of the same spot
can contradict each other: placed "to your left" (about 34 degrees) and turned 15 degrees left, it
is about 19 degrees left, still in view; if the head then says "not in view", one of the two
sentences is wrong, and the two frames cannot tell which. The tracker tries the placement once: it
writes where the turn has moved the landmark ("slightly to your left"), so the model turns on
towards it. If the head still does not see it after that turn, the placement is refuted: while the
drone stays on this spot, the head's placements at that heading read "not in view", and the model
goes on searching the way it turns for an unseen landmark instead of back. A forward step or a climb
starts a new spot with nothing remembered. The headings come from the executed actions the policy
is told (`previous`), which the navigator keeps on a real drone too.
"""
from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass, field

from aeroact_ros.actions import TURN_SIGNS, parse_action
from aeroact_ros.prompts import DONE, SLIGHT_BAND, STRAIGHT_BAND, parse_sight, sight_sentence, where_words

#: The bearing (degrees, left positive) each placing sight stands for: the middle of its band, the
#: outer band ending at the edge of the view.
VIEW_HALF = 45.0  # the training camera's 90-degree horizontal field of view
_SLIGHT, _OUTER = (STRAIGHT_BAND + SLIGHT_BAND) / 2, (SLIGHT_BAND + VIEW_HALF) / 2
BEARING = {"straight ahead": 0.0, "slightly to your left": _SLIGHT, "slightly to your right": -_SLIGHT,
           "to your left": _OUTER, "to your right": -_OUTER}


def spot_heading(previous: Sequence[str]) -> tuple[int, int]:
    """(which spot, heading in degrees left of the one the drone arrived there with, in [0, 360)) after
    the executed actions `previous`: each move that is not a turn starts a new spot."""
    spot, heading = 0, 0.0
    for text in previous:
        for p in parse_action(text.removeprefix(DONE).strip(), max_primitives=10_000):
            if p.name in TURN_SIGNS:
                heading += TURN_SIGNS[p.name] * p.amount
            elif p.name != "stop":
                spot, heading = spot + 1, 0.0
    return spot, round(heading) % 360


def _offset(a: int, b: int) -> int:
    """Degrees from heading b to heading a, in (-180, 180]."""
    d = (a - b) % 360
    return d - 360 if d > 180 else d


@dataclass
class _Spot:
    """What the head said of each landmark at the headings of one spot."""

    index: int
    placed: dict[str, dict[int, tuple[str, int | None]]] = field(default_factory=dict)  # name -> heading -> (where, m)
    tried: set[tuple[str, int]] = field(default_factory=set)  # placements followed once against "not in view"
    refuted: set[tuple[str, int]] = field(default_factory=set)


class SightTracker:
    """Per episode: `track(previous, sentence)` is the sentence the model is given instead of the
    head's `sentence`, at the drone's heading after `previous`."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self._spot = _Spot(0)
        self._step, self._before = -1, self._spot
        self.corrections = 0  # sentences changed this episode

    def track(self, previous: Sequence[str], sentence: str) -> str:
        parts = parse_sight(sentence)
        if parts is None:
            return sentence
        if len(previous) < self._step:  # a new episode
            self.reset()
        if len(previous) == self._step:  # a retry of the same decision: decide it again from before it
            self._spot = copy.deepcopy(self._before)
        else:
            self._step, self._before = len(previous), copy.deepcopy(self._spot)
        spot, heading = spot_heading(previous)
        if spot != self._spot.index:
            self._spot = _Spot(spot)
        name, where, metres = parts
        out = self._check(name.lower(), heading, where, metres)
        if out is None:
            return sentence
        self.corrections += 1
        return sight_sentence(name, *out)

    def _check(self, name: str, heading: int, where: str, metres: int | None) -> tuple[str, int | None] | None:
        """The (where, metres) to say instead of the head's, None to keep the head's."""
        s = self._spot
        if where in BEARING:
            if (name, heading) in s.refuted:
                return "not in view", None
            s.placed.setdefault(name, {}).pop(heading, None)
            s.placed[name][heading] = (where, metres)  # the latest placement last
            return None
        if where != "not in view":
            return None
        for at, (said, m) in reversed(list(s.placed.get(name, {}).items())):
            if at == heading or (name, at) in s.refuted:
                continue
            moved = BEARING[said] - _offset(heading, at)
            if abs(moved) >= VIEW_HALF:
                return None  # the latest placement agrees: turned out of view
            if (name, at) in s.tried:
                s.refuted.add((name, at))
                return None
            s.tried.add((name, at))
            return where_words(moved), m
        return None
