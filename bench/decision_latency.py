"""Per-decision latency of the AeroAct policy: naive vs visual-token cache, constrained decoding,
prompt-prefix KV reuse and int8, measured side by side in one run.

    .venv/bin/python bench/decision_latency.py [--policy embedded|random|DIR] [--k 8] [--threads 2]
                                               [--decisions 40]

Latency is wall clock of `policy.decide(frames, instruction)` (uint8 frames + instruction in,
action text out) at K keyframes from a simulated flight; variants run round-robin on the same
frames each decision (rotating the order) so machine load hits all of them alike. Prints p50/p95,
the ratio of each p50 to the naive one, the share of outputs `parse_action` accepts, peak RSS,
and the load average.
"""
from __future__ import annotations

import argparse
import os
import resource
import time
from dataclasses import dataclass, field

import numpy as np
import torch
from tqdm import tqdm

from aeroact_ros.actions import ActionParseError, parse_action
from aeroact_ros.keyframes import KeyframeBuffer
from aeroact_ros.policy import AeroActPolicy
from aeroact_ros.policy.cache import frame_key
from bench_model import INSTRUCTION, default_policy_spec, flight_frames, resolve_checkpoint

#: name -> AeroActPolicy options. "naive" re-encodes all K frames and decodes freely.
VARIANTS: dict[str, dict] = {
    "naive": dict(cache=False, constrained=False),
    "+cache": dict(cache=True, prefix_cache=False, constrained=False),
    "+constrained": dict(cache=False, constrained=True),
    "+cache+constrained": dict(cache=True, prefix_cache=False, constrained=True),
    "+cache+constrained+prefixKV": dict(cache=True, prefix_cache=True, constrained=True),
    "+cache+constrained+prefixKV+int8": dict(cache=True, prefix_cache=True, constrained=True, quantize="int8"),
    # a sight checkpoint with a sight head, without it: the model's own sight stands
    "+cache+constrained+prefixKV-sighthead": dict(cache=True, prefix_cache=True, constrained=True, sight_head=False),
}
FP32_OF = {"+cache+constrained+prefixKV+int8": "+cache+constrained+prefixKV"}


@dataclass
class Result:
    times_ms: list[float] = field(default_factory=list)
    valid: int = 0

    def pct(self, q: float) -> float:
        return float(np.percentile(self.times_ms, q))


def is_valid(text: str) -> bool:
    try:
        parse_action(text)
    except ActionParseError:
        return False
    return True


def hash_cost_ms(frame: np.ndarray, n: int = 50) -> float:
    """Median ms of one `frame_key` (the visual cache's per-frame overhead)."""
    times = []
    for _ in range(n):
        start = time.perf_counter()
        frame_key(frame)
        times.append(time.perf_counter() - start)
    return float(np.median(times)) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", default=default_policy_spec(),
                    help="embedded | random (random 'embedded'-preset model) | checkpoint dir (default: %(default)s)")
    ap.add_argument("--k", type=int, default=8, help="keyframes per decision")
    ap.add_argument("--threads", type=int, default=2, help="torch threads")
    ap.add_argument("--decisions", type=int, default=40, help="timed decisions per variant")
    ap.add_argument("--frame-size", type=int, nargs=2, default=(224, 224), metavar=("W", "H"))
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    directory, description = resolve_checkpoint(args.policy)
    print(f"policy: {description}")
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    policies = {name: AeroActPolicy(directory, **VARIANTS[name]) for name in args.variants}
    frames = flight_frames(args.k - 1 + args.decisions, tuple(args.frame_size))

    hash_ms = {f"{w}x{h}": hash_cost_ms(np.zeros((h, w, 3), np.uint8)) for w, h in ((224, 224), (640, 480))}

    buffer = KeyframeBuffer(args.k)
    for t, frame in enumerate(frames[: args.k - 1]):
        buffer.add(frame, float(t))
    for name, policy in policies.items():  # warm-up: first-call allocations, not part of the figures
        policy.decide(buffer.sample() + [frames[args.k - 1]], INSTRUCTION)
        policy.reset()
    results = {name: Result() for name in policies}
    names = list(policies)
    for i, frame in enumerate(tqdm(frames[args.k - 1:], desc="decisions")):
        buffer.add(frame, float(args.k - 1 + i))
        sample = buffer.sample()
        for name in names[i % len(names):] + names[: i % len(names)]:
            start = time.perf_counter()
            text = policies[name].decide(sample, INSTRUCTION)
            results[name].times_ms.append((time.perf_counter() - start) * 1e3)
            results[name].valid += is_valid(text)

    naive = results["naive"].pct(50) if "naive" in results else None
    print(f"K={args.k}, {args.threads} torch threads, {args.decisions} decisions/variant, frames "
          f"{args.frame_size[0]}x{args.frame_size[1]}, load average {'/'.join(f'{x:.2f}' for x in os.getloadavg())} "
          f"on {os.cpu_count()} CPUs")
    print(f"{'variant':36s} {'p50 ms':>8s} {'p95 ms':>8s} {'x naive':>8s} {'valid':>7s}")
    for name, res in results.items():
        ratio = f"{res.pct(50) / naive:8.2f}" if naive else f"{'-':>8s}"
        line = f"{name:36s} {res.pct(50):8.1f} {res.pct(95):8.1f} {ratio} {res.valid / len(res.times_ms):7.0%}"
        if name in FP32_OF and FP32_OF[name] in results:
            line += f"   x fp32 {res.pct(50) / results[FP32_OF[name]].pct(50):.2f}"
        print(line)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    hashes = ", ".join(f"{ms:.3f} ms at {size}" for size, ms in hash_ms.items())
    print(f"frame content hash (blake2b, per frame not memoised): {hashes}; peak RSS {peak:.0f} MiB "
          f"({rss_before:.0f} MiB before loading {len(policies)} model copies)")


if __name__ == "__main__":
    main()
