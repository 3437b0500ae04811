"""Instruction and spatial-QA text templates.

Each clause kind has several phrasings and each phrasing has slots for landmark names
(colour + kind, from `Landmark.name`), relative directions, heights and distances, so
that the composed instruction can only be followed by looking, and cannot be memorised.
All choices go through the caller's `numpy.random.Generator`, so text is deterministic.
"""
from __future__ import annotations

import re

import numpy as np

#: Phrasings per clause kind; `{x}` slots are filled by `clause`.
TEMPLATES: dict[str, tuple[str, ...]] = {
    "climb_roof": (
        "climb to the roof height of {x}",
        "rise until you are level with the top of {x}",
        "ascend to the height of the roof of {x}",
        "fly up to roughly the rooftop level of {x}",
        "gain altitude until you reach the roof of {x}",
        "go up as high as {x}",
    ),
    "climb_by": (
        "climb about {h} metres",
        "ascend roughly {h} metres",
        "go up about {h} metres",
        "gain about {h} metres of height",
    ),
    "climb_to": (
        "rise to an altitude of around {h} metres",
        "climb until you are about {h} metres above the ground",
        "ascend to roughly {h} metres",
    ),
    "descend": (
        "descend to about {h} metres",
        "drop down to roughly {h} metres",
        "lower your altitude to around {h} metres",
        "come down until you are about {h} metres high",
    ),
    "turn": (
        "turn {dir} towards {y}",
        "rotate {dir} until {y} is straight ahead",
        "turn {dir} to face {y}",
        "swing {dir} so that you face {y}",
        "yaw {dir} until {y} is in front of you",
        "{y} is on your {side}, turn to face it",
        "turn {side} about {deg} degrees to face {y}",
    ),
    "turn_around": (
        "turn around to your {side} to face {y}",
        "make a u-turn to the {side} towards {y}",
        "turn back over your {side} until you see {y} ahead",
    ),
    "ahead": (
        "{y} should be right in front of you",
        "keep {y} ahead of you",
        "look for {y} straight ahead",
    ),
    # Every stop / pass point is stated: as the stand-off {gap} from the landmark's near side, or
    # as the distance {d} to fly (a camera policy cannot guess an unstated 10-30 m stand-off).
    "approach": (
        "fly towards {y} and stop about {gap} metres before it",
        "head to {y} until it is about {gap} metres away",
        "move forward about {d} metres towards {y}",
        "go straight towards {y}, halting about {gap} metres in front of it",
        "proceed towards {y} for roughly {d} metres",
        "approach {y} and hold about {gap} metres short of it",
    ),
    "past": (
        "fly past {y}, keeping it on your {side}, until you are about {gap} metres beyond it",
        "go forward past {y} with it on your {side} and continue about {gap} metres",
        "continue about {gap} metres beyond {y}, which will be on your {side}",
        "pass {y} on your {side} and go on for about {gap} metres after it",
    ),
    "along": (
        "fly along {y} for about {d} metres",
        "follow {y} for roughly {d} metres",
        "keep flying over {y} for about {d} metres",
    ),
    "above": (
        "stop above {y}",
        "fly over {y} and stop there",
        "hover right above {y}",
        "halt when you are over {y}",
    ),
    "stop_near": (
        "stop about {gap} metres before {y}",
        "stop in front of {y}, about {gap} metres from it",
        "wait about {gap} metres short of {y}",
        "your destination is about {gap} metres before {y}",
        "fly about {d} metres and stop roughly {gap} metres short of {y}",
    ),
}

TAKEOFF = ("take off and ", "lift off, then ", "first take off, ", "")

CONNECTORS = (", then ", " and ", ", and then ", ", after that ", ". Next, ", ". Then ")

