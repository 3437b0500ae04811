"""Closed-loop evaluation in the simulator (`aeroact-eval`).

Episodes are flown by the navigator node's own loop (`aeroact_ros.episode.EpisodeController`)
on a simulated clock: at each decision the policy sees K sampled keyframes and the instruction;
its text is parsed into primitives that run one by one in `NavEnv` until the policy stops, the
UAV collides, the repetition rule or the step budget (500) ends it. Output that names no action
is counted and handled by the configured fallback: "turn_right" (the paper's conservative action)
or "hold" (the node's rule: decide again on the same view, then end after
`max_decision_retries`).

Episodes run in parallel worker processes (spawn-safe: each worker builds its own policy).
"""
from __future__ import annotations

import argparse
import json
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from tqdm import tqdm

from aeroact_ros.actions import ACTION_SPACES, ActionParseError, climbing_instead, forward_metres, parse_action
from aeroact_ros.episode import POLICY_STOP, Decision, EpisodeController, EpisodeSettings, episode_settings
from aeroact_ros.metrics import aggregate, aggregate_by_difficulty
from aeroact_ros.keyframes import select_history
from aeroact_ros.policy import checkpoint_dir, read_provenance
from aeroact_ros.policy.baselines import BaselineError
from aeroact_ros.safety import Pose
from aeroact_ros.state import Phase
from aeroact_ros.prompts import DONE, sight_sentence
from aeroact_ros.training.dataset import DEAF_INSTRUCTION, NOTE, config_from_dict, part_pointers, sight_parts
from aeroact_ros.training.pool import pool_map
from aeroact_ros.worker import InlineDecider
from msg_adapters.airsim import CHANNEL_ORDERS, EPISODE_FRAMES
from sim_bridge.env import EnvError

FALLBACKS = ("turn_right", "hold")
ENVS = ("sim", "airsim")
DECODINGS = ("constrained", "free")
SIM_T0 = 1.0  # s: the simulated clock of an episode (ROS reads 0 as "unset")
DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "config" / "eval.yaml"


class EvalError(ValueError):
    """Evaluation was configured with something that cannot run."""


@dataclass(frozen=True)
class EvalConfig:
    """How episodes are flown. History/keyframe/control fields follow the policy's training."""

    split: str = "val_unseen"
    episodes: int = 20
    seed: int = 0
    max_steps: int = 500
    image_size: int = 224
    space: str = "aerialvln"
    num_frames: int = 8
    history: str = "uniform"
    keyframe_selection: bool = True  # False: every primitive's frame enters the history
    fallback: str = "turn_right"
    max_primitives: int = 12
    max_decision_retries: int = 3  # fallback "hold": re-decisions after unparseable output, then abort
    repeat_stop_identical: int = 40  # AirVLN's rule, as the navigator node applies it (0 = off)
    repeat_stop_turns: int = 30
    blind: bool = False
    deaf: bool = False
    # A sight checkpoint told what the frame shows: --stepwise, the reference's sight (its action after it
    # is scored); closed loop, a parts one, the sight of its own frame of the landmark of the part it is at.
    given_sight: bool = False
    # Closed loop: a forward move into what the true depth shows within its distance is flown as one
    # ascend instead (the perception oracle's rule): what a perfect obstacle reflex would add.
    given_clearance: bool = False
    # A sight-head checkpoint's tracker (`policy/sight_tracker.py`); False: each frame's head sentence stands.
    sight_tracker: bool = True
    # A checkpoint's clearance head (`policy/clearance_head.py`); False: its forward moves fly as the model says.
    clearance: bool = True
    # A checkpoint whose prompt states the height gap flies no climb past the part's stated height (False: as it says).
    height_cap: bool = True
    oracle_grid: int = 0  # perception-oracle: read each frame as G x G cells, as a vision tower's patches (0: pixels)
    oracle_cover: float = 0.5  # a cell shows a landmark covering this share of it (0: any pixel; oracle_grid only)
    oracle_tower: str = ""  # perception-oracle: read each frame through this saved tower + dense head (tower_sight)
    teacher_sight: str = ""  # sight-teacher: read each frame's sight with this checkpoint's sight head ("": the true one)
    label_counts: str = ""  # PROVENANCE.json / label-count JSON for "action-sampling"
    quantize: str | None = None  # "int8": CPU dynamic quantization of a model policy
    decoding: str | None = None  # a model policy's: constrained | free (None: the policy's default)
    env: str = "sim"  # sim: our city | airsim: an AirSim server (AerialVLN), episodes from episodes_file
    episodes_file: str = ""  # airsim: an AerialVLN episode JSON
    episode_frame: str = "ned"  # its coordinates: ned (AerialVLN's, AirSim world) | enu (aeroact-sim-export's)
    scene_id: str = ""  # airsim: only the episodes of this scene (the one the server has open); "" = all
    airsim: str = "127.0.0.1:41451"  # the AirSim RPC server
    airsim_vehicle: str = "Drone_1"
    airsim_camera: str = "front_0"
    airsim_channel_order: str = "bgr"  # uncompressed Scene byte order: bgr | rgb (builds differ)

    def __post_init__(self) -> None:
        if self.fallback not in FALLBACKS:
            raise EvalError(f"fallback must be one of {FALLBACKS}, got {self.fallback!r}")
        if self.space not in ACTION_SPACES:
            raise EvalError(f"unknown action space {self.space!r}")
        if self.episodes < 1 or self.max_steps < 1:
            raise EvalError("episodes and max_steps must be >= 1")
        if self.oracle_grid < 0:
            raise EvalError(f"oracle_grid must be >= 0 (0: per pixel), got {self.oracle_grid}")
        if not 0.0 <= self.oracle_cover <= 1.0:
            raise EvalError(f"oracle_cover is a share of a cell, in [0, 1]; got {self.oracle_cover}")
        if self.oracle_tower and self.oracle_cover == 0:
            raise EvalError("oracle_cover 0 (any pixel) is for oracle_grid's exact cells; a tower's head gives "
                            "shares: give --oracle-cover above 0 with --oracle-tower")
        if self.oracle_grid and self.oracle_tower:
            raise EvalError("give oracle_grid (perfect cells) or oracle_tower (a tower's cells), not both")
        if self.env not in ENVS:
            raise EvalError(f"env must be one of {ENVS}, got {self.env!r}")
        if self.decoding not in (None, *DECODINGS):
            raise EvalError(f"decoding must be one of {DECODINGS}, got {self.decoding!r}")
        if self.env == "airsim" and not self.episodes_file:
            raise EvalError("--env airsim flies the episodes of an AerialVLN JSON: give --episodes-file")


