"""Multi-task training samples from episodes in the AerialVLN layout (paper, Data Preprocessing).

The sample kinds share one next-token format:

- navigation ``(tau_t, I, a_t)``: reference actions merged (max 3), keyframes at merged
  boundaries, K=8 uniformly sampled history frames, answer = merged action text, weight
  ``w(a_t)`` (label reweighting Eq.); with ``transition_weight`` the decisions that change the
  action just flown weigh more, and with ``sight`` the answer starts with what the frame shows of
  the landmark being flown to (ours, both off by default);
- spatial perception: one frame + a question from ``spatial_qa.json``, weight ``lambda_sp``;
- trajectory reasoning: a sub-trajectory's keyframes from ``labeled_segments.json`` -> its
  sub-instruction, plus compositions of 2-3 consecutive segments (paper appendix), weight
  ``lambda_tr``;
- turn words (ours, off by default; text only): the instruction -> its turn directions in order,
  and the next one after N turns, weight ``lambda_turns``: a dense signal for reading "left" and
  "right" out of the instruction, which the navigation loss alone did not teach (README, "Learner");
- landmark words (ours, off by default; text only): the instruction and the actions flown so far
  -> the landmark flown to now, weight ``lambda_landmarks``: the first words of a sight;
- climb words (ours, off by default; text only): the instruction and the actions flown so far
  -> climb on by how much, or level off, at every step of a climb and the step after it, also
  past the height the expert levelled at; weight ``lambda_climbs``.

Samples hold frame *indices*; pixels are decoded lazily by `FrameStore` so a large export
never has to fit in memory before training starts.
"""
from __future__ import annotations

import re
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from PIL import Image

from aeroact_ros.actions import LABEL_PREFIX, MergedAction, action_weights, changes_action, merge_actions
from aeroact_ros.keyframes import HISTORY_STRATEGIES, sample_keyframe_indices, select_history
from aeroact_ros.prompts import (DONE, PROMPT_STYLES, climb_prompt, instruction_parts, landmark_prompt,
                                 mark_part_starts, navigation_prompt, spatial_prompt, trajectory_prompt, turns_prompt)

TASKS = ("nav", "sp", "tr", "turns", "landmarks", "climbs")
CLIMB_NOTES = ("", "height", "clause")
#: Instruction the "deaf" control sees instead of the real one.
DEAF_INSTRUCTION = "Follow the route."


class DatasetError(ValueError):
    """The export is missing a file, or a sample refers to data that is not there."""


def config_from_dict(cls: type, d: dict[str, Any] | None, where: str, error: type[Exception]) -> Any:
    """Build the config dataclass `cls` from a YAML mapping, naming unknown keys (typos) in `error`."""
    d = d or {}
    known = {f.name for f in fields(cls)}
    unknown = set(d) - known
    if unknown:
        raise error(f"unknown keys {sorted(unknown)} in {where}; known: {sorted(known)}")
    return cls(**d)


class EpisodeRecord(Protocol):
    """What the builder reads from `sim_bridge.export.load_dataset` records."""

    episode_id: str
    instruction: str
    actions: Sequence[str]  # reference primitive names (empty for annotation-only episodes)
    frames: Sequence[Path]  # frame i = the observation before primitive i
    keyframes: Sequence[Sequence[int]]  # keyimstep of each labeled segment, in segment order
    sub_instructions: Sequence[Any]  # objects with .text, one per labeled segment
    qa: Sequence[dict[str, Any]]  # spatial QA: frame, question, answer


