"""Action spaces, motion primitives and AeroAct's action-text format.

Parsing (`parse_action`), merging (`merge_actions`) and label weights (`action_weights`)
live here too; everything is pure Python so training, evaluation and the node share it.
"""
from __future__ import annotations

import itertools
import math
import re
from collections.abc import Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass

#: Primitive names, in AirVLN's integer-id order (0 = stop ... 7 = right), see `AIRVLN_ACTION_IDS`.
PRIMITIVE_NAMES = ("stop", "forward", "turn_left", "turn_right", "ascend", "descend", "left", "right")
AIRVLN_ACTION_IDS = {name: i for i, name in enumerate(PRIMITIVE_NAMES)}


#: Body-frame (FLU: x forward, y left, z up) unit displacement of each translation primitive.
TRANSLATIONS: dict[str, tuple[float, float, float]] = {
    "forward": (1.0, 0.0, 0.0),
    "left": (0.0, 1.0, 0.0),
    "right": (0.0, -1.0, 0.0),
    "ascend": (0.0, 0.0, 1.0),
    "descend": (0.0, 0.0, -1.0),
}
#: Yaw direction of each turn primitive (counter-clockwise positive, about body up).
TURN_SIGNS: dict[str, float] = {"turn_left": 1.0, "turn_right": -1.0}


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


