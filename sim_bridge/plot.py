"""Episode figures: a top-down map with reference vs executed path, and strips of egocentric frames.

CLI (`aeroact-sim-plot`):
    aeroact-sim-plot --split val_unseen --seed 0 --episode-index 3 --out map.png \\
        [--trajectory eval/episodes/<id>.json] [--frames-out strip.png] [--map-out city.png]
"""
from __future__ import annotations

import argparse
import json
import sys
import textwrap
from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from aeroact_ros.actions import merge_actions  # noqa: E402
from aeroact_ros.keyframes import sample_keyframe_indices  # noqa: E402
from sim_bridge.render import Renderer, render_topdown  # noqa: E402
from sim_bridge.world import Scene, generate_scene  # noqa: E402

Path3 = Sequence[Sequence[float]]


class PlotError(ValueError):
    """Bad plot input (empty path, unreadable trajectory file, ...)."""


def _as_path(path: Path3, what: str) -> np.ndarray:
    arr = np.asarray(path, dtype=float)
    if arr.ndim != 2 or arr.shape[0] == 0 or arr.shape[1] != 3 or not np.all(np.isfinite(arr)):
        raise PlotError(f"{what} must be a non-empty list of finite (x, y, z), got shape {arr.shape}")
    return arr


def _save(fig: Any, title: str, wrap: int, out_png: str | Path, dpi: int) -> Path:
    """Title (wrapped at `wrap` characters), lay out, write the PNG (making its folder), close."""
    if title:
        fig.suptitle("\n".join(textwrap.wrap(title, wrap)), fontsize=9)
    fig.tight_layout()
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out


def plot_episode(scene: Scene, reference_path: Path3, executed_path: Path3 | None, goal: Sequence[float],
                 success_radius: float, out_png: str | Path, title: str = "") -> Path:
    """Top-down map (zoomed to the episode) plus an altitude profile; returns the PNG path."""
    ref = _as_path(reference_path, "reference_path")
    exe = _as_path(executed_path, "executed_path") if executed_path is not None and len(executed_path) else None
    goal = np.asarray(goal, dtype=float)
    x0, y0, x1, y1 = scene.extent
    fig, (ax, alt) = plt.subplots(1, 2, figsize=(11, 6), gridspec_kw={"width_ratios": [3, 2]})
    ax.imshow(render_topdown(scene, 1000), extent=(x0, x1, y0, y1), interpolation="bilinear")
    ax.plot(ref[:, 0], ref[:, 1], "--", color="white", lw=3.0)
    ax.plot(ref[:, 0], ref[:, 1], "--", color="black", lw=1.6, label="reference")
    if exe is not None:
        ax.plot(exe[:, 0], exe[:, 1], "-", color="#ff2d6f", lw=2.0, label="executed")
    ax.plot(*ref[0, :2], "o", color="#00c853", ms=9, mec="black", label="start")
    ax.add_patch(Circle(goal[:2], success_radius, fill=False, ec="#ffd600", lw=2.5, label=f"goal ({success_radius:g} m)"))
    ax.plot(*goal[:2], "*", color="#ffd600", ms=14, mec="black")
    pts = np.vstack([ref[:, :2], goal[None, :2]] + ([exe[:, :2]] if exe is not None else []))
    lo, hi = pts.min(0) - success_radius - 25, pts.max(0) + success_radius + 25
    half = max(float((hi - lo).max()) / 2, 70.0)
    half = min(half, (x1 - x0) / 2, (y1 - y0) / 2)
    mid = np.clip((lo + hi) / 2, (x0 + half, y0 + half), (x1 - half, y1 - half))  # stay on the map
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.legend(loc="lower right", fontsize=8, framealpha=0.9)
    alt.plot(ref[:, 2], "--", color="black", label="reference")
    if exe is not None:
        alt.plot(exe[:, 2], "-", color="#ff2d6f", label="executed")
    alt.axhline(goal[2], color="#ffd600", lw=1.5, label="goal altitude")
    alt.set_xlabel("step")
    alt.set_ylabel("altitude (m)")
    alt.grid(alpha=0.3)
    alt.legend(fontsize=8)
    return _save(fig, title, 130, out_png, dpi=110)