def config_from_training(cfg: EvalConfig, provenance: dict[str, Any]) -> EvalConfig:
    """Fly the policy with the history, keyframe and control settings it was trained with."""
    data = provenance.get("config", {}).get("data", {})
    export = provenance.get("config", {}).get("export", {})
    keys = {"num_frames", "history", "keyframe_selection", "blind", "deaf"}
    updates = {k: data[k] for k in keys if k in data}
    if "image_size" in export:
        updates["image_size"] = int(export["image_size"])
    return replace(cfg, **updates)


PolicyFactory = Callable[[Any, int], Any]  # (env, episode seed) -> Policy


def policy_factory(spec: str, cfg: EvalConfig) -> PolicyFactory:
    """Build policies for one worker: a model is loaded once, baselines are seeded per episode."""
    from aeroact_ros.policy import BASELINES, AeroActPolicy, load_policy

    if (cfg.oracle_grid or cfg.oracle_tower or cfg.oracle_cover != EvalConfig.oracle_cover) and spec != "perception-oracle":
        raise EvalError(f"--oracle-grid, --oracle-cover and --oracle-tower set what the perception-oracle sees; "
                        f"{spec} does not read them: drop them, or fly --policy perception-oracle")
    if spec in ("expert", "perception-oracle", "sight-teacher") and cfg.env != "sim":
        raise EvalError(f"{spec} reads our simulator's ground truth; it cannot fly --env {cfg.env}")
    if spec == "expert":
        return lambda env, seed: load_policy(
            "expert", situation=lambda: (env.scene, env.episode, env.uav.state), space=cfg.space)
    if spec == "perception-oracle":
        reader = None
        if cfg.oracle_tower:  # loaded once per worker
            from aeroact_ros.training.tower_sight import TowerSight

            reader = TowerSight(cfg.oracle_tower, cover=cfg.oracle_cover)
        return lambda env, seed: load_policy(
            spec, situation=lambda: (env.renderer(env.episode.scene_seed), env.scene, env.episode, env.uav.state),
            space=cfg.space, grid=cfg.oracle_grid, reader=reader, cover=cfg.oracle_cover)
    if cfg.teacher_sight and spec != "sight-teacher":
        raise EvalError(f"--teacher-sight says how the sight-teacher reads its frames; {spec} does not: drop it")
    if spec == "sight-teacher":
        sight = head_reader(cfg.teacher_sight) if cfg.teacher_sight else None  # loaded once per worker
        return lambda env, seed: load_policy(
            spec, situation=lambda: (env.renderer(env.episode.scene_seed), env.scene, env.episode, env.uav.state),
            space=cfg.space, sight=sight)
    if spec in BASELINES:  # seeded per episode: results do not depend on the worker count
        from aeroact_ros.policy.baselines import load_label_counts

        extra = {"label_counts": load_label_counts(cfg.label_counts) if cfg.label_counts else None} \
            if spec == "action-sampling" else {}
        return lambda env, seed: load_policy(spec, seed=seed, space=cfg.space, **extra)

    options = {"quantize": cfg.quantize} if cfg.quantize else {}
    if cfg.decoding is not None:
        options["constrained"] = cfg.decoding == "constrained"
    policy = load_policy(spec, **options)
    if isinstance(policy, AeroActPolicy):  # its perception aids (other policies have none to turn off)
        if not cfg.sight_tracker:
            policy.tracker = None
        if not cfg.clearance or cfg.given_clearance:  # the true depth's test replaces the head's
            policy.clearance_head = None
        policy.height_cap = cfg.height_cap

    def reuse(env: Any, seed: int) -> Any:
        policy.reset()
        return policy

    return reuse


def head_reader(checkpoint: str) -> Callable[[np.ndarray, str], str]:
    """(frame, landmark name) -> the sentence the sight head saved beside `checkpoint` writes of it."""
    from aeroact_ros.policy import load_policy

    policy = load_policy(checkpoint)
    if getattr(policy, "sight_head", None) is None:
        raise EvalError(f"{checkpoint} has no sight head beside it (sight_head.safetensors): give a sight checkpoint "
                        "with its head, e.g. embedded")
    return lambda frame, name: policy.head_sight(frame, name) or sight_sentence(name, "not in view")


