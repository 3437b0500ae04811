"""Dense perception pre-training of the vision tower on the simulator's per-pixel ground truth.

Why: trained from scratch on next-token loss alone, the embedded tower named the colour of the
building ahead 21 % of the time (12 colours), so "turn towards the red tower" could not be
grounded. The renderer knows what every pixel shows, so each frame gives one label per patch
(what kind of surface, which colour, how far, and with `bearing_weight` where the landmark it
belongs to lies) instead of one answer per sample. The tower learns
these first; the VLM is then trained from it as usual (the `vision:` section of a training YAML).

Poses are the training episodes' reference poses, jittered so that the off-route views a
learner flies into are covered too. Frames go through the export's JPEG round trip.
"""
from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from sim_bridge.episodes import MAX_ALT, START_Z, anchor_point, local_landmarks, relative_bearing
from sim_bridge.world import PALETTE, PATCH_KINDS

#: Per-patch classes: sky, untextured ground, ground patch kinds, box kinds.
BOX_KINDS = ("building", "tower", "water_tank", "leg", "stadium", "bridge", "tree")
SURFACES = ("sky", "ground", *PATCH_KINDS, *BOX_KINDS)
COLOURS = ("none", *PALETTE)  # "none": not a box
MAX_DEPTH = 400.0  # metres; depth targets are log(1 + d) / log(1 + MAX_DEPTH)
JPEG_QUALITY = 90  # as sim_bridge.export writes frames
BEARING_UNIT = 45.0  # degrees; bearing targets are bearing / 45 (half the field of view), clipped to +-2


class VisionPretrainError(ValueError):
    """The vision pre-training settings or data are unusable."""


@dataclass(frozen=True)
class VisionConfig:
    """The `vision:` section of a training YAML; frames = 0 skips pre-training."""

    frames: int = 0  # rendered frames (10 % held out for the reported accuracy)
    steps: int = 1500
    batch_size: int = 64
    learning_rate: float = 1e-3
    warmup_ratio: float = 0.05
    weight_decay: float = 0.01
    jitter_xy: float = 8.0  # metres, std of the position jitter around reference poses
    jitter_z: float = 4.0
    random_yaw: float = 0.5  # fraction of frames with a uniformly random heading
    seed: int = 0
    workers: int = 2  # render processes
    freeze: bool = False  # keep the tower fixed while the VLM trains (DAgger rounds too): ~1/3 faster steps
    # Loss weight of each patch's landmark bearing (0 = off, the shipped tower): where a "where is X"
    # answer comes from, finer than the patch grid (a 15-degree patch against 7.5-degree answer bands).
    bearing_weight: float = 0.0
    # Loss weight of each surface class's own depth in a patch (0 = off, the shipped tower): how far the
    # red tower is when it is a sliver of its patch, which the patch's mean depth does not say.
    class_depth_weight: float = 0.0
    # A finished run's checkpoint (dir or "embedded") whose tower a fresh model takes instead of
    # pre-training its own: runs then share one tower (paired ablations) and skip the ~9 min here.
    tower_from: str | None = None


@dataclass(frozen=True)
class DenseSet:
    """Rendered frames with their patch targets."""

    frames: np.ndarray  # (N, S, S, 3) uint8
    surface: np.ndarray  # (N, P, len(SURFACES)) float32 pixel fractions
    colour: np.ndarray  # (N, P, len(COLOURS)) float32 pixel fractions
    depth: np.ndarray  # (N, P) float32 normalised mean log depth
    bearing: np.ndarray  # (N, P, 2) float32: mean landmark bearing / BEARING_UNIT, fraction of pixels with one
    class_depth: np.ndarray  # (N, P, len(SURFACES)) float32: each class's normalised mean log depth (0: absent)


def pixel_bearings(scene: Any, position: Sequence[float], yaw: float, box: np.ndarray,
                   ground_patch: np.ndarray) -> np.ndarray:
    """Per pixel, the bearing (degrees, CCW+) of the landmark it shows, as the spatial QA measures
    it (`anchor_point`); a box outside every landmark counts as its own; NaN for other ground and sky."""
    xy = np.asarray(position[:2], np.float64)
    of_box: dict[int, np.ndarray] = {}
    of_patch: dict[int, np.ndarray] = {}
    for lm in local_landmarks(scene, xy):
        anchor = anchor_point(scene, lm, xy)
        for i in lm.box_ids:
            of_box.setdefault(i, anchor)
        for i in lm.patch_ids:
            of_patch.setdefault(i, anchor)
    box_deg = np.array([math.degrees(relative_bearing(position, yaw, of_box.get(i, np.asarray(b.center))))
                        for i, b in enumerate(scene.boxes)] + [np.nan])
    patch_deg = np.array([math.degrees(relative_bearing(position, yaw, of_patch[i])) if i in of_patch else np.nan
                          for i in range(len(scene.patches))] + [np.nan])
    return np.where(box >= 0, box_deg[box], np.where(box == -1, patch_deg[ground_patch], np.nan))


