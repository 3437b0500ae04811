"""Export generated episodes as an AerialVLN-style dataset, and load such datasets back.

Layout of DIR (AerialVLN's episode JSON + AeroAct's frame and segment files):
  DIR/<split>.json            {"episodes": [{episode_id, scene_id, instruction: {instruction_text},
                               start_position, start_rotation [w,x,y,z], goals: [{position}],
                               reference_path, actions (AirVLN int ids), ...}]}
  DIR/<episode_id>/rgb/frame_000.jpg ...   frame i = the observation before primitive i
                               (the last frame, before "stop", is the final view)
  DIR/labeled_segments.json   {episode_id: [{seg_id, keyimstep, sub_instruction}]}
  DIR/spatial_qa.json         [{episode_id, frame, kind, question, answer}]
  DIR/sights.json             {"source": SIGHTS_SOURCE, "episodes": {episode_id: [per frame: what it shows of
                               the segment's landmark]}} (ours, `sights.sight_text`: the answers' first
                               sentence with `data.sight`)
A recovery export (`--recovery N`, `sim_bridge.recovery`) holds N noise-injected flights of each
episode instead, with ids "<id>-r<k>", a per-primitive `noise` list in their JSON and no spatial QA.
A teacher export (`--teacher`, `sim_bridge.teacher`) holds the sight teacher's successful flight of
each episode instead, with id "<id>-t" and no spatial QA.
Positions are ENU metres of the simulated city.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from PIL import Image

from aeroact_ros.actions import AIRVLN_ACTION_IDS, merge_actions, names_from_airvln_ids
from aeroact_ros.training.dataset import DatasetError
from aeroact_ros.training.pool import pool_map
from msg_adapters.frames import quaternion_to_yaw, yaw_to_quaternion
from sim_bridge.episodes import Episode, SubInstruction, generate_episode, scene_for
from sim_bridge.recovery import recovery_flight
from sim_bridge.render import Camera, Renderer
from sim_bridge.sights import episode_sights
from sim_bridge.teacher import teacher_flight
from sim_bridge.world import SPLITS

FRAME_DIR = "rgb"
SEGMENTS_FILE = "labeled_segments.json"
QA_FILE = "spatial_qa.json"
SIGHTS_FILE = "sights.json"
#: What sights.json's sentences are read from; an older file (geometric visibility, pixels at the
#: former 0.5 % share, or "below you" over any part of a landmark instead of near its middle) is rewritten.
SIGHTS_SOURCE = "pixels-0.001-middle"


def frame_name(i: int) -> str:
    return f"frame_{i:03d}.jpg"


def episode_record(ep: Episode) -> dict[str, Any]:
    """The AerialVLN JSON entry of an episode (plus split, reference_yaw and waypoints)."""
    return {
        "episode_id": ep.episode_id,
        "scene_id": ep.scene_seed,
        "split": ep.split,
        "instruction": {"instruction_text": ep.instruction},
        "start_position": list(ep.start_position),
        "start_rotation": list(yaw_to_quaternion(ep.start_yaw)),
        "goals": [{"position": list(ep.goal)}],
        "reference_path": [list(p) for p in ep.reference_path],
        "reference_yaw": list(ep.reference_yaw),
        "actions": [AIRVLN_ACTION_IDS[name] for name in ep.actions],
        "waypoints": [list(w) for w in ep.waypoints],
        "action_space": ep.space,
    }


def labeled_segments(ep: Episode) -> list[dict[str, Any]]:
    """AeroAct's segments: keyimstep = merged-action start frames within the segment, plus its end
    frame (which is the next segment's first keyframe, as in AeroAct's own files)."""
    last = len(ep.actions) - 1
    out = []
    for k, sub in enumerate(ep.sub_instructions, start=1):
        merged = merge_actions(ep.actions[sub.start:sub.end], space=ep.space)
        keys = sorted({sub.start + m.start for m in merged} | {min(sub.end, last)})
        out.append({"seg_id": k, "keyimstep": keys, "sub_instruction": sub.text})
    return out


_RENDERERS: dict[tuple[int, int], Renderer] = {}


def renderer_for(seed: int, size: int) -> Renderer:
    """Square-camera renderer of scene `seed`, cached per process (pool workers keep theirs across jobs)."""
    if (seed, size) not in _RENDERERS:
        _RENDERERS[(seed, size)] = Renderer(scene_for(seed), Camera(width=size, height=size))
    return _RENDERERS[(seed, size)]


def write_frames(ep: Episode, out: Path, image_size: int) -> list[np.ndarray]:
    """Render and write the frame before each reference primitive; returns the frames."""
    frames = out / ep.episode_id / FRAME_DIR
    frames.mkdir(parents=True, exist_ok=True)
    renderer = renderer_for(ep.scene_seed, image_size)
    rendered = []
    for i, (pos, yaw) in enumerate(zip(ep.reference_path, ep.reference_yaw)):
        rendered.append(renderer.render(pos, yaw))
        Image.fromarray(rendered[-1]).save(frames / frame_name(i), quality=90)
    return rendered


NEAR_IDENTICAL = 2.0  # mean absolute difference, in grey levels, below which two frames look the same


def ambiguous_steps(ep: Episode, frames: Sequence[np.ndarray]) -> tuple[int, int]:
    """(ambiguous, all) merged navigation steps: a step is ambiguous when its keyframe looks the same
    as the previous step's but its label differs (from the frames alone, the two cannot be told apart)."""
    steps = merge_actions(list(ep.actions))
    bad = 0
    for prev, step in zip(steps, steps[1:]):
        diff = float(np.abs(frames[step.start].astype(np.int16) - frames[prev.start].astype(np.int16)).mean())
        bad += diff < NEAR_IDENTICAL and step.text != prev.text
    return bad, len(steps)


