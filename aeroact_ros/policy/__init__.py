"""Navigation policies: `load_policy(spec)` -> an object with `decide(frames, instruction) -> str`.

spec is "embedded" (the checkpoint shipped in `policy/embedded/`), a local checkpoint directory
(our AeroAct model when its config.json says model_type "aeroact", otherwise any transformers
image-text-to-text VLM), "expert" (the simulator's privileged planner, for tests and evaluation:
imported from sim_bridge only when asked for), "perception-oracle" (simulator-only as well: decides
from the current frame's exact layers and its own actions, the upper bound for a camera policy),
the paper's baselines "random" and "action-sampling" (`policy/baselines.py`), or a name
registered with `register_policy`.
"""
from __future__ import annotations

import json
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from aeroact_ros.prompts import DONE, height_to_go, instruction_parts, mark_part_starts, part_index, says_done

EMBEDDED_DIR = Path(__file__).resolve().parent / "embedded"
TRAIN_HINT = "aeroact-train --config config/train_embedded.yaml"
PROVENANCE = "PROVENANCE.json"
ANSWER_TOKENS = 24  # spatial answers are a short sentence ("The red tower is higher.")
PROGRESS_TOKENS = 64  # a completed span may be two or three sub-instructions


class Policy(ABC):
    """Maps the sampled keyframes (H x W x 3 uint8 RGB, oldest first) and the instruction to action text.

    `previous` is the merged actions the episode loop has executed so far, oldest first, as
    canonical label texts ("The next action is move forward 15 units."); a policy trained
    with its own progress in the prompt reads them, others ignore them."""

    @abstractmethod
    def decide(self, frames: Sequence[np.ndarray], instruction: str, previous: Sequence[str] = ()) -> str: ...

    def reset(self) -> None:
        """Forget per-episode state (the episode loop calls it before an episode's first decision):
        cached frames, a parts model's pointer."""

    def answer(self, frame: np.ndarray, question: str) -> str:
        """Answer a free question about the current view (`/aeroact/query`)."""
        raise NotImplementedError(f"{type(self).__name__} cannot answer questions")

    def progress(self, frames: Sequence[np.ndarray], instruction: str) -> str:
        """Which part of `instruction` the keyframes `frames` have completed (`/aeroact/progress`)."""
        raise NotImplementedError(f"{type(self).__name__} cannot report progress")


#: Room for a sight sentence before the action ("The bridge over the river is slightly to your
#: right, about 40 metres away." is ~20 tokens of the embedded tokenizer).
SIGHT_TOKENS = 32
NOTE_TOKENS = 16  # "Height: rise to an altitude of around 20 metres." is 11


