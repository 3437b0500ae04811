#!/usr/bin/env python
"""Do a model's visual tokens say where in the frame they lie?

A linear probe (held-out frames) of each patch's row and column from the frozen tower's patch
tokens, and of each visual token's column from what the LM gets (tower -> STC -> projector, plus
`model.image_positions` when the model has them). "Where is the river?" and "turn until it is in
front of you" need the column; with 9 tokens a frame the LM has no other cue for it than counting
RoPE offsets from the frame's first token.

    .venv/bin/python scripts/position_probe.py runs/embedded_turns_warm2 [--frames 480]
"""
import argparse
import random

import torch
from where_probe import patch_tokens

from aeroact_ros.policy.modeling import AeroActForCausalLM
from aeroact_ros.training.dataset import FrameStore
from sim_bridge.export import load_dataset


FIT_SHARE = 0.75  # of the frames fit the probe; the rest score it


def held_out_accuracy(features: torch.Tensor, target: torch.Tensor, classes: int, steps: int = 300) -> float:
    """Percent right on the last quarter of frames of a linear softmax probe fitted on the rest:
    features (N, T, C), target (T,) the class of each of a frame's T tokens."""
    n_fit = int(len(features) * FIT_SHARE)
    fit, test = features[:n_fit].flatten(0, 1), features[n_fit:].flatten(0, 1)
    mean, std = fit.mean(0), fit.std(0) + 1e-5
    fit, test = (fit - mean) / std, (test - mean) / std
    y_fit, y_test = target.repeat(n_fit), target.repeat(len(features) - n_fit)
    probe = torch.nn.Linear(fit.shape[1], classes)
    opt = torch.optim.Adam(probe.parameters(), 1e-2, weight_decay=1e-4)
    for _ in range(steps):
        opt.zero_grad()
        torch.nn.functional.cross_entropy(probe(fit), y_fit).backward()
        opt.step()
    with torch.no_grad():
        return 100.0 * float((probe(test).argmax(1) == y_test).float().mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model", help="an AeroAct checkpoint directory")
    ap.add_argument("--data", default="data/sim_train_v4", help="export whose training frames to probe")
    ap.add_argument("--frames", type=int, default=480, help="frames, a quarter of them held out")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    rng = random.Random(0)
    model = AeroActForCausalLM.from_pretrained(args.model).eval()
    records = load_dataset(args.data, "train")
    size = model.config.vision_config.image_size
    store = FrameStore(records, size)
    picks = [rng.choice(records) for _ in range(args.frames)]
    frames = [store.get(r.episode_id, rng.randrange(len(r.frames))) for r in picks]
    patches = patch_tokens(model, frames, size)
    rows, cols = model.config.patch_grid
    index = torch.arange(rows * cols)
    with torch.no_grad():
        tokens = model.project(model.stc(patches))  # = encode_images, without running the tower again
    token_cols = -(-cols // model.config.stc_grid)
    print(f"{args.model}: {len(frames)} training frames, linear probes on the last {len(frames) - int(len(frames) * FIT_SHARE)}")
    print(f"  patch row    from tower tokens: {held_out_accuracy(patches, index // cols, rows):5.1f} % (chance {100 / rows:.0f})")
    print(f"  patch column from tower tokens: {held_out_accuracy(patches, index % cols, cols):5.1f} % (chance {100 / cols:.0f})")
    column = torch.arange(tokens.shape[1]) % token_cols
    print(f"  visual-token column the LM gets: {held_out_accuracy(tokens, column, token_cols):5.1f} % "
          f"(chance {100 / token_cols:.0f}; image_positions {'on' if model.image_positions is not None else 'off'})")


if __name__ == "__main__":
    main()