@dataclass(frozen=True)
class DataConfig:
    """Dataset switches; each ablation of the paper is one field."""

    max_merge: int = 3  # AM: 1 = no action merging
    # False: every turn primitive is its own step. A sight says on which side the landmark is, not
    # how far ("to your left" is anything past 22.5 degrees), so a merged "turn left 45 degrees"
    # is a guess the sight teacher never makes: it turns 15 degrees and looks again.
    merge_turns: bool = True
    # With parts: the prompt's odometry also says how much the drone has climbed since the part it
    # flies began ("climb about 10 metres" in a later part counts from there), the part's first
    # action marked in the history as the policy's "Done." marks it (`prompts.mark_part_starts`).
    part_odometry: bool = False
    # With part_odometry: the prompt also says how far the drone is from the height its part
    # states ("4 m to climb", `prompts.height_gap`); heights above the ground count from this
    # take-off height (our simulator's START_Z, 1.5 m). None: not said. The learners climbed and
    # descended in turn around "about 10 metres": comparing two numbers in the prompt was the one
    # thing they did not learn (docs/learner.md).
    takeoff_height: float | None = None
    keyframe_selection: bool = True  # KS: history from merged boundaries, else every frame
    reweight: bool = True  # LR: w(a_t) from label frequencies, else 1
    history: str = "uniform"  # uniform (K sampled) | fifo (last K) | current (only x_t)
    num_frames: int = 8  # K
    spatial: bool = True  # SP task
    trajectory: bool = True  # TR task
    lambda_sp: float = 1.0
    lambda_tr: float = 0.5
    max_compose: int = 3  # TR compositions of up to this many consecutive segments
    tr_instruction: bool = False  # TR prompts quote the instruction: the answer is a span of it
    blind: bool = False  # control: frames blacked out
    deaf: bool = False  # control: instruction replaced by DEAF_INSTRUCTION
    prompt_style: str = "paper"  # navigation prompt: "paper" (AeroAct's) | "short" (no boilerplate)
    action_history: int | None = None  # None: the paper's prompt; N: it states the last N actions flown
    normalize_weights: bool = False  # scale w(a_t) so navigation samples average weight 1
    sp_fraction: float = 1.0  # keep this share of the spatial-perception samples
    tr_fraction: float = 1.0  # keep this share of the trajectory-reasoning samples
    mirror: bool = False  # add every navigation sample mirrored: frames flipped, "left" <-> "right"
    turns: bool = False  # turn-word task (text only), mirrored too when `mirror`
    lambda_turns: float = 1.0
    # Navigation samples whose label changes the action just flown (`changes_action`: ending a
    # climb, a turn or a leg, the stop) weigh this many times the rest; navigation's total weight
    # stays the same. 1: the paper's weighting.
    transition_weight: float = 1.0
    # Navigation answers first say what the frame shows of the landmark being flown to
    # (`sim_bridge.sights.sight_text`, the export's sights.json): "The red tower is slightly to
    # your right, about 40 metres away. The next action is turn right 15 degrees." Every decision
    # then supervises the perception it needs, and the action follows the model's own words.
    sight: bool = False
    # Landmark-word task (text only, from sights.json): at every navigation step, the instruction
    # and the actions flown so far -> which landmark the drone flies to now ("The purple stadium."),
    # the first words of its sight. Copying the right name is a text skill, taught like the turns.
    landmarks: bool = False
    lambda_landmarks: float = 1.0
    # Climb-word task (text only): at each step of a climb or descent and at the step after it,
    # the instruction and the actions flown so far -> "Ascend 6 units." / "Level off.", and
    # `overshoot` more states per levelling step, 1..N primitives past the expert's height ->
    # back by as much. Closed loop, sight models climbed on past the named height until the
    # 42-climb guard stopped them: comparing "Climbed 24 m" with "about 20 metres" is a text skill.
    climbs: bool = False
    lambda_climbs: float = 1.0
    overshoot: int = 3
    # Answers of the steps of a climb or descent and of the step after it (navigation and climb
    # words) first copy the height its clause states (`CLIMB_NOTES`): "height" as "Up 10 m."
    # ("climb about 10 metres") / "To 20 m." ("rise to an altitude of around 20 metres"),
    # "clause" as the clause's own words, "Height: climb about 10 metres.". Taught from text
    # alone the climb words stayed at chance; with the right height next to its answer the model
    # ends the climb there (docs/learner.md). "": no note.
    climb_note: str = ""
    # The navigation prompt quotes only the part of the instruction being flown and the next one
    # (`prompts.instruction_parts`, one per segment of our episodes), and the first answer after a
    # part ends starts with "Done." (`prompts.DONE`), which moves the policy's pointer on.
    # The learners wrote the commonest height whatever the instruction said: finding the current
    # clause among all of them is a copy the small LM did not learn; a pointer makes it a lookup.
    parts: bool = False
    # With parts, the answers that say "Done." weigh this many times the rest (on top of
    # `transition_weight`; navigation's total weight stays the same). They are 4 % of the samples,
    # and at weight 1 a model never said it (docs/learner.md, "A pointer into the instruction").
    done_weight: float = 1.0

    def __post_init__(self) -> None:
        if self.max_merge < 1:
            raise DatasetError(f"max_merge must be >= 1, got {self.max_merge}")
        if self.num_frames < 1:
            raise DatasetError(f"num_frames must be >= 1, got {self.num_frames}")
        if self.history not in HISTORY_STRATEGIES:
            raise DatasetError(f"history must be one of {HISTORY_STRATEGIES}, got {self.history!r}")
        if self.max_compose < 1:
            raise DatasetError(f"max_compose must be >= 1, got {self.max_compose}")
        if self.prompt_style not in PROMPT_STYLES:
            raise DatasetError(f"prompt_style must be one of {PROMPT_STYLES}, got {self.prompt_style!r}")
        if self.action_history is not None and self.action_history < 0:
            raise DatasetError(f"action_history must be None or >= 0, got {self.action_history}")
        if not (0.0 <= self.sp_fraction <= 1.0 and 0.0 <= self.tr_fraction <= 1.0):
            raise DatasetError("sp_fraction and tr_fraction must be within [0, 1]")
        if self.climb_note not in CLIMB_NOTES:
            raise DatasetError(f"climb_note must be one of {CLIMB_NOTES}, got {self.climb_note!r}")
        if self.overshoot < 0:
            raise DatasetError(f"overshoot must be >= 0, got {self.overshoot}")
        for name in ("transition_weight", "done_weight"):
            if not 0.0 < getattr(self, name) < float("inf"):
                raise DatasetError(f"{name} must be a positive number, got {getattr(self, name)}")
        if self.parts and (self.deaf or self.action_history is None):
            raise DatasetError("data.parts needs the instruction (not deaf) and action_history (the prompt the "
                               "pointer is built with)")


