"""The paper's ablations as config overrides: train each variant, evaluate it closed loop, one table.

Groups (paper, Ablation Studies): data preprocessing (action merging AM, keyframe selection
KS, label reweighting LR), auxiliary tasks (SP, TR), history strategies (current only, FIFO
last 8, long-horizon uniform K=8), plus the blind / deaf controls that show the benchmark
needs both the frames and the instruction. "full" is the base config (uniform K=8, all on).

    python -m aeroact_ros.training.ablations --config config/train_embedded.yaml \
        --out runs/ablations --episodes 50 --set train.epochs=1

Finished variants are skipped on a rerun (their metrics.json is reused), so an interrupted
sweep continues where it stopped.
"""
from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from aeroact_ros.policy import PROVENANCE, read_provenance
from aeroact_ros.training.evaluate import (
    EvalConfig,
    config_from_training,
    evaluate,
    load_eval_config,
    metrics_markdown,
)
from aeroact_ros.training.train import load_config, train

#: name -> (group, overrides of the base training config)
VARIANTS: dict[str, tuple[str, list[str]]] = {
    "full": ("all", []),
    "no-AM": ("preprocessing", ["data.max_merge=1"]),
    "no-KS": ("preprocessing", ["data.keyframe_selection=false"]),
    "no-LR": ("preprocessing", ["data.reweight=false"]),
    "no-AM-KS-LR": ("preprocessing", ["data.max_merge=1", "data.keyframe_selection=false",
                                      "data.reweight=false"]),
    "no-SP": ("auxiliary", ["data.spatial=false"]),
    "no-TR": ("auxiliary", ["data.trajectory=false"]),
    "no-SP-TR": ("auxiliary", ["data.spatial=false", "data.trajectory=false"]),
    "current-only": ("history", ["data.history=current"]),
    "fifo-8": ("history", ["data.history=fifo"]),
    # Issue #12: AeroAct's exact navigation prompt, which never states the drone's own actions.
    "paper-prompt": ("prompt", ["data.prompt_style=paper", "data.action_history=null"]),
    "blind": ("controls", ["data.blind=true"]),
    "deaf": ("controls", ["data.deaf=true"]),
}
SPLITS = ("val_seen", "val_unseen")


def run_variant(name: str, config: str, overrides: Sequence[str], out: Path, eval_base: EvalConfig,
                workers: int) -> list[dict[str, Any]]:
    """Train variant `name` into out/name/model (unless done) and evaluate it on both splits."""
    group, variant_overrides = VARIANTS[name]
    model_dir = out / name / "model"
    rows = []
    if not (model_dir / PROVENANCE).is_file():
        cfg = load_config(config, [*overrides, *variant_overrides,
                                   f"train.output_dir={model_dir}", f"train.work_dir={out / name / 'run'}"])
        train(cfg, config_path=config)
    eval_cfg = config_from_training(eval_base, read_provenance(str(model_dir)))
    for split in SPLITS:
        split_dir = out / name / split
        metrics_path = split_dir / "metrics.json"
        if metrics_path.is_file():
            summary = json.loads(metrics_path.read_text())
        else:
            summary = evaluate(str(model_dir), replace(eval_cfg, split=split), split_dir, workers=workers)
        rows.append({**summary, "variant": name, "group": group})
    return rows


def ablation_table(rows: Sequence[dict[str, Any]]) -> str:
    """One markdown table per split, variants in VARIANTS order."""
    parts = []
    for split in SPLITS:
        split_rows = [r for r in rows if r["split"] == split]
        parts.append(f"### {split}\n\n" + metrics_markdown(split_rows, label_key="variant"))
    return "\n".join(parts)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description="Train and evaluate the AeroAct ablation variants into one table.")
    p.add_argument("--config", default="config/train_embedded.yaml",
                   help="base training config (from scratch; default config/train_embedded.yaml)")
    p.add_argument("--out", required=True, help="output directory (one subdirectory per variant)")
    p.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    p.add_argument("--episodes", type=int, default=50, help="evaluation episodes per split")
    p.add_argument("--seed", type=int, default=0, help="evaluation episode seed")
    p.add_argument("--workers", type=int, default=1, help="evaluation worker processes")
    p.add_argument("--eval-config", default=None, help="eval YAML (default config/eval.yaml)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override applied to every variant, e.g. --set train.epochs=1")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    out = Path(args.out)
    eval_base = replace(load_eval_config(args.eval_config), episodes=args.episodes, seed=args.seed)
    rows: list[dict[str, Any]] = []
    for name in args.variants:
        rows += run_variant(name, args.config, args.overrides, out, eval_base, args.workers)
        (out / "ablations.json").write_text(json.dumps(rows, indent=2))
        (out / "ablations.md").write_text(ablation_table(rows))
    print(ablation_table(rows), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