class AeroActPolicy(Policy):
    """Our AeroAct checkpoint: processor + model + (optionally constrained) greedy decoding."""

    def __init__(self, path: str | Path, constrained: bool = True, space: str = "aerialvln",
                 max_new_tokens: int = 16, num_threads: int | None = None, device: str = "cpu",
                 cache: bool = True, prefix_cache: bool = True, cache_frames: int = 2048,
                 quantize: str | None = None, selection: str = "greedy", sight_head: bool = True,
                 sight_tracker: bool = True, clearance: bool = True, height_cap: bool = True) -> None:
        """cache: reuse each keyframe's visual tokens (LRU of `cache_frames` frames); prefix_cache:
        reuse the prompt's KV up to the first frame (only with cache). Both leave outputs unchanged.
        quantize="int8": int8 dynamic quantization of the Linear layers (CPU only).
        selection: how constrained decoding picks a label, see `decoding.generate`.
        sight_head: a sight checkpoint's sight head, when one is saved beside it, places the
        landmark the model names (`policy/sight_head.py`); False: the model's own sight stands.
        sight_tracker: the head's sentences are checked against each other while the drone turns
        in place (`policy/sight_tracker.py`); False: each frame's sentence stands on its own.
        clearance: with a clearance head saved beside the checkpoint, a forward move it sees blocked
        is flown as one climb step instead (`policy/clearance_head.py`); False: the model's moves stand.
        height_cap: a checkpoint whose prompt says how far the part's stated height is
        (`processor.takeoff_height`) flies no climb or descent past it (`_capped`); False: as it says."""
        from aeroact_ros.policy.modeling import AeroActForCausalLM
        from aeroact_ros.policy.processing import AeroActProcessor
        from aeroact_ros.policy.quantize import check_quantize_mode, quantize_model
        from aeroact_ros.policy.note_reader import NoteReader
        from aeroact_ros.policy.clearance_head import ClearanceHead
        from aeroact_ros.policy.sight_head import SightHead
        from aeroact_ros.policy.sight_tracker import SightTracker

        import torch

        if num_threads is not None:
            torch.set_num_threads(num_threads)
        check_quantize_mode(quantize)
        self.processor = AeroActProcessor.from_pretrained(path)
        self.model = AeroActForCausalLM.from_pretrained(path).to(device).eval()
        if quantize is not None:
            self.model = quantize_model(self.model, quantize)
        self.constrained = constrained
        self.selection = selection
        self.space = space
        self.max_new_tokens = max_new_tokens
        self.caches = make_caches(self.model, self.processor, cache, prefix_cache, cache_frames)
        self.sight_head = SightHead.load(path) if sight_head and self.processor.sight else None
        self.tracker = SightTracker() if sight_tracker and self.sight_head is not None else None
        self.clearance_head = ClearanceHead.load(path) if clearance else None
        self.climbs_instead = 0  # forward moves the clearance head flew as a climb, since the policy was made
        self.height_cap = height_cap
        self.climbs_capped = 0  # climbs and descents cut at the part's stated height, since the policy was made
        # A climb-note checkpoint's note reader writes the note its constrained answers may carry.
        self.note_reader = NoteReader.load(path) if self.processor.climb_note == "height" else None
        # A parts model's pointer: {len(previous): (part quoted, said "Done.")} of this episode's
        # decisions; a retry on the same step replaces its entry, so a refused "Done." moves nothing.
        self._parts_said: dict[int, tuple[int, bool]] = {}

    def decide(self, frames: Sequence[np.ndarray], instruction: str, previous: Sequence[str] = (),
               part: int | None = None, told_sight: Callable[[int], str] | None = None) -> str:
        """The action text. A checkpoint trained to say what it sees first (`processor.sight`) or
        a climb's height (`processor.climb_note`) decodes free, those words and then the action, and
        `parse_action` reads the action; the grammar of constrained decoding holds actions only.
        With a sight head (`self.sight_head`) the model names the landmark and the head writes
        where it is in `frames[-1]` and how far (`decoding.placed_generate`).

        A checkpoint trained with parts (`processor.parts`) is told the part of the instruction
        being flown: `part`, or (None) its own pointer, moved on by each executed decision of this
        episode that said "Done." (`prompts.DONE`).

        `told_sight` (evaluation of a sight checkpoint with perfect perception): the answer is
        made to start with `told_sight(p)`, p the part it flies after its own "Done." or not."""
        from aeroact_ros.policy.decoding import generate, greedy_generate, placed_generate

        sight, note = self.processor.sight, self.processor.climb_note
        tracked, executed = part is None, previous
        if tracked:
            part = self.pointer(len(previous))
        if self.processor.part_odometry:  # the actions that began a part, as training marks them
            previous = mark_part_starts(previous, [self._parts_said.get(i, (0, False))[1] for i in range(len(previous))])
        budget = self.max_new_tokens + (SIGHT_TOKENS if sight else 0) + (NOTE_TOKENS if note else 0)
        if told_sight is not None:
            if not sight:
                raise ValueError("told_sight is for a checkpoint trained with data.sight: this one writes no sights")
            said = greedy_generate(self.model, self.processor, frames, instruction,
                                   len(self.processor.encode_answer(DONE)) - 1, self.caches, previous,
                                   part=part) if self.processor.parts else ""  # as many tokens as "Done."
            prefix = DONE + " " if says_done(said) else ""
            prefix += told_sight(min(part + bool(prefix), len(instruction_parts(instruction)) - 1))
            text = greedy_generate(self.model, self.processor, frames, instruction, budget - SIGHT_TOKENS,
                                   self.caches, previous, answer_prefix=prefix, part=part)
        elif self.sight_head is not None:  # the model names the landmark, the head places it
            text = placed_generate(self.model, self.processor, frames, instruction,
                                   lambda name: self.tracked_sight(frames[-1], name, executed),
                                   budget, self.caches, previous, part, *self._grammar(instruction, part))
        else:
            text = generate(self.model, self.processor, frames, instruction, budget,
                            constrained=self.constrained and not (sight or note), space=self.space,
                            caches=self.caches, selection=self.selection, previous=previous, part=part)
        if tracked and self.processor.parts:
            self._parts_said[len(previous)] = (part, says_done(text))
        return self._cleared(self._capped(text, instruction, previous, part), frames[-1])

    def _capped(self, text: str, instruction: str, previous: Sequence[str], part: int) -> str:
        """`text`, its climb or descent cut where it would pass the height the part it flies states:
        the gap its prompt says (`prompts.height_to_go`, from the executed actions `previous`, their
        part starts marked), which the model reads but does not always fly (a copy says "ascend 6
        units" at "4 m to climb", and then loops between climbing and descending: docs/learner.md)."""
        from aeroact_ros.actions import climb_within

        if not (self.height_cap and self.processor.states_height_gap):
            return text
        parts, starting = instruction_parts(instruction), says_done(text)  # "Done.": it begins the next part
        to_go = height_to_go(previous, parts[part_index(parts, part + starting)], self.processor.takeoff_height,
                             starting)
        capped = text if to_go is None else climb_within(text, to_go, self.space)
        self.climbs_capped += capped != text
        return capped

    def _cleared(self, text: str, frame: np.ndarray) -> str:
        """`text`, or with a clearance head that sees its forward move blocked in `frame`, one climb step."""
        from aeroact_ros.actions import climbing_instead, forward_metres

        ahead = forward_metres(text, self.space) if self.clearance_head is not None else 0.0
        if ahead and self.clearance_head.blocked(self._patch_tokens(frame), ahead):
            self.climbs_instead += 1
            return climbing_instead(text, self.space)
        return text

    def _grammar(self, instruction: str, part: int) -> tuple[list[str], list[str]]:
        """Constrained decoding of a sight-head answer: (what may follow the sight, the openings:
        "<name> is" for each landmark name the head can place of the text the answer's sight is
        about); empty lists when decoding is free. That text is the instruction, or for a parts
        model the part flown ("<name> is") and the part after it ("Done. <name> is"), the parts the
        prompt quotes; a text that names none leaves the whole instruction's names, and no names an
        opening free. What follows the sight is an action, or with a note reader (a climb-note
        checkpoint) also the reader's note of the part flown and then an action."""
        from aeroact_ros.policy.decoding import action_candidates

        if not self.constrained:
            return [], []
        names = self.sight_head.names_in
        parts = instruction_parts(instruction) if self.processor.parts else [instruction]
        part = min(part, len(parts) - 1)
        actions = action_candidates(self.space)
        note = self.note_reader.read(parts[part]) if self.note_reader is not None else ""
        then = [*actions, *(f"{note} {a}" for a in actions)] if note else actions
        everywhere = names(instruction)
        openings = [f"{name} is" for name in names(parts[part]) or everywhere]
        if part + 1 < len(parts):  # a parts model's "Done." moves on to the part after it
            openings += [f"{DONE} {name} is" for name in names(parts[part + 1]) or everywhere]
        return then, openings

    def _patch_tokens(self, frame: np.ndarray) -> Any:
        """The vision tower's patch tokens (P, hidden) of one frame, as the sight head reads them
        (with the visual cache, those its encoding of the frame for the prompt already made)."""
        from aeroact_ros.policy.cache import tower_patches

        if self.caches is not None:
            return self.caches.visual.patch_tokens(frame)
        return tower_patches(self.model, [frame], self.processor.image_size)[0]

    def head_sight(self, frame: np.ndarray, name: str) -> str | None:
        """The sight head's sentence of the landmark `name` in `frame` (None: a kind it does not know)."""
        import torch

        with torch.inference_mode():
            return self.sight_head.read(self._patch_tokens(frame), name)

    def tracked_sight(self, frame: np.ndarray, name: str, previous: Sequence[str]) -> str | None:
        """`head_sight`, checked by the tracker (when there is one) against what the head said at the
        other headings of this spot, the drone's heading taken from the executed actions `previous`."""
        sentence = self.head_sight(frame, name)
        return sentence if sentence is None or self.tracker is None else self.tracker.track(previous, sentence)

    def pointer(self, step: int) -> int:
        """The part of the instruction the decision after `step` executed actions is told of: the
        latest earlier decision's part, one on if it said "Done." (0 at the first step)."""
        if step == 0:
            self._parts_said.clear()
        earlier = [n for n in self._parts_said if n < step]
        if not earlier:
            return 0
        part, done = self._parts_said[max(earlier)]
        return part + done

    def reset(self) -> None:
        """Drop cached visual tokens and prefix KV (a new episode shares no frames with the last)
        and the parts pointer."""
        if self.caches is not None:
            self.caches.clear()
        self._parts_said.clear()
        if self.tracker is not None:
            self.tracker.reset()

    def answer(self, frame: np.ndarray, question: str) -> str:
        """The spatial-perception task: the paper's spatial prompt over the current frame."""
        from aeroact_ros.policy.decoding import answer
        from aeroact_ros.prompts import spatial_prompt

        return answer(self.model, self.processor, [frame], spatial_prompt(question), ANSWER_TOKENS)

    def progress(self, frames: Sequence[np.ndarray], instruction: str) -> str:
        """The trajectory-reasoning task over the keyframes: the completed sub-instruction(s)."""
        from aeroact_ros.policy.decoding import answer

        return answer(self.model, self.processor, frames, self.processor.trajectory_prompt(instruction, len(frames)),
                      PROGRESS_TOKENS)