@dataclass(frozen=True)
class Sample:
    """One supervised example: the frames (indices into an episode's rgb/) plus prompt and answer."""

    task: str
    episode_id: str
    frames: tuple[int, ...]
    prompt: str
    answer: str
    weight: float = 1.0
    mirrored: bool = False  # frames flipped left-right (the text is already mirrored)
    transition: bool = False  # navigation: the label changes the action just flown (`changes_action`)
    sight: str = ""  # navigation with `DataConfig.sight`: said before the answer, and supervised too
    note: str = ""  # navigation with `DataConfig.climb_note`: the climb's stated height, after the sight
    done: bool = False  # navigation with `DataConfig.parts`: the part in the prompt is done

    @property
    def target(self) -> str:
        """The text the model learns to write: "Done.", the sight and the climb note, if any, then the answer."""
        return " ".join(t for t in (DONE if self.done else "", self.sight, self.note, self.answer) if t)


def instruction_for(record: EpisodeRecord, cfg: DataConfig) -> str:
    return DEAF_INSTRUCTION if cfg.deaf else record.instruction


def nav_prompt(instruction: str, num_frames: int, previous: Sequence[str], cfg: DataConfig,
               part: int | None = None) -> str:
    """The navigation prompt in `cfg`'s format (`AeroActProcessor.navigation_prompt` at run time)."""
    if cfg.action_history is None:
        return navigation_prompt(instruction, num_frames, style=cfg.prompt_style)
    return navigation_prompt(instruction, num_frames, list(previous), cfg.prompt_style, cfg.action_history, part,
                             cfg.part_odometry, cfg.takeoff_height)


def part_pointers(record: EpisodeRecord, merged: Sequence[MergedAction]) -> list[tuple[int, bool]]:
    """(the part the prompt quotes, whether the answer says "Done.") at each merged step, as the
    policy's pointer moves (`DataConfig.parts`, `AeroActPolicy.pointer`): a step whose first primitive lies in a later
    segment than the pointer's answers "Done." and moves the pointer one part on."""
    from sim_bridge.episodes import segment_at

    parts = instruction_parts(record.instruction)
    texts = [s.text for s in record.sub_instructions]
    if parts != texts:
        raise DatasetError(f"data.parts: {record.episode_id}'s instruction splits into {len(parts)} parts, not its "
                           f"{len(texts)} segments {texts!r}")
    pointer, out = 0, []
    for step in merged:
        done = record.sub_instructions.index(segment_at(record, step.start)) > pointer
        out.append((pointer, done))
        pointer += done
    return out


