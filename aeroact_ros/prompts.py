"""AeroAct's three task prompts (paper, "Unified Prompting Interface") and instruction cleanup.

Every prompt holds one `IMAGE_TOKEN` per frame, in frame order; the processor replaces each with
that frame's visual tokens. With K frames the navigation and trajectory prompts show K-1 history
frames followed by the current one (AeroAct always samples the first and the current frame).
"""
from __future__ import annotations

import math
import re
from collections.abc import Sequence

from aeroact_ros.actions import ACTION_SPACES, LABEL_PREFIX, parse_action

IMAGE_TOKEN = "<image>"
MAX_INSTRUCTION_CHARS = 2000

_PREAMBLE = "Imagine you are a robot programmed for navigation tasks. You have been given "


class PromptError(ValueError):
    """An instruction, question or frame count that cannot make a prompt (or a prompt whose
    `<image>` count does not match the frames given)."""


def clean_text(text: str, what: str = "instruction", max_chars: int = MAX_INSTRUCTION_CHARS) -> str:
    """Strip, collapse whitespace and reject empty or over-long text (raises `PromptError`).

    Image tokens in user text are removed: they would misalign images and placeholders.
    """
    if not isinstance(text, str):
        raise PromptError(f"{what} must be a string, got {type(text).__name__}")
    cleaned = " ".join(text.replace(IMAGE_TOKEN, " ").split())
    if not cleaned:
        raise PromptError(f"{what} is empty")
    if len(cleaned) > max_chars:
        raise PromptError(f"{what} has {len(cleaned)} characters, more than {max_chars}")
    return cleaned


def _observations(num_frames: int) -> str:
    if isinstance(num_frames, bool) or not isinstance(num_frames, int) or num_frames < 1:
        raise PromptError(f"num_frames must be a positive int, got {num_frames!r}")
    if num_frames == 1:
        return f"a current observation {IMAGE_TOKEN}"
    history = IMAGE_TOKEN * (num_frames - 1)
    return f"a video of historical observations {history} and current observation {IMAGE_TOKEN}"


PROMPT_STYLES = ("paper", "short")

#: What a model trained with parts (`DataConfig.parts`) writes before its action when the part of
#: the instruction it was flying is done; the policy's pointer then moves to the next part.
DONE = "Done."

#: Where a sight sentence (`DataConfig.sight`) places the landmark flown to.
SIGHT_WHERE = ("not in view", "straight ahead", "slightly to your left", "slightly to your right", "to your left",
               "to your right", "below you")
_UNPLACED = ("not in view", "below you")  # sentences without a distance
_SIGHT = re.compile(rf"^(.+?) is ({'|'.join(SIGHT_WHERE)})(?:, about (\d+) metres away)?\.$")


#: The sight words' bands, in degrees from the view's centre: within the first "straight ahead",
#: within the second "slightly to your <side>", beyond it "to your <side>" (to the view's edge).
STRAIGHT_BAND, SLIGHT_BAND = 7.5, 22.5


def where_words(bearing_deg: float | None) -> str:
    """Where a bearing (degrees, left positive; None: not in view) lies in the view, in words."""
    if bearing_deg is None:
        return "not in view"
    if abs(bearing_deg) <= STRAIGHT_BAND:
        return "straight ahead"
    side = "left" if bearing_deg > 0 else "right"
    return f"slightly to your {side}" if abs(bearing_deg) <= SLIGHT_BAND else f"to your {side}"


def sight_sentence(name: str, where: str, metres: int | None = None) -> str:
    """What the frame shows of a landmark, in the words the sight models learn: "The river is
    slightly to your left, about 60 metres away." / "The park is not in view." / "... below you."."""
    if where not in SIGHT_WHERE:
        raise PromptError(f"a sight places a landmark {' / '.join(SIGHT_WHERE)}, not {where!r}")
    name = name[:1].upper() + name[1:]
    return f"{name} is {where}." if where in _UNPLACED else f"{name} is {where}, about {metres} metres away."


