"""Weighted multi-task SFT of AeroAct (`aeroact-train`), on the transformers Trainer.

Loss (paper, Eq. final_loss): L = 1/|B| sum_u W(u) * CE(y_u, z_u), CE the mean token
cross-entropy of sample u's answer and W(u) = w(a_t) / lambda_sp / lambda_tr by task.
The Trainer gives the cosine schedule with warm-up, checkpoints, `--resume`, the progress bar,
and multi-GPU runs: the same command works under `torchrun` / `accelerate launch`, and
`train.deepspeed: config/deepspeed_zero3.json` switches on ZeRO-3 as the paper trained.

One run: export simulator episodes (or reuse an export), build the samples, train the
tokenizer on their texts, train the model, save it (safetensors) with PROVENANCE.json.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import subprocess
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
import yaml

from aeroact_ros.policy import PROVENANCE
from aeroact_ros.policy.cache import FrozenTowerCache
from aeroact_ros.policy.sight_head import HEAD_CONFIG, HEAD_FILE
from aeroact_ros.policy.tokenizer import TokenizerError
from aeroact_ros.training.dagger import DaggerConfig, collect_round, dagger_samples, select_round
from aeroact_ros.training.dataset import (
    AeroActDataset,
    BuiltDataset,
    DataConfig,
    FrameStore,
    DatasetError,
    build_samples,
    config_from_dict,
    weigh,
)
from aeroact_ros.training.vision_pretrain import VisionConfig, pretrain_vision

REPO_ROOT = Path(__file__).resolve().parents[2]
TOKENIZER_DIR = "tokenizer"


class TrainConfigError(ValueError):
    """The training config is incomplete or inconsistent."""


@dataclass(frozen=True)
class ExportConfig:
    """Which simulator episodes to train on; an existing export at `dir` is reused."""

    dir: str = "data/sim_train"
    split: str = "train"
    episodes: int = 200
    seed: int = 0
    image_size: int = 96
    workers: int = 2  # export processes
    recovery: int = 0  # > 0: also train on that many recovery flights per episode, exported to <dir>-recovery
    # Navigate like the sight teacher: navigation samples come from its flights (<dir>-teacher), not
    # the expert's demonstrations, whose labels the learner's inputs do not decide; the auxiliary
    # tasks still come from the demonstrations.
    teacher: bool = False


@dataclass(frozen=True)
class OptimConfig:
    """Optimisation and bookkeeping (the `train:` section)."""

    output_dir: str = "aeroact_ros/policy/embedded"
    work_dir: str = "runs/embedded"  # checkpoints and logs; --resume continues from here
    learning_rate: float = 2e-5  # the paper's fine-tuning lr; from-scratch wants ~1e-3
    epochs: float = 1.0
    max_steps: int = -1  # > 0 overrides epochs; 0: no behaviour cloning (DAgger rounds on init_from as it is)
    batch_size: int = 8
    grad_accum: int = 1
    warmup_ratio: float = 0.03
    weight_decay: float = 0.0
    max_grad_norm: float = 1.0
    logging_steps: int = 10
    save_steps: int = 200
    save_total_limit: int = 2
    num_threads: int = 2
    dataloader_workers: int = 0
    deepspeed: str | None = None  # path to a DeepSpeed JSON (config/deepspeed_zero3.json)
    bf16: bool = False
    seed: int = 0
    init_from: str | None = None  # fine-tune this model (dir, "embedded" or a training YAML) instead of a fresh one


@dataclass(frozen=True)
class RunConfig:
    export: ExportConfig
    data: DataConfig
    optim: OptimConfig
    model: dict[str, Any]  # preset + overrides for aeroact_ros.policy config_for_tokenizer
    tokenizer: dict[str, Any]  # build_tokenizer keyword arguments
    dagger: DaggerConfig = DaggerConfig()
    vision: VisionConfig = VisionConfig()

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunConfig:
        unknown = set(d) - {"export", "data", "train", "model", "tokenizer", "dagger", "vision"}
        if unknown:
            raise TrainConfigError(f"unknown top-level config keys {sorted(unknown)}")
        run = cls(
            export=config_from_dict(ExportConfig, d.get("export"), "export:", TrainConfigError),
            data=config_from_dict(DataConfig, d.get("data"), "data:", TrainConfigError),
            optim=config_from_dict(OptimConfig, d.get("train"), "train:", TrainConfigError),
            model=dict(d.get("model") or {}),
            tokenizer=dict(d.get("tokenizer") or {}),
            dagger=config_from_dict(DaggerConfig, d.get("dagger"), "dagger:", TrainConfigError),
            vision=config_from_dict(VisionConfig, d.get("vision"), "vision:", TrainConfigError),
        )
        if run.optim.max_steps == 0 and not (run.optim.init_from and run.dagger.rounds):
            raise TrainConfigError("train.max_steps: 0 (no behaviour cloning) needs train.init_from and dagger.rounds >= 1")
        sighted = run.data.sight and run.data.parts and not (run.data.landmarks or run.data.climb_note)
        if run.dagger.rounds and run.dagger.teacher == "sight" and not sighted:
            raise TrainConfigError("dagger.teacher: sight labels a sight model's parts: it needs data.sight and "
                                   "data.parts, and writes no landmark words or climb notes (data.landmarks, data.climb_note)")
        if (run.data.sight or run.data.landmarks or run.data.parts) and run.dagger.rounds and run.dagger.teacher == "expert":
            raise TrainConfigError("data.sight, data.landmarks or data.parts with dagger.rounds >= 1: the expert's "
                                   "relabelled states carry no sights and no part of the route; relabel with "
                                   "dagger.teacher: sight, or train with one or the other")
        if run.data.part_odometry and not run.data.parts:
            raise TrainConfigError("data.part_odometry counts the climb since the part began: it needs data.parts")
        if run.data.takeoff_height is not None and not run.data.part_odometry:
            raise TrainConfigError("data.takeoff_height says how far the part's climb is from its stated height: "
                                   "it needs data.part_odometry")
        return run

    def to_dict(self) -> dict[str, Any]:
        return {"export": asdict(self.export), "data": asdict(self.data), "train": asdict(self.optim),
                "model": self.model, "tokenizer": self.tokenizer, "dagger": asdict(self.dagger),
                "vision": asdict(self.vision)}


def apply_overrides(config: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """`section.key=value` overrides (value parsed as YAML), as the ablations use them."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in config.items()}
    for item in overrides:
        key, sep, value = item.partition("=")
        section, dot, field = key.partition(".")
        if not sep or not dot or not field:
            raise TrainConfigError(f"override {item!r} is not section.key=value")
        out.setdefault(section, {})[field] = yaml.safe_load(value)
    return out