def flying_factory(spec: str, cfg: EvalConfig) -> PolicyFactory:
    """`policy_factory` for closed loop: with `cfg.given_sight`, each policy is a `PerfectSight`;
    with `cfg.given_clearance`, wrapped in a `PerfectClearance`."""
    factory = sighted_factory(spec, cfg)
    if not cfg.given_clearance:
        return factory
    if cfg.env != "sim":
        raise EvalError("--given-clearance reads our simulator's depth: fly it with --env sim")
    return lambda env, seed: PerfectClearance(factory(env, seed), env)


def sighted_factory(spec: str, cfg: EvalConfig) -> PolicyFactory:
    factory = policy_factory(spec, cfg)
    if not cfg.given_sight:
        return factory
    processor = getattr(factory(None, 0), "processor", None)
    if not (getattr(processor, "sight", False) and getattr(processor, "parts", False)):
        raise EvalError("--given-sight in closed loop tells a checkpoint trained with data.sight and data.parts "
                        "the sight of the landmark of the part its pointer is at: this one is not, so score it "
                        "with --stepwise --given-sight")
    return lambda env, seed: PerfectSight(factory(env, seed), env)


class PerfectSight:
    """A sight and parts checkpoint flown with perfect perception: each answer starts with what
    the drone's own frame shows (`sim_bridge.sights.sight_text` at its true pose) of the landmark
    of the part its pointer is at. How far its actions go once perception is solved."""

    def __init__(self, policy: Any, env: Any) -> None:
        self.policy, self.env = policy, env

    def decide(self, frames: Sequence[np.ndarray], instruction: str, previous: Sequence[str] = ()) -> str:
        return told(self.policy, frames, instruction, previous, self._sight)

    def _sight(self, part: int) -> str:
        from sim_bridge.export import renderer_for
        from sim_bridge.sights import sight_text

        episode, state = self.env.episode, self.env.uav.state
        segment = episode.sub_instructions[min(part, len(episode.sub_instructions) - 1)]
        return sight_text(renderer_for(episode.scene_seed, self.policy.processor.image_size), self.env.scene,
                          np.array(state.position), state.yaw, segment.landmark)

    def reset(self) -> None:
        self.policy.reset()


class PerfectClearance:
    """A policy whose forward moves into an obstacle are flown as one ascend instead: the
    simulator's depth at the drone's true pose says whether anything is within the move's
    distance ahead (`sim_bridge.oracle.perceive`, the perception oracle's test). A bound on what
    avoiding obstacles by sight would add, not a policy."""

    def __init__(self, policy: Any, env: Any) -> None:
        self.policy, self.env = policy, env

    def decide(self, frames: Sequence[np.ndarray], instruction: str, previous: Sequence[str] = ()) -> str:
        from sim_bridge.oracle import perceive

        text = self.policy.decide(frames, instruction, previous)
        ahead = forward_metres(text, self.env.space)  # 0 too for text the episode loop's fallback handles
        if not ahead:
            return text
        episode, state = self.env.episode, self.env.uav.state
        seen = perceive(self.env.renderer(episode.scene_seed), self.env.scene, np.array(state.position), state.yaw,
                        (), ahead)
        return climbing_instead(text, self.env.space) if seen.blocked else text

    def reset(self) -> None:
        self.policy.reset()


def settings_for(cfg: EvalConfig) -> EpisodeSettings:
    """The navigator's episode loop with the evaluation's history, fallback and step limits (the
    geofence, speeds and retries are the node's defaults)."""
    return episode_settings({
        "action_space": cfg.space, "num_frames": cfg.num_frames, "history": cfg.history,
        "keyframes": "decisions" if cfg.keyframe_selection else "primitives",
        "parse_failure_fallback": "turn_right" if cfg.fallback == "turn_right" else "",
        "max_decision_retries": cfg.max_decision_retries, "max_primitives": cfg.max_primitives,
        "max_episode_steps": cfg.max_steps, "repeat_stop_identical": cfg.repeat_stop_identical,
        "repeat_stop_turns": cfg.repeat_stop_turns, "keyframe_size": 0})


