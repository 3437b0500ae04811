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
from typing import NamedTuple

LEVELS = ("easy", "moderate", "hard")


def mcnemar_p(b: int, c: int) -> float:
    """Exact two-sided McNemar p-value for b and c discordant pairs (1.0 when there are none)."""
    n = b + c
    tail = sum(comb(n, k) for k in range(min(b, c) + 1)) / 2 ** n
    return min(1.0, 2 * tail)


def p_text(p: float) -> str:
    """Two decimals, or three below 0.01 (so that a small p does not print as 0.00)."""
    return f"{p:.2f}" if p >= 0.01 else f"{p:.3f}"


class Outcome(NamedTuple):
    """One episode of one evaluation."""

    level: str
    reached: bool
    collided: bool


def outcomes(out: Path) -> dict[str, Outcome]:
    """episode id -> its Outcome, from an `aeroact-eval --out` directory."""
    records = [json.loads(p.read_text()) for p in sorted((out / "episodes").glob("*.json"))]
    if not records:
        raise SystemExit(f"{out}/episodes holds no episode records: run aeroact-eval --out {out} first")
    return {r["episode_id"]: Outcome(r["difficulty"], r["success"] > 0, r["collision"] > 0) for r in records}


def count(run: dict[str, Outcome], ids: list[str], field: str) -> int:
    """How many of `ids` have `field` (reached / collided) true in `run`."""
    return sum(getattr(run[e], field) for e in ids)


def paired_counts(base: dict[str, Outcome], other: dict[str, Outcome], shared: list[str], field: str,
                  by: str) -> str:
    """`field`'s discordant episodes (true for the base only, for the other only) and their p-value;
    `by`: the preposition the sentence needs ("reached by the base only", "collided in ...")."""
    b = sum(getattr(base[e], field) and not getattr(other[e], field) for e in shared)
    c = sum(getattr(other[e], field) and not getattr(base[e], field) for e in shared)
    return f"{by} the base only {b}, {by} the other only {c}, McNemar p = {p_text(mcnemar_p(b, c))}"


def compare(base: dict[str, Outcome], other: dict[str, Outcome]) -> str:
    """One line: the shared episodes' SR for both, the discordant counts, the p-value, SR by level,
    then the collisions' counts and p-value."""
    shared = sorted(base.keys() & other.keys())
    if not shared:
        raise SystemExit("the two evaluations share no episode: fly them on the same split, seed and count")
    sr = [100 * count(run, shared, "reached") / len(shared) for run in (base, other)]
    levels = []
    for level in LEVELS:
        ids = [e for e in shared if base[e].level == level]
        if ids:
            levels.append(f"{level} {count(base, ids, 'reached')}→{count(other, ids, 'reached')}/{len(ids)}")
    return (f"{len(shared)} episodes: SR {sr[0]:.1f} → {sr[1]:.1f} ({sr[1] - sr[0]:+.1f}); reached "
            + paired_counts(base, other, shared, "reached", "by") + "; "
            + ", ".join(levels)
            + f"; collisions {count(base, shared, 'collided')} → {count(other, shared, 'collided')}, "
            + paired_counts(base, other, shared, "collided", "in"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("base", type=Path, help="the baseline's `aeroact-eval --out` directory")
    ap.add_argument("other", type=Path, nargs="+", help="the compared models' directories, same split and seed")
    args = ap.parse_args()
    base = outcomes(args.base)
    for out in args.other:
        print(f"{out} against {args.base}: {compare(base, outcomes(out))}")


if __name__ == "__main__":
    main()