_SIDES = re.compile(r"\b(left|right)\b", re.IGNORECASE)


def mirror_text(text: str) -> str:
    """`text` as it reads in the left-right mirrored world: each word "left" becomes "right" and
    the reverse (capitals kept). Headings, distances and heights do not change in a mirror."""
    def swap(m: re.Match[str]) -> str:
        word = "right" if m.group(0).lower() == "left" else "left"
        return word.capitalize() if m.group(0)[0].isupper() else word
    return _SIDES.sub(swap, text)


def sides(cfg: DataConfig) -> list[tuple[bool, Callable[[str], str]]]:
    """(mirrored, how text reads there) for the world as flown and, with `cfg.mirror`, its mirror image."""
    return [(False, str), (True, mirror_text)] if cfg.mirror else [(False, str)]


def flown_merge(record: EpisodeRecord, cfg: DataConfig) -> list[MergedAction]:
    """The record's primitives merged (AM), a merged step never spanning the start or end of a
    recovery flight's injected run (`sim_bridge.recovery`), nor (`cfg.merge_turns` False) a turn."""
    noise = list(getattr(record, "noise", ()))
    breaks = {i for i in range(1, len(noise)) if noise[i] != noise[i - 1]}
    if not cfg.merge_turns:
        breaks |= {i for i, name in enumerate(record.actions) if name in ("turn_left", "turn_right")}
    return merge_actions(list(record.actions), max_merge=cfg.max_merge, breaks=breaks)


def injected(record: EpisodeRecord, step: MergedAction) -> bool:
    """Whether `step` is a recovery flight's injected mistake: flown, in later steps' history, never a label."""
    noise = getattr(record, "noise", ())
    return bool(noise) and noise[step.start]


def _flown_steps(record: EpisodeRecord, cfg: DataConfig) -> Iterator[tuple[bool, Callable[[str], str], list[int],
                                                                         list[str], MergedAction]]:
    """(mirrored, how text reads there, keyframes, merged actions flown before, merged step) of
    each navigation step, as flown and, with `cfg.mirror`, in the mirror-image city."""
    merged = flown_merge(record, cfg)
    boundaries = [m.start for m in merged]
    for mirrored, text in sides(cfg):
        for t, step in enumerate(merged):
            pool = boundaries[: t + 1] if cfg.keyframe_selection else list(range(step.start + 1))
            yield mirrored, text, select_history(pool, cfg.history, cfg.num_frames), [text(m.text) for m in merged[:t]], step


def _need_sights(record: EpisodeRecord, what: str) -> None:
    if len(getattr(record, "sights", ())) < len(record.actions):
        raise DatasetError(f"{what} needs the export's sights.json, which has no sights for {record.episode_id}: "
                           "run aeroact-sim-export --sights-only with the export's --split/--episodes/--seed/--out")


def navigation_samples(record: EpisodeRecord, cfg: DataConfig) -> list[Sample]:
    """Step-wise tuples (tau_t, I, a_t) of one episode; weights are set later by `reweight`.

    With `cfg.mirror` each one also comes mirrored: the same flight in the mirror-image city.
    Left and right are then equally likely in every context, so a turn's direction can only be
    learnt from the words and the frames, not from a prior (the model otherwise turned right
    whatever the instruction said: README, "Learner").
    """
    instruction = instruction_for(record, cfg)
    if cfg.sight:
        _need_sights(record, "data.sight")
    notes = climb_notes(record, cfg) if cfg.climb_note else {}
    merged = flown_merge(record, cfg)
    pointers = part_pointers(record, merged) if cfg.parts else [(None, False)] * len(merged)
    starts = [done for _, done in pointers] if cfg.part_odometry else [False] * len(merged)
    return [Sample("nav", record.episode_id, tuple(frames),
                   nav_prompt(text(instruction), len(frames), mark_part_starts(previous, starts), cfg,
                              pointers[len(previous)][0]),
                   text(step.text), mirrored=mirrored, transition=changes_action(previous, step.text),
                   sight=text(record.sights[step.start]) if cfg.sight else "", note=notes.get(len(previous), ""),
                   done=pointers[len(previous)][1])
            for mirrored, text, frames, previous, step in _flown_steps(record, cfg) if not injected(record, step)]