def load_config(path: str | Path, overrides: Sequence[str] = ()) -> RunConfig:
    try:
        raw = yaml.safe_load(Path(path).read_text()) or {}
    except OSError as exc:
        raise TrainConfigError(f"cannot read config {path}: {exc}") from exc
    return RunConfig.from_dict(apply_overrides(raw, overrides))


def weighted_causal_lm_loss(logits: torch.Tensor, labels: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """mean_u W(u) * mean_token CE_u over the supervised (label != -100) tokens of each sample.

    logits (B, L, V) predict the next token, so they are compared with labels shifted by one.
    A sample without supervised tokens contributes 0 (its CE is defined as 0).
    """
    shift_logits = logits[:, :-1].float()
    shift_labels = labels[:, 1:]
    token_ce = F.cross_entropy(shift_logits.reshape(-1, shift_logits.shape[-1]), shift_labels.reshape(-1),
                               ignore_index=-100, reduction="none").view(shift_labels.shape)
    mask = (shift_labels != -100).to(token_ce.dtype)
    per_sample = (token_ce * mask).sum(1) / mask.sum(1).clamp(min=1.0)
    return (per_sample * weights.to(per_sample.dtype)).mean()


def _trainer_class() -> type:
    from transformers import Trainer

    class WeightedTrainer(Trainer):
        """Trainer whose loss is the paper's per-sample weighted CE."""

        # compute_loss returns a per-batch mean: the Trainer divides it by the accumulation steps.
        loss_is_scaled_for_ga = False

        def compute_loss(self, model: Any, inputs: dict[str, Any], return_outputs: bool = False,
                         num_items_in_batch: Any = None) -> Any:
            weights = inputs.pop("weight")
            labels = inputs.pop("labels")
            outputs = model(**inputs)
            loss = weighted_causal_lm_loss(outputs.logits, labels, weights)
            return (loss, outputs) if return_outputs else loss

    return WeightedTrainer


EXPORT_MARKER = "EXPORT.json"


def ensure_export(cfg: ExportConfig, sights: bool = False) -> Path:
    """Export simulator episodes with a fixed seed unless `cfg.dir` already holds that split.

    Our exports leave EXPORT.json with their settings: reusing one made with other settings is
    refused rather than silently training on the wrong data. A directory without the marker
    (real AerialVLN data, a hand-made set) is used as it is. With `sights` (a `data.sight` or
    `data.landmarks` run), one of ours without a pixel sights.json (made before it existed, or with
    the older geometric sights) gets one, without its frames being written again.
    """
    out = resolve(cfg.dir)
    marker = out / EXPORT_MARKER
    # recovery 0 and teacher False are left out: exports made before they existed stay valid.
    settings = {k: v for k, v in asdict(cfg).items()
                if k not in ("dir", "workers") and (k not in ("recovery", "teacher") or v)}
    if (out / f"{cfg.split}.json").is_file():
        if marker.is_file() and json.loads(marker.read_text()).get(cfg.split) != settings:
            raise TrainConfigError(f"{out} was exported with {marker.read_text().strip()}, not {settings}; "
                                   "delete it or point export.dir elsewhere")
        if sights and marker.is_file():
            from sim_bridge.export import export_sights, read_sights

            if not read_sights(out):
                if cfg.recovery or cfg.teacher:
                    raise TrainConfigError(f"{out} holds flights whose sights are missing or of an older source; "
                                           "they are written with the flights: delete it to export it again")
                export_sights(cfg.split, cfg.episodes, out, seed=cfg.seed, workers=cfg.workers)
        return out
    from sim_bridge.export import export

    export(cfg.split, cfg.episodes, out, seed=cfg.seed, workers=cfg.workers, image_size=cfg.image_size,
           recovery=cfg.recovery, teacher=cfg.teacher)
    previous = json.loads(marker.read_text()) if marker.is_file() else {}
    marker.write_text(json.dumps({**previous, cfg.split: settings}, indent=2) + "\n")
    return out


def resolve(path: str | Path) -> Path:
    """Relative config paths are relative to the repository root, not the caller's cwd."""
    p = Path(path)
    return p if p.is_absolute() else REPO_ROOT / p


def build_training_set(cfg: RunConfig) -> tuple[Path, list[Any], BuiltDataset]:
    """The export directory, its episode records and the sample mixture built from them."""
    from sim_bridge.export import load_dataset

    sights = cfg.data.sight or cfg.data.landmarks
    data_dir = ensure_export(replace(cfg.export, recovery=0, teacher=False), sights=sights)
    records = load_dataset(data_dir, cfg.export.split)
    if not records:
        raise TrainConfigError(f"{data_dir} holds no {cfg.export.split} episodes")
    # Navigation samples of the expert's way back from injected mistakes, and of the sight
    # teacher's flights (instead of the expert's), each exported beside the demonstrations.
    flown = []
    for kind, wanted in (("recovery", cfg.export.recovery), ("teacher", cfg.export.teacher)):
        if wanted:
            flown += load_dataset(ensure_export(flights_export(cfg.export, kind), sights=sights), cfg.export.split)
    return data_dir, records + flown, build_samples(records, cfg.data, flown, navigate=not cfg.export.teacher)


def flights_dir(cfg: ExportConfig, kind: str) -> str:
    """Where an export's recovery or teacher flights go: beside it, as <dir>-<kind>."""
    return f"{cfg.dir.rstrip('/')}-{kind}"


def flights_export(cfg: ExportConfig, kind: str) -> ExportConfig:
    """The export of `cfg`'s flights of `kind` ("recovery" or "teacher"): in `flights_dir`, that kind only."""
    return replace(cfg, dir=flights_dir(cfg, kind), recovery=cfg.recovery if kind == "recovery" else 0,
                   teacher=kind == "teacher")


def corpus(built: BuiltDataset) -> list[str]:
    """Distinct prompt and answer texts: what the tokenizer must encode well."""
    return sorted({s.prompt for s in built.samples} | {s.target for s in built.samples})


def _tokenizer(cfg: RunConfig, built: BuiltDataset, work_dir: Path, resume: bool) -> Any:
    """Train the tokenizer, or reuse the run's saved one so a resumed run keeps its vocabulary."""
    from transformers import AutoTokenizer

    from aeroact_ros.policy.tokenizer import build_tokenizer

    saved = work_dir / TOKENIZER_DIR
    if resume:
        if not (saved / "tokenizer.json").is_file():
            raise TrainConfigError(f"cannot resume: {saved} holds no tokenizer of an earlier run")
        return AutoTokenizer.from_pretrained(saved)
    tokenizer = build_tokenizer(corpus(built), **cfg.tokenizer)
    tokenizer.save_pretrained(saved)
    return tokenizer


def git_commit() -> str:
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO_ROOT, capture_output=True,
                              text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO_ROOT,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("-dirty" if dirty else "")


def _total_steps(n_samples: int, optim: OptimConfig, world_size: int) -> int:
    if optim.max_steps > 0:
        return optim.max_steps
    per_step = optim.batch_size * optim.grad_accum * world_size
    return max(1, math.ceil(math.ceil(n_samples / per_step) * optim.epochs))


def _model_and_processor(cfg: RunConfig, built: BuiltDataset, work_dir: Path, resume: bool,
                         source: Path | None) -> tuple[Any, Any]:
    """A fresh model with a tokenizer trained on this data, or the model and tokenizer in `source`."""
    from aeroact_ros.policy.configuration import config_for_tokenizer
    from aeroact_ros.policy.modeling import AeroActForCausalLM
    from aeroact_ros.policy.processing import AeroActProcessor

    if source is not None:
        return AeroActForCausalLM.from_pretrained(source), AeroActProcessor.from_pretrained(source)
    tokenizer = _tokenizer(cfg, built, work_dir, resume)
    model_cfg = dict(cfg.model)
    model_config = config_for_tokenizer(tokenizer, model_cfg.pop("preset", "embedded"), **model_cfg)
    return AeroActForCausalLM(model_config), AeroActProcessor.for_config(tokenizer, model_config)


def _vision_stage(cfg: RunConfig, model: Any, data_dir: Path, image_size: int, work_dir: Path, fresh: bool,
                  resume: bool | str) -> dict[str, Any] | None:
    """Dense pre-training of a fresh model's vision tower, then freezing it if asked. A resumed run
    skips the pre-training: its checkpoint already holds the tower."""
    summary_path = work_dir / "vision_pretrain.json"
    summary = None
    if fresh and cfg.vision.tower_from:
        summary = _shared_tower(model, cfg.vision.tower_from)
    elif fresh and cfg.vision.frames > 0:
        if resume and summary_path.is_file() and any(work_dir.glob("checkpoint-*")):
            summary = json.loads(summary_path.read_text())
        else:
            summary = pretrain_vision(model, data_dir, cfg.export.split, cfg.vision, image_size, summary_path)
    if cfg.vision.freeze:
        model.vision_tower.requires_grad_(False)
    return summary


def _shared_tower(model: Any, spec: str) -> dict[str, Any]:
    """`vision.tower_from`: the tower of the checkpoint `spec` names, loaded into `model`; returns the
    record for PROVENANCE: where the tower came from and that checkpoint's own pre-training summary."""
    from safetensors.torch import load_file

    directory = init_dir(spec)
    prefix = "vision_tower."
    weights = {k[len(prefix):]: v for k, v in load_file(directory / "model.safetensors").items() if k.startswith(prefix)}
    try:
        model.vision_tower.load_state_dict(weights)
    except RuntimeError as exc:
        raise TrainConfigError(f"vision.tower_from: the tower in {directory} does not fit this model "
                               f"(give both the same model preset): {str(exc).splitlines()[0]}") from exc
    provenance = directory / PROVENANCE
    source = json.loads(provenance.read_text()).get("vision_pretrain") if provenance.is_file() else None
    return {"tower_from": str(directory), "source": source}


def init_dir(spec: str) -> Path:
    """`train.init_from`: "embedded" (the shipped model), a directory holding an AeroAct checkpoint,
    or a training YAML: its output_dir, trained first by that recipe when it is not there yet."""
    if spec == "embedded":
        from aeroact_ros.policy import EMBEDDED_DIR

        return Path(EMBEDDED_DIR)
    path = resolve(spec)
    if path.suffix in (".yaml", ".yml"):
        parent = load_config(path)
        path = resolve(parent.optim.output_dir)
        if not (path / "config.json").is_file():
            train(parent, config_path=spec)
    if not (path / "config.json").is_file():
        raise TrainConfigError(f"train.init_from: {path} holds no AeroAct checkpoint (config.json)")
    return path


def _fit(model: Any, dataset: AeroActDataset, o: OptimConfig, work_dir: Path, resume: bool | str) -> tuple[Any, Any]:
    """One Trainer run over `dataset` (checkpoints in `work_dir`); returns the trainer and its result."""
    from transformers import TrainingArguments

    args = TrainingArguments(
        output_dir=str(work_dir),
        per_device_train_batch_size=o.batch_size,
        gradient_accumulation_steps=o.grad_accum,
        learning_rate=o.learning_rate,
        num_train_epochs=o.epochs,
        max_steps=o.max_steps,
        lr_scheduler_type="cosine",
        weight_decay=o.weight_decay,
        max_grad_norm=o.max_grad_norm,
        logging_steps=o.logging_steps,
        save_strategy="steps",
        save_steps=o.save_steps,
        save_total_limit=o.save_total_limit,
        dataloader_num_workers=o.dataloader_workers,
        remove_unused_columns=False,
        report_to=[],
        dataloader_pin_memory=torch.cuda.is_available(),
        seed=o.seed,
        bf16=o.bf16,
        deepspeed=str(resolve(o.deepspeed)) if o.deepspeed else None,
    )
    # Warm-up as a ratio of the real step count (portable across transformers versions).
    args.warmup_steps = math.ceil(o.warmup_ratio * _total_steps(len(dataset), o, args.world_size))
    trainer = _trainer_class()(model=model, args=args, train_dataset=dataset, data_collator=dataset.collate)
    if o.max_steps == 0:  # no behaviour cloning: round 0 is the init_from model as it is
        return trainer, None
    has_checkpoint = any(work_dir.glob("checkpoint-*"))
    result = trainer.train(resume_from_checkpoint=resume if resume and has_checkpoint else None)
    return trainer, result


def _save_round(trainer: Any, processor: Any, result: Any, directory: Path, summary: dict[str, Any],
                config: dict[str, Any], head: Path | None = None) -> dict[str, Any]:
    """Save a round's model and a PROVENANCE.json with the run's config and the round's summary, so
    `aeroact-eval --policy <round dir>` flies it with its training settings; every rank calls this.
    `head`: a checkpoint whose sight head reads this model's frozen tower too, copied beside it."""
    trainer.save_model(str(directory))
    if trainer.is_world_process_zero():
        (directory / "training_args.bin").unlink(missing_ok=True)  # not needed to load, not shipped
        processor.save_pretrained(directory)
        for name in (HEAD_FILE, HEAD_CONFIG) if head is not None else ():
            shutil.copyfile(head / name, directory / name)
        losses = [h["loss"] for h in trainer.state.log_history if "loss" in h]
        summary = {**summary, "steps": trainer.state.global_step, "train_loss": result.training_loss if result else None,
                   "first_logged_loss": losses[0] if losses else None,
                   "final_logged_loss": losses[-1] if losses else None}
        (directory / PROVENANCE).write_text(json.dumps({"config": config, **summary}, indent=2) + "\n")
    return summary


def train(cfg: RunConfig, resume: bool | str = False, config_path: str | None = None) -> dict[str, Any]:
    """Run the whole recipe; returns the provenance record written beside the model.

    Round 0 learns from the expert's demonstrations; each DAgger round r >= 1 then lets the
    round r-1 model fly new training episodes, has the expert relabel the states it visits, and
    fine-tunes on those labels plus a replay of demonstrations. Every round's model is kept in
    work_dir/round-r (so `aeroact-eval --policy runs/.../round-r` shows what a round added); the
    one `dagger.select` picks (the last, or the best on val_seen) is copied to output_dir.
    """
    from transformers import set_seed

    started, commit = time.time(), git_commit()  # the code this run runs, not what HEAD is when it ends
    torch.set_num_threads(cfg.optim.num_threads)
    set_seed(cfg.optim.seed)
    work_dir, out_dir = resolve(cfg.optim.work_dir), resolve(cfg.optim.output_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    data_dir, records, built = build_training_set(cfg)
    source = init_dir(cfg.optim.init_from) if cfg.optim.init_from else None
    model, processor = _model_and_processor(cfg, built, work_dir, bool(resume), source)
    # The checkpoint carries its navigation prompt format, so every loop that flies it builds the same prompt.
    processor.prompt_style, processor.action_history = cfg.data.prompt_style, cfg.data.action_history
    processor.trajectory_instruction = cfg.data.tr_instruction
    processor.sight, processor.climb_note, processor.parts = cfg.data.sight, cfg.data.climb_note, cfg.data.parts
    processor.part_odometry, processor.takeoff_height = cfg.data.part_odometry, cfg.data.takeoff_height
    shares = built.weight_shares()
    print("loss-weight share per task: " + ", ".join(f"{t} {100 * v:.1f} %" for t, v in shares.items())
          + f" ({built.task_counts})", flush=True)
    moved, moved_weight = built.nav_share("transition")
    print(f"navigation samples that change the action just flown: {100 * moved:.1f} % of them, "
          f"{100 * moved_weight:.1f} % of navigation's weight (data.transition_weight {cfg.data.transition_weight:g})",
          flush=True)
    said, said_weight = built.nav_share("done")
    if cfg.data.parts:
        print(f'navigation answers that say "Done.": {100 * said:.1f} % of them, {100 * said_weight:.1f} % of '
              f"navigation's weight (data.done_weight {cfg.data.done_weight:g})", flush=True)
    vision = _vision_stage(cfg, model, data_dir, processor.image_size, work_dir, source is None, resume)
    if cfg.vision.freeze:  # the frozen tower's features are computed once per frame, not once per sample
        model.tower_cache = FrozenTowerCache(model)
    frames = FrameStore(records, processor.image_size, blind=cfg.data.blind)
    rounds: list[dict[str, Any]] = []
    config = cfg.to_dict()
    # A frozen tower is init_from's, so its sight head still reads it: every round flies (and DAgger collects) with it.
    head = source if source is not None and cfg.vision.freeze and (source / HEAD_FILE).is_file() else None
    round_dir = work_dir / "round-0"
    trainer, result = _fit(model, AeroActDataset(built.samples, processor, frames), cfg.optim, work_dir, resume)
    rounds.append(_save_round(trainer, processor, result, round_dir,
                              {"round": 0, "samples": built.task_counts, "wall_time_s": _since(started)}, config, head))
    relabelled: list[Any] = []
    rng = np.random.default_rng(cfg.dagger.seed)
    for r in range(1, cfg.dagger.rounds + 1):
        round_started = time.time()
        previous, round_dir = round_dir, work_dir / f"round-{r}"
        collected = collect_round(previous, r, cfg.dagger, cfg.data, cfg.export.image_size,
                                  work_dir / f"dagger-{r}", resume)
        frames.add(collected.records)
        relabelled += dagger_samples(collected.records, {}, cfg.data)
        replay = rng.choice(len(built.samples), min(len(built.samples), int(cfg.dagger.replay * len(relabelled))),
                            replace=False)
        mixture, _, round_weights = weigh(relabelled + [built.samples[i] for i in replay], cfg.data)
        o = replace(cfg.optim, max_steps=cfg.dagger.steps, learning_rate=cfg.dagger.learning_rate)
        trainer, result = _fit(model, AeroActDataset(mixture, processor, frames), o, round_dir / "trainer", resume)
        rounds.append(_save_round(trainer, processor, result, round_dir,
                                  {"round": r, "relabelled_samples": len(relabelled), "replayed_samples": len(replay),
                                   "label_weights": round_weights, "collection": collected.summary,
                                   "wall_time_s": _since(round_started)}, config, head))
    if not trainer.is_world_process_zero():
        return {}
    round_dirs = [work_dir / f"round-{r}" for r in range(cfg.dagger.rounds + 1)]
    chosen, selection = select_round(round_dirs, cfg.dagger, cfg.data, cfg.export.image_size, resume)
    round_dir = round_dirs[chosen]
    if out_dir.resolve() != round_dir.resolve():
        out_dir.mkdir(parents=True, exist_ok=True)
        for f in round_dir.iterdir():
            if f.is_file():  # the round's PROVENANCE.json is replaced by the run's below
                shutil.copyfile(f, out_dir / f.name)
    parent = source / PROVENANCE if source is not None else None
    provenance = {
        "config": config,
        "config_path": config_path,
        "data_dir": str(data_dir),
        "data_seed": cfg.export.seed,
        "git_commit": commit,
        "samples": built.task_counts,
        "loss_weight_shares": shares,
        "transition_share": {"samples": moved, "weight": moved_weight},
        "done_share": {"samples": said, "weight": said_weight},
        "label_counts": built.label_counts,
        "label_weights": built.label_weights,
        "parameters": sum(p.numel() for p in model.parameters()),
        "vision_pretrain": vision,
        "steps": sum(r["steps"] for r in rounds[:chosen + 1]),  # of the shipped model
        "rounds": rounds,
        "shipped_round": chosen,
        "selection": selection,
        "train_loss": rounds[chosen]["train_loss"],
        "first_logged_loss": rounds[0]["first_logged_loss"],
        "final_logged_loss": rounds[chosen]["final_logged_loss"],
        "wall_time_s": _since(started),
        "resumed": bool(resume),  # wall_time_s then covers only this invocation
        "checkpoint_bytes": sum(f.stat().st_size for f in out_dir.iterdir() if f.is_file()),
        "init_from": json.loads(parent.read_text()) if parent is not None and parent.is_file() else None,
        "host": {"python": platform.python_version(), "torch": torch.__version__,
                 "cpu_threads": cfg.optim.num_threads, "machine": platform.machine()},
    }
    (out_dir / PROVENANCE).write_text(json.dumps(provenance, indent=2) + "\n")
    return provenance


def _since(start: float) -> float:
    return round(time.time() - start, 1)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="aeroact-train",
        description="Weighted multi-task SFT of AeroAct: export simulator data, train the tokenizer "
                    "and the model, save it with PROVENANCE.json. Multi-GPU: run under torchrun or "
                    "accelerate launch; DeepSpeed ZeRO-3 via --set train.deepspeed=config/deepspeed_zero3.json.")
    p.add_argument("--config", required=True, help="training YAML, e.g. config/train_embedded.yaml")
    p.add_argument("--resume", nargs="?", const=True, default=False, metavar="CHECKPOINT",
                   help="continue from the latest checkpoint in train.work_dir (or the one given)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a config value (repeatable), e.g. --set data.history=fifo")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
    try:
        cfg = load_config(args.config, args.overrides)
        provenance = train(cfg, resume=args.resume, config_path=args.config)
    except (TrainConfigError, DatasetError, TokenizerError) as exc:
        raise SystemExit(f"aeroact-train: {exc}") from exc
    if provenance:
        print(json.dumps({k: provenance[k] for k in ("samples", "steps", "train_loss", "wall_time_s")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
