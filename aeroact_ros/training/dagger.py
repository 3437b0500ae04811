"""DAgger rounds: the learner flies, the simulator's expert labels the states it visits.

Behaviour cloning only ever sees the expert's own states, so one early mistake puts the learner
where it has no data (covariate shift). A DAgger round (Ross et al. 2011, as AirVLN's baselines
use it) flies new training episodes with the current model, asks the closed-loop expert at every
decision what it would do from there (`expert_label`, merged like the demonstrations), and adds
those (history, instruction, expert action) samples to the training mixture. With probability
`beta ** round` the expert's action is flown instead of the learner's, so early rounds stay near
the route while later ones see the learner's own mistakes.

`dagger.teacher: sight` relabels with the sight teacher instead (`sim_bridge.teacher`, the rule
that decides from a sight model's own inputs): for a model trained with `data.sight` and
`data.parts`, which the expert's labels cannot teach. The teacher rides along in the part the
learner's pointer is in, counts what the learner flew, and answers what it would from there: "Done."
or not, the true sight sentence, the merged action (`TeacherPilot`).
"""
from __future__ import annotations

import json
import zlib
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
from PIL import Image

from aeroact_ros.actions import ACTION_SPACES, action_text, changes_action, parse_action
from aeroact_ros.prompts import mark_part_starts, says_done
from aeroact_ros.training.dataset import DataConfig, Sample, instruction_for, nav_prompt, reweight, sides
from aeroact_ros.training.pool import pool_map
from sim_bridge.export import FRAME_DIR, frame_name

DAGGER_FILE = "dagger.json"
SELECTIONS = ("last", "val_seen")
TEACHERS = ("expert", "sight")


@dataclass(frozen=True)
class DaggerConfig:
    """The `dagger:` section of a training config (rounds: 0 = behaviour cloning only)."""

    rounds: int = 0
    episodes: int = 100  # training-split episodes the learner flies per round
    seed: int = 17  # episode seed of round r is seed + r (disjoint from the demonstrations' export)
    beta: float = 0.5  # round r flies the expert's action with probability beta ** r
    max_steps: int = 200  # primitive budget per flown episode (reference routes have <= 200)
    steps: int = 400  # fine-tuning steps per round
    learning_rate: float = 3.0e-4
    replay: float = 1.0  # demonstration samples replayed per relabelled sample
    workers: int = 2
    select: str = "last"  # which round's model to ship: "last", or "val_seen" (best closed loop there)
    select_episodes: int = 20  # val_seen episodes per round for select: val_seen
    teacher: str = "expert"  # who relabels: the expert, or "sight": the sight teacher (`TeacherPilot`)

    def __post_init__(self) -> None:
        if self.rounds < 0 or self.episodes < 1 or self.steps < 1 or self.workers < 1 or self.select_episodes < 1:
            raise ValueError("dagger: rounds must be >= 0 and episodes, steps, workers, select_episodes >= 1")
        if not 0.0 <= self.beta <= 1.0:
            raise ValueError(f"dagger.beta must be in [0, 1], got {self.beta}")
        if self.select not in SELECTIONS:
            raise ValueError(f"dagger.select must be one of {SELECTIONS}, got {self.select!r}")
        if self.teacher not in TEACHERS:
            raise ValueError(f"dagger.teacher must be one of {TEACHERS}, got {self.teacher!r}")
        if self.teacher == "sight" and self.beta:
            raise ValueError("dagger.teacher: sight flies the learner only (dagger.beta: 0): the learner's part "
                             "pointer follows its own answers, so a flown teacher answer would leave it behind")


def expert_label(scene: Any, episode: Any, state: Any, max_merge: int = 3, radius: float = 1.0) -> str:
    """What the expert would answer from `state`: its next primitive, repeated while it would keep
    choosing it (up to `max_merge`), as one merged action text like the demonstrations'."""
    from sim_bridge.expert import expert_action
    from sim_bridge.uav import UAV

    space = ACTION_SPACES[episode.space]
    first = expert_action(scene, episode, state, radius)
    if first == "stop":
        return action_text("stop", 1, episode.space)
    uav = UAV(scene, state.copy(), radius)
    count = 0
    while count < max_merge and expert_action(scene, episode, uav.state, radius) == first:
        count += 1
        if uav.apply(space.primitive(first)):  # the expert's own step would collide: stop merging
            break
    return action_text(first, max(1, count), episode.space)