def parse_sight(sentence: str) -> tuple[str, str, int | None] | None:
    """(name, where, metres or None) of a sentence `sight_sentence` writes; None for any other text."""
    m = _SIGHT.match(sentence.strip())
    if m is None or (m.group(3) is None) != (m.group(2) in _UNPLACED):
        return None
    return m.group(1), m.group(2), None if m.group(3) is None else int(m.group(3))


# A sentence that opens with one of these words goes on with the sentence before it ("Then turn
# left ..."), so it belongs to the same part of the route.
_CONTINUES = re.compile(r"^(?:then|next|after that|and|afterwards)\b", re.IGNORECASE)
_SENTENCE_END = re.compile(r"(?<=[.!?])\s+")


def instruction_parts(instruction: str) -> list[str]:
    """The parts of an instruction, in order: its sentences, each joined by the ones after it that
    go on with it ("Take off and climb about 10 metres. Then turn left towards the red tower.
    Stop above the bridge." -> two parts). Our simulator's instructions give one part per segment
    of the route (tests/test_prompts.py); any text gives at least one part."""
    parts: list[str] = []
    for sentence in _SENTENCE_END.split(clean_text(instruction)):
        if parts and _CONTINUES.match(sentence):
            parts[-1] += " " + sentence
        else:
            parts.append(sentence)
    return parts


def part_index(parts: Sequence[str], part: int) -> int:
    """The index into `parts` of the pointer `part`: a pointer past the end stays at the last part."""
    if isinstance(part, bool) or not isinstance(part, int) or part < 0:
        raise PromptError(f"part must be a non-negative int, got {part!r}")
    return min(part, len(parts) - 1)


def task_text(instruction: str, part: int | None) -> str:
    """The task as the navigation prompt quotes it: the whole instruction, or (`part`: the pointer
    of a model trained with parts) the part being flown and the one after it."""
    if part is None:
        return f'"{clean_text(instruction)}"'
    parts = instruction_parts(instruction)
    now = part_index(parts, part)
    after = f'Then: "{parts[now + 1]}"' if now + 1 < len(parts) else "Then: nothing more"
    return f'"{parts[now]}". {after}'


def navigation_prompt(instruction: str, num_frames: int, previous: Sequence[str] | None = None,
                      style: str = "paper", history: int = 6, part: int | None = None,
                      part_odometry: bool = False, takeoff_height: float | None = None) -> str:
    """Embodied-navigation prompt: the model answers "The next action is ...".

    style "paper" is AeroAct's prompt; "short" drops its constant boilerplate (76 of ~216 tokens).
    `previous` (None: the paper's prompt, which never says what the drone has done) is the
    merged actions executed so far this episode, oldest first; the prompt then states the last
    `history` of them and the odometry they add up to (`progress_text`), which a drone knows
    without any extra sensor. `part` (None: the whole instruction, as the paper) quotes only the
    part being flown and the next one (`task_text`); `part_odometry`, the height gained in that
    part too, and (`takeoff_height` not None) how far that is from the height the part states
    (`height_gap`).
    """
    if style not in PROMPT_STYLES:
        raise PromptError(f"prompt style must be one of {PROMPT_STYLES}, got {style!r}")
    stated = None
    if part is not None and takeoff_height is not None:
        parts = instruction_parts(instruction)
        stated = (parts[part_index(parts, part)], takeoff_height)
    progress = "" if previous is None else progress_text(previous, history, part_odometry, stated) + " "
    task = task_text(instruction, part)
    if style == "short":
        return f"Frames {_observations(num_frames)}. Task: {task}. {progress}Next action?"
    return (
        f"{_PREAMBLE}{_observations(num_frames)}. "
        f'Your assigned task is: {task}. {progress}'
        "Analyze this series of images to decide your next action, which could be turning left or "
        "right by a specific degree, moving forward a certain distance, ascend or descend a certain "
        "distance, or stop if the task is completed."
    )


