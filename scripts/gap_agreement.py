#!/usr/bin/env python
"""How often the sight teacher's DAgger labels agree with the height gap the prompt states.

Reads each round's `dagger-R/dagger.json` in a DAgger work directory and, for every relabelled
decision in a part whose words state a height that does not say "Done.", builds the gap the
prompt states there (`prompts.height_to_go`, from the decision's history and part) and counts
whether the label climbs when the gap says climb, descends when it says descend and does neither
at the part's height. Disagreements are split by whether the part has already flown forward: the
teacher corrects the height only until it has faced the part's landmark.

It also counts what the flying model itself did at those states (the action it flew is the next
decision's last executed one), while the part has not flown forward yet: at each gap, how often it
climbed, descended or did neither, and how often its climb or descent went past the gap.

    .venv/bin/python scripts/gap_agreement.py runs/hdagger_work --takeoff-height 1.5
"""
from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

from aeroact_ros.actions import Primitive, parse_action
from aeroact_ros.prompts import DONE, height_to_go, instruction_parts, mark_part_starts, part_index, part_start
from aeroact_ros.training.dagger import load_collection


GAPS = {"ascend": "to climb", "descend": "to descend", None: "at its height"}


def parsed(text: str) -> list[Primitive]:
    """The primitives of an action text, "Done." or not."""
    return parse_action(text.removeprefix(DONE).strip())


def primitives(text: str) -> list[str]:
    """The primitive names of an action text, "Done." or not."""
    return [p.name for p in parsed(text)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("work_dir", type=Path, help="a DAgger run's train.work_dir (holds dagger-R/dagger.json)")
    ap.add_argument("--takeoff-height", type=float, default=1.5, help="data.takeoff_height the gap counts from")
    args = ap.parse_args()
    rounds = sorted(args.work_dir.glob("dagger-*/dagger.json"))
    if not rounds:
        raise SystemExit(f"{args.work_dir} holds no dagger-R/dagger.json: run a DAgger round first")
    for path in rounds:
        agree = total = after_forward = past = 0
        flown: Counter[tuple[str, str]] = Counter()
        for record in load_collection(path.parent).records:
            parts = instruction_parts(record.instruction)
            for d, after in zip(record.decisions, [*record.decisions[1:], None]):
                previous = mark_part_starts(d.previous, d.starts) if d.starts else list(d.previous)
                to_go = height_to_go(previous, parts[part_index(parts, d.part)], args.takeoff_height)
                if d.done or to_go is None:
                    continue
                want = "ascend" if to_go > 0 else "descend" if to_go < 0 else None
                forward = any(name == "forward" for t in previous[part_start(previous):] for name in primitives(t))
                if after is not None and after.part == d.part and not forward:  # what the model flew from here
                    moved = parsed(after.previous[-1])
                    name = moved[0].name if moved[0].name in ("ascend", "descend") else "neither"
                    flown[(GAPS[want], name)] += 1
                    past += name == want and sum(p.amount for p in moved) > abs(to_go)
                said = primitives(d.label)[0]
                total += 1
                if said == want or (want is None and said not in ("ascend", "descend")):
                    agree += 1
                    continue
                after_forward += forward
        print(f"{path.parent.name}: the label agrees with the gap in {agree} of {total} decisions "
              f"({100 * agree / max(1, total):.1f} %); of the {total - agree} others, {after_forward} come after "
              f"the part has flown forward")
        moves = "; ".join(f"{gap}: " + ", ".join(f"{name} {flown[(gap, name)]}" for name in ("ascend", "descend", "neither"))
                          for gap in GAPS.values())
        print(f"  the model flew, before the part's first forward move: {moves}; past the gap {past} times")


if __name__ == "__main__":
    main()