def sight_parts(sight: str) -> tuple[str, str] | None:
    """(the landmark, where it is) of a sight sentence: "The river is slightly to your left, about 60
    metres away." -> ("The river", "slightly to your left"); None when it is not one."""
    name, found, rest = sight.partition(" is ")
    return (name, re.split(r"[,.]", rest, maxsplit=1)[0].strip()) if found else None


def landmark_name(sight: str) -> str:
    """The landmark a sight is about, as the landmark-word answer ("The river is below you." -> "The river.")."""
    parts = sight_parts(sight)
    if parts is None:
        raise DatasetError(f"not a sight sentence (\"<landmark> is <where> ...\"): {sight!r}")
    return parts[0] + "."


def landmark_samples(record: EpisodeRecord, cfg: DataConfig) -> list[Sample]:
    """Text-only landmark-word samples of one episode: one per navigation step (`DataConfig.landmarks`)."""
    _need_sights(record, "data.landmarks")
    instruction = instruction_for(record, cfg)
    return [Sample("landmarks", record.episode_id, (), landmark_prompt(text(instruction), previous, cfg.action_history or 0),
                   landmark_name(record.sights[step.start]), cfg.lambda_landmarks, mirrored=mirrored)
            for mirrored, text, _, previous, step in _flown_steps(record, cfg)]


VERTICAL = {"ascend": "descend", "descend": "ascend"}  # each vertical primitive and the one that undoes it
LEVEL_OFF = "Level off."


def _answer(text: str) -> str:
    """A label as a short answer: "The next action is ascend 6 units." -> "Ascend 6 units."."""
    from sim_bridge.episodes import capitalised

    return capitalised(text.removeprefix(LABEL_PREFIX))


def _run_before(merged: Sequence[MergedAction], t: int) -> Sequence[MergedAction]:
    """The steps of `merged[t - 1]`'s primitive that end just before step t (the run a climb's
    levelling step ends, or a climb step continues), oldest first; empty at t = 0."""
    first = t
    while first > 0 and merged[first - 1].name == merged[t - 1].name:
        first -= 1
    return merged[first:t]


#: A climb note (either style) at the end of the text said before the action.
NOTE = re.compile(r"\s*\b(?:(?:Up|To) \d+ m|Height: [^.]*)\.\s*$")


def climb_note(segment_text: str, style: str) -> str:
    """The note of a segment's climb in `style` ("height": "Up 10 m." / "To 20 m."; "clause":
    "Height: go up about 10 metres."); "" when its text states no height."""
    from sim_bridge.instructions import height_clause

    stated = height_clause(segment_text)
    if stated is None:
        return ""
    kind, metres, words = stated
    return f"Height: {words}." if style == "clause" else f"{'Up' if kind == 'climb_by' else 'To'} {metres} m."


def climb_notes(record: EpisodeRecord, cfg: DataConfig) -> dict[int, str]:
    """{merged step index: climb note} for each step of a climb or descent and the step after it,
    from the sub-instruction the climb starts in (`DataConfig.climb_note`)."""
    from sim_bridge.episodes import segment_at

    merged = flown_merge(record, cfg)
    notes: dict[int, str] = {}
    for t, step in enumerate(merged):
        run = _run_before(merged, t)
        climbing = step.name in VERTICAL
        if not (climbing or (run and run[0].name in VERTICAL)) or not record.sub_instructions:
            continue  # neither climbing nor just levelled, or no segments to read a height from
        first = merged[t - len(run)] if run and (not climbing or run[0].name == step.name) else step
        note = climb_note(segment_at(record, first.start).text, cfg.climb_note)
        if note:
            notes[t] = note
    return notes