def says_done(answer: str) -> bool:
    """Whether a parts model's answer says its part is done (it opens with `DONE`)."""
    return answer.lstrip().startswith(DONE)


def answer_sight(answer: str) -> tuple[str, str, int | None] | None:
    """`parse_sight` of the sight sentence a sight model's answer opens with, after its "Done." and
    before its action: "Done. The river is below you. The next action is stop." -> ("The river",
    "below you", None); None when it opens with none."""
    return parse_sight(answer.strip().removeprefix(DONE).strip().rpartition(LABEL_PREFIX)[0].strip())


def mark_part_starts(previous: Sequence[str], starts: Sequence[bool]) -> list[str]:
    """`previous` with each action that began a part of the instruction (the answer said "Done.",
    `starts[i]`) written "Done. <action>", as `progress_text(part_odometry=True)` reads them."""
    return [f"{DONE} {text}" if start else text for text, start in zip(previous, starts)]


def odometry(previous: Sequence[str]) -> tuple[float, float]:
    """(height gained since take-off, metres forward since the last turn or climb) of the merged
    actions `previous`, oldest first."""
    climbed = straight = 0.0
    for text in previous:
        for p in parse_action(text.removeprefix(DONE).strip()):
            climbed += p.amount if p.name == "ascend" else -p.amount if p.name == "descend" else 0.0
            straight = straight + p.amount if p.name == "forward" else 0.0
    return climbed, straight


def part_start(previous: Sequence[str]) -> int:
    """Index of the first action of the part being flown (`mark_part_starts`; none marked: 0)."""
    return max([i for i, t in enumerate(previous) if t.startswith(DONE)], default=0)


#: A clause that states a height: a vertical verb, a few words without a number or a clause break,
#: then metres ("go up about 10 metres", "come down until you are about 20 metres high").
_HEIGHT = re.compile(r"\b(?P<verb>climb|ascend|rise|go up|gain|fly up|descend|drop|lower|come down)\b"
                     r"(?P<between>(?:(?!\b(?:and|then)\b)[^.,;:\d]){0,40}?)"
                     r"\b(?P<metres>\d+(?:\.\d+)?) ?(?:m|metres|meters)\b", re.IGNORECASE)
_ABSOLUTE = re.compile(r"\b(?:to|until|altitude)\b", re.IGNORECASE)
_DOWN = ("descend", "drop", "lower", "come down")


def stated_height(text: str) -> tuple[bool, float] | None:
    """(whether the height is above the ground, metres) of the first clause of `text` that states
    one: "climb about 10 metres" -> (False, 10.0), a change; "ascend to roughly 20 metres" -> (True,
    20.0); "descend 10 metres" -> (False, -10.0). None without one ("climb to the roof of the red
    tower" is seen, not stated)."""
    found = _HEIGHT.search(text)
    if found is None:
        return None
    metres = float(found.group("metres"))
    if _ABSOLUTE.search(found.group("between")):
        return True, metres
    return False, -metres if found.group("verb").lower() in _DOWN else metres


def height_to_go(previous: Sequence[str], part_text: str, takeoff_height: float,
                 starting: bool = False) -> float | None:
    """How far the drone is from the height its part states, in metres of the whole vertical steps
    that close it (positive: below it; 0 within half a step, where the simulator's teacher and
    expert level off; None when the part states none). A change counts from the part's first
    action (marked as `progress_text` reads them; `starting`: the next action is that first one),
    a height above the ground from `takeoff_height`, the drone's height above the ground at take-off."""
    stated = stated_height(part_text)
    if stated is None:
        return None
    absolute, metres = stated
    if absolute:
        climbed = odometry(previous)[0]
    else:
        climbed = 0.0 if starting else odometry(previous[part_start(previous):])[0]
    gap = metres - (takeoff_height if absolute else 0.0) - climbed
    step = ACTION_SPACES["aerialvln"].steps["ascend"]  # the space `odometry` parses in
    steps = max(0, math.ceil((abs(gap) - step / 2) / step))
    return math.copysign(step * steps, gap) if steps else 0.0