@dataclass(frozen=True)
class _Job:
    split: str
    seed: int
    index: int
    out: Path
    image_size: int
    space: str
    recovery: int = 0  # > 0: that many recovery flights of the episode instead of it
    teacher: bool = False  # the sight teacher's flight of the episode instead of it (none if it fails)


_Exported = tuple[dict, list[dict], list[dict], tuple[int, int], list[str]]


def _export_one(job: _Job) -> list[_Exported]:
    ep = generate_episode(job.split, job.seed, job.index, job.space)
    if job.recovery:
        flown = (recovery_flight(ep, k) for k in range(job.recovery))
        return [_written(f, job, {"noise": noise}) for f, noise in filter(None, flown)]
    if job.teacher:
        taught = teacher_flight(ep, renderer_for(ep.scene_seed, job.image_size))
        return [] if taught is None else [_written(taught, job)]
    return [_written(ep, job)]


def _written(ep: Episode, job: _Job, extra: dict | None = None) -> _Exported:
    """Write `ep`'s frames; its JSON record (plus `extra`), segments, QA, ambiguity and sights."""
    ambiguity = ambiguous_steps(ep, write_frames(ep, job.out, job.image_size))
    qa = [{"episode_id": ep.episode_id, **q} for q in ep.qa]
    sights = episode_sights(renderer_for(ep.scene_seed, job.image_size), scene_for(ep.scene_seed), ep)
    return {**episode_record(ep), **(extra or {})}, labeled_segments(ep), qa, ambiguity, sights


def _sights_one(job: _Job) -> tuple[str, list[str]]:
    ep = generate_episode(job.split, job.seed, job.index, job.space)
    return ep.episode_id, episode_sights(renderer_for(ep.scene_seed, job.image_size), scene_for(ep.scene_seed), ep)


def read_sights(root: Path) -> dict[str, list[str]]:
    """DIR/sights.json's sentences per episode; none from a missing file or one of an older source."""
    data = _read_json(root / SIGHTS_FILE) if (root / SIGHTS_FILE).exists() else {}
    return data.get("episodes", {}) if data.get("source") == SIGHTS_SOURCE else {}


def _write_sights(out: Path, sights: dict[str, list[str]]) -> None:
    """Merge into DIR/sights.json (several splits may share DIR)."""
    (out / SIGHTS_FILE).write_text(json.dumps({"source": SIGHTS_SOURCE, "episodes": {**read_sights(out), **sights}}))


def export_sights(split: str, n: int, out: str | Path, seed: int = 0, workers: int = 1, space: str = "aerialvln",
                  progress: bool = True) -> Path:
    """Write only DIR/sights.json for the `n` episodes an earlier `export` wrote, read at the size of
    its frames (only the segmentation is rendered, no frame is written)."""
    out = Path(out)
    if not (out / f"{split}.json").exists():
        raise DatasetError(f"{out} holds no {split}.json: export the episodes first (without --sights-only)")
    try:
        first = _read_json(out / f"{split}.json")["episodes"][0]["episode_id"]
        with Image.open(out / first / FRAME_DIR / frame_name(0)) as image:
            size = image.width
    except (KeyError, IndexError, TypeError, OSError) as exc:
        raise DatasetError(f"{out} has no frames of its first {split} episode: export the episodes first "
                           "(without --sights-only)") from exc
    jobs = [_Job(split, seed, i, out, size, space) for i in range(n)]
    _write_sights(out, dict(pool_map(_sights_one, jobs, workers, desc=f"sights {split}", unit="ep",
                                     disable=not progress)))
    return out / SIGHTS_FILE