def run_episode(episode: Any, policy: Any, env: Any, cfg: EvalConfig,
                keyframes: list[np.ndarray] | None = None) -> dict[str, Any]:
    """Fly one episode closed loop through the navigator's `EpisodeController`, on a simulated
    clock that each primitive advances by its duration; returns env metrics plus decisions.

    Each decision records the keyframe indices it was shown; pass a list as `keyframes` to get
    the keyframes themselves (DAgger stores them). When the loop ends the episode (the policy's
    stop, the repetition rule, failed decisions) the drone stops where it is, as AirVLN's stop.
    """
    obs = env.reset(episode)
    seen = (lambda rgb: np.zeros_like(rgb)) if cfg.blind else (lambda rgb: rgb)
    controller = EpisodeController(settings_for(cfg), InlineDecider(policy),
                                   on_keyframe=None if keyframes is None else keyframes.append)
    t = SIM_T0
    controller.on_odom(Pose(*obs.position, obs.yaw))
    controller.start(DEAF_INSTRUCTION if cfg.deaf else episode.instruction, t)
    controller.on_frame(seen(obs.rgb), t, t)
    decisions: list[Decision] = []
    for _ in range(20 * (cfg.max_steps + 1) * (cfg.max_decision_retries + 2)):  # a bound, never reached
        decisions += controller.tick(t).decisions
        if not controller.active:
            break
        if controller.phase is not Phase.MOVING:
            continue  # a retry: the next tick decides again
        for primitive, end in controller.primitive_ends():
            obs = env.step(primitive)
            controller.on_odom(Pose(*obs.position, obs.yaw))
            if obs.done:
                break
            controller.on_frame(seen(obs.rgb), end, end)  # a keyframe only without keyframe selection
        if obs.done:  # collided, or the env's step budget is spent
            break
        t = controller.motion_end + 1e-6  # past the plan's end despite float sums
        controller.on_frame(seen(obs.rgb), t, t)
    else:
        raise RuntimeError(f"episode {episode.episode_id}: the episode loop did not finish")
    status = controller.status
    forced = "" if obs.done or status.reason == POLICY_STOP else status.reason
    out_of_steps = obs.done
    if not obs.done:
        obs = env.step("stop")
    result = dict(env.metrics())
    ended = ("collision" if result.get("collision") else "step budget" if out_of_steps
             else "forced stop" if forced else "stop")
    result.update(episode_id=episode.episode_id, instruction=episode.instruction, difficulty=episode.difficulty,
                  decisions=len(decisions), parse_failures=status.counters.parse_failures, forced_stop=forced,
                  ended=ended,
                  actions=[{"text": d.text, "primitives": list(d.primitives), "frames": list(d.frames),
                            "previous": list(d.previous)} for d in decisions],
                  path=[list(p) for p in env.path])
    return result


# Worker state: one policy factory per process, built by the pool initializer.
_WORKER: dict[str, Any] = {}


def _init_worker(spec: str, cfg: EvalConfig, threads: int) -> None:
    import torch

    torch.set_num_threads(threads)
    _WORKER.update(factory=flying_factory(spec, cfg), cfg=cfg, env=make_env(cfg))


def make_env(cfg: EvalConfig) -> Any:
    """The environment episodes are flown in: `NavEnv` (one per worker: it caches a renderer per
    scene, the slow part of a reset) or `AirSimEnv` on the configured server."""
    from sim_bridge.env import NavEnv

    if cfg.env == "sim":
        return NavEnv(split=cfg.split, max_steps=cfg.max_steps, image_size=cfg.image_size, space=cfg.space)
    from sim_bridge.airsim_env import AirSimEnv
    from sim_bridge.airsim_rpc import AirSimClient

    host, _, port = cfg.airsim.rpartition(":")
    return AirSimEnv(AirSimClient(host or "127.0.0.1", int(port)), cfg.airsim_vehicle, cfg.airsim_camera,
                     cfg.airsim_channel_order, cfg.max_steps, cfg.space)


def load_episodes(cfg: EvalConfig) -> list[Any]:
    """`cfg.episodes` episodes: generated for our city, or the first ones of `cfg.episodes_file`."""
    if cfg.env == "airsim":
        from sim_bridge.airsim_env import load_aerialvln_episodes

        episodes = load_aerialvln_episodes(cfg.episodes_file, cfg.episode_frame)
        chosen = [e for e in episodes if not cfg.scene_id or str(e.scene_id) == cfg.scene_id][:cfg.episodes]
        if not chosen:
            raise EvalError(f"{cfg.episodes_file} has no episodes of scene_id {cfg.scene_id!r}")
        return chosen
    from sim_bridge.episodes import generate_episodes

    return generate_episodes(cfg.split, cfg.episodes, cfg.seed, space=cfg.space)


def _worker_episode(job: tuple[int, Any]) -> dict[str, Any]:
    index, episode = job
    cfg: EvalConfig = _WORKER["cfg"]
    env = _WORKER["env"]
    # Per-episode seeds keep stochastic baselines independent of the worker count.
    policy = _WORKER["factory"](env, cfg.seed * 100_003 + index)
    return run_episode(episode, policy, env, cfg)


def evaluate(spec: str, cfg: EvalConfig, out_dir: str | Path, workers: int = 1,
             plots: bool = False, threads_per_worker: int = 1) -> dict[str, Any]:
    """Evaluate `spec` on `cfg.episodes` episodes of `cfg.split`; writes metrics.json/.md and episodes/."""
    out = Path(out_dir)
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    episodes = load_episodes(cfg)
    if cfg.env == "airsim":
        workers = 1  # one simulator, one vehicle
    finished = pool_map(_worker_episode, list(enumerate(episodes)), workers, _init_worker,
                        (spec, cfg, threads_per_worker), desc=f"eval {spec} {cfg.split}", unit="ep")
    for result in finished:
        (out / "episodes" / f"{result['episode_id']}.json").write_text(json.dumps(result, indent=1))
    if plots:
        _plot_episodes(episodes, finished, out / "plots")
    summary = summarize(spec, cfg, finished)
    (out / "metrics.json").write_text(json.dumps(summary, indent=2))
    (out / "metrics.md").write_text(metrics_markdown(with_levels(summary)))
    return summary


