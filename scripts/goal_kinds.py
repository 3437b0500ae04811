#!/usr/bin/env python
"""Success by the kind of goal an episode ends at, and where the stops that missed it were.

Reads the episode records `aeroact-eval --out DIR` wrote (simulator episodes) and sorts them by
their last part's kind ("above": hover over the landmark, or "stop_near": stop a stated distance
short of it; every episode ends with one of the two) and difficulty. The goal of an "above" part
is the landmark's centre (the river's nearest centre-line point), and a drone over a wide
landmark's edge is past the success radius from it (the sight sentences said "below you" there
before "below you" meant near its middle); so each stop that missed its goal is placed against the
landmark's rectangle: "short of it" (not over it yet: how far from its nearest edge) or "over it,
off the goal" (over the landmark, farther than the success radius from its centre).

    .venv/bin/python scripts/goal_kinds.py runs/eval_fast_seed1_val_unseen [OUT ...]
"""
from __future__ import annotations

import argparse
import json
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from aeroact_ros.metrics import SUCCESS_RADIUS
from sim_bridge.episodes import Episode, episode_from_id, landmark_rect, rect_gap, scene_for
from sim_bridge.oracle import named_landmarks


def missed_stop(record: dict, episode: Episode) -> tuple[str, float]:
    """Where a stop that missed its goal is: ("short of it", metres to the landmark's nearest edge)
    or ("over it, off the goal", metres to the goal), against the last part's landmark."""
    last = episode.sub_instructions[-1]
    scene = scene_for(episode.scene_seed)
    found = named_landmarks(scene, np.asarray(episode.goal), [last.landmark])
    at = np.asarray(record["path"][-1], float)
    if not found:  # a goal not anchored on a landmark: only its distance
        return "short of it", float(record["ne"])
    gap = rect_gap(*landmark_rect(scene, found[0][1]), at)
    if gap > 0.0:
        return "short of it", gap
    return "over it, off the goal", float(np.linalg.norm(at[:2] - np.asarray(episode.goal)[:2]))


def report(records: list[dict]) -> list[str]:
    """The lines printed for one evaluation: SR / OSR by last part's kind and difficulty, then the
    missed stops of each kind by `missed_stop`, with their median metres."""
    table: dict[tuple[str, str], list[tuple[bool, bool]]] = defaultdict(list)
    missed: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for record in records:
        episode = episode_from_id(record["episode_id"], record.get("space", "aerialvln"))
        kind = episode.sub_instructions[-1].spec.get("kind", "?")
        table[(kind, record["difficulty"])].append((record["success"] > 0, record["oracle_success"] > 0))
        if record.get("ended") == "stop" and not record["success"]:
            where, metres = missed_stop(record, episode)
            missed[kind][where].append(metres)
    lines = []
    for kind in sorted({k for k, _ in table}):
        cells = {level: table[(kind, level)] for level in ("easy", "moderate", "hard") if table[(kind, level)]}
        flat = [x for cell in cells.values() for x in cell]
        lines.append(f"{kind}: {len(flat)} episodes, SR {100 * np.mean([s for s, _ in flat]):.1f} / OSR "
                     f"{100 * np.mean([o for _, o in flat]):.1f} (" +
                     ", ".join(f"{level} {sum(s for s, _ in c)}/{len(c)}" for level, c in cells.items()) + ")")
        for where, metres in sorted(missed[kind].items()):
            lines.append(f"  stopped and missed, {where}: {len(metres)}, median {np.median(metres):.0f} m")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path, nargs="+", help="`aeroact-eval --out` directories of simulator episodes")
    args = ap.parse_args()
    for out in args.out:
        records = [json.loads(p.read_text()) for p in sorted((out / "episodes").glob("*.json"))]
        if not records:
            raise SystemExit(f"{out}/episodes holds no episode records: run aeroact-eval --out {out} first")
        ended = Counter(r.get("ended", "?") for r in records)
        print(f"{out}: {len(records)} episodes, success within {SUCCESS_RADIUS:.0f} m of the goal; ended by " +
              ", ".join(f"{k} {v}" for k, v in ended.most_common()))
        print("\n".join(report(records)))


if __name__ == "__main__":
    main()
