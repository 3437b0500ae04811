#!/usr/bin/env python
"""Can the embedded model learn one sub-skill of navigation on its own, and how fast?

Trains a fresh `embedded`-preset model (or the checkpoint `--init`) on one task alone, with the
vision tower frozen, and scores it every `--every` steps on unseen episodes (by default
val_unseen, seed 0):

- `--task turns`: the text-only turn-word task (`data.turns`: "Turns in order?", "Turns done: k.
  Next turn?") of the training export's instructions; scored on the first turn and all turns.
  A navigation model cannot copy the direction of the clause it flies without it.
- `--task landmarks`: the text-only landmark-word task (`data.landmarks`: the instruction and
  the actions flown so far -> "Landmark now?" -> "The purple stadium.") of the export's episodes;
  scored at every step of the unseen episodes (the reference's actions flown before), and at the
  first step alone. A sight model cannot say where the landmark is without naming the right one.
- `--task climbs`: the text-only climb-word task (`data.climbs`: the instruction and the actions
  flown so far -> "Climb on?" -> "Ascend 6 units." / "Level off.", also past the expert's height
  -> "Descend 4 units.") of the export's episodes; scored on the unseen episodes' climbing steps,
  levelling steps and states past the height, apart. A navigation model cannot stop climbing at
  "about 20 metres" without comparing the height it has climbed with it.
- `--task spatial`: the spatial-perception questions (`data.spatial`: "Where is the river?",
  "Which landmark is in front of you?", ...) on the export's frames; scored on the unseen
  episodes' questions by kind. A navigation model cannot know when the river "is in front of
  you" without it.

    .venv/bin/python scripts/learnability.py --task turns --steps 500 --tokenizer runs/embedded_v4_1700

With `--init DIR --save OUT` it warms a trained checkpoint up on the task and saves the result
(config/train_embedded_turns_warm.yaml then fine-tunes navigation from such a model).

`--image-positions` switches on `model.image_positions` (a learned embedding per visual-token slot,
of the visual tokens' scale) under `--init`'s weights: whether the LM reads "where" once each token says
which part of the frame it shows.

`--tower DIR` swaps in another checkpoint's tower (e.g. one pre-trained with `vision.bearing_weight`)
under `--init`'s projector and LM, to measure what a better tower gives the same readout.

`--stc-grid G` measures the visual readout: the checkpoint's tower and LM with a fresh projector
over G x G patches per visual token (the embedded preset has 2: 9 tokens per 96 px frame; 1
gives 36), so two runs compare how well the same LM reads the same tower through each.
"""
from __future__ import annotations

import argparse
import json
import random
import sys
import time
from dataclasses import replace
from pathlib import Path

import torch

from aeroact_ros.training.dataset import (LEVEL_OFF, DataConfig, FrameStore, climb_samples, landmark_samples, sides,
                                          spatial_samples, turn_samples, turn_words)
from aeroact_ros.training.evaluate import EvalConfig, spatial_scores, turn_word_answers
from aeroact_ros.training.train import weighted_causal_lm_loss
from sim_bridge.episodes import generate_episodes
from sim_bridge.export import load_dataset

TASKS = ("turns", "landmarks", "climbs", "spatial")
HISTORY_DATA = DataConfig(action_history=6)  # the landmark and climb words state the last 6 actions, as our recipes


def turn_scores(model, proc, instructions: list[str]) -> tuple[float, float]:
    """(first turn right, all turns right) in percent over the instructions that name a turn."""
    scores = [turn_word_answers(model, proc, text) for text in instructions if turn_words(text)]
    n = len(scores)
    firsts = sum(bool(first) for _, first in scores)
    lists = sum(in_order for in_order, _ in scores)
    return 100.0 * firsts / max(1, n), 100.0 * lists / max(1, n)


def task_samples(task: str, records, mirror: bool, note: str = ""):
    cfg = DataConfig(mirror=mirror)
    if task == "turns":
        return [s for r in records for s in turn_samples(r, cfg)]
    if task == "landmarks":
        return [s for r in records for s in landmark_samples(r, replace(HISTORY_DATA, mirror=mirror))]
    if task == "climbs":
        return [s for r in records for s in climb_samples(r, replace(HISTORY_DATA, mirror=mirror, climb_note=note))]
    # Mirrored like the navigation samples: the frame flipped, "left" <-> "right" in question and answer.
    return [replace(s, prompt=text(s.prompt), answer=text(s.answer), mirrored=mirrored)
            for r in records for s in spatial_samples(r, 1.0) for mirrored, text in sides(cfg)]


