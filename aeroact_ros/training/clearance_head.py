"""Fit a checkpoint's clearance head (`aeroact_ros.policy.clearance_head`) on simulator views.

    .venv/bin/python -m aeroact_ros.training.clearance_head --policy runs/clear \\
        --flights runs/eval/train_flights --episodes 400

The views are of two kinds, each labelled with how far a forward move can fly from it (the
depth layer's `sim_bridge.oracle.corridor_distance`, as the perception oracle tests it):
- every pose of the learner's own flights of training episodes (`--flights`: an `aeroact-eval
  --split train --out DIR` of the checkpoint), replayed: where it flies into buildings;
- views jittered around the reference poses of `--episodes` generated training episodes
  (`vision_pretrain.jittered_poses`), for the views it has not flown.
Each is also mirrored (the corridor is symmetric). The tower stays frozen: its patch tokens are
computed once and only the head learns. 10 % of the episodes are held out; the head is saved
beside the checkpoint (`clearance_head.safetensors` + `.json`), where `AeroActPolicy` finds it,
and its training is added to the checkpoint's PROVENANCE.json (`clearance_head`).
"""
from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from aeroact_ros.policy.clearance_head import REACHES, ClearanceHead, reach_class
from aeroact_ros.training.sight_head import fit_head, held_out, patch_tokens, record_provenance
from aeroact_ros.training.train import git_commit
from aeroact_ros.training.vision_pretrain import VisionConfig, jittered_poses


def flown_poses(flights: Path) -> list[tuple[str, int, list[float], float]]:
    """(episode id, scene, position, yaw) of every pose of the flights an `aeroact-eval --out` directory
    recorded, replayed primitive by primitive in `NavEnv` with its frames off (they are rendered later,
    once per kept view)."""
    from sim_bridge.env import NavEnv
    from sim_bridge.episodes import episode_from_id

    class Unrendered(NavEnv):
        def _frame(self, state: object) -> None:
            return None

    records = [json.loads(p.read_text()) for p in sorted((flights / "episodes").glob("*.json"))]
    if not records:
        raise SystemExit(f"{flights}/episodes holds no episode records: run aeroact-eval --split train --out {flights}")
    out = []
    for r in tqdm(records, desc="replay flights", unit="episode"):
        space = r.get("space", "aerialvln")
        env = Unrendered(split="train", max_steps=10_000, space=space)
        episode = episode_from_id(r["episode_id"], space)
        env.reset(episode)
        for name in (n for a in r["actions"] for n in a["primitives"]):
            state = env.uav.state
            out.append((r["episode_id"], episode.scene_seed, [float(v) for v in state.position], float(state.yaw)))
            if env.done:
                break
            env.step(name)
    return out


def reference_poses(n_episodes: int, n_views: int, seed: int) -> list[tuple[str, int, list[float], float]]:
    """(episode id, scene, position, yaw) of `n_views` views jittered around the reference poses of
    `n_episodes` generated training episodes."""
    from sim_bridge.episodes import generate_episode

    episodes = [generate_episode("train", seed, i) for i in tqdm(range(n_episodes), desc="episodes", unit="episode")]
    records = [{"reference_path": e.reference_path, "reference_yaw": e.reference_yaw, "scene_id": e.scene_seed,
                "episode_id": e.episode_id} for e in episodes]
    by_scene = {}
    for r in records:
        by_scene.setdefault(r["scene_id"], r["episode_id"])  # a view is held out with an episode of its scene
    return [(by_scene[s], s, p, y) for s, p, y in jittered_poses(records, n_views, VisionConfig(seed=seed))]


def render_views(poses: Sequence[tuple[str, int, list[float], float]], image_size: int
                 ) -> tuple[list[np.ndarray], np.ndarray, list[str]]:
    """The frames the policy sees at `poses` (those not inside a building), each one's corridor
    distance, and its episode id."""
    from sim_bridge.export import renderer_for
    from sim_bridge.oracle import perceive

    frames, clear, ids = [], [], []
    for episode_id, seed, position, yaw in tqdm(sorted(poses, key=lambda p: p[1]), desc="render views", unit="view"):
        renderer = renderer_for(seed, image_size)
        if renderer.scene.collides(position, 1.0):
            continue  # inside a building: a view the UAV never has
        layers = renderer.render_layers(position, yaw)  # one render for the frame and its label
        frames.append(layers.rgb)
        clear.append(perceive(renderer, renderer.scene, np.array(position), yaw, (), 0.0, layers=layers).clear)
        ids.append(episode_id)
    return frames, np.array(clear), ids