def climb_samples(record: EpisodeRecord, cfg: DataConfig) -> list[Sample]:
    """Text-only climb-word samples of one episode (`DataConfig.climbs`): each vertical step and
    the step after a vertical run, plus that step's states `cfg.overshoot` primitives past it."""
    merged = flown_merge(record, cfg)
    instruction = instruction_for(record, cfg)
    notes = climb_notes(record, cfg) if cfg.climb_note else {}
    out = []

    def add(t: int, text: Callable[[str], str], previous: list[str], answer: str, mirrored: bool) -> None:
        note = notes.get(t, "")  # the note of step t, also at the states past its height
        out.append(Sample("climbs", record.episode_id, (), climb_prompt(text(instruction), previous, cfg.action_history or 0),
                          f"{note} {answer}" if note else answer, cfg.lambda_climbs, mirrored=mirrored))

    for mirrored, text, _, previous, step in _flown_steps(record, cfg):
        t = len(previous)
        if step.name in VERTICAL:
            add(t, text, previous, _answer(step.text), mirrored)
            continue
        run = _run_before(merged, t)
        if not run or run[0].name not in VERTICAL:
            continue
        add(t, text, previous, LEVEL_OFF, mirrored)
        name, flown = run[0].name, sum(m.count for m in run)
        for extra in range(1, cfg.overshoot + 1):
            past = [text(m.text) for m in merge_actions([name] * (flown + extra), max_merge=cfg.max_merge)]
            back = merge_actions([VERTICAL[name]] * extra, max_merge=cfg.max_merge)[0].text
            add(t, text, previous[:t - len(run)] + past, _answer(back), mirrored)
    return out


#: A turn: a side word after a turning verb ("turn right", "rotate slowly left", "swing to the right").
_TURN = re.compile(r"\b(?:turn|rotate|yaw|swing|veer|bank|pivot|spin)\w*\b(?:\W+\w+){0,3}?\W+(left|right)\b", re.IGNORECASE)


def turn_words(instruction: str) -> list[str]:
    """The instruction's turn directions in order ("right in front of you" is not a turn)."""
    return [m.group(1).lower() for m in _TURN.finditer(instruction)]


def turn_answers(instruction: str) -> tuple[str, list[str]]:
    """The turn-word task's answers for `instruction`: all its turns in order, and each k-th turn."""
    turns = turn_words(instruction)
    listed = ", then ".join(f"turn {w}" for w in turns) + "." if turns else "no turns."
    return listed, [f"turn {w}." for w in turns]


def turn_samples(record: EpisodeRecord, cfg: DataConfig) -> list[Sample]:
    """Text-only turn-word samples of one episode (and its mirror image with `cfg.mirror`)."""
    out = []
    for _, text in sides(cfg):
        instruction = text(record.instruction)
        listed, each = turn_answers(instruction)
        out.append(Sample("turns", record.episode_id, (), turns_prompt(instruction), listed, cfg.lambda_turns))
        for done, one in enumerate(each):
            out.append(Sample("turns", record.episode_id, (), turns_prompt(instruction, done), one, cfg.lambda_turns))
    return out


def label_counts(samples: Iterable[Sample]) -> dict[str, int]:
    """Training label distribution: how often each merged action text is the answer."""
    return dict(Counter(s.answer for s in samples if s.task == "nav"))


def reweight(samples: Sequence[Sample], weights: dict[str, float], transition_weight: float = 1.0,
             done_weight: float = 1.0) -> list[Sample]:
    """Navigation samples get w(a_t) (labels unseen in `weights`: 1), transitions `transition_weight`
    times that and answers that say "Done." `done_weight` times, rescaled so that navigation's total
    weight is still the sum of w(a_t)."""
    paper = [weights.get(s.answer, 1.0) if s.task == "nav" else s.weight for s in samples]
    emphasis = [(transition_weight if s.transition else 1.0) * (done_weight if s.done else 1.0) for s in samples]
    nav = [s.task == "nav" for s in samples]
    scale = (sum(w for w, n in zip(paper, nav) if n)
             / (sum(w * e for w, e, n in zip(paper, emphasis, nav) if n) or 1.0))
    return [replace(s, weight=w * e * scale) if n else s for s, w, e, n in zip(samples, paper, emphasis, nav)]


