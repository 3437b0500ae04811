#!/usr/bin/env python
"""How an evaluated policy ends the first climb and the first turn of its episodes.

Reads the episode records `aeroact-eval --out DIR` wrote (simulator episodes) and, per episode,
replays the primitives flown up to the end of the first turn:

- the first climb: the height reached before the first non-climb action, against the height the
  reference flew to (within one ascend primitive counts as right);
- the first turn: the bearing of the first segment's landmark (the point one flies to) once the
  policy stops turning, i.e. whether it stopped facing what the instruction named. The reference
  ends every first turn within half a turn primitive of it.

A policy trained with `data.climb_note` also gets its first decision's note checked: whether it
copied the height the first segment states, and how often the climb ends right when it did and
when it did not. A policy trained with `data.parts` gets its "Done." counted: how many times an
episode said it against how many parts the instruction has, and how the episodes end when the
count is right and when it is not.

Last, how many episodes climb and descend in turn (three decisions in a row: an ascent, a descent,
an ascent), and how many of those the step budget ended; and how many turn back the way they have
just turned while their own sight says the landmark is only slightly off-centre (a sight policy's
decisions; the sight teacher flies forward there), and how many of those 30 turns in a row ended.

Step-wise accuracy scores these decisions on the reference's states; this scores them in closed
loop, where the policy's own earlier choices decide what it sees.

    .venv/bin/python scripts/first_turn.py runs/eval_embedded_towercd_ended
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from aeroact_ros.actions import ACTION_SPACES, LABEL_PREFIX
from aeroact_ros.policy import read_provenance
from aeroact_ros.prompts import DONE, answer_sight
from aeroact_ros.training.dataset import NOTE, climb_note
from sim_bridge.episodes import Episode, anchor_point, episode_from_id, local_landmarks, relative_bearing, scene_for


def first_climb_and_turn(record: dict, episode: Episode) -> tuple[float, float, float | None]:
    """(height reached by the first climb, the reference's, |bearing| in degrees of the first
    segment's landmark after the first turn; None when the policy never turned)."""
    space = ACTION_SPACES[episode.space]
    climb, turn = space.steps["ascend"], math.radians(space.steps["turn_left"])
    reference = next(z for (_, _, z), a in zip(episode.reference_path, episode.actions) if a not in ("ascend", "descend"))
    z, yaw, turned, climbed = episode.start_position[2], episode.start_yaw, False, None
    for action in record["actions"]:
        for name in action["primitives"]:
            if climbed is None and name not in ("ascend", "descend"):
                climbed = z
            if turned and not name.startswith("turn"):
                break
            z += climb if name == "ascend" else -climb if name == "descend" else 0.0
            yaw += turn if name == "turn_left" else -turn if name == "turn_right" else 0.0
            turned = turned or name.startswith("turn")
        else:
            continue
        break
    if not turned:
        return climbed if climbed is not None else z, reference, None
    scene = scene_for(episode.scene_seed)
    position = np.array(episode.start_position)  # climbs and turns do not move the drone sideways
    name = episode.sub_instructions[0].landmark
    landmark = next(lm for lm in local_landmarks(scene, position[:2]) if lm.name == name)  # what the words mean here
    bearing = relative_bearing(position, yaw, anchor_point(scene, landmark, position[:2]))
    return climbed, reference, abs(math.degrees(bearing))


def first_note(record: dict, episode: Episode) -> bool | None:
    """Whether the first decision's climb note is the one the first segment's words give; None
    when it wrote none (a policy without notes, or one that did not start with a climb)."""
    found = NOTE.search(record["actions"][0]["text"].rpartition(LABEL_PREFIX)[0].strip()) if record["actions"] else None
    if found is None:
        return None
    said = found.group(0).strip()
    return said == climb_note(episode.sub_instructions[0].text, "clause" if said.startswith("Height:") else "height")


def trained_with_parts(out: Path) -> bool:
    """Whether the checkpoint `aeroact-eval --out` evaluated was trained with `data.parts` (so that
    never saying "Done." is reported, not skipped)."""
    metrics = out / "metrics.json"
    policy = json.loads(metrics.read_text()).get("policy", "") if metrics.is_file() else ""
    return bool(read_provenance(policy).get("config", {}).get("data", {}).get("parts"))


def yo_yos(record: dict) -> bool:
    """Whether three decisions in a row of the episode ascend, descend and ascend."""
    kinds = [a["primitives"][0] if a["primitives"] else "" for a in record["actions"]]
    return any(kinds[i:i + 3] == ["ascend", "descend", "ascend"] for i in range(len(kinds) - 2))


def undone_turns(record: dict) -> int:
    """How many decisions turn back the way the decision before turned, their sight saying the
    landmark is slightly to that side ("The river is slightly to your left, ..." after a right turn)."""
    undone = 0
    for before, now in zip(record["actions"], record["actions"][1:]):
        turned, turn = before["primitives"][:1], now["primitives"][:1]
        sight = answer_sight(now["text"])
        side = "left" if turn == ["turn_left"] else "right" if turn == ["turn_right"] else None
        if side and turned == [f"turn_{'right' if side == 'left' else 'left'}"] and sight and \
                sight[1] == f"slightly to your {side}":
            undone += 1
    return undone


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path, help="an `aeroact-eval --out` directory of simulator episodes")
    args = ap.parse_args()
    records = [json.loads(p.read_text()) for p in sorted((args.out / "episodes").glob("*.json"))]
    if not records:
        raise SystemExit(f"{args.out}/episodes holds no episode records: run aeroact-eval --out {args.out} first")
    episodes = [episode_from_id(r["episode_id"], r.get("space", "aerialvln")) for r in records]
    rows = [first_climb_and_turn(r, e) for r, e in zip(records, episodes)]
    step = ACTION_SPACES[records[0].get("space", "aerialvln")].steps["ascend"]
    climbs = [abs(a - b) <= step + 1e-6 for a, b, _ in rows]
    bearings = np.array([b for _, _, b in rows if b is not None])
    print(f"{args.out}: {len(rows)} episodes")
    print(f"first climb ends within {step:g} m of the reference's height: {100 * np.mean(climbs):.0f} %")
    notes = [first_note(r, e) for r, e in zip(records, episodes)]
    if any(n is not None for n in notes):
        right = [c for c, n in zip(climbs, notes) if n]
        wrong = [c for c, n in zip(climbs, notes) if n is False]
        print(f"first decision's climb note: {sum(map(bool, notes))} of {len(notes)} copy the first segment's height "
              f"({len(wrong)} another); the climb ends right after a right note {100 * np.mean(right or [0]):.0f} %, "
              f"after a wrong one {100 * np.mean(wrong or [0]):.0f} %")
    said = [sum(a["text"].lstrip().startswith(DONE) for a in r["actions"]) for r in records]
    if any(said) or trained_with_parts(args.out):
        ends = [len(e.sub_instructions) - 1 for e in episodes]
        right = [n == m for n, m in zip(said, ends)]
        sr = [[bool(r.get("success")) for r, ok in zip(records, right) if ok is want] for want in (True, False)]
        print(f"parts: \"{DONE}\" said {np.mean(said):.2f} times an episode against {np.mean(ends):.2f} part ends; "
              f"as many times as the instruction's part ends in {sum(right)} of {len(right)} episodes (SR "
              f"{100 * np.mean(sr[0] or [0]):.0f} %), the others SR {100 * np.mean(sr[1] or [0]):.0f} %")
    if len(bearings):
        print(f"first turn ({len(bearings)} episodes turned): the landmark within 15 deg of the heading after it "
              f"{100 * np.mean(bearings <= 15):.0f} %, within 30 deg {100 * np.mean(bearings <= 30):.0f} %, "
              f"median |bearing| {np.median(bearings):.0f} deg")
    yo = [r for r in records if yo_yos(r)]
    print(f"climbs and descends in turn (ascend, descend, ascend): {len(yo)} of {len(records)} episodes, "
          f"{sum(r.get('ended') == 'step budget' for r in yo)} of them ended by the step budget")
    undone = [undone_turns(r) for r in records]
    back = [r for r, n in zip(records, undone) if n]
    print(f"turns back the way it just turned, the landmark slightly to that side: {sum(undone)} decisions in "
          f"{len(back)} of {len(records)} episodes, {sum(r.get('ended') == 'forced stop' for r in back)} of them "
          "ended by the forced stop")


if __name__ == "__main__":
    main()
