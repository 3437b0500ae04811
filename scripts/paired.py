#!/usr/bin/env python
"""Two models on the same episodes: how many goals each reached that the other did not, and how
likely a gap that size is from chance alone.

An ablation flown on the same split, seed and episode count as its baseline meets the same
episodes, so the comparison is paired: only the episodes one model reached and the other did not
(the discordant ones) say which is better. With b of them for the baseline alone and c for the
other alone, the exact two-sided McNemar test gives the chance of a split at least that uneven if
neither model were better (b + c fair coin flips). On 100 episodes an SR gap of 5 points is
usually noise; the p-value says how much. Collisions are compared the same way, episode by episode.

    .venv/bin/python scripts/paired.py runs/eval_fast_middle_taught_val_unseen runs/eval_abl_no_lr_val_unseen [OUT ...]
"""
from __future__ import annotations

import argparse
import json
from math import comb
from pathlib import Path

LEVELS = ("easy", "moderate", "hard")


def mcnemar_p(b: int, c: int) -> float:
    """Exact two-sided McNemar p-value for b and c discordant pairs (1.0 when there are none)."""
    n = b + c
    tail = sum(comb(n, k) for k in range(min(b, c) + 1)) / 2 ** n
    return min(1.0, 2 * tail)


def p_text(p: float) -> str:
    """Two decimals, or three below 0.01 (so that a small p does not print as 0.00)."""
    return f"{p:.2f}" if p >= 0.01 else f"{p:.3f}"


Outcome = tuple[str, bool, bool]  # difficulty, reached the goal, collided


def successes(out: Path) -> dict[str, Outcome]:
    """episode id -> (difficulty, reached the goal, collided) from an `aeroact-eval --out` directory."""
    records = [json.loads(p.read_text()) for p in sorted((out / "episodes").glob("*.json"))]
    if not records:
        raise SystemExit(f"{out}/episodes holds no episode records: run aeroact-eval --out {out} first")
    return {r["episode_id"]: (r["difficulty"], r["success"] > 0, r["collision"] > 0) for r in records}


def discordant(base: dict[str, Outcome], other: dict[str, Outcome], shared: list[str], field: int) -> tuple[int, int]:
    """How many shared episodes have `field` true for the base only, and for the other only."""
    return (sum(base[e][field] and not other[e][field] for e in shared),
            sum(other[e][field] and not base[e][field] for e in shared))


def compare(base: dict[str, Outcome], other: dict[str, Outcome]) -> str:
    """One line: the shared episodes' SR for both, the discordant counts, the p-value, SR by level,
    then the collisions' counts and p-value."""
    shared = sorted(base.keys() & other.keys())
    if not shared:
        raise SystemExit("the two evaluations share no episode: fly them on the same split, seed and count")
    b, c = discordant(base, other, shared, 1)
    cb, cc = discordant(base, other, shared, 2)
    sr = [100 * sum(run[e][1] for e in shared) / len(shared) for run in (base, other)]
    levels = []
    for level in LEVELS:
        ids = [e for e in shared if base[e][0] == level]
        if ids:
            levels.append(f"{level} {sum(base[e][1] for e in ids)}→{sum(other[e][1] for e in ids)}/{len(ids)}")
    return (f"{len(shared)} episodes: SR {sr[0]:.1f} → {sr[1]:.1f} ({sr[1] - sr[0]:+.1f}); "
            f"reached by the base only {b}, by the other only {c}, McNemar p = {p_text(mcnemar_p(b, c))}; "
            + ", ".join(levels)
            + f"; collisions {sum(base[e][2] for e in shared)} → {sum(other[e][2] for e in shared)}, in the base only "
              f"{cb}, in the other only {cc}, McNemar p = {p_text(mcnemar_p(cb, cc))}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("base", type=Path, help="the baseline's `aeroact-eval --out` directory")
    ap.add_argument("other", type=Path, nargs="+", help="the compared models' directories, same split and seed")
    args = ap.parse_args()
    base = successes(args.base)
    for out in args.other:
        print(f"{out} against {args.base}: {compare(base, successes(out))}")


if __name__ == "__main__":
    main()