def spatial_samples(record: EpisodeRecord, lam: float) -> list[Sample]:
    """Spatial-perception QA on single frames of one episode."""
    out = []
    for item in record.qa:
        try:
            frame, question, answer = int(item["frame"]), str(item["question"]), str(item["answer"])
        except (KeyError, TypeError, ValueError) as exc:
            raise DatasetError(f"malformed spatial QA entry of {record.episode_id}: {item!r}") from exc
        out.append(Sample("sp", record.episode_id, (frame,), spatial_prompt(question), answer, lam))
    return out


def trajectory_samples(record: EpisodeRecord, cfg: DataConfig) -> list[Sample]:
    """Sub-trajectory keyframes -> sub-instruction, and 2..max_compose consecutive segments composed."""
    steps = [[int(i) for i in keys] for keys in record.keyframes]
    texts = [str(sub.text).strip() for sub in record.sub_instructions]
    if len(steps) != len(texts):
        raise DatasetError(f"{record.episode_id}: {len(steps)} keyframe lists for {len(texts)} sub-instructions")
    quoted = instruction_for(record, cfg) if cfg.tr_instruction else None
    out = []
    for span in range(1, cfg.max_compose + 1):
        for first in range(len(steps) - span + 1):
            # Consecutive segments share their boundary keyframe; keep it once.
            keyframes = sorted({i for keys in steps[first:first + span] for i in keys})
            if not keyframes:
                continue
            chosen = tuple(keyframes[i] for i in sample_keyframe_indices(len(keyframes), cfg.num_frames))
            out.append(Sample("tr", record.episode_id, chosen, trajectory_prompt(len(chosen), quoted),
                              " ".join(texts[first:first + span]), cfg.lambda_tr))
    return out


@dataclass
class BuiltDataset:
    """The training mixture plus the label statistics evaluation baselines need."""

    samples: list[Sample]
    label_counts: dict[str, int]
    label_weights: dict[str, float]
    task_counts: dict[str, int] = field(default_factory=dict)

    def weight_shares(self) -> dict[str, float]:
        """Each task's share of the total sample weight (its share of the loss, per epoch)."""
        total = sum(s.weight for s in self.samples) or 1.0
        return {t: sum(s.weight for s in self.samples if s.task == t) / total for t in TASKS}

    def nav_share(self, flag: str) -> tuple[float, float]:
        """(share of navigation samples, share of navigation's weight) whose `flag` is set: "transition"
        (the label changes the action just flown, `changes_action`) or "done" (the answer says "Done.")."""
        nav = [s for s in self.samples if s.task == "nav"]
        chosen = [s for s in nav if getattr(s, flag)]
        return (len(chosen) / (len(nav) or 1), sum(s.weight for s in chosen) / (sum(s.weight for s in nav) or 1.0))


def weigh(samples: Sequence[Sample], cfg: DataConfig) -> tuple[list[Sample], dict[str, int], dict[str, float]]:
    """(`samples` with the navigation ones weighted, their label counts, the label weights w(a)):
    w(a) from the label frequencies of these navigation samples (with `cfg.normalize_weights`
    averaging 1 per sample), then `reweight`'s emphasis. A DAgger round weighs its whole mixture
    again, so a label its relabels make common (the descents of a learner that climbed too far) is
    not weighted as the rarity it is in the flights."""
    counts = label_counts([s for s in samples if s.task == "nav"])
    weights = action_weights(counts) if cfg.reweight and counts else {}
    if weights and cfg.normalize_weights:  # the paper's relative weights, averaging 1 per sample
        mean = sum(weights[a] * n for a, n in counts.items()) / sum(counts.values())
        weights = {a: w / mean for a, w in weights.items()}
    return reweight(samples, weights, cfg.transition_weight, cfg.done_weight), counts, weights


def _subsample(samples: list[Sample], fraction: float, seed: int) -> list[Sample]:
    if fraction >= 1.0:
        return samples
    keep = np.random.default_rng(seed).random(len(samples)) < fraction
    return [s for s, k in zip(samples, keep) if k]


