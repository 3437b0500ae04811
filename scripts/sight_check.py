#!/usr/bin/env python
"""Were a sight policy's words true where it flew?

Reads the episode records `aeroact-eval --out DIR` wrote for a `data.sight` checkpoint (simulator
episodes), replays each episode's primitives from its start, and at every decision reads what the
frame at the drone's own pose shows of the landmark the policy named (`sights.sight_text`, from
its pixels at the model's 96 px frame size), and what it then did. Step-wise scoring (`aeroact-eval --stepwise`) checks
the sentences on the reference's states; this checks them on the learner's, where "not in view"
may well be true.

    .venv/bin/python scripts/sight_check.py runs/eval_pos2_psight_val_unseen
"""
from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np

from aeroact_ros.actions import ACTION_SPACES, LABEL_PREFIX
from aeroact_ros.prompts import DONE
from aeroact_ros.training.dataset import sight_parts
from sim_bridge.episodes import RADIUS, episode_from_id, scene_for
from sim_bridge.export import renderer_for
from sim_bridge.sights import sight_text
from sim_bridge.uav import UAV, NoObstacles, UAVState

def said_and_true(record: dict, frame_size: int) -> list[tuple[str, str, str]]:
    """(where the policy said its landmark is, where the frame at its pose shows it, the primitive
    it then flew) per decision."""
    episode = episode_from_id(record["episode_id"], record.get("space", "aerialvln"))
    scene, space = scene_for(episode.scene_seed), ACTION_SPACES[episode.space]
    renderer = renderer_for(episode.scene_seed, frame_size)
    uav = UAV(NoObstacles(), UAVState(np.array(episode.start_position, float), episode.start_yaw), RADIUS)
    out = []
    for action in record["actions"]:
        said = sight_parts(action["text"].split(LABEL_PREFIX)[0].strip().removeprefix(DONE).lstrip())  # parts: "Done." first
        if said is not None:
            name = said[0][:1].lower() + said[0][1:]
            shown = sight_parts(sight_text(renderer, scene, uav.state.position.copy(), uav.state.yaw, name))
            out.append((said[1], shown[1], (action["primitives"] or ["none"])[0]))
        for name in action["primitives"]:
            if name != "stop":
                uav.apply(space.primitive(name))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", help="an aeroact-eval --out directory of a sight checkpoint")
    ap.add_argument("--frame-size", type=int, default=96, help="the model's frame size (default 96)")
    args = ap.parse_args()
    pairs = [p for f in sorted(Path(args.out, "episodes").glob("*.json"))
             for p in said_and_true(json.loads(f.read_text()), args.frame_size)]
    if not pairs:
        raise SystemExit(f"{args.out}: no sight sentences in its episode records (a data.sight checkpoint writes them)")
    right = sum(s == t for s, t, _ in pairs)
    print(f"{args.out}: {len(pairs)} sights, {100.0 * right / len(pairs):.1f} % true of the frame at the drone's pose")
    shown, did = Counter((s, t) for s, t, _ in pairs), Counter((s, a) for s, _, a in pairs)
    for said, n in Counter(s for s, _, _ in pairs).most_common():
        truth = ", ".join(f"{t} {v}" for (s, t), v in shown.most_common() if s == said)
        then = ", ".join(f"{a} {100.0 * v / n:.0f} %" for (s, a), v in did.most_common() if s == said)
        print(f"  said {said!r:26s} {n:5d} ({100.0 * n / len(pairs):4.1f} %): the frame shows {truth}; then {then}")


if __name__ == "__main__":
    main()