def checkpoint_dir(spec: str) -> Path | None:
    """The directory of a checkpoint policy spec ("embedded" or a path); None for other specs."""
    if spec == "embedded":
        return EMBEDDED_DIR
    path = Path(spec).expanduser()
    return path if path.is_dir() else None


def read_provenance(spec: str) -> dict[str, Any]:
    """The PROVENANCE.json beside a trained checkpoint (empty for policies without one)."""
    path = checkpoint_dir(spec)
    if path is None or not (path / PROVENANCE).is_file():
        return {}
    return json.loads((path / PROVENANCE).read_text())


def make_caches(model: Any, processor: Any, cache: bool = True, prefix_cache: bool = True,
                cache_frames: int = 2048) -> Any:
    """The `DecodeCaches` for `model`: None when `cache` is off (the prefix cache then is too,
    as it is keyed by the visual cache's frame keys)."""
    from aeroact_ros.policy.cache import PrefixKVCache, VisualTokenCache
    from aeroact_ros.policy.decoding import DecodeCaches

    if not cache:
        return None
    visual = VisualTokenCache(model, processor.image_size, cache_frames)
    return DecodeCaches(visual, PrefixKVCache() if prefix_cache else None)


_REGISTRY: dict[str, Callable[..., Policy]] = {}
#: The paper's reference baselines (`policy/baselines.py`): name -> class.
BASELINES = {"random": "RandomPolicy", "action-sampling": "ActionSamplingPolicy"}


