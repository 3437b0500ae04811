"""Train a sight checkpoint's sight head (`aeroact_ros.policy.sight_head`) on an export's sights.

    .venv/bin/python -m aeroact_ros.training.sight_head --policy runs/embedded_parts_sight \\
        --data data/sim_train_v4

The checkpoint's own tower stays frozen: its patch tokens of every exported frame (and of each
frame mirrored, with "left" and "right" swapped in its sentence) are computed once, and only the
head learns. 10 % of the episodes are held out and scored as it goes: the place, the distance (of
the sentences that state one) and the whole sentence. The head is saved beside the checkpoint
(`sight_head.safetensors` + `sight_head.json`), where `AeroActPolicy` finds it.
"""
from __future__ import annotations

import argparse
import json
import time
import zlib
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from aeroact_ros.policy import PROVENANCE
from aeroact_ros.policy.sight_head import SightHead, landmark_words, sight_labels
from aeroact_ros.prompts import parse_sight
from aeroact_ros.training.dataset import FrameStore, mirror_text
from aeroact_ros.training.train import git_commit


def held_out(episode_id: str, share: float = 0.1) -> bool:
    """A fixed share of the episodes, by a hash of the id (the same on every run; a small export
    whose ids all miss it holds out its last episode)."""
    return zlib.crc32(episode_id.encode()) % 1000 < share * 1000


@torch.no_grad()
def patch_tokens(tower: torch.nn.Module, frames: Sequence[np.ndarray], image_size: int, batch: int = 256) -> torch.Tensor:
    """The tower's patch tokens of each frame (N, P, hidden), as float16 to halve the memory."""
    from aeroact_ros.policy.processing import preprocess_frames

    return torch.cat([tower(pixel_values=preprocess_frames(frames[i:i + batch], image_size)).last_hidden_state.half()
                      for i in tqdm(range(0, len(frames), batch), desc="tower tokens", unit="batch")])


def accuracy(head: SightHead, tokens: torch.Tensor, labels: torch.Tensor) -> dict[str, float]:
    """Held-out place / distance (where stated) / whole-sentence accuracy, in %."""
    with torch.no_grad():
        where, distance = head(tokens.float(), labels[:, 0], labels[:, 1])
    place = where.argmax(-1) == labels[:, 2]
    stated = labels[:, 3] >= 0
    metres = distance.argmax(-1) == labels[:, 3]
    whole = place & (metres | ~stated)
    return {"place": 100.0 * place.float().mean().item(), "distance": 100.0 * metres[stated].float().mean().item(),
            "sentence": 100.0 * whole.float().mean().item()}


def fit_head(head: torch.nn.Module, train_idx: torch.Tensor, loss_of: Callable[[torch.Tensor], torch.Tensor],
             scores_of: Callable[[], dict[str, float]], steps: int, batch: int, lr: float, desc: str) -> dict[str, float]:
    """Fit a head on the frozen tower's tokens: AdamW with a cosine schedule, `steps` batches of `batch`
    indices drawn from `train_idx` (`loss_of(idx)` their loss), the held-out `scores_of()` printed every
    500 steps and returned at the end."""
    opt = torch.optim.AdamW(head.parameters(), lr=lr, weight_decay=0.01)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    progress = tqdm(range(steps), desc=desc, unit="step")
    for step in progress:
        loss = loss_of(train_idx[torch.randint(len(train_idx), (batch,))])
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if (step + 1) % 500 == 0 or step + 1 == steps:
            head.eval()
            scores = scores_of()
            head.train()
            progress.write(f"step {step + 1}: loss {loss.item():.3f}; held out: " +
                           ", ".join(f"{k} {v:.1f}" for k, v in scores.items()))
    return scores


def frame_sights(data_dirs: Sequence[str | Path], dagger_dirs: Sequence[str | Path] = ()) -> tuple[list, dict]:
    """(the episodes, {(episode id, frame index): true sight sentence}) of the train-split sights of
    `data_dirs` (an export, and its recovery flights' too, whose frames are off the route) and of
    the DAgger collections `dagger_dirs` (the states a learner flew itself: each decision's own
    frame, with the sentence its sight-teacher relabel read there)."""
    from aeroact_ros.training.dagger import load_collection
    from sim_bridge.export import load_dataset

    records = [r for d in data_dirs for r in load_dataset(d, "train") if r.sights]
    sights = {(r.episode_id, i): s for r in records for i, s in enumerate(r.sights[:len(r.frames)])}
    for d in dagger_dirs:
        flown = [r for r in load_collection(Path(d)).records if any(x.sight for x in r.decisions)]
        records += flown
        sights.update({(r.episode_id, x.frames[-1]): x.sight for r in flown for x in r.decisions if x.frames and x.sight})
    return records, sights