def _require_positive_int(value: object, what: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{what} must be a positive int, got {value!r}")


def get_space(space: str | ActionSpace) -> ActionSpace:
    """Resolve an action-space name (or pass an `ActionSpace` through); unknown names raise ValueError."""
    if isinstance(space, ActionSpace):
        return space
    try:
        return ACTION_SPACES[space]
    except (KeyError, TypeError):
        raise ValueError(f"unknown action space {space!r}; known: {sorted(ACTION_SPACES)}") from None


# ---------------------------------------------------------------------------------------------
# Label text (AeroAct's format: "The next action is move forward 15 units.")
# ---------------------------------------------------------------------------------------------

LABEL_PREFIX = "The next action is "
#: The words AeroAct's labels use for each primitive, and the unit word after the amount.
_PHRASES = {
    "forward": ("move forward", "units"),
    "turn_left": ("turn left", "degrees"),
    "turn_right": ("turn right", "degrees"),
    "ascend": ("ascend", "units"),
    "descend": ("descend", "units"),
    "left": ("move left", "units"),
    "right": ("move right", "units"),
}
_TURNS = frozenset({"turn_left", "turn_right"})


def _format_amount(amount: float) -> str:
    # Labels write whole numbers ("15 units"); non-integral steps keep up to 3 decimals.
    return str(int(round(amount))) if abs(amount - round(amount)) < 1e-9 else f"{amount:.3f}".rstrip("0")


def action_text(name: str, count: int = 1, space: str | ActionSpace = "aerialvln") -> str:
    """Label text for `count` consecutive `name` primitives: the amount is count × the space's step.

    Stop ignores `count` (there is only one way to stop).
    """
    spec = get_space(space)
    spec.primitive(name)  # raises KeyError for a name outside the space
    _require_positive_int(count, "count")
    if name == "stop":
        return LABEL_PREFIX + "stop."
    words, unit = _PHRASES[name]
    return f"{LABEL_PREFIX}{words} {_format_amount(count * spec.steps[name])} {unit}."


# ---------------------------------------------------------------------------------------------
# Parsing model output into primitives (paper, Appendix "Action Parsing Procedure")
# ---------------------------------------------------------------------------------------------


class ActionParseError(ValueError):
    """Text that names no valid action for the space. `.text` is the input, `.reason` says why."""

    def __init__(self, text: str, reason: str) -> None:
        super().__init__(f"cannot parse action ({reason}): {text!r}")
        self.text = text
        self.reason = reason


_SIDE = r"\s+(?:to\s+(?:the\s+)?)?"
# One named group per primitive; re.search picks the leftmost match, so the first action
# mentioned wins. Synonyms are only ones with a single reading: a bare "left"/"go left" could
# be a turn or a lateral move, so lateral moves need a translation verb and turns a turn verb.
_ACTION_RE = re.compile(
    "|".join(
        [
            rf"(?P<turn_left>\b(?:turn|rotate|yaw)(?:s|ing)?{_SIDE}left\b)",
            rf"(?P<turn_right>\b(?:turn|rotate|yaw)(?:s|ing)?{_SIDE}right\b)",
            rf"(?P<left>\b(?:move|moving|moves|fly|flying|flies|strafe|strafing|shift|shifting|slide|sliding){_SIDE}left\b)",
            rf"(?P<right>\b(?:move|moving|moves|fly|flying|flies|strafe|strafing|shift|shifting|slide|sliding){_SIDE}right\b)",
            r"(?P<forward>\bforwards?\b|\b(?:go|going|move|moving|fly|flying|head|heading)\s+(?:straight\s+)?ahead\b)",
            r"(?P<ascend>\bascend(?:s|ing)?\b|\b(?:go|going|fly|flying|move|moving|climb|climbing)\s+up(?:wards?)?\b"
            r"|\b(?:rise|climb)\b)",
            r"(?P<descend>\bdescend(?:s|ing)?\b|\b(?:go|going|fly|flying|move|moving)\s+down(?:wards?)?\b)",
            r"(?P<stop>\bstop(?:s|ping)?\b|\bhalt\b)",
        ]
    )
)
# The amount must follow the action phrase directly ("turn left by 45°", "forward, 10 m").
_AMOUNT_RE = re.compile(
    r"\s*[,:]?\s*(?:(?:by|for|about|around|approximately|roughly|of)\s+)?"
    r"(?P<num>[-+]?(?:[0-9]+(?:\.[0-9]+)?|\.[0-9]+))"
    r"\s*(?P<unit>units?|meters?|metres?|m|degrees?|degs?|°)?(?![a-z0-9]|,[0-9])"
)
_ANCHOR_RE = re.compile(r"next\s+action\s*(?:is|:)")
# Something number-like where the amount goes that `_AMOUNT_RE` refused ("1e308 units", "NaN
# degrees", "1,000 m"): an error, never one primitive.
_BAD_AMOUNT_RE = re.compile(
    r"\s*[,:]?\s*(?:(?:by|for|about|around|approximately|roughly|of)\s+)?(?:[-+]?\.?[0-9]|[-+]?(?:nan|inf)\b)"
)
_HUGE_COUNT = 10**6  # bounds absurd amounts ("1e400 units"); callers cap far lower
_ANGLE_UNITS = frozenset({"degree", "degrees", "deg", "degs", "°"})


@dataclass(frozen=True)
class ActionCommand:
    """What a text asks for before the per-decision cap: `count` primitives of `name`."""

    name: str
    count: int


def interpret_action(text: str, space: str | ActionSpace = "aerialvln") -> ActionCommand:
    """Find the action a text names and how many primitives it asks for (uncapped).

    Text after "next action is" is searched when that phrase occurs, so leading chatter is
    ignored; otherwise the first action mentioned counts. Amounts are rounded up to whole
    primitives; no amount means one primitive.
    """
    spec = get_space(space)
    if not isinstance(text, str):
        raise ActionParseError(repr(text), "not a string")
    lowered = text.lower()
    anchor = _ANCHOR_RE.search(lowered)
    region = lowered[anchor.end():] if anchor else lowered
    found = _ACTION_RE.search(region)
    if found is None:
        raise ActionParseError(text, "no action phrase")
    name = found.lastgroup
    assert name is not None  # every alternative is a named group
    if name not in spec.steps:
        raise ActionParseError(text, f"{name!r} is not in the {spec.name} action space")
    if name == "stop":
        return ActionCommand("stop", 1)
    amount = _AMOUNT_RE.match(region, found.end())
    if amount is None:
        if _BAD_AMOUNT_RE.match(region, found.end()):
            raise ActionParseError(text, "malformed amount")
        return ActionCommand(name, 1)
    unit = amount.group("unit")
    if unit is not None and (unit in _ANGLE_UNITS) != (name in _TURNS):
        raise ActionParseError(text, f"unit {unit!r} does not fit {name!r}")
    value = float(amount.group("num"))
    if not value > 0:
        raise ActionParseError(text, f"amount must be positive, got {amount.group('num')}")
    ratio = value / spec.steps[name]
    if not math.isfinite(ratio):
        return ActionCommand(name, _HUGE_COUNT)
    # The small tolerance keeps "15 units" at exactly 3 steps despite float division.
    return ActionCommand(name, min(_HUGE_COUNT, max(1, math.ceil(ratio - 1e-6))))



def parse_action(
    text: str, space: str | ActionSpace = "aerialvln", max_primitives: int = 12
) -> list[Primitive]:
    """Parse model output into primitives, e.g. "move forward 15 units" -> 3 × forward(5 m).

    A request for more than `max_primitives` is clipped to that many (use `interpret_action`
    to see the uncapped count, e.g. to log the clip). Raises `ActionParseError` for text with no
    valid action in the space; never guesses.
    """
    _require_positive_int(max_primitives, "max_primitives")
    spec = get_space(space)
    command = interpret_action(text, spec)
    return [spec.primitive(command.name)] * min(command.count, max_primitives)


# ---------------------------------------------------------------------------------------------
# Action merging and keyframes at segment boundaries (paper, Data Preprocessing)
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MergedAction:
    """`count` consecutive `name` primitives starting at primitive index `start`, with its label."""

    name: str
    count: int
    start: int
    text: str


def forward_metres(text: str, space: str | ActionSpace = "aerialvln") -> float:
    """Metres of the forward moves the action of `text` opens with (0: it opens with none, or names no action)."""
    try:
        primitives = parse_action(text, space)
    except ActionParseError:
        return 0.0
    return sum(p.amount for p in itertools.takewhile(lambda p: p.name == "forward", primitives))


def climbing_instead(text: str, space: str | ActionSpace = "aerialvln") -> str:
    """`text` with its action replaced by one climb step; what the answer says before it (a sight) stays."""
    return text.rpartition(LABEL_PREFIX)[0] + action_text("ascend", 1, space)


def climb_within(text: str, to_go: float, space: str | ActionSpace = "aerialvln") -> str:
    """`text`, its climb (`to_go` > 0) or descent (`to_go` < 0) cut to the whole steps within
    `to_go` metres when it would go past them; what the answer says before the action stays. Any
    other action, a move the other way, or one shorter than a step would have to be is unchanged."""
    spec = get_space(space)
    try:
        command = interpret_action(text, spec)
    except ActionParseError:
        return text
    way = {"ascend": 1.0, "descend": -1.0}.get(command.name, 0.0)
    if way * to_go <= 0:
        return text
    steps = math.floor(abs(to_go) / spec.steps[command.name] + 1e-6)
    if not 0 < steps < command.count:
        return text
    return text.rpartition(LABEL_PREFIX)[0] + action_text(command.name, steps, spec)


def merge_actions(
    names: Sequence[str], max_merge: int = 3, space: str | ActionSpace = "aerialvln", breaks: Collection[int] = ()
) -> list[MergedAction]:
    """Merge runs of identical primitives into segments of at most `max_merge` (7 forwards -> 3, 3, 1).

    Stop never merges: each stop is its own segment. A segment never runs on into a primitive
    index in `breaks` (where a recovery flight's injected primitives start or end).
    """
    _require_positive_int(max_merge, "max_merge")
    spec = get_space(space)
    merged: list[MergedAction] = []
    i = 0
    while i < len(names):
        name = names[i]
        if name not in spec.steps:
            raise ValueError(f"primitive {name!r} at index {i} is not in the {spec.name} action space")
        limit = 1 if name == "stop" else max_merge
        j = i + 1
        while j < len(names) and j - i < limit and names[j] == name and j not in breaks:
            j += 1
        merged.append(MergedAction(name, j - i, i, action_text(name, j - i, spec)))
        i = j
    return merged


def changes_action(previous: Sequence[str], label: str, space: str | ActionSpace = "aerialvln") -> bool:
    """Whether `label` is a different action from the last one executed (`previous`, merged action
    texts, oldest first): the decisions that end a climb, a turn or a leg, and the stop. Closed-loop
    success rests on them, while continuing what was just done is most of a flight's decisions."""
    if not previous:
        return False
    return interpret_action(label, space).name != interpret_action(previous[-1], space).name


def expand_merged(merged: Sequence[MergedAction]) -> list[str]:
    """Inverse of `merge_actions`: the primitive names the segments stand for."""
    return [m.name for m in merged for _ in range(m.count)]


def keyframe_indices_for(merged: Sequence[MergedAction], n_frames: int) -> list[int]:
    """Keyframes of a trajectory: the frame at each segment start, plus the final frame.

    Frame i is the observation before primitive i (AerialVLN's layout), so segment starts index
    frames directly.
    """
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    starts = sorted({m.start for m in merged} | {n_frames - 1})
    if starts[-1] >= n_frames:
        raise ValueError(f"segment start {starts[-1]} is outside a trajectory of {n_frames} frames")
    return starts


def names_from_airvln_ids(ids: Iterable[int]) -> list[str]:
    """AirVLN integer action ids (0 = stop ... 7 = right) to primitive names."""
    names = []
    for i in ids:
        if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < len(PRIMITIVE_NAMES):
            raise ValueError(f"AirVLN action ids are ints 0..{len(PRIMITIVE_NAMES) - 1}, got {i!r}")
        names.append(PRIMITIVE_NAMES[i])
    return names


# ---------------------------------------------------------------------------------------------
# Label reweighting (paper, Eq. action_weight)
# ---------------------------------------------------------------------------------------------


def action_weights(label_counts: Mapping[str, float]) -> dict[str, float]:
    """w(a) = sqrt((1/p(a)) / mean_b(1/p(b))) with p the label frequencies from `label_counts`.

    Counts may be raw counts or probabilities (only ratios matter). Labels with count 0 have no
    defined weight and are rejected, as are negative or non-finite counts.
    """
    if not label_counts:
        raise ValueError("label_counts is empty")
    for label, count in label_counts.items():
        if isinstance(count, bool) or not isinstance(count, (int, float)) or not (0 < count < math.inf):
            raise ValueError(f"count of {label!r} must be a positive finite number, got {count!r}")
    total = float(sum(label_counts.values()))
    inverse = {label: total / count for label, count in label_counts.items()}  # 1/p(a)
    mean_inverse = sum(inverse.values()) / len(inverse)
    return {label: math.sqrt(inv / mean_inverse) for label, inv in inverse.items()}