QA_TEMPLATES: dict[str, tuple[str, ...]] = {
    "left": ("What is on your left?", "Which landmark can you see to your left?"),
    "right": ("What is on your right?", "Which landmark can you see to your right?"),
    "ahead": ("What is straight ahead of you?", "Which landmark is in front of you?"),
    "higher": ("Which is higher, {a} or {b}?", "Which one is taller: {a} or {b}?"),
    "colour": ("What colour is the {thing} straight ahead at your altitude?",
               "What colour is the {thing} you would hit flying straight ahead?"),
    "distance": ("Roughly how far away is {a}?", "About how many metres is it to {a}?"),
    "where": ("Where is {a}?", "In which direction is {a}?",
              "Is {a} to your left, to your right or straight ahead?"),
}


class TemplateError(KeyError):
    """A clause kind or slot that the templates do not define."""


def pick(rng: np.random.Generator, options: tuple[str, ...]) -> str:
    return options[int(rng.integers(len(options)))]


def template_count() -> int:
    """Number of instruction phrasings (not counting QA)."""
    return sum(len(v) for v in TEMPLATES.values())


def clause(rng: np.random.Generator, kind: str, **slots: object) -> str:
    """One clause of kind `kind`, phrased by a template whose slots are all in `slots`."""
    return stated_clause(rng, kind, **slots)[0]


def stated_clause(rng: np.random.Generator, kind: str, **slots: object) -> tuple[str, dict[str, object]]:
    """`clause`, plus the slots its phrasing states (what a reader of the text can know)."""
    if kind not in TEMPLATES:
        raise TemplateError(f"no templates for clause kind {kind!r}")
    options = tuple(t for t in TEMPLATES[kind] if set(re.findall(r"{(\w+)}", t)) <= set(slots))
    if not options:
        raise TemplateError(f"no {kind!r} template can be filled from slots {sorted(slots)}")
    template = pick(rng, options)
    return template.format(**slots), {k: slots[k] for k in re.findall(r"{(\w+)}", template)}


def turn_words(relative_deg: float) -> tuple[str, str]:
    """('slightly left'|'left'|... , 'left'|'right') for a target at `relative_deg` (CCW+)."""
    side = "left" if relative_deg > 0 else "right"
    size = abs(relative_deg)
    if size < 35:
        return f"slightly {side}", side
    if size < 120:
        return side, side
    return f"sharply {side}", side


def sentence(parts: list[str], rng: np.random.Generator) -> str:
    """Join clauses with varied connectors into one capitalised sentence."""
    text = parts[0]
    for p in parts[1:]:
        text += pick(rng, CONNECTORS) + p
    text = ". ".join(s[:1].upper() + s[1:] for s in text.split(". "))
    return text.rstrip(".") + "."


#: The clauses that state a height the drone can compare with the height it has climbed.
_HEIGHT_CLAUSES = {kind: [re.compile(re.escape(t).replace(re.escape("{h}"), r"(\d+)"), re.IGNORECASE) for t in TEMPLATES[kind]]
                   for kind in ("climb_by", "climb_to", "descend")}


def height_clause(text: str) -> tuple[str, int, str] | None:
    """(kind, metres, the clause's words) of the first clause of `text` that states a height ("Go
    up about 10 metres, then" -> ("climb_by", 10, "Go up about 10 metres")); None without one (a
    roof to climb to is seen, not stated)."""
    found = [(m.start(), kind, int(m.group(1)), m.group(0)) for kind, patterns in _HEIGHT_CLAUSES.items()
             for pattern in patterns if (m := pattern.search(text))]
    return min(found)[1:] if found else None


def round_metres(d: float, step: int = 10) -> int:
    """Distances as people say them: to the nearest 10 m (5 m below 20 m), never 0."""
    step = 5 if d < 20 else step
    return max(step, int(round(d / step)) * step)


def qa_question(rng: np.random.Generator, kind: str, **slots: object) -> str:
    if kind not in QA_TEMPLATES:
        raise TemplateError(f"no QA templates for {kind!r}")
    return pick(rng, QA_TEMPLATES[kind]).format(**slots)