def export(split: str, n: int, out: str | Path, seed: int = 0, workers: int = 1,
           image_size: int = 224, space: str = "aerialvln", progress: bool = True, recovery: int = 0,
           teacher: bool = False) -> Path:
    """Generate and write `n` episodes (with `recovery` > 0, that many recovery flights of each
    instead: a flight that would collide is left out; with `teacher`, the sight teacher's flight of
    each that reaches its goal); returns the path of DIR/<split>.json."""
    if recovery and teacher:
        raise DatasetError("an export holds recovery flights or teacher flights, not both")
    if split not in SPLITS:
        raise DatasetError(f"unknown split {split!r}; expected one of {sorted(SPLITS)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [_Job(split, seed, i, out, image_size, space, recovery, teacher) for i in range(n)]
    results = [r for rs in pool_map(_export_one, jobs, workers, desc=f"export {split}", unit="ep",
                                    disable=not progress) for r in rs]
    episodes = [r[0] for r in results]
    segments = {r[0]["episode_id"]: r[1] for r in results}
    qa = [q for r in results for q in r[2]]
    bad, steps = (sum(r[3][i] for r in results) for i in (0, 1))
    if progress:
        print(f"ambiguity: {bad} of {steps} navigation steps ({100.0 * bad / max(1, steps):.2f} %) look the same "
              f"as the previous step (mean |diff| < {NEAR_IDENTICAL:g} grey levels) with another label")
    path = out / f"{split}.json"
    path.write_text(json.dumps({"episodes": episodes}))
    # Several splits may be exported into one DIR: keep the other episodes' segments and QA.
    seg_path, qa_path = out / SEGMENTS_FILE, out / QA_FILE
    old_segments = _read_json(seg_path) if seg_path.exists() else {}
    seg_path.write_text(json.dumps({**old_segments, **segments}))
    old_qa = [q for q in (_read_json(qa_path) if qa_path.exists() else []) if q["episode_id"] not in segments]
    qa_path.write_text(json.dumps(old_qa + qa))
    _write_sights(out, {r[0]["episode_id"]: r[4] for r in results})
    return path


# ---------------------------------------------------------------- loading


@dataclass
class DatasetRecord:
    """One episode of an AerialVLN-layout dataset; fields the files lack are empty."""

    episode_id: str
    instruction: str
    frames: list[Path]
    actions: list[str] = field(default_factory=list)
    reference_path: list[tuple[float, float, float]] = field(default_factory=list)
    goal: tuple[float, float, float] | None = None
    start_position: tuple[float, float, float] | None = None
    start_yaw: float | None = None
    scene_id: Any = None
    sub_instructions: list[SubInstruction] = field(default_factory=list)
    keyframes: list[list[int]] = field(default_factory=list)  # keyimstep per segment
    qa: list[dict[str, Any]] = field(default_factory=list)
    sights: list[str] = field(default_factory=list)  # per frame (DIR/sights.json; empty without it)
    noise: list[bool] = field(default_factory=list)  # per primitive: injected (a recovery flight's; else empty)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}: not valid JSON: {exc}") from exc


def _frames_of(root: Path, episode_id: str, single: bool) -> list[Path]:
    """DIR/<id>/rgb/*.jpg, or DIR/rgb/*.jpg for a single-episode folder such as AeroAct's demo."""
    for d in (root / episode_id / FRAME_DIR, root / FRAME_DIR if single else None):
        if d is not None and d.is_dir():
            return sorted(d.glob("frame_*.jpg"))
    return []


def _segments(entries: list[dict], n_actions: int) -> tuple[list[SubInstruction], list[list[int]]]:
    """Sub-instructions from keyimstep lists: a segment spans its first keyframe up to the next
    segment's; the last one runs to the end of the actions (or past its last keyframe)."""
    ordered = sorted(entries, key=lambda s: int(s["seg_id"]))
    keys = [[int(k) for k in seg["keyimstep"]] for seg in ordered]
    subs = []
    for i, (seg, steps) in enumerate(zip(ordered, keys)):
        end = keys[i + 1][0] if i + 1 < len(keys) else max(n_actions, steps[-1] + 1)
        subs.append(SubInstruction(str(seg["sub_instruction"]), steps[0], end))
    return subs, keys


def load_dataset(root: str | Path, split: str) -> list[DatasetRecord]:
    """Episodes of DIR/<split>.json with their frames, segments and QA.

    Without a split JSON (e.g. AeroAct's released demo folder: frames + labeled_segments.json)
    the episodes come from labeled_segments.json alone: instruction = the joined sub-instructions,
    no actions or poses.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root} is not a directory")
    seg_path, qa_path, split_path = root / SEGMENTS_FILE, root / QA_FILE, root / f"{split}.json"
    segments = _read_json(seg_path) if seg_path.exists() else {}
    sights = read_sights(root)
    qa: dict[str, list] = {}
    for q in _read_json(qa_path) if qa_path.exists() else []:
        qa.setdefault(q["episode_id"], []).append(q)
    if split_path.exists():
        entries = _read_json(split_path).get("episodes")
        if not isinstance(entries, list):
            raise DatasetError(f"{split_path} has no 'episodes' list")
    elif segments:
        entries = [{"episode_id": k} for k in segments]
    else:
        raise DatasetError(f"{root} has neither {split_path.name} nor {SEGMENTS_FILE}")
    single = len(entries) == 1
    records = []
    for e in entries:
        try:
            records.append(_record(root, e, segments, qa, sights, single))
        except (KeyError, TypeError, ValueError) as exc:
            raise DatasetError(f"{root}: bad episode {e.get('episode_id', '?')}: {exc!r}") from exc
    return records


def _record(root: Path, e: dict, segments: dict, qa: dict, sights: dict, single: bool) -> DatasetRecord:
    eid = str(e["episode_id"])
    actions = names_from_airvln_ids(e.get("actions", []))
    subs, keys = _segments(segments.get(eid, []), len(actions))
    text = e.get("instruction", {}).get("instruction_text") or " ".join(s.text for s in subs)
    if not text.strip():
        raise DatasetError(f"episode {eid} has no instruction.instruction_text and no labeled segments")
    goals = e.get("goals") or [{}]
    rot = e.get("start_rotation")

    def point(v: Any) -> tuple[float, float, float] | None:
        return None if v is None else tuple(float(c) for c in list(v)[:3])

    return DatasetRecord(
        episode_id=eid, instruction=text, frames=_frames_of(root, eid, single), actions=actions,
        reference_path=[point(p) for p in e.get("reference_path", [])], goal=point(goals[0].get("position")),
        start_position=point(e.get("start_position")), start_yaw=None if rot is None else quaternion_to_yaw(rot),
        scene_id=e.get("scene_id"), sub_instructions=subs, keyframes=keys, qa=qa.get(eid, []),
        sights=[str(t) for t in sights.get(eid, [])], noise=[bool(v) for v in e.get("noise", [])],
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="aeroact-sim-export",
        description="Generate simulator episodes and write them as an AerialVLN-layout dataset "
                    "(episode JSON, per-step RGB frames, AeroAct labeled_segments.json, spatial QA).")
    parser.add_argument("--split", default="train", choices=sorted(SPLITS), help="scene split (default train)")
    parser.add_argument("--episodes", type=int, required=True, help="number of episodes")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--seed", type=int, default=0, help="episode seed (default 0)")
    parser.add_argument("--workers", type=int, default=max(1, min(4, mp.cpu_count())),
                        help="parallel worker processes (default min(4, CPUs))")
    parser.add_argument("--image-size", type=int, default=224, help="square frame size in pixels (default 224)")
    parser.add_argument("--space", default="aerialvln", choices=("aerialvln", "openfly"),
                        help="action space of the reference actions (default aerialvln)")
    parser.add_argument("--recovery", type=int, default=0, metavar="N",
                        help="write N recovery flights of each episode instead (the expert's route with injected "
                             "overshoots and its way back, sim_bridge.recovery; default 0: the episodes themselves)")
    parser.add_argument("--teacher", action="store_true",
                        help="write the sight teacher's flight of each episode instead, where it reaches the goal "
                             "(sim_bridge.teacher: a rule on the learner's own inputs, so its labels can be copied)")
    parser.add_argument("--sights-only", action="store_true",
                        help="only (re)write sights.json for the episodes an earlier export of the same "
                             "--split/--episodes/--seed wrote to --out (no frames written)")
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.workers < 1 or args.image_size < 8 or args.recovery < 0:
        parser.error("--episodes and --workers must be >= 1, --image-size >= 8 and --recovery >= 0")
    if args.recovery and args.teacher:
        parser.error("give --recovery N or --teacher, not both")
    if args.sights_only and (args.recovery or args.teacher):
        parser.error("--sights-only rereads the episodes themselves; a flights export (--recovery, --teacher) "
                     "gets its sights when it is written: export it again")
    if args.sights_only:
        try:
            path = export_sights(args.split, args.episodes, args.out, args.seed, args.workers, args.space)
        except DatasetError as exc:
            raise SystemExit(f"aeroact-sim-export: {exc}") from exc
        print(f"wrote the sights of {args.episodes} episodes to {path}")
        return 0
    path = export(args.split, args.episodes, args.out, args.seed, args.workers, args.image_size, args.space,
                  recovery=args.recovery, teacher=args.teacher)
    print(f"wrote {len(_read_json(path)['episodes'])} episodes to {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