def blocked_scores(head: ClearanceHead, tokens: torch.Tensor, clear: np.ndarray) -> dict[str, float]:
    """Held-out class accuracy, and per reach the precision and recall of "a move that far is blocked", in %."""
    with torch.no_grad():
        p = head(tokens.float()).softmax(-1)
    truth = torch.tensor([reach_class(c, head.reaches) for c in clear])
    out = {"class": 100.0 * (p.argmax(-1) == truth).float().mean().item()}
    for k, r in enumerate(head.reaches):
        said, real = p[:, :k + 1].sum(-1) >= head.threshold, truth <= k
        out[f"precision_{r:g}m"] = 100.0 * (said & real).sum().item() / max(1, said.sum().item())
        out[f"recall_{r:g}m"] = 100.0 * (said & real).sum().item() / max(1, real.sum().item())
        out[f"blocked_{r:g}m"] = 100.0 * real.float().mean().item()
    return out


def train_clearance_head(policy_dir: str | Path, flights: Sequence[Path], n_episodes: int, n_views: int,
                         steps: int = 3000, batch: int = 512, lr: float = 2e-3, seed: int = 0
                         ) -> tuple[ClearanceHead, dict[str, float], int]:
    """Fit the head on the views of `flights` and of `n_episodes` generated episodes; returns it, its
    held-out scores and how many views it saw."""
    from aeroact_ros.policy.modeling import AeroActForCausalLM

    torch.manual_seed(seed)
    model = AeroActForCausalLM.from_pretrained(policy_dir)
    vision = model.config.vision_config
    poses = [p for f in flights for p in flown_poses(f)] + (reference_poses(n_episodes, n_views, seed) if n_views else [])
    frames, clear, ids = render_views(poses, vision.image_size)
    frames += [f[:, ::-1] for f in frames]  # mirrored: the same corridor
    clear, ids = np.concatenate([clear, clear]), ids + ids
    tokens = patch_tokens(model.vision_tower.eval(), frames, vision.image_size)
    head = ClearanceHead(vision.hidden_size, (vision.image_size // vision.patch_size) ** 2, REACHES)
    labels = torch.tensor([reach_class(c) for c in clear])
    held = {i for i in ids if held_out(i)} or {ids[-1]}  # a small set whose ids all miss the share: its last
    test = torch.tensor([i in held for i in ids])
    train_idx, test_idx = torch.nonzero(~test)[:, 0], torch.nonzero(test)[:, 0]
    print(f"clearance head: {len(train_idx)} training and {len(test_idx)} held-out views (mirrored too); blocked "
          + ", ".join(f"within {r:g} m {100 * (clear <= r).mean():.1f} %" for r in REACHES))
    xent = torch.nn.CrossEntropyLoss()
    scores = fit_head(head, train_idx, lambda idx: xent(head(tokens[idx].float()), labels[idx]),
                      lambda: blocked_scores(head, tokens[test_idx], clear[test_idx.numpy()]), steps, batch, lr,
                      "clearance head")
    return head.eval(), scores, len(frames)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m aeroact_ros.training.clearance_head",
        description="Fit a checkpoint's clearance head (how far a forward move can fly, read from the frozen tower's "
                    "tokens of the current frame) on simulator views labelled by the depth layer, and save it beside "
                    "the checkpoint: the policy then flies a forward move it sees blocked as a climb step.")
    p.add_argument("--policy", required=True, help="the checkpoint whose tower the head reads")
    p.add_argument("--flights", nargs="*", type=Path, default=[], metavar="DIR",
                   help="aeroact-eval --split train --out directories of this checkpoint: its own flights' poses")
    p.add_argument("--episodes", type=int, default=400, help="generated training episodes whose reference poses "
                                                             "the jittered views are drawn around")
    p.add_argument("--views", type=int, default=10_000, help="jittered views (0: the flights' poses only)")
    p.add_argument("--seed", type=int, default=0, help="episode generation, view sampling and training seed")
    p.add_argument("--steps", type=int, default=3000, help="training steps (batch 512)")
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--out", help="where to save the head (default: the checkpoint directory)")
    args = p.parse_args(argv)
    if not args.flights and not args.views:
        p.error("no views: give --flights, or --views above 0")
    start, commit = time.time(), git_commit()  # the code this run runs
    head, scores, views = train_clearance_head(args.policy, args.flights, args.episodes, args.views, args.steps,
                                               lr=args.lr, seed=args.seed)
    out = Path(args.out or args.policy)
    out.mkdir(parents=True, exist_ok=True)
    head.save(out)
    record_provenance(out, {"flights": " ".join(map(str, args.flights)), "episodes": args.episodes, "views": args.views,
                            "rendered": views, "seed": args.seed, "steps": args.steps, "lr": args.lr,
                            "held_out": scores, "wall_time_s": round(time.time() - start, 1), "git_commit": commit},
                      "clearance_head")
    print(f"saved {out}: held out " + ", ".join(f"{k} {v:.1f}" for k, v in scores.items()) +
          f" ({time.time() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
