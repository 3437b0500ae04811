"""Action spaces, motion primitives and AeroAct's action-text format.

Parsing (`parse_action`), merging (`merge_actions`) and label weights (`action_weights`)
live here too; everything is pure Python so training, evaluation and the node share it.
"""
from __future__ import annotations

from dataclasses import dataclass

#: Primitive names, in AirVLN's integer-id order (0 = stop ... 7 = right), see `AIRVLN_ACTION_IDS`.
PRIMITIVE_NAMES = ("stop", "forward", "turn_left", "turn_right", "ascend", "descend", "left", "right")
AIRVLN_ACTION_IDS = {name: i for i, name in enumerate(PRIMITIVE_NAMES)}


@dataclass(frozen=True)
class Primitive:
    """One fixed-size motion step: `amount` is metres (translations) or degrees (turns); 0 for stop."""

    name: str
    amount: float


@dataclass(frozen=True)
class ActionSpace:
    """A discrete action set: the step size of each primitive it allows."""

    name: str
    steps: dict[str, float]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.steps)

    def primitive(self, name: str) -> Primitive:
        if name not in self.steps:
            raise KeyError(f"primitive {name!r} is not in the {self.name} action space {self.names}")
        return Primitive(name, self.steps[name])


ACTION_SPACES: dict[str, ActionSpace] = {
    # AerialVLN: horizontal 5 m, vertical 2 m, turns 15 deg (paper, Task Definition).
    "aerialvln": ActionSpace(
        "aerialvln",
        {"stop": 0.0, "forward": 5.0, "turn_left": 15.0, "turn_right": 15.0,
         "ascend": 2.0, "descend": 2.0, "left": 5.0, "right": 5.0},
    ),
    # OpenFly: horizontal 3 m, vertical 3 m, turns 30 deg, no lateral moves.
    "openfly": ActionSpace(
        "openfly",
        {"stop": 0.0, "forward": 3.0, "turn_left": 30.0, "turn_right": 30.0,
         "ascend": 3.0, "descend": 3.0},
    ),
}