class _Pilot:
    """A `Policy` that flies the learner and relabels each decision: `relabels` and `said` (the
    learner's answer) map the number of actions executed before a decision to it, so a retried
    decision replaces its entry."""

    def __init__(self, learner: Any) -> None:
        self.learner = learner
        self.relabels: dict[int, Relabel] = {}
        self.said: dict[int, str] = {}
        self.expert_flown = 0

    def reset(self) -> None:
        self.learner.reset()
        self.relabels.clear()
        self.said.clear()


class DaggerPilot(_Pilot):
    """Records the expert's label at each decision and flies the learner's answer (or, with
    probability `beta`, the expert's)."""

    def __init__(self, learner: Any, env: Any, beta: float, max_merge: int, rng: np.random.Generator) -> None:
        super().__init__(learner)
        self.env, self.beta, self.max_merge, self.rng = env, beta, max_merge, rng

    def decide(self, frames: Sequence[np.ndarray], instruction: str, previous: Sequence[str] = ()) -> str:
        env = self.env
        label = expert_label(env.scene, env.episode, env.uav.state, self.max_merge, env.radius)
        learned = self.learner.decide(frames, instruction, previous)
        self.relabels[len(previous)] = Relabel((), label, tuple(previous))
        self.said[len(previous)] = learned
        if self.rng.random() < self.beta:
            self.expert_flown += 1
            return label
        return learned


class TeacherPilot(_Pilot):
    """Flies the learner (a sight + parts checkpoint) and records at each decision the sight
    teacher's answer from there (`SightTeacherPolicy.label`), the teacher in the part the learner's
    pointer is in and counting what the learner flew (`SightTeacherPolicy.follow`)."""

    def __init__(self, learner: Any, env: Any, space: str, max_merge: int) -> None:
        from sim_bridge.teacher import SightTeacherPolicy

        super().__init__(learner)
        self.space, self.max_merge = space, max_merge
        self.teacher = SightTeacherPolicy(
            lambda: (env.renderer(env.episode.scene_seed), env.scene, env.episode, env.uav.state), space)
        self._followed = 0  # executed actions the teacher has counted

    def decide(self, frames: Sequence[np.ndarray], instruction: str, previous: Sequence[str] = ()) -> str:
        n = len(previous)
        starts = tuple(says_done(self.said[k]) for k in range(n))  # the executed answers that began a part
        for k in range(self._followed, n):  # what the learner flew since the last decision
            self.teacher.follow(starts[k], [p.name for p in parse_action(previous[k], self.space)])
        self._followed = n
        part = self.learner.pointer(n)  # as its decide will quote it
        done, sight, label = self.teacher.label(self.max_merge)
        learned = self.learner.decide(frames, instruction, previous)
        self.relabels[n] = Relabel((), label, tuple(previous), part, starts, sight, done)
        self.said[n] = learned
        return learned

    def reset(self) -> None:
        super().reset()
        self.teacher.reset()
        self._followed = 0


@dataclass(frozen=True)
class Relabel:
    """One relabelled decision: the frames shown, the label (an action text), the actions executed
    before it; for the sight teacher also the part the learner's prompt quoted, which of those
    actions began a part, the sight sentence and whether the label says "Done."."""

    frames: tuple[int, ...]
    label: str
    previous: tuple[str, ...]
    part: int | None = None
    starts: tuple[bool, ...] = ()
    sight: str = ""
    done: bool = False

    def agrees(self, said: str) -> bool:
        """Whether the learner's answer `said` is the label: the same action, "Done." as the label."""
        return said.strip().endswith(self.label.strip()) and says_done(said) == self.done


@dataclass
class DaggerRecord:
    """One flown episode: its keyframes on disk and its relabelled decisions."""

    episode_id: str
    instruction: str
    frames: list[Path]
    decisions: list[Relabel]


@dataclass
class Collected:
    records: list[DaggerRecord]
    summary: dict[str, Any]