def stepwise_accuracy(spec: str, cfg: EvalConfig, max_merge: int = 3) -> dict[str, Any]:
    """Per-step action accuracy on the expert's own states (teacher forcing): at every merged
    reference step the policy sees the reference keyframes so far and is scored against the
    merged reference action. Closed-loop success far below this number means covariate shift.
    `transitions` scores only the decisions whose label changes the action just flown
    (`changes_action`: ending a climb, a turn or a leg, the stop), which closed loop rests on.
    A policy that says what it sees first (`data.sight`) is scored on the action after it, and its
    sight sentences against the reference's (`sight`: exact, and where the landmark is); with
    `cfg.given_sight` it is told the reference's sight instead (its answer starts with it), which
    scores its actions given perfect perception. A parts policy (`processor.parts`) is told the
    reference's part at each step and its "Done." is scored against the reference's (`done`:
    right at the steps that end a part and at the others)."""
    from aeroact_ros.actions import LABEL_PREFIX, changes_action, merge_actions
    from sim_bridge.env import NavEnv
    from sim_bridge.episodes import generate_episodes, segment_at
    from sim_bridge.export import renderer_for
    from sim_bridge.sights import sight_text

    env = NavEnv(split=cfg.split, image_size=cfg.image_size, space=cfg.space)
    make_policy = policy_factory(spec, cfg)
    hits: dict[str, list[tuple[bool, bool]]] = {}
    confusion: dict[str, Counter[str]] = {}
    moved: dict[str, list[tuple[bool, bool]]] = {}
    sights: list[tuple[bool, bool, bool]] = []
    misnamed: Counter[str] = Counter()
    dones: dict[bool, list[bool]] = {True: [], False: []}
    for index, episode in enumerate(tqdm(generate_episodes(cfg.split, cfg.episodes, cfg.seed, space=cfg.space),
                                         desc=f"stepwise {spec} {cfg.split}", unit="ep")):
        env.reset(episode)
        policy = make_policy(env, cfg.seed * 100_003 + index)
        render = env.renderer(episode.scene_seed).render
        instruction = DEAF_INSTRUCTION if cfg.deaf else episode.instruction
        steps = merge_actions(list(episode.actions), max_merge=max_merge)
        pointers = part_pointers(episode, steps) if getattr(getattr(policy, "processor", None), "parts", False) else None
        keyframes = [render(np.array(episode.reference_path[i]), episode.reference_yaw[i])
                     for i in ([m.start for m in steps] if cfg.keyframe_selection else range(len(episode.actions)))]
        for t, step in enumerate(steps):
            # The privileged expert reads the UAV state, so put the UAV where the reference is.
            env.uav.state.position[:] = episode.reference_path[step.start]
            env.uav.state.yaw = episode.reference_yaw[step.start]
            pool = range(t + 1) if cfg.keyframe_selection else range(step.start + 1)
            frames = [np.zeros_like(keyframes[i]) if cfg.blind else keyframes[i]
                      for i in select_history(pool, cfg.history, cfg.num_frames)]
            previous = [m.text for m in steps[:t]]

            def truth() -> str:  # the reference's sight: only a sight policy's decisions need it
                # read at the model's frame size, as the export's sights.json it learnt from
                size = getattr(getattr(policy, "processor", None), "image_size", cfg.image_size)
                return sight_text(renderer_for(episode.scene_seed, size), env.scene,
                                  np.array(episode.reference_path[step.start]), episode.reference_yaw[step.start],
                                  segment_at(episode, step.start).landmark)

            told_part = {} if pointers is None else {"part": pointers[t][0]}
            said, _, action = (told(policy, frames, instruction, previous, lambda _: truth(), **told_part)
                               if cfg.given_sight
                               else policy.decide(frames, instruction, previous, **told_part)).strip().rpartition(LABEL_PREFIX)
            text = LABEL_PREFIX + action if _ else action
            if pointers is not None:
                dones[pointers[t][1]].append(said.startswith(DONE) == pointers[t][1])
                said = said.removeprefix(DONE)
            said = NOTE.sub("", said)  # a climb note after the sight is not part of it
            if said.strip() and not cfg.given_sight:
                sights.append(sight_match(said.strip(), truth()))
                if not sights[-1][1]:
                    misnamed[wrong_name(said.strip(), episode)] += 1
            try:
                first = parse_action(text, cfg.space, cfg.max_primitives)[0].name
            except ActionParseError:
                first = None
            # exact: the merged label; kind: the same primitive (forward 10 for forward 15 counts)
            hits.setdefault(step.name, []).append((text == step.text, first == step.name))
            if changes_action(previous, step.text, cfg.space):
                moved.setdefault(step.name, []).append(hits[step.name][-1])
            confusion.setdefault(step.name, Counter())[first or "unparsed"] += 1
    every = [h for v in hits.values() for h in v]

    def rates(v: list[tuple[bool, bool]]) -> dict[str, float]:
        return {"n": len(v), "exact": 100.0 * float(np.mean([e for e, _ in v])),
                "kind": 100.0 * float(np.mean([k for _, k in v]))}

    return {"policy": spec, "split": cfg.split, "episodes": cfg.episodes, "decisions": len(every),
            **{f"{k}_accuracy": v for k, v in rates(every).items() if k != "n"},
            "by_action": {k: {**rates(v), "predicted": dict(confusion[k].most_common())} for k, v in sorted(hits.items())},
            "transitions": {**rates([h for v in moved.values() for h in v]),
                            "by_action": {k: rates(v) for k, v in sorted(moved.items())}},
            **({"sight": {"n": len(sights), **{k: 100.0 * float(np.mean([s[i] for s in sights]))
                                               for i, k in enumerate(("exact", "name", "where"))},
                          "wrong_name": {k: 100.0 * v / len(sights) for k, v in misnamed.most_common()}}}
               if sights else {}),
            **({"done": {"at_part_ends": {"n": len(dones[True]), "right": 100.0 * float(np.mean(dones[True] or [0]))},
                         "elsewhere": {"n": len(dones[False]), "right": 100.0 * float(np.mean(dones[False] or [0]))}}}
               if dones[True] or dones[False] else {}),
            "blind": cfg.blind, "deaf": cfg.deaf, "given_sight": cfg.given_sight}