def train_sight_head(policy_dir: str | Path, data_dirs: Sequence[str | Path], steps: int = 3000, batch: int = 512,
                     lr: float = 2e-3, seed: int = 0, dagger_dirs: Sequence[str | Path] = (),
                     width: int = 64) -> tuple[SightHead, dict[str, float]]:
    """Fit the head (`width` wide) on the sights of `data_dirs` and `dagger_dirs` (`frame_sights`);
    returns it and its held-out accuracy."""
    from aeroact_ros.policy.modeling import AeroActForCausalLM
    from sim_bridge.recovery import demonstration_of
    from sim_bridge.world import PALETTE

    torch.manual_seed(seed)
    model = AeroActForCausalLM.from_pretrained(policy_dir)
    vision = model.config.vision_config
    records, sights = frame_sights(data_dirs, dagger_dirs)
    if not records:
        raise SystemExit(f"{', '.join(map(str, [*data_dirs, *dagger_dirs]))}: no sights.json of a train split: run "
                         "aeroact-sim-export --sights-only with the export's --split/--episodes/--seed/--out")
    colours = sorted(PALETTE)
    sentences = {(e, i, m): mirror_text(s) if m else s for (e, i), s in sights.items() for m in (False, True)}
    kinds = sorted({landmark_words(parse_sight(s)[0], colours)[1] for s in sentences.values() if parse_sight(s)})
    metres = sorted({p[2] for s in sentences.values() if (p := parse_sight(s)) and p[2] is not None})
    head = SightHead(vision.hidden_size, (vision.image_size // vision.patch_size) ** 2, colours, kinds, metres, width)
    keys = [k for k, s in sentences.items() if sight_labels(s, head) is not None]
    store = FrameStore(records, vision.image_size)
    frames = [store.get(*k) for k in tqdm(keys, desc="frames", unit="frame")]
    tokens = patch_tokens(model.vision_tower.eval(), frames, vision.image_size)
    labels = torch.tensor([sight_labels(sentences[k], head) for k in keys])
    # A recovery flight ("<id>-r<k>") is held out with its episode: the same route is not seen in training.
    held = {r.episode_id for r in records if held_out(demonstration_of(r.episode_id))} or {records[-1].episode_id}
    test = torch.tensor([k[0] in held for k in keys])
    train_idx, test_idx = torch.nonzero(~test)[:, 0], torch.nonzero(test)[:, 0]
    print(f"sight head: {len(train_idx)} training and {len(test_idx)} held-out frames (mirrored too), "
          f"{len(kinds)} kinds, {len(metres)} distances")
    xent = torch.nn.CrossEntropyLoss(ignore_index=-1)

    def loss_of(idx: torch.Tensor) -> torch.Tensor:
        where, distance = head(tokens[idx].float(), labels[idx, 0], labels[idx, 1])
        return xent(where, labels[idx, 2]) + xent(distance, labels[idx, 3])

    scores = fit_head(head, train_idx, loss_of, lambda: accuracy(head, tokens[test_idx], labels[test_idx]),
                      steps, batch, lr, "sight head")
    return head.eval(), scores


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m aeroact_ros.training.sight_head",
        description="Fit a sight checkpoint's sight head (where the named landmark is in the current frame and how "
                    "far, read from the frozen tower) on an export's sights.json, and save it beside the checkpoint.")
    p.add_argument("--policy", required=True, help="the sight checkpoint (data.sight) whose tower the head reads")
    p.add_argument("--data", required=True, nargs="+", metavar="DIR",
                   help="aeroact-sim-export directories with sights.json (an export, and its recovery flights' "
                        "beside it: <dir>-recovery)")
    p.add_argument("--dagger", nargs="+", default=[], metavar="DIR",
                   help="DAgger collections relabelled by the sight teacher (a run's work_dir/dagger-<r>): the "
                        "states the learner flew itself, each decision's frame with its true sight")
    p.add_argument("--steps", type=int, default=3000, help="training steps (batch 512)")
    p.add_argument("--width", type=int, default=64, help="the head's width (its name, patch and attention features)")
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--out", help="where to save the head (default: the checkpoint directory)")
    args = p.parse_args(argv)
    start, commit = time.time(), git_commit()  # the code this run runs
    head, scores = train_sight_head(args.policy, args.data, args.steps, lr=args.lr, dagger_dirs=args.dagger,
                                    width=args.width)
    out = Path(args.out or args.policy)
    out.mkdir(parents=True, exist_ok=True)
    head.save(out)
    record_provenance(out, {"data_dir": " ".join(args.data), "dagger_dirs": " ".join(args.dagger), "width": args.width,
                            "steps": args.steps, "lr": args.lr, "held_out": scores,
                            "wall_time_s": round(time.time() - start, 1), "git_commit": commit})
    print(f"saved {out}: held out " + ", ".join(f"{k} {v:.1f} %" for k, v in scores.items()) +
          f" ({time.time() - start:.0f} s)")
    return 0


def record_provenance(directory: Path, entry: dict, key: str = "sight_head") -> None:
    """Add how a head was trained to the checkpoint's PROVENANCE.json (under `key`), if it has one."""
    path = directory / PROVENANCE
    if path.is_file():
        path.write_text(json.dumps({**json.loads(path.read_text()), key: entry}, indent=2))


if __name__ == "__main__":
    raise SystemExit(main())