def dagger_samples(records: Sequence[DaggerRecord], weights: dict[str, float], cfg: DataConfig) -> list[Sample]:
    """Navigation samples of relabelled states, weighted w(a) with `weights` (a training round
    passes none and weighs its whole mixture, `dataset.weigh`); with `cfg.mirror` each also
    mirrored, as the demonstrations are. A sight teacher's
    decisions carry the prompt's part (`cfg.parts`), its part starts (`cfg.part_odometry`), the
    sight (`cfg.sight`) and "Done.", as `navigation_samples` builds them from a flight."""
    def history(d: Relabel, text: Callable[[str], str]) -> list[str]:
        previous = [text(p) for p in d.previous]
        return mark_part_starts(previous, d.starts) if cfg.part_odometry and d.starts else previous

    samples = [Sample("nav", rec.episode_id, d.frames,
                      nav_prompt(text(instruction_for(rec, cfg)), len(d.frames), history(d, text), cfg,
                                 d.part if cfg.parts else None),
                      text(d.label), mirrored=mirrored, transition=changes_action(d.previous, d.label),
                      sight=text(d.sight) if cfg.sight else "", done=d.done)
               for mirrored, text in sides(cfg) for rec in records for d in rec.decisions]
    return reweight(samples, weights if cfg.reweight else {}, cfg.transition_weight, cfg.done_weight)


# Worker state, built once per process by the pool initializer.
_WORKER: dict[str, Any] = {}


def _init_worker(model_dir: str, eval_cfg: Any, out: Path, beta: float, max_merge: int, teacher: str) -> None:
    import torch

    from aeroact_ros.policy import load_policy
    from sim_bridge.env import NavEnv

    torch.set_num_threads(1)
    _WORKER.update(learner=load_policy(model_dir), cfg=eval_cfg, out=out, beta=beta, max_merge=max_merge, teacher=teacher,
                   env=NavEnv(split=eval_cfg.split, max_steps=eval_cfg.max_steps,
                              image_size=eval_cfg.image_size, space=eval_cfg.space))


def _fly(job: tuple[int, Any, str]) -> dict[str, Any]:
    from aeroact_ros.training.evaluate import run_episode

    index, episode, episode_id = job
    w = _WORKER
    if w["teacher"] == "sight":
        pilot: _Pilot = TeacherPilot(w["learner"], w["env"], episode.space, w["max_merge"])
    else:
        pilot = DaggerPilot(w["learner"], w["env"], w["beta"], w["max_merge"],
                            np.random.default_rng([index, zlib.crc32(episode_id.encode())]))
    pilot.reset()
    keyframes: list[np.ndarray] = []
    result = run_episode(episode, pilot, w["env"], w["cfg"], keyframes)
    rgb = w["out"] / episode_id / FRAME_DIR
    rgb.mkdir(parents=True, exist_ok=True)
    for i, frame in enumerate(keyframes):
        Image.fromarray(frame).save(rgb / frame_name(i), quality=95)
    # The decisions executed, each with its relabel (keyed by the actions executed before it).
    decisions = [replace(pilot.relabels[len(d["previous"])], frames=tuple(d["frames"])) for d in result["actions"]]
    agree = [r.agrees(pilot.said[len(r.previous)]) for r in decisions]
    return {"episode_id": episode_id, "instruction": episode.instruction, "frames": len(keyframes),
            "decisions": [asdict(r) for r in decisions],
            "agreement": float(np.mean(agree)) if agree else 0.0, "expert_flown": pilot.expert_flown,
            "success": result.get("success", 0.0), "collision": bool(result.get("collision")),
            "ne": result.get("ne")}


def _records(out: Path, flown: Sequence[dict[str, Any]]) -> list[DaggerRecord]:
    return [DaggerRecord(f["episode_id"], f["instruction"],
                         [out / f["episode_id"] / FRAME_DIR / frame_name(i) for i in range(f["frames"])],
                         [Relabel(tuple(d["frames"]), d["label"], tuple(d["previous"]), d["part"], tuple(d["starts"]),
                                  d["sight"], d["done"]) for d in f["decisions"]])
            for f in flown]