def sight_match(said: str, truth: str) -> tuple[bool, bool, bool]:
    """(the whole sight sentence is the reference's, the landmark it names is, the landmark and
    where it is, up to the comma, are)."""
    got, ref = sight_parts(said), sight_parts(truth)
    return said == truth, got is not None and ref is not None and got[0] == ref[0], got is not None and got == ref


def wrong_name(said: str, episode: Any) -> str:
    """What a sight that names the wrong landmark names instead."""
    name = (sight_parts(said) or (said,))[0].lower()
    if name in (s.landmark.lower() for s in episode.sub_instructions):
        return "another segment's landmark"
    return "named in the instruction, no segment's" if name in episode.instruction.lower() else "not in the instruction"


def told(policy: Any, frames: Sequence[np.ndarray], instruction: str, previous: Sequence[str],
         sight: Callable[[int], str], part: int | None = None) -> str:
    """A sight checkpoint's decision when its answer is made to start with `sight(p)`, p the part it
    flies (`AeroActPolicy.decide`'s `told_sight`)."""
    if not getattr(getattr(policy, "processor", None), "sight", False):
        raise EvalError("--given-sight scores an AeroAct checkpoint trained with data.sight: this policy writes no sights")
    return policy.decide(frames, instruction, previous, part=part, told_sight=sight)


def spatial_accuracy(spec: str, cfg: EvalConfig) -> dict[str, Any]:
    """Exact-answer accuracy of an AeroAct checkpoint on the simulator's spatial QA of `cfg.split`
    episodes (at their reference frames), by question kind: the perception navigation rests on."""
    from aeroact_ros.policy import AeroActPolicy, load_policy
    from sim_bridge.episodes import generate_episodes

    policy = load_policy(spec) if checkpoint_dir(spec) is not None else None
    if not isinstance(policy, AeroActPolicy):
        raise EvalError(f"--spatial-qa needs an AeroAct checkpoint ('embedded' or its directory), not {spec!r}")
    episodes = tqdm(generate_episodes(cfg.split, cfg.episodes, cfg.seed, space=cfg.space),
                    desc=f"spatial QA {spec} {cfg.split}", unit="ep")
    return {"policy": spec, "split": cfg.split, "episodes": cfg.episodes,
            **spatial_scores(policy.model, policy.processor, episodes, cfg), "blind": cfg.blind}


def spatial_scores(model: Any, processor: Any, episodes: Iterable[Any], cfg: EvalConfig) -> dict[str, Any]:
    """{questions, accuracy, by_kind: {kind: {n, accuracy}}} of `model` answering the spatial QA
    of `episodes` at their reference frames (blacked out with `cfg.blind`)."""
    from aeroact_ros.policy.decoding import answer
    from aeroact_ros.prompts import spatial_prompt
    from sim_bridge.env import NavEnv

    env = NavEnv(split=cfg.split, image_size=cfg.image_size, space=cfg.space)
    hits: dict[str, list[bool]] = {}
    for episode in episodes:
        render = env.renderer(episode.scene_seed).render
        for q in episode.qa:
            frame = render(np.array(episode.reference_path[q["frame"]]), episode.reference_yaw[q["frame"]])
            frames = [np.zeros_like(frame) if cfg.blind else frame]
            text = answer(model, processor, frames, spatial_prompt(q["question"]))
            hits.setdefault(q["kind"], []).append(text.strip() == q["answer"])
    every = [h for v in hits.values() for h in v]
    return {"questions": len(every), "accuracy": 100.0 * float(np.mean(every)) if every else 0.0,
            "by_kind": {k: {"n": len(v), "accuracy": 100.0 * float(np.mean(v))} for k, v in sorted(hits.items())}}


def turn_word_answers(model: Any, processor: Any, instruction: str) -> tuple[bool, bool | None]:
    """Whether an AeroAct model answers the text-only turn-word task (`data.turns`) right on
    `instruction`: (all turns in order, the first turn; None when it names no turn)."""
    from aeroact_ros.policy.decoding import answer
    from aeroact_ros.prompts import turns_prompt
    from aeroact_ros.training.dataset import turn_answers

    listed, each = turn_answers(instruction)
    in_order = answer(model, processor, [], turns_prompt(instruction)).strip() == listed
    first = answer(model, processor, [], turns_prompt(instruction, 0)).strip() == each[0] if each else None
    return in_order, first


#: How an episode ends (`ended` of each result): the policy said stop, it collided, the loop forced
#: a stop (repetition rule, step limit, failed decisions), or the simulator's step budget ran out.
ENDINGS = ("stop", "collision", "forced stop", "step budget")