def register_policy(name: str, factory: Callable[..., Policy]) -> None:
    """Make `load_policy(name, **kw)` return `factory(**kw)` (e.g. a scripted policy in a test)."""
    _REGISTRY[name] = factory


def _model_type(directory: Path) -> str | None:
    config = directory / "config.json"
    if not config.is_file():
        return None
    try:
        return json.loads(config.read_text()).get("model_type")
    except (json.JSONDecodeError, AttributeError) as err:
        raise ValueError(f"{config} is not a JSON object: {err}") from None


def load_policy(spec: str, **kw: Any) -> Policy:
    """Build the policy `spec` names; keyword arguments go to its constructor.

    AeroAct kwargs: constrained (default True), space, max_new_tokens, num_threads, device,
    cache / prefix_cache (default True), cache_frames, quantize (None or "int8"), selection,
    sight_head / sight_tracker / clearance (default True: the heads saved beside the checkpoint).
    HF kwargs: constrained (default False), space, max_new_tokens, quantize (None or "int8", CPU),
    plus `from_pretrained` kwargs such as dtype, device_map, quantization_config (AWQ/GPTQ/bitsandbytes).
    """
    if spec in _REGISTRY:
        return _REGISTRY[spec](**kw)
    if spec == "expert":
        # The simulator's privileged planner (tests and evaluation only): situation= (aeroact-eval),
        # or split / seed / episode_index / pose= (a navigator on sim_bridge's odometry).
        from sim_bridge.expert import ExpertPolicy, expert_on_pose

        return ExpertPolicy(**kw) if "situation" in kw else expert_on_pose(**kw)
    if spec == "perception-oracle":
        # Simulator-only too: reads the rendered frame's layers; needs situation= (see sim_bridge.oracle).
        from sim_bridge.oracle import PerceptionOraclePolicy

        return PerceptionOraclePolicy(**kw)
    if spec == "sight-teacher":
        # Simulator-only: decides from a sight sentence, the part's stated spec and its own odometry.
        from sim_bridge.teacher import SightTeacherPolicy

        return SightTeacherPolicy(**kw)
    if spec in BASELINES:
        from aeroact_ros.policy import baselines

        return getattr(baselines, BASELINES[spec])(**kw)
    if spec == "embedded":
        if _model_type(EMBEDDED_DIR) is None:
            raise FileNotFoundError(
                f"no embedded checkpoint in {EMBEDDED_DIR} (config.json missing); train it with `{TRAIN_HINT}`"
            )
        return AeroActPolicy(EMBEDDED_DIR, **kw)
    directory = Path(spec).expanduser()
    if not directory.is_dir():
        known = ["embedded", "expert", "perception-oracle", "sight-teacher", *BASELINES, *sorted(_REGISTRY)]
        raise FileNotFoundError(f"policy spec {spec!r} is neither a registered name {known} nor a directory")
    model_type = _model_type(directory)
    if model_type is None:
        raise FileNotFoundError(f"{directory} has no config.json, so it is not a model checkpoint")
    if model_type == "aeroact":
        return AeroActPolicy(directory, **kw)
    from aeroact_ros.policy.hf_backend import HFVisionLanguagePolicy
    from aeroact_ros.policy.quantize import check_quantize_mode, quantize_model

    # quantize= is our CPU int8 option, not a from_pretrained kwarg (GPU: quantization_config=...).
    quantize = check_quantize_mode(kw.pop("quantize", None))
    policy = HFVisionLanguagePolicy(directory, **kw)
    if quantize is not None:
        policy.model = quantize_model(policy.model, quantize)
    return policy


__all__ = ["AeroActPolicy", "EMBEDDED_DIR", "Policy", "checkpoint_dir", "load_policy", "make_caches", "read_provenance",
           "register_policy"]