def height_gap(previous: Sequence[str], part_text: str, takeoff_height: float) -> str:
    """`height_to_go` as the prompt says it: "4 m to climb", "2 m to descend", "at its height"; ""
    when the part states no height. A camera cannot tell the drone's height; its own actions can."""
    to_go = height_to_go(previous, part_text, takeoff_height)
    if to_go is None:
        return ""
    if not to_go:
        return "at its height"
    return f"{abs(to_go):g} m to {'climb' if to_go > 0 else 'descend'}"


def progress_text(previous: Sequence[str], history: int, part_odometry: bool = False,
                  stated: tuple[str, float] | None = None) -> str:
    """What the drone has done: its last `history` merged actions (newest last), the height it has
    gained since take-off and the distance flown since its last turn or climb. `part_odometry`:
    also the height gained since the part being flown began (its first action is marked by
    `mark_part_starts`; none marked: the first part), which "climb about 10 metres" is counted from,
    and (`stated`: the part's text and the take-off height) how far from the height it states."""
    gap = height_gap(previous, *stated) if part_odometry and stated is not None else ""
    if not previous:
        return f"You have not moved yet, {gap}." if gap else "You have not moved yet."
    climbed, straight = odometry(previous)
    plain = [t.removeprefix(DONE).strip() for t in previous]
    last = "; ".join(t.removeprefix(LABEL_PREFIX).rstrip(".") for t in plain[-history:]) if history > 0 else ""
    done = f"Last actions: {last}. " if last else ""
    if part_odometry:
        climbed_text = f"Climbed {climbed:g} m, {odometry(previous[part_start(previous):])[0]:g} m of it in this part"
        climbed_text += f", {gap}" if gap else ""
    else:
        climbed_text = f"Climbed {climbed:g} m"
    return f"{done}{climbed_text}; {straight:g} m forward since the last turn or climb."


def spatial_prompt(question: str) -> str:
    """Spatial-perception prompt: an egocentric question about the current view (one image)."""
    return f"{_PREAMBLE}{_observations(1)}. {clean_text(question, 'question')}"


def trajectory_prompt(num_frames: int, instruction: str | None = None) -> str:
    """Trajectory-reasoning prompt: name the part of the route these frames have completed.

    AeroAct's answers are sub-instructions cut verbatim from the instruction, so when the
    instruction is given the prompt quotes it and the task becomes picking the completed span.
    """
    task = "" if instruction is None else f'Your assigned task is: "{clean_text(instruction)}". '
    return (
        f"{_PREAMBLE}{_observations(num_frames)}. {task}"
        "Summarize the trajectory shown by this series of images: which sub-instruction has been "
        "completed so far?"
    )


def turns_prompt(instruction: str, done: int | None = None) -> str:
    """Turn-word prompt (text only): the instruction's turns in order, or the one after `done` turns."""
    ask = "Turns in order?" if done is None else f"Turns done: {done}. Next turn?"
    return f'Task: "{clean_text(instruction)}". {ask}'


def landmark_prompt(instruction: str, previous: Sequence[str], history: int = 6) -> str:
    """Landmark-word prompt (text only): which landmark the drone flies to now, after the merged
    actions `previous` (stated as the navigation prompt states them)."""
    return f'Task: "{clean_text(instruction)}". {progress_text(previous, history)} Landmark now?'


def climb_prompt(instruction: str, previous: Sequence[str], history: int = 6) -> str:
    """Climb-word prompt (text only): after the merged actions `previous` (stated as the navigation
    prompt states them), does the drone climb on, and how far, or level off?"""
    return f'Task: "{clean_text(instruction)}". {progress_text(previous, history)} Climb on?'


def count_image_tokens(prompt: str) -> int:
    """How many frames a prompt expects."""
    return prompt.count(IMAGE_TOKEN)