def summarize(spec: str, cfg: EvalConfig, results: Sequence[dict[str, Any]]) -> dict[str, Any]:
    metric_keys = ("ne", "success", "oracle_success", "ndtw", "sdtw", "spl", "path_length", "collision")
    rows = [{k: r[k] for k in metric_keys if k in r} for r in results]
    summary = aggregate(rows)
    summary["by_difficulty"] = aggregate_by_difficulty(rows, [r["difficulty"] for r in results])
    if all("airvln" in r for r in results) and results:  # AirSimEnv: AirVLN's convention beside ours
        summary["airvln_compat"] = aggregate([r["airvln"] for r in results])
    decisions = sum(r["decisions"] for r in results)
    summary.update(
        episodes=len(results),
        policy=f"{spec} ({', '.join(options)})" if (options := [o for o in (cfg.quantize, cfg.decoding) if o]) else spec,
        split=cfg.split,
        seed=cfg.seed,
        parse_failures=sum(r["parse_failures"] for r in results),
        parse_failure_rate=100.0 * sum(r["parse_failures"] for r in results) / max(1, decisions),
        mean_steps=float(np.mean([r.get("steps", 0) for r in results])),
        # How episodes end says what a low SR is made of: a policy that never stops, or one that flies into things.
        endings={e: sum(r["ended"] == e for r in results) for e in ENDINGS},
        config=asdict(cfg),
    )
    return summary


TABLE_COLUMNS = (("sr", "SR↑"), ("osr", "OSR↑"), ("ne", "NE↓"), ("ndtw", "nDTW↑"),
                 ("sdtw", "SDTW↑"), ("spl", "SPL↑"), ("collision_rate", "Coll.↓"))


def with_levels(summary: dict[str, Any]) -> list[dict[str, Any]]:
    """The summary's row followed by one row per difficulty level."""
    return [summary] + [{**v, "policy": f"{summary['policy']} · {level}", "split": summary["split"]}
                        for level, v in summary.get("by_difficulty", {}).items()]


