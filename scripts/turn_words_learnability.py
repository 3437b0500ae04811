#!/usr/bin/env python
"""Can the embedded model's language model learn to read the turns out of an instruction at all?

Trains the LM of a fresh `embedded`-preset model (or of the checkpoint `--init`; frames never
used) on the text-only turn-word task alone (`data.turns`: "Turns in order?", "Turns done: k.
Next turn?") of the training export's instructions, and scores it every `--every` steps on the instructions of unseen episodes (by
default val_unseen, seed 0): the first turn, and all turns in order. A navigation model cannot
copy the direction of the clause it flies if this sub-skill is out of reach of the LM at the
budget it trains with.

    .venv/bin/python scripts/turn_words_learnability.py --steps 500 --tokenizer runs/embedded_v4_1700

With `--init DIR --save OUT` it warms up a trained checkpoint's LM on the task and saves the
result (config/train_embedded_turns_warm.yaml then fine-tunes navigation from it).
"""
from __future__ import annotations

import argparse
import random
import time

import torch

from aeroact_ros.training.dataset import DataConfig, turn_samples, turn_words
from aeroact_ros.training.evaluate import turn_word_answers
from aeroact_ros.training.train import weighted_causal_lm_loss
from sim_bridge.episodes import generate_episodes
from sim_bridge.export import load_dataset


def score(model, proc, instructions: list[str]) -> tuple[float, float]:
    """(first turn right, all turns right) in percent over the instructions that name a turn."""
    scores = [turn_word_answers(model, proc, text) for text in instructions if turn_words(text)]
    n = len(scores)
    firsts = sum(bool(first) for _, first in scores)
    lists = sum(in_order for in_order, _ in scores)
    return 100.0 * firsts / max(1, n), 100.0 * lists / max(1, n)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default="data/sim_train_v4", help="training export (its train split)")
    ap.add_argument("--tokenizer", default="runs/embedded_v4_1700", help="a checkpoint whose tokenizer to use")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--every", type=int, default=500)
    ap.add_argument("--eval-split", default="val_unseen")
    ap.add_argument("--eval-episodes", type=int, default=60)
    ap.add_argument("--mirror", action="store_true", help="also the mirrored instructions (as data.mirror)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--init", help="train this checkpoint's LM instead of a fresh one (its tokenizer is used)")
    ap.add_argument("--save", help="write the trained checkpoint here (with PROVENANCE.json)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    random.seed(0)

    from aeroact_ros.policy.configuration import config_for_tokenizer
    from aeroact_ros.policy.modeling import AeroActForCausalLM
    from aeroact_ros.policy.processing import AeroActProcessor

    if args.init:
        model, proc = AeroActForCausalLM.from_pretrained(args.init), AeroActProcessor.from_pretrained(args.init)
    else:
        source = AeroActProcessor.from_pretrained(args.tokenizer)
        model = AeroActForCausalLM(config_for_tokenizer(source.tokenizer, "embedded"))
        proc = AeroActProcessor.for_config(source.tokenizer, model.config)
    records = load_dataset(args.data, "train")
    samples = [s for r in records for s in turn_samples(r, DataConfig(mirror=args.mirror))]
    train_texts = [r.instruction for r in records[:args.eval_episodes]]
    unseen = [e.instruction for e in generate_episodes(args.eval_split, args.eval_episodes, 0)]
    print(f"{len(samples)} turn-word samples from {len(records)} episodes; the LM of {args.init or 'a fresh embedded model'}, "
          f"batch {args.batch}, lr {args.lr}")
    optimizer = torch.optim.AdamW([p for n, p in model.named_parameters() if not n.startswith("vision")],
                                  lr=args.lr, weight_decay=0.01)
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: min(1.0, (s + 1) / 100))
    start = time.time()
    for step in range(1, args.steps + 1):
        model.train()
        batch = proc.collate([proc(s.prompt, [], s.answer) for s in random.sample(samples, args.batch)])
        logits = model(input_ids=batch["input_ids"], attention_mask=batch["attention_mask"]).logits
        loss = weighted_causal_lm_loss(logits, batch["labels"], torch.ones(args.batch))
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimizer.step()
        schedule.step()
        if step % args.every == 0 or step == args.steps:
            model.eval()
            with torch.no_grad():
                seen_first, seen_all = score(model, proc, train_texts)
                new_first, new_all = score(model, proc, unseen)
            print(f"step {step:5d} loss {loss.item():.3f} | training instructions: first turn {seen_first:.0f} %, "
                  f"all turns {seen_all:.0f} % | {args.eval_split}: first turn {new_first:.0f} %, all turns "
                  f"{new_all:.0f} % | {time.time() - start:.0f} s", flush=True)
    if args.save:
        save(model, proc, args, {"first_turn": new_first, "all_turns": new_all, "wall_time_s": time.time() - start})


def save(model, proc, args: argparse.Namespace, result: dict) -> None:
    """The checkpoint plus a PROVENANCE.json: the source's (so K and history stay) and this warm-up."""
    import json
    import sys
    from pathlib import Path

    from aeroact_ros.policy import read_provenance
    from aeroact_ros.training.train import git_commit

    out = Path(args.save)
    model.save_pretrained(out)
    proc.save_pretrained(out)
    provenance = read_provenance(args.init) if args.init else {}
    provenance["turn_words_warmup"] = {"command": " ".join(sys.argv), "source": args.init, "steps": args.steps,
                                       "batch": args.batch, "lr": args.lr, "git_commit": git_commit(), **result}
    (out / "PROVENANCE.json").write_text(json.dumps(provenance, indent=2))


if __name__ == "__main__":
    main()