def load_collection(out: Path) -> Collected:
    """A round's collection as `collect_round` wrote it to `out` (frames + dagger.json)."""
    saved = Path(out) / DAGGER_FILE
    if not saved.is_file():
        raise FileNotFoundError(f"{saved}: not a DAgger round's collection (a training run's work_dir/dagger-<r>)")
    stored = json.loads(saved.read_text())
    return Collected(_records(Path(out), stored["episodes"]), stored["summary"])


def collect_round(model_dir: Path, r: int, cfg: DaggerConfig, data: DataConfig, image_size: int,
                  out: Path, resume: bool | str = False) -> Collected:
    """Fly `cfg.episodes` training episodes with the model in `model_dir` and relabel them; written to
    `out` (frames + dagger.json) and reused from there by a resumed run."""
    from sim_bridge.episodes import generate_episodes

    saved = out / DAGGER_FILE
    if resume and saved.is_file():
        return load_collection(out)
    beta = cfg.beta ** r
    eval_cfg = flight_config(data, image_size, split="train", episodes=cfg.episodes, seed=cfg.seed + r,
                             max_steps=cfg.max_steps)
    episodes = generate_episodes("train", cfg.episodes, cfg.seed + r)
    jobs = [(i, ep, f"dagger{r}-{ep.episode_id}") for i, ep in enumerate(episodes)]
    out.mkdir(parents=True, exist_ok=True)
    init = (str(model_dir), eval_cfg, out, beta, data.max_merge, cfg.teacher)
    flown = pool_map(_fly, jobs, cfg.workers, _init_worker, init, desc=f"dagger round {r}", unit="ep")
    decisions = sum(len(f["decisions"]) for f in flown)
    summary = {"round": r, "beta": beta, "episodes": len(flown), "decisions": decisions,
               "learner_agreement": float(np.mean([f["agreement"] for f in flown])),
               "expert_flown_fraction": sum(f["expert_flown"] for f in flown) / max(1, decisions),
               "success_rate": 100.0 * float(np.mean([f["success"] for f in flown])),
               "collision_rate": 100.0 * float(np.mean([f["collision"] for f in flown])),
               "config": asdict(cfg)}
    saved.write_text(json.dumps({"summary": summary, "episodes": flown}, indent=1) + "\n")
    return Collected(_records(out, flown), summary)


def flight_config(data: DataConfig, image_size: int, **fields: Any) -> Any:
    """An `EvalConfig` that flies a model with the history and inputs it was trained with."""
    from aeroact_ros.training.evaluate import EvalConfig

    return EvalConfig(image_size=image_size, num_frames=data.num_frames, history=data.history,
                      keyframe_selection=data.keyframe_selection, blind=data.blind, deaf=data.deaf, **fields)


def select_round(round_dirs: Sequence[Path], cfg: DaggerConfig, data: DataConfig, image_size: int,
                 resume: bool | str = False) -> tuple[int, list[dict[str, Any]]]:
    """Index of the round whose model ships, and the val_seen scores it was chosen on.

    "last" ships the last round. "val_seen" flies every round's model on `select_episodes` val_seen
    episodes and takes the highest SR, then nDTW: a round that makes the model worse (DAgger
    with a weak learner can) is not shipped, and val_unseen stays untouched for reporting.
    """
    from aeroact_ros.training.evaluate import evaluate

    if cfg.select == "last":
        return len(round_dirs) - 1, []
    scores = []
    for r, directory in enumerate(round_dirs):
        out = directory / "val_seen"
        scored = out / "metrics.json"
        saved = json.loads(scored.read_text()) if resume and scored.is_file() else {}
        # a resumed run asked for another number of episodes scores the round again
        if saved.get("episodes") == cfg.select_episodes:
            metrics = saved
        else:
            metrics = evaluate(str(directory), flight_config(data, image_size, split="val_seen",
                                                             episodes=cfg.select_episodes, seed=0),
                               out, workers=cfg.workers)
        scores.append({"round": r, **{k: metrics[k] for k in ("sr", "ndtw", "ne", "collision_rate")}})
    best = max(range(len(scores)), key=lambda i: (scores[i]["sr"], scores[i]["ndtw"]))
    return best, scores
