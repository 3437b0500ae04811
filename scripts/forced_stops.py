#!/usr/bin/env python
"""Why a sight policy's evaluated episodes ended by the forced stop (30 turns in a row), and
whether its sight sentences there were true.

Reads the episode records `aeroact-eval --out DIR` wrote (simulator episodes) and sorts the
forced stops by the sentences of their last six decisions: a cycle between "not in view" and a
place (the landmark to one side, then not in view, and so on), "not in view" throughout, or in
view throughout. It then replays each episode's primitives in the simulator and, at each of those
decisions, compares the sentence the policy wrote with the true one (`sim_bridge.sights`, the
name it wrote, its own pose, the frame size it saw), counted as (said, true) places.

    .venv/bin/python scripts/forced_stops.py runs/eval/h3g_unseen
"""
from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np

from aeroact_ros.prompts import answer_sight, parse_sight
from sim_bridge.env import NavEnv
from sim_bridge.episodes import episode_from_id
from sim_bridge.sights import sight_text

LAST = 6  # decisions read before the stop: the cycles are two or three decisions long


def kind(record: dict) -> str:
    """How the last decisions of a forced stop place the landmark."""
    unseen = [(s := answer_sight(a["text"])) is not None and s[1] == "not in view" for a in record["actions"][-LAST:]]
    if all(unseen):
        return "not in view throughout"
    return "in view throughout" if not any(unseen) else "a cycle between not in view and a place"


def replayed_places(record: dict, env: NavEnv) -> Counter:
    """(said place, true place) of the last decisions, the episode's primitives replayed."""
    episode = episode_from_id(record["episode_id"], record.get("space", "aerialvln"))
    env.reset(episode)
    renderer, out = env.renderer(episode.scene_seed), Counter()
    actions = record["actions"]
    for i, action in enumerate(actions):
        said = answer_sight(action["text"])
        if i >= len(actions) - LAST and said is not None:
            state = env.uav.state
            # the scene names its landmarks in lower case ("the tall red tower"), as the instructions do
            truth = parse_sight(sight_text(renderer, env.scene, np.array(state.position), state.yaw, said[0].lower()))
            out[(said[1], truth[1] if truth else "unreadable")] += 1
        for name in action["primitives"]:
            if not env.done:
                env.step(name)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path, help="an `aeroact-eval --out` directory of simulator episodes")
    ap.add_argument("--image-size", type=int, default=96, help="the frame size the policy saw (the embedded model's 96)")
    args = ap.parse_args()
    records = [json.loads(p.read_text()) for p in sorted((args.out / "episodes").glob("*.json"))]
    forced = [r for r in records if r.get("ended") == "forced stop"]
    if not records:
        raise SystemExit(f"{args.out}/episodes holds no episode records: run aeroact-eval --out {args.out} first")
    kinds = Counter(kind(r) for r in forced)
    print(f"{args.out}: {len(forced)} of {len(records)} episodes ended by the forced stop: " +
          ", ".join(f"{k} {v}" for k, v in kinds.most_common()))
    env = NavEnv(split=records[0]["episode_id"].split("-")[0], image_size=args.image_size, max_steps=10_000)
    places = sum((replayed_places(r, env) for r in forced), Counter())
    print(f"their last {LAST} decisions' places, said -> true (replayed): " +
          ", ".join(f"{s} -> {t} {n}" for (s, t), n in places.most_common()))


if __name__ == "__main__":
    main()