def with_sights(episodes, image_size: int):
    """The episodes as records the landmark words read (their actions and pixel sights)."""
    from types import SimpleNamespace

    from sim_bridge.episodes import scene_for
    from sim_bridge.export import renderer_for
    from sim_bridge.sights import episode_sights

    return [SimpleNamespace(episode_id=e.episode_id, instruction=e.instruction, actions=e.actions,
                            sights=episode_sights(renderer_for(e.scene_seed, image_size), scene_for(e.scene_seed), e))
            for e in episodes]


def hits(model, proc, samples) -> list[bool]:
    """Whether the model answers each text-only sample exactly."""
    from aeroact_ros.policy.decoding import answer

    return [answer(model, proc, [], s.prompt).strip() == s.answer for s in samples]


def landmark_scores(model, proc, cases) -> tuple[float, float]:
    """(right at the first step, right at every step) in percent; `cases` holds each episode's samples."""
    scored = [hits(model, proc, samples) for samples in cases]
    return 100.0 * sum(h[0] for h in scored) / len(scored), 100.0 * sum(map(sum, scored)) / sum(map(len, scored))


def scorer(task: str, args: argparse.Namespace, records, image_size: int):
    """A function (model, processor) -> (one-line report, result dict) for `task`."""
    unseen = generate_episodes(args.eval_split, args.eval_episodes, 0)
    if task == "turns":
        train_texts = [r.instruction for r in records[:args.eval_episodes]]

        def score(model, proc):
            seen_first, seen_all = turn_scores(model, proc, train_texts)
            first, every = turn_scores(model, proc, [e.instruction for e in unseen])
            line = (f"training instructions: first turn {seen_first:.0f} %, all turns {seen_all:.0f} % | "
                    f"{args.eval_split}: first turn {first:.0f} %, all turns {every:.0f} %")
            return line, {"first_turn": first, "all_turns": every}
        return score
    if task == "landmarks":
        cases = [landmark_samples(r, HISTORY_DATA) for r in with_sights(unseen, image_size)]

        def score(model, proc):
            first, every = landmark_scores(model, proc, cases)
            return f"{args.eval_split}: landmark now {every:.1f} % of the steps, {first:.0f} % at the first step", \
                {"landmark_now": every, "first_step": first}
        return score
    if task == "climbs":
        cfg = replace(HISTORY_DATA, climb_note=args.climb_note)
        flown = [s for e in unseen for s in climb_samples(e, replace(cfg, overshoot=0))]
        visited = set(flown)
        groups = {"climbing": [s for s in flown if not s.answer.endswith(LEVEL_OFF)],
                  "level": [s for s in flown if s.answer.endswith(LEVEL_OFF)],
                  "past": [s for e in unseen for s in climb_samples(e, cfg) if s not in visited]}

        def score(model, proc):
            result = {k: 100.0 * sum(hits(model, proc, v)) / max(1, len(v)) for k, v in groups.items()}
            line = ", ".join(f"{k} {v:.1f} % of {len(groups[k])}" for k, v in result.items())
            return f"{args.eval_split} climb words: {line}", result
        return score
    cfg = EvalConfig(split=args.eval_split, image_size=image_size)

    def score(model, proc):
        result = spatial_scores(model, proc, unseen, cfg)
        kinds = ", ".join(f"{k} {v['accuracy']:.0f}" for k, v in result["by_kind"].items())
        return f"{args.eval_split} spatial QA: {result['accuracy']:.1f} % of {result['questions']} ({kinds})", result
    return score


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", choices=TASKS, default="turns")
    ap.add_argument("--data", default="data/sim_train_v4", help="training export (its train split)")
    ap.add_argument("--tokenizer", default="runs/embedded_v4_1700", help="a checkpoint whose tokenizer to use")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--every", type=int, default=500)
    ap.add_argument("--eval-split", default="val_unseen")
    ap.add_argument("--eval-episodes", type=int, default=None,
                    help="unseen episodes scored (default: 60 instructions for turns, 10 episodes for the others)")
    ap.add_argument("--mirror", action="store_true", help="also the mirrored samples (as data.mirror)")
    ap.add_argument("--climb-note", choices=("height", "clause"), default="",
                    help="climbs: answers first copy the climb's height (data.climb_note: \"Up 10 m. Level off.\", "
                    "or its clause's words)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--init", help="train this checkpoint instead of a fresh model (its tokenizer is used)")
    ap.add_argument("--save", help="write the trained checkpoint here (with PROVENANCE.json)")
    ap.add_argument("--stc-grid", type=int, help="with --init: a fresh projector over this STC grid (see above)")
    ap.add_argument("--image-positions", action="store_true",
                    help="with --init: add a learned position embedding per visual-token slot (see above)")
    ap.add_argument("--tower", help="with --init: use this checkpoint's vision tower instead (same shape; its "
                                    "projector and LM stay --init's)")
    args = ap.parse_args()
    if (args.stc_grid or args.tower or args.image_positions) and not args.init:
        ap.error("--stc-grid, --tower and --image-positions need --init (the model they change)")
    if args.eval_episodes is None:
        args.eval_episodes = 60 if args.task == "turns" else 10
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    random.seed(0)

    from aeroact_ros.policy.cache import FrozenTowerCache
    from aeroact_ros.policy.configuration import config_for_tokenizer
    from aeroact_ros.policy.modeling import AeroActForCausalLM
    from aeroact_ros.policy.processing import AeroActProcessor

    if args.init:
        model, proc = AeroActForCausalLM.from_pretrained(args.init), AeroActProcessor.from_pretrained(args.init)
        if args.stc_grid:
            model = rebuilt(model, "projector.", stc_grid=args.stc_grid)
            proc = AeroActProcessor.for_config(proc.tokenizer, model.config)
        if args.image_positions:
            model = rebuilt(model, "image_positions", image_positions=True)
        if args.tower:
            model.vision_tower.load_state_dict(AeroActForCausalLM.from_pretrained(args.tower).vision_tower.state_dict())
    else:
        source = AeroActProcessor.from_pretrained(args.tokenizer)
        model = AeroActForCausalLM(config_for_tokenizer(source.tokenizer, "embedded"))
        proc = AeroActProcessor.for_config(source.tokenizer, model.config)
    model.vision_tower.requires_grad_(False)  # as vision.freeze: the projector and the LM learn
    model.tower_cache = FrozenTowerCache(model)
    records = load_dataset(args.data, "train")
    frames = FrameStore(records, proc.image_size)
    samples = task_samples(args.task, records, args.mirror, args.climb_note)
    score = scorer(args.task, args, records, proc.image_size)
    print(f"{len(samples)} {args.task} samples from {len(records)} episodes; {args.init or 'a fresh embedded model'}, "
          f"batch {args.batch}, lr {args.lr}")
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=args.lr, weight_decay=0.01)
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: min(1.0, (s + 1) / 100))
    start = time.time()
    for step in range(1, args.steps + 1):
        model.train()
        batch = proc.collate([proc(s.prompt, [frames.get(s.episode_id, j, s.mirrored) for j in s.frames], s.answer)
                              for s in random.sample(samples, args.batch)])
        inputs = {k: v for k, v in batch.items() if k != "labels"}
        loss = weighted_causal_lm_loss(model(**inputs).logits, batch["labels"], torch.ones(args.batch))
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimizer.step()
        schedule.step()
        if step % args.every == 0 or step == args.steps:
            model.eval()
            with torch.no_grad():
                line, result = score(model, proc)
            print(f"step {step:5d} loss {loss.item():.3f} | {line} | {time.time() - start:.0f} s", flush=True)
    if args.save:
        model.tower_cache = None
        save(model, proc, args, {**result, "wall_time_s": time.time() - start})