def patch_targets(renderer: Any, layers: Any, position: Sequence[float], yaw: float,
                  patch: int) -> tuple[np.ndarray, ...]:
    """Surface and colour pixel fractions, mean log depth, landmark bearing (`DenseSet.bearing`) and
    each surface class's own mean log depth of each patch of a level frame that `renderer` (a
    `sim_bridge.render.Renderer`) drew at `position`, `yaw` as `layers`."""
    scene = renderer.scene
    size = layers.box_index.shape[0]
    box = layers.box_index.ravel()
    surface = np.where(box == -2, 0, 1)
    colour = np.zeros(box.shape, np.int64)
    boxed = np.flatnonzero(box >= 0)
    if boxed.size:
        kinds = np.array([2 + len(PATCH_KINDS) + BOX_KINDS.index(b.kind) for b in scene.boxes])
        colours = np.array([1 + list(PALETTE).index(b.color) for b in scene.boxes])
        surface[boxed], colour[boxed] = kinds[box[boxed]], colours[box[boxed]]
    ground = np.flatnonzero(box == -1)
    ground_patch = np.full(box.shape, -1)
    if ground.size:
        hit = layers.depth.ravel()[ground, None] * renderer.ray_directions(yaw)[ground]
        gx, gy = position[0] + hit[:, 0], position[1] + hit[:, 1]
        for j, p in enumerate(scene.patches):  # later patches are drawn over earlier ones, as in the texture
            inside = (gx >= p.xmin) & (gx <= p.xmax) & (gy >= p.ymin) & (gy <= p.ymax)
            surface[ground[inside]] = 2 + PATCH_KINDS.index(p.kind)
            ground_patch[ground[inside]] = j
    grid = size // patch
    cells = (np.arange(size) // patch).clip(max=grid - 1)
    cell = (cells[:, None] * grid + cells[None, :]).ravel()
    n = grid * grid
    counts = np.bincount(cell, minlength=n)[:, None].astype(np.float32)
    s = np.zeros((n, len(SURFACES)), np.float32)
    np.add.at(s, (cell, surface), 1.0)
    c = np.zeros((n, len(COLOURS)), np.float32)
    np.add.at(c, (cell, colour), 1.0)
    log_depth = np.log1p(np.minimum(layers.depth.ravel(), MAX_DEPTH)) / math.log1p(MAX_DEPTH)
    d = np.bincount(cell, log_depth, minlength=n) / counts[:, 0]
    by_class = np.zeros((n, len(SURFACES)), np.float32)
    np.add.at(by_class, (cell, surface), log_depth)
    deg = pixel_bearings(scene, position, yaw, box, ground_patch)
    known = ~np.isnan(deg)
    with_bearing = np.bincount(cell, known, minlength=n)
    unit = np.clip(np.nan_to_num(deg) / BEARING_UNIT, -2.0, 2.0)
    b = np.bincount(cell, np.where(known, unit, 0.0), minlength=n) / np.maximum(with_bearing, 1)
    bearing = np.stack([b, with_bearing / counts[:, 0]], 1).astype(np.float32)
    return s / counts, c / counts, d.astype(np.float32), bearing, by_class / np.maximum(s, 1.0)


def jittered_poses(episodes: Sequence[dict[str, Any]], n: int, cfg: VisionConfig) -> list[tuple[int, list[float], float]]:
    """`n` (scene, position, yaw) views near the reference poses of `episodes` (export records):
    jittered by `cfg.jitter_xy` / `jitter_z`, a `cfg.random_yaw` share of them facing anywhere."""
    rng = np.random.default_rng(cfg.seed)
    out = []
    for _ in range(n):
        e = episodes[rng.integers(len(episodes))]
        path, yaws = e["reference_path"], e["reference_yaw"]
        i = int(rng.integers(len(path)))
        p = np.asarray(path[i], np.float64) + rng.normal(0, [cfg.jitter_xy, cfg.jitter_xy, cfg.jitter_z])
        p[2] = float(np.clip(p[2], START_Z, MAX_ALT))  # the altitudes episodes fly at
        yaw = float(rng.uniform(-math.pi, math.pi)) if rng.random() < cfg.random_yaw else float(yaws[i] + rng.normal(0, 0.3))
        out.append((int(e["scene_id"]), p.tolist(), yaw))
    return out


def _render_chunk(args: tuple[list[tuple[int, list[float], float]], int, int]) -> list[tuple[np.ndarray, ...]]:
    from sim_bridge.export import renderer_for

    poses, size, patch = args
    out = []
    for seed, pos, yaw in poses:
        renderer = renderer_for(seed, size)
        if renderer.scene.collides(pos, 1.0):
            continue  # inside a building: a view the UAV never has
        layers = renderer.render_layers(pos, yaw)
        _, jpg = cv2.imencode(".jpg", layers.rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        rgb = cv2.imdecode(jpg, cv2.IMREAD_COLOR)[:, :, ::-1]
        out.append((rgb, *patch_targets(renderer, layers, pos, yaw, patch)))
    return out


def render_dense_set(episodes: Sequence[dict[str, Any]], cfg: VisionConfig, image_size: int, patch: int) -> DenseSet:
    """Render `cfg.frames` jittered reference views of `episodes` (export records with poses)."""
    if not episodes:
        raise VisionPretrainError("vision pre-training needs exported episodes with reference poses")
    poses = sorted(jittered_poses(episodes, cfg.frames, cfg), key=lambda p: p[0])  # group by scene: renderer reuse
    chunks = [poses[i:i + 200] for i in range(0, len(poses), 200)]
    rows: list[tuple[np.ndarray, ...]] = []
    with ProcessPoolExecutor(max(1, cfg.workers)) as pool, tqdm(total=len(poses), desc="render dense labels",
                                                               unit="frame") as bar:
        for chunk, got in zip(chunks, pool.map(_render_chunk, [(c, image_size, patch) for c in chunks])):
            rows += got
            bar.update(len(chunk))
    order = np.random.default_rng(cfg.seed + 1).permutation(len(rows))  # held-out part spans all scenes
    return DenseSet(*(np.stack([rows[i][k] for i in order]) for k in range(6)))


class DenseHead(torch.nn.Module):
    """Linear read-out of each patch token: surface logits, colour logits, depth, bearing, class depths."""

    def __init__(self, hidden: int) -> None:
        super().__init__()
        self.proj = torch.nn.Linear(hidden, 2 * len(SURFACES) + len(COLOURS) + 2)

    def forward(self, tokens: torch.Tensor) -> tuple[torch.Tensor, ...]:
        out = self.proj(tokens)
        ns, nc = len(SURFACES), len(COLOURS)
        return out[..., :ns], out[..., ns:ns + nc], out[..., ns + nc], out[..., ns + nc + 1], out[..., -ns:]


def dense_loss(outputs: tuple[torch.Tensor, ...], surface: torch.Tensor, colour: torch.Tensor,
               depth: torch.Tensor, bearing: torch.Tensor, class_depth: torch.Tensor,
               bearing_weight: float = 0.0, class_depth_weight: float = 0.0) -> torch.Tensor:
    """Soft-target CE on surface and colour fractions, squared error on depth, (weighted by the
    share of the patch that shows a landmark) on bearing, and on the depth of each class present."""
    s_logits, c_logits, d_pred, b_pred, cd_pred = outputs
    ce_s = -(surface * F.log_softmax(s_logits, -1)).sum(-1).mean()
    ce_c = -(colour * F.log_softmax(c_logits, -1)).sum(-1).mean()
    loss = ce_s + ce_c + 10.0 * F.mse_loss(d_pred, depth)
    if bearing_weight > 0:
        shown = bearing[..., 1]
        loss = loss + bearing_weight * (shown * (b_pred - bearing[..., 0]) ** 2).sum() / shown.sum().clamp(min=1.0)
    if class_depth_weight > 0:
        present = (surface > 0).float()
        loss = loss + class_depth_weight * (present * (cd_pred - class_depth) ** 2).sum() / present.sum().clamp(min=1.0)
    return loss


def _batches(data: DenseSet, idx: np.ndarray, image_size: int) -> tuple[torch.Tensor, ...]:
    from aeroact_ros.policy.processing import preprocess_frames

    return (preprocess_frames(list(data.frames[idx]), image_size), torch.from_numpy(data.surface[idx]),
            torch.from_numpy(data.colour[idx]), torch.from_numpy(data.depth[idx]), torch.from_numpy(data.bearing[idx]),
            torch.from_numpy(data.class_depth[idx]))


@torch.no_grad()
def dense_accuracy(tower: torch.nn.Module, head: DenseHead, data: DenseSet, idx: np.ndarray,
                   image_size: int, with_bearing: bool = False, with_class_depth: bool = False) -> dict[str, Any]:
    """Held-out patch accuracy: majority surface, majority colour of patches at least half box, depth
    error; with `with_bearing` / `with_class_depth` (only meaningful when the head learns them) the
    bearing error in degrees of patches at least half landmark, and the depth error of classes covering
    at most a quarter of their patch (the slivers the patch's mean depth misses)."""
    tower.eval()
    hits_s = hits_c = n_c = 0
    err, b_err, cd_err = [], [], []
    for start in range(0, len(idx), 128):
        px, surface, colour, depth, bearing, class_depth = _batches(data, idx[start:start + 128], image_size)
        s, c, d, b, cd = head(tower(pixel_values=px).last_hidden_state)
        hits_s += int((s.argmax(-1) == surface.argmax(-1)).sum())
        boxed = colour[..., 0] <= 0.5
        hits_c += int((c[..., 1:].argmax(-1) == colour[..., 1:].argmax(-1))[boxed].sum())
        n_c += int(boxed.sum())
        err.append((d - depth).abs().flatten() * math.log1p(MAX_DEPTH))
        b_err.append((b - bearing[..., 0]).abs()[bearing[..., 1] >= 0.5] * BEARING_UNIT)
        sliver = (surface > 0) & (surface <= 0.25)
        cd_err.append((cd - class_depth).abs()[sliver] * math.log1p(MAX_DEPTH))
    tower.train()
    n = len(idx) * data.surface.shape[1]
    out = {"surface_acc": round(hits_s / max(n, 1), 4), "colour_acc": round(hits_c / max(n_c, 1), 4),
           "log_depth_mae": round(float(torch.cat(err).mean()), 4), "patches": n, "box_patches": n_c}
    b_err_all = torch.cat(b_err)
    if with_bearing and len(b_err_all):
        out.update(bearing_mae_deg=round(float(b_err_all.mean()), 2), landmark_patches=len(b_err_all))
    cd_err_all = torch.cat(cd_err)
    if with_class_depth and len(cd_err_all):
        out.update(sliver_log_depth_mae=round(float(cd_err_all.mean()), 4), slivers=len(cd_err_all))
    return out


def pretrain_tower(tower: torch.nn.Module, data: DenseSet, cfg: VisionConfig, image_size: int,
                   probe: bool = False, head: DenseHead | None = None) -> dict[str, Any]:
    """Train `tower` (a SiglipVisionModel, in place) with a linear dense head; returns a summary.

    `probe` trains only the head: a linear probe of what a frozen tower already encodes."""
    started = time.time()
    gen = torch.Generator().manual_seed(cfg.seed)
    n_val = max(1, len(data.frames) // 10)
    val, train = np.arange(n_val), np.arange(n_val, len(data.frames))
    if len(train) < cfg.batch_size:
        raise VisionPretrainError(f"{len(data.frames)} frames are too few for batch size {cfg.batch_size}")
    if head is None:  # a caller that passes its own keeps it
        head = DenseHead(tower.config.hidden_size)
    params = [*head.parameters()] if probe else [*tower.parameters(), *head.parameters()]
    opt = torch.optim.AdamW(params, lr=cfg.learning_rate, weight_decay=cfg.weight_decay)
    warm = max(1, int(cfg.warmup_ratio * cfg.steps))
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min(1.0, (s + 1) / warm) * 0.5 * (1 + math.cos(math.pi * min(s, cfg.steps) / cfg.steps)))
    shown = {"with_bearing": cfg.bearing_weight > 0, "with_class_depth": cfg.class_depth_weight > 0}
    before = dense_accuracy(tower, head, data, val, image_size, **shown)
    tower.train()
    losses = []
    for _ in tqdm(range(cfg.steps), desc="probe vision tower" if probe else "pretrain vision tower", unit="step"):
        idx = train[torch.randint(len(train), (cfg.batch_size,), generator=gen).numpy()]
        targets = _batches(data, idx, image_size)
        with torch.set_grad_enabled(not probe):
            tokens = tower(pixel_values=targets[0]).last_hidden_state
        loss = dense_loss(head(tokens), *targets[1:], cfg.bearing_weight, cfg.class_depth_weight)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        sched.step()
        losses.append(loss.item())
    return {"config": asdict(cfg), "probe": probe, "frames": len(data.frames), "held_out": n_val, "before": before,
            "after": dense_accuracy(tower, head, data, val, image_size, **shown),
            "first_loss": round(float(np.mean(losses[:20])), 4), "final_loss": round(float(np.mean(losses[-20:])), 4),
            "wall_time_s": round(time.time() - started, 1)}


def pretrain_vision(model: Any, data_dir: Path, split: str, cfg: VisionConfig, image_size: int,
                    summary_path: Path | None = None, probe: bool = False, head: DenseHead | None = None) -> dict[str, Any]:
    """Render dense labels for the episodes in `data_dir/<split>.json` and pre-train (or probe)
    `model.vision_tower`."""
    split_json = data_dir / f"{split}.json"
    try:
        episodes = [e for e in json.loads(split_json.read_text())["episodes"] if e.get("reference_path")]
    except (OSError, KeyError, ValueError) as exc:
        raise VisionPretrainError(f"vision pre-training reads poses from {split_json}: {exc}") from exc
    patch = model.config.vision_config.patch_size
    data = render_dense_set(episodes, cfg, image_size, patch)
    summary = pretrain_tower(model.vision_tower, data, cfg, image_size, probe, head)
    if summary_path is not None:
        summary_path.write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    """Linear probe of a checkpoint's tower: how well its patch tokens encode surface, colour, depth
    and landmark bearing."""
    import argparse

    from aeroact_ros.policy.modeling import AeroActForCausalLM
    from aeroact_ros.policy import checkpoint_dir

    p = argparse.ArgumentParser(prog="python -m aeroact_ros.training.vision_pretrain",
                                description="Linear probe of an AeroAct checkpoint's vision tower on dense simulator "
                                            "labels (held-out patch accuracy of a head trained on frozen tokens).")
    p.add_argument("--policy", required=True, help='"embedded" or an AeroAct checkpoint directory')
    p.add_argument("--data", required=True, help="an export directory with <split>.json (reference poses)")
    p.add_argument("--split", default="train", help="which <split>.json of --data gives the poses")
    p.add_argument("--frames", type=int, default=3000, help="rendered views (10 %% held out for the accuracy)")
    p.add_argument("--steps", type=int, default=600, help="head training steps (batch 64)")
    p.add_argument("--threads", type=int, default=2, help="torch threads")
    p.add_argument("--random-init", action="store_true",
                   help="probe a freshly initialised tower of the checkpoint's size instead (the baseline)")
    p.add_argument("--seed", type=int, default=0, help="frame sampling, training and --random-init seed")
    p.add_argument("--save-head", type=Path, metavar="PATH",
                   help="keep the trained head (with the tower's path) for `aeroact-eval --policy perception-oracle "
                        "--oracle-tower PATH`: the oracle then sees what this tower's patch tokens say")
    args = p.parse_args(argv)
    if args.save_head and args.random_init:
        p.error("--save-head keeps a head for the checkpoint's own tower, not a random one")
    torch.set_num_threads(args.threads)
    directory = checkpoint_dir(args.policy)
    if directory is None or not (directory / "config.json").is_file():
        raise SystemExit(f"vision probe: {args.policy} is not an AeroAct checkpoint directory")
    model = AeroActForCausalLM.from_pretrained(directory)
    if args.random_init:
        torch.manual_seed(args.seed)
        model = AeroActForCausalLM(model.config)
    cfg = VisionConfig(frames=args.frames, steps=args.steps, seed=args.seed, bearing_weight=1.0, class_depth_weight=10.0)
    head = DenseHead(model.config.vision_config.hidden_size)
    try:
        summary = pretrain_vision(model, Path(args.data), args.split, cfg, model.config.vision_config.image_size,
                                  probe=True, head=head)
    except VisionPretrainError as exc:
        raise SystemExit(f"vision probe: {exc}") from exc
    if args.save_head:
        torch.save({"tower": str(directory.resolve()), "head": head.state_dict(), "after": summary["after"]},
                   args.save_head)
    print(json.dumps({"policy": args.policy, "random_init": args.random_init,
                      **{k: summary[k] for k in ("frames", "before", "after")}}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