def metrics_markdown(rows: Sequence[dict[str, Any]], label_key: str = "policy") -> str:
    """A markdown table, one row per summary (rates in percent, NE in metres)."""
    head = "| " + " | ".join([label_key, "split", "episodes"] + [t for _, t in TABLE_COLUMNS]) + " |"
    sep = "|" + "---|" * (3 + len(TABLE_COLUMNS))
    lines = [head, sep]
    for r in rows:
        cells = [str(r.get(label_key, "")), str(r.get("split", "")), str(r.get("episodes", ""))]
        cells += [f"{float(r[k]):.1f}" if k in r else "–" for k, _ in TABLE_COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _plot_episodes(episodes: Sequence[Any], results: Sequence[dict[str, Any]], out: Path) -> None:
    from sim_bridge.plot import plot_episode_record

    by_id = {e.episode_id: e for e in episodes}
    for r in tqdm(results, desc="plots", unit="ep"):
        plot_episode_record(by_id[r["episode_id"]], r["path"], out / f"{r['episode_id']}.png")


def load_eval_config(path: str | Path | None) -> EvalConfig:
    path = Path(path) if path else DEFAULT_CONFIG
    if not path.is_file():
        raise EvalError(f"eval config {path} not found")
    return config_from_dict(EvalConfig, yaml.safe_load(path.read_text()), str(path), EvalError)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="aeroact-eval",
        description="Closed-loop evaluation of a policy in the AeroAct simulator "
                    "(NE, SR, OSR, nDTW, SDTW, SPL, collision rate).")
    p.add_argument("--policy", required=True,
                   help='"embedded", a model directory, "expert", "random" or "action-sampling"')
    p.add_argument("--config", default=None, help=f"eval YAML (default {DEFAULT_CONFIG})")
    p.add_argument("--split", help="train | val_seen | val_unseen")
    p.add_argument("--episodes", type=int, help="number of episodes")
    p.add_argument("--seed", type=int, help="episode generation seed")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes")
    p.add_argument("--threads", type=int, default=1, help="torch threads per worker")
    p.add_argument("--plots", action="store_true", help="write a top-down plot per episode")
    p.add_argument("--fallback", choices=FALLBACKS, help="what unparseable output does")
    p.add_argument("--label-counts", help="training label distribution for action-sampling (a PROVENANCE.json "
                                          "or {label: count} JSON; default: the embedded model's)")
    p.add_argument("--max-steps", type=int, help="step budget per episode")
    p.add_argument("--quantize", choices=["int8"], help="quantize a model policy (int8: CPU dynamic, Linear layers)")
    p.add_argument("--decoding", choices=DECODINGS,
                   help="a model policy's decoding: constrained (its answers' grammar: the embedded model's "
                        "default) or free greedy (default: the policy's own)")
    p.add_argument("--blind", action="store_true", help="black out the frames the policy sees (input ablation)")
    p.add_argument("--deaf", action="store_true", help=f"replace the instruction with {DEAF_INSTRUCTION!r}")
    p.add_argument("--given-sight", action="store_true",
                   help="a checkpoint trained with data.sight: tell it what the frame shows, so its actions are "
                        "scored with perfect perception. With --stepwise the reference's sight starts its answer; "
                        "flying (a data.parts checkpoint too), the sight of its own frame of the landmark of the "
                        "part its pointer is at")
    p.add_argument("--no-sight-tracker", action="store_true",
                   help="a sight-head checkpoint: give the model each frame's head sentence as it is, unchecked "
                        "against the other headings of the spot (the tracker of aeroact_ros/policy/sight_tracker.py)")
    p.add_argument("--no-clearance-head", action="store_true",
                   help="a checkpoint with a clearance head: fly its forward moves as the model says, without the "
                        "climb the head makes of a move into what it sees (aeroact_ros/policy/clearance_head.py)")
    p.add_argument("--no-height-cap", action="store_true",
                   help="a checkpoint whose prompt says how far the part's stated height is: fly its climbs and "
                        "descents as the model says, also past that height (AeroActPolicy._capped)")
    p.add_argument("--given-clearance", action="store_true",
                   help="closed loop, our simulator: a forward move into an obstacle the true depth shows within its "
                        "distance is flown as one ascend instead (a bound on avoiding obstacles by sight)")
    p.add_argument("--oracle-grid", type=int, metavar="G",
                   help="perception-oracle: see each frame as G x G cells, one point each and one per named landmark shown, as a "
                        "vision tower's patch tokens at best (6: the embedded model's 16 px patches of 96 px)")
    p.add_argument("--oracle-cover", type=float, metavar="F",
                   help="with --oracle-grid or --oracle-tower: a cell shows a named landmark that covers at least this "
                        "share of it, at the landmark's own depth there (default 0.5; 0: any pixel, --oracle-grid only)")
    p.add_argument("--oracle-tower", metavar="HEAD",
                   help="perception-oracle: see each frame through a trained tower's patch tokens, read by the dense "
                        "head saved with `python -m aeroact_ros.training.vision_pretrain --save-head HEAD`")
    p.add_argument("--teacher-sight", metavar="DIR",
                   help="sight-teacher: read each frame's sight with the sight head saved beside checkpoint DIR "
                        "(e.g. embedded) instead of the true sentence: how far the rule gets on a learnt head's sights")
    p.add_argument("--env", choices=ENVS, help="sim: our city (default) | airsim: an AirSim server such as "
                                               "AerialVLN's, flying the episodes of --episodes-file")
    p.add_argument("--episodes-file", help="--env airsim: an AerialVLN episode JSON ({'episodes': [...]})")
    p.add_argument("--episode-frame", choices=EPISODE_FRAMES,
                   help="coordinates of --episodes-file: ned (AerialVLN's files, default) | enu (aeroact-sim-export's)")
    p.add_argument("--scene-id", help="--env airsim: only the episodes of this scene_id (the scene the server has open)")
    p.add_argument("--airsim", help="AirSim RPC server host:port (default 127.0.0.1:41451)")
    p.add_argument("--airsim-vehicle", help="vehicle name (default Drone_1, as AerialVLN)")
    p.add_argument("--airsim-camera", help="camera name (default front_0, as AerialVLN)")
    p.add_argument("--airsim-channel-order", choices=CHANNEL_ORDERS,
                   help="byte order of uncompressed Scene images (default bgr; builds differ: check a frame)")
    p.add_argument("--stepwise", action="store_true",
                   help="instead of flying, score each decision on the expert's reference states "
                        "(per-step action accuracy, by action kind); writes stepwise.json")
    p.add_argument("--spatial-qa", action="store_true",
                   help="instead of flying, answer the episodes' spatial questions (AeroAct checkpoints "
                        "only; accuracy by question kind); writes spatial_qa.json")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        base = load_eval_config(args.config)
        cfg = config_from_training(base, read_provenance(args.policy))
        cli = {"split": args.split, "episodes": args.episodes, "seed": args.seed,
               "fallback": args.fallback, "label_counts": args.label_counts, "max_steps": args.max_steps,
               "quantize": args.quantize, "decoding": args.decoding, "blind": args.blind or None, "deaf": args.deaf or None,
               "given_sight": args.given_sight or None, "given_clearance": args.given_clearance or None,
               "sight_tracker": False if args.no_sight_tracker else None,
               "clearance": False if args.no_clearance_head else None,
               "height_cap": False if args.no_height_cap else None,
               "oracle_grid": args.oracle_grid, "oracle_cover": args.oracle_cover, "oracle_tower": args.oracle_tower,
               "teacher_sight": args.teacher_sight,
               "env": args.env, "episodes_file": args.episodes_file, "episode_frame": args.episode_frame,
               "scene_id": args.scene_id, "airsim": args.airsim, "airsim_vehicle": args.airsim_vehicle,
               "airsim_camera": args.airsim_camera,
               "airsim_channel_order": args.airsim_channel_order}
        cfg = replace(cfg, **{k: v for k, v in cli.items() if v is not None})
        if args.stepwise or args.spatial_qa:
            report, name = ((stepwise_accuracy(args.policy, cfg), "stepwise.json") if args.stepwise
                            else (spatial_accuracy(args.policy, cfg), "spatial_qa.json"))
            Path(args.out).mkdir(parents=True, exist_ok=True)
            (Path(args.out) / name).write_text(json.dumps(report, indent=2))
            print(json.dumps(report, indent=2))
            return 0
        summary = evaluate(args.policy, cfg, args.out, args.workers, args.plots, args.threads)
    except (EvalError, BaselineError, EnvError, FileNotFoundError) as exc:  # EnvError: also AirSimError
        raise SystemExit(f"aeroact-eval: {exc}") from exc
    print(metrics_markdown(with_levels(summary)), end="")
    print("ended by: " + ", ".join(f"{e} {n}" for e, n in summary["endings"].items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