def rebuilt(model, fresh: str, **changes):
    """`model` with its config changed by `changes`: the weights whose names start with `fresh`
    are new (as the changed config initialises them), all others are `model`'s."""
    import copy

    from aeroact_ros.policy.modeling import AeroActForCausalLM

    config = copy.deepcopy(model.config)
    for key, value in changes.items():
        setattr(config, key, value)
    out = AeroActForCausalLM(config)
    kept = {k: v for k, v in model.state_dict().items() if not k.startswith(fresh)}
    missing, unexpected = out.load_state_dict(kept, strict=False)
    assert not unexpected and all(k.startswith(fresh) for k in missing), (missing, unexpected)
    return out


def save(model, proc, args: argparse.Namespace, result: dict) -> None:
    """The checkpoint plus a PROVENANCE.json: the source's (so K and history stay) and this warm-up."""
    from aeroact_ros.policy import read_provenance
    from aeroact_ros.training.train import git_commit

    out = Path(args.save)
    model.save_pretrained(out)
    proc.save_pretrained(out)
    provenance = read_provenance(args.init) if args.init else {}
    provenance[f"{args.task}_warmup"] = {"command": " ".join(sys.argv), "source": args.init, "steps": args.steps,
                                         "batch": args.batch, "lr": args.lr, "git_commit": git_commit(), **result}
    (out / "PROVENANCE.json").write_text(json.dumps(provenance, indent=2))


if __name__ == "__main__":
    main()
