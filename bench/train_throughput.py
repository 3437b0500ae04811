"""Training throughput of the AeroAct model: samples/s of forward + backward + AdamW step.

    .venv/bin/python bench/train_throughput.py [--preset embedded] [--batch 8] [--steps 10] [--threads 2]
        [--prompt paper|short] [--history N] [--frozen-tower [--tower-cache]]

The recipe before and after issue #12, side by side (same machine, same load):
    bench/train_throughput.py                                                          # paper prompt, tower trained
    bench/train_throughput.py --prompt short --history 6 --frozen-tower --tower-cache  # config/train_embedded.yaml
With --tower-cache every step after the first finds its frames cached, as most training steps do
(a sample's K frames are shared with its episode's other samples).

A synthetic batch (K random 224x224 frames per sample, the navigation prompt, an action answer)
is collated by AeroActProcessor exactly as training batches are; the model is randomly
initialised from the preset (throughput does not depend on the weights).
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from aeroact_ros.policy.cache import FrozenTowerCache
from aeroact_ros.policy.decoding import action_candidates
from aeroact_ros.policy.modeling import AeroActForCausalLM
from aeroact_ros.policy.processing import AeroActProcessor
from aeroact_ros.prompts import PROMPT_STYLES, navigation_prompt
from bench_model import INSTRUCTION, random_checkpoint


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="embedded", help="model size preset (configuration.PRESETS)")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--k", type=int, default=8, help="frames per sample")
    ap.add_argument("--steps", type=int, default=10, help="timed optimizer steps (after 2 warm-up steps)")
    ap.add_argument("--threads", type=int, default=2, help="torch threads")
    ap.add_argument("--prompt", choices=PROMPT_STYLES, default="paper", help="navigation prompt style")
    ap.add_argument("--history", type=int, default=None,
                    help="state the last N of 6 synthetic flown actions in the prompt (default: the paper's prompt)")
    ap.add_argument("--frozen-tower", action="store_true", help="no gradients for the vision tower (vision.freeze)")
    ap.add_argument("--tower-cache", action="store_true", help="with --frozen-tower: FrozenTowerCache, as training uses")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    with tempfile.TemporaryDirectory() as tmp:
        random_checkpoint(Path(tmp), args.preset)
        processor = AeroActProcessor.from_pretrained(tmp)
        model = AeroActForCausalLM.from_pretrained(tmp).train()
    if args.frozen_tower:
        model.vision_tower.requires_grad_(False)
        if args.tower_cache:
            model.tower_cache = FrozenTowerCache(model)
    rng = np.random.default_rng(0)
    answers = action_candidates()
    flown = None if args.history is None else answers[:6]
    prompt = navigation_prompt(INSTRUCTION, args.k, flown, args.prompt, args.history or 0)
    samples = [processor(prompt,
                         [rng.integers(0, 256, (224, 224, 3), dtype=np.uint8) for _ in range(args.k)],
                         answer=answers[i % len(answers)]) for i in range(args.batch)]
    batch = processor.collate(samples)
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)

    def step() -> float:
        loss = model(**batch).loss
        loss.backward()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        return float(loss)

    for _ in range(2):
        step()
    start = time.perf_counter()
    for _ in tqdm(range(args.steps), desc="steps"):
        step()
    elapsed = time.perf_counter() - start
    n_params = sum(p.numel() for p in model.parameters())
    print(f"preset {args.preset} ({n_params / 1e6:.1f} M parameters), batch {args.batch} x K={args.k} frames, "
          f"{batch['input_ids'].shape[1]} tokens/sample ({args.prompt} prompt, history {args.history}, "
          f"{'frozen' if args.frozen_tower else 'trained'} tower{', cached' if args.tower_cache else ''}), "
          f"{args.threads} torch threads, load average "
          f"{'/'.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} CPUs")
    print(f"{args.batch * args.steps / elapsed:.2f} samples/s ({elapsed / args.steps * 1e3:.0f} ms per optimizer step)")


if __name__ == "__main__":
    main()