def plot_episode_record(episode: Any, executed_path: Path3 | None, out_png: str | Path, success_radius: float = 20.0) -> Path:
    """`plot_episode` for a `sim_bridge.episodes.Episode` (scene from its seed, title from its instruction)."""
    return plot_episode(generate_scene(episode.scene_seed), episode.reference_path, executed_path, episode.goal,
                        success_radius, out_png, f"{episode.episode_id}: {episode.instruction}")


def frames_strip(frames: Sequence[np.ndarray], captions: Sequence[str], out_png: str | Path, title: str = "",
                 cols: int = 4) -> Path:
    """Egocentric frames in a grid, each with its caption (e.g. the action chosen there)."""
    if not frames or len(frames) != len(captions):
        raise PlotError(f"need one caption per frame and at least one frame, got {len(frames)} frames, {len(captions)} captions")
    cols = max(1, min(cols, len(frames)))
    rows = -(-len(frames) // cols)
    titles = ["\n".join(line for part in caption.split("\n") for line in textwrap.wrap(part, 34)) for caption in captions]
    lines = max(t.count("\n") + 1 for t in titles)  # rows grow with the longest caption, so none overlaps
    fig, axes = plt.subplots(rows, cols, figsize=(3.0 * cols, (3.3 + 0.16 * lines) * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, frame, title in zip(axes.ravel(), frames, titles):
        ax.imshow(frame)
        ax.set_title(title, fontsize=8)
    return _save(fig, title, 120, out_png, dpi=100)


def reference_frames(scene: Scene, episode: Any, count: int = 8) -> tuple[list[np.ndarray], list[str]]:
    """Frames at sampled merged-action starts along the reference, captioned with the action taken."""
    merged = merge_actions(episode.actions, space=episode.space)
    picks = [merged[i] for i in sample_keyframe_indices(len(merged), count)]
    renderer = Renderer(scene)
    frames = [renderer.render(episode.reference_path[m.start], episode.reference_yaw[m.start]) for m in picks]
    return frames, [f"step {m.start}: {m.text.removeprefix('The next action is ')}" for m in picks]


def load_trajectory(path: str | Path) -> list[tuple[float, float, float]]:
    """Executed path from a JSON file: a list of (x, y, z), or an object with "path"/"executed_path"."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise PlotError(f"cannot read trajectory {path}: {exc}") from exc
    if isinstance(data, dict):
        data = data.get("path", data.get("executed_path"))
    return [tuple(p) for p in _as_path(data if data is not None else [], f"trajectory in {path}")]


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="aeroact-sim-plot", description="Top-down plot (and frame strip) of a generated episode.")
    ap.add_argument("--split", default="val_unseen", help="train | val_seen | val_unseen")
    ap.add_argument("--seed", type=int, default=0, help="episode generation seed")
    ap.add_argument("--episode-index", type=int, default=0, help="index of the episode within (split, seed)")
    ap.add_argument("--out", required=True, help="output PNG for the top-down map")
    ap.add_argument("--trajectory", help="JSON with the executed path (list of xyz, or {'path': [...]}, "
                                         "e.g. aeroact-eval's episodes/<id>.json)")
    ap.add_argument("--frames-out", help="also write a strip of egocentric frames along the reference to this PNG")
    ap.add_argument("--frames", type=int, default=8, help="frames in the strip")
    ap.add_argument("--map-out", help="also write the whole labelled city map of the episode's scene to this PNG")
    ap.add_argument("--success-radius", type=float, default=20.0, help="goal circle radius (m)")
    args = ap.parse_args(argv)
    from sim_bridge.episodes import EpisodeError, generate_episode  # the sim's episode module (heavy import)
    from sim_bridge.world import WorldError

    try:
        episode = generate_episode(args.split, args.seed, args.episode_index)
        executed = load_trajectory(args.trajectory) if args.trajectory else None
        scene = generate_scene(episode.scene_seed)
        print(plot_episode(scene, episode.reference_path, executed, episode.goal, args.success_radius, args.out,
                           f"{episode.episode_id}: {episode.instruction}"))
        if args.map_out:
            Path(args.map_out).parent.mkdir(parents=True, exist_ok=True)
            plt.imsave(args.map_out, render_topdown(scene, 1000))
            print(args.map_out)
        if args.frames_out:
            frames, captions = reference_frames(scene, episode, args.frames)
            print(frames_strip(frames, captions, args.frames_out, episode.instruction))
    except (PlotError, EpisodeError, WorldError) as exc:
        print(f"aeroact-sim-plot: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