def build_samples(records: Sequence[EpisodeRecord], cfg: DataConfig, flown: Sequence[EpisodeRecord] = (),
                  navigate: bool = True) -> BuiltDataset:
    """The full multi-task mixture of the demonstrations `records` and the `flown` recovery or
    teacher flights (navigation samples only); `navigate` False: the demonstrations give only the
    auxiliary tasks. Every sample's frames exist in its record."""
    nav = [s for r in [*(records if navigate else ()), *flown] for s in navigation_samples(r, cfg)]
    samples, counts, weights = weigh(nav, cfg)
    if cfg.spatial:
        samples += _subsample([s for r in records for s in spatial_samples(r, cfg.lambda_sp)], cfg.sp_fraction, 1)
    if cfg.trajectory:
        samples += _subsample([s for r in records for s in trajectory_samples(r, cfg)], cfg.tr_fraction, 2)
    if cfg.turns and not cfg.deaf:
        samples += [s for r in records for s in turn_samples(r, cfg)]
    if cfg.landmarks and not cfg.deaf:
        samples += [s for r in records for s in landmark_samples(r, cfg)]
    if cfg.climbs and not cfg.deaf:
        samples += [s for r in records for s in climb_samples(r, cfg)]
    n_frames = {r.episode_id: len(r.frames) for r in [*records, *flown]}
    for s in samples:
        if s.frames and (max(s.frames) >= n_frames[s.episode_id] or min(s.frames) < 0):
            raise DatasetError(f"{s.task} sample of {s.episode_id} uses frame {max(s.frames)} but the "
                               f"episode has {n_frames[s.episode_id]} frames")
    return BuiltDataset(samples, counts, weights, dict(Counter(s.task for s in samples)))


class FrameStore:
    """Lazily decoded, resized RGB frames, cached in memory (each jpg is decoded once)."""

    def __init__(self, records: Sequence[EpisodeRecord], image_size: int, blind: bool = False) -> None:
        self.paths = {r.episode_id: list(r.frames) for r in records}
        self.image_size = image_size
        self.blind = blind
        self._cache: dict[tuple[str, int], np.ndarray] = {}

    def add(self, records: Sequence[EpisodeRecord]) -> None:
        """Make more episodes' frames available (DAgger rounds add the states the learner flew)."""
        self.paths.update({r.episode_id: list(r.frames) for r in records})

    def get(self, episode_id: str, index: int, mirrored: bool = False) -> np.ndarray:
        key = (episode_id, index, mirrored)
        frame = self._cache.get(key)
        if frame is None:
            frame = self._load(episode_id, index)
            if mirrored:
                frame = np.ascontiguousarray(frame[:, ::-1])
            self._cache[key] = frame
        return frame

    def _load(self, episode_id: str, index: int) -> np.ndarray:
        paths = self.paths.get(episode_id)
        if paths is None or not 0 <= index < len(paths):
            raise DatasetError(f"episode {episode_id!r} has no frame {index}")
        if self.blind:
            return np.zeros((self.image_size, self.image_size, 3), np.uint8)
        try:
            with Image.open(paths[index]) as im:
                im = im.convert("RGB").resize((self.image_size, self.image_size), Image.BILINEAR)
                return np.asarray(im, dtype=np.uint8)
        except OSError as exc:
            raise DatasetError(f"cannot read frame {paths[index]}: {exc}") from exc

    def __len__(self) -> int:
        return len(self._cache)


class AeroActDataset:
    """Map-style dataset (torch-compatible): processor outputs of each sample plus its `weight`."""

    def __init__(self, samples: Sequence[Sample], processor: Any, frames: FrameStore) -> None:
        self.samples = list(samples)
        self.processor = processor
        self.frames = frames

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, i: int) -> dict[str, Any]:
        import torch

        s = self.samples[i]
        item = self.processor(s.prompt, [self.frames.get(s.episode_id, j, s.mirrored) for j in s.frames], s.target)
        item["weight"] = torch.tensor(s.weight, dtype=torch.float32)
        return item

    def collate(self, items: Sequence[dict[str, Any]]) -> dict[str, Any]:
        """The processor's padding, with the per-sample loss weights W(u) alongside."""
        import torch

        batch = self.processor.collate(items)
        batch["weight"] = torch.stack([item["weight"] for item in items])
        return batch
