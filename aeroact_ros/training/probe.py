"""How predictable are the expert's labels from each input set? (`python -m aeroact_ros.training.probe`)

A linear probe (multinomial logistic regression in torch) predicts each merged navigation label
from features of what a policy is given, trained on training episodes and scored on val_unseen
ones, for the label's action kind and for the exact label:

- prior: no input (the most frequent training label);
- instruction: hashed words and word pairs of the instruction;
- history: the last N merged actions (one-hot per position), the odometry `progress_text` states
  and the decision index;
- instruction + history.

There are no frames here: the probe bounds what the text and the drone's own actions give, so a
VLM that scores below it is not using even those, and one that scores far above it reads the frames.
"""
from __future__ import annotations

import argparse
import json
import zlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from aeroact_ros.actions import merge_actions, parse_action
from aeroact_ros.policy.decoding import action_candidates
from aeroact_ros.prompts import odometry

INPUT_SETS = ("prior", "instruction", "history", "instruction+history")
_HASH_DIM = 2048


def _words(text: str) -> list[str]:
    tokens = "".join(c.lower() if c.isalnum() else " " for c in text).split()
    return tokens + [f"{a}_{b}" for a, b in zip(tokens, tokens[1:])]


def instruction_features(text: str) -> np.ndarray:
    v = np.zeros(_HASH_DIM, np.float32)
    for w in _words(text):
        v[zlib.crc32(w.encode()) % _HASH_DIM] = 1.0
    return v


def history_features(previous: Sequence[str], labels: Sequence[str], history: int) -> np.ndarray:
    """One-hot of each of the last `history` labels (newest first), the odometry and the step."""
    index = {t: i for i, t in enumerate(labels)}
    v = np.zeros(history * len(labels) + 3, np.float32)
    for pos, text in enumerate(reversed(previous[-history:])):
        v[pos * len(labels) + index[text]] = 1.0
    climbed, straight = odometry(previous)
    v[-3:] = climbed / 50.0, straight / 100.0, len(previous) / 50.0
    return v


def probe_rows(episodes: Sequence[object], history: int) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """(instruction features, history features, label) per merged step of each episode."""
    labels = action_candidates()
    rows = []
    for ep in episodes:
        words = instruction_features(ep.instruction)
        steps = merge_actions(list(ep.actions))
        for t, step in enumerate(steps):
            rows.append((words, history_features([m.text for m in steps[:t]], labels, history), step.text))
    return rows


def _fit_predict(x_train: np.ndarray, y_train: np.ndarray, x_test: np.ndarray, classes: int,
                 steps: int = 400) -> np.ndarray:
    torch.manual_seed(0)
    xt, yt = torch.from_numpy(x_train), torch.from_numpy(y_train)
    layer = torch.nn.Linear(xt.shape[1], classes)
    opt = torch.optim.Adam(layer.parameters(), lr=0.05, weight_decay=1e-4)
    for _ in range(steps):
        opt.zero_grad()
        torch.nn.functional.cross_entropy(layer(xt), yt).backward()
        opt.step()
    with torch.no_grad():
        return layer(torch.from_numpy(x_test)).argmax(1).numpy()


def probe(train_eps: Sequence[object], test_eps: Sequence[object], history: int = 6) -> dict[str, dict[str, float]]:
    """Accuracy (%) of the kind and of the exact label, per input set."""
    train, test = probe_rows(train_eps, history), probe_rows(test_eps, history)
    labels = sorted({r[2] for r in train + test})
    kinds = sorted({parse_action(t)[0].name for t in labels})
    out = {}
    for name in INPUT_SETS:
        def features(rows: list) -> np.ndarray:
            parts = {"prior": [np.ones((len(rows), 1), np.float32)],
                     "instruction": [np.stack([r[0] for r in rows])],
                     "history": [np.stack([r[1] for r in rows])]}
            chosen = ["prior"] if name == "prior" else name.split("+")
            return np.concatenate([p for c in chosen for p in parts[c]], axis=1)

        result = {}
        for target, names in (("kind", kinds), ("exact", labels)):
            def encode(rows: list) -> np.ndarray:
                values = [r[2] if target == "exact" else parse_action(r[2])[0].name for r in rows]
                return np.array([names.index(v) for v in values])

            pred = _fit_predict(features(train), encode(train), features(test), len(names))
            result[target] = 100.0 * float(np.mean(pred == encode(test)))
        out[name] = result
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m aeroact_ros.training.probe", description=__doc__.split("\n\n")[0])
    p.add_argument("--train-episodes", type=int, default=300, help="training episodes (split train) to fit on")
    p.add_argument("--test-episodes", type=int, default=100, help="val_unseen episodes to score on")
    p.add_argument("--seed", type=int, default=0, help="episode generation seed")
    p.add_argument("--history", type=int, default=6, help="merged actions in the history features")
    p.add_argument("--out", help="write the table as JSON here")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    from sim_bridge.episodes import generate_episodes

    args = build_parser().parse_args(argv)
    torch.set_num_threads(1)
    result = probe(generate_episodes("train", args.train_episodes, args.seed),
                   generate_episodes("val_unseen", args.test_episodes, args.seed), args.history)
    print("| inputs | kind accuracy | exact accuracy |\n|---|---|---|")
    for name, r in result.items():
        print(f"| {name} | {r['kind']:.1f} % | {r['exact']:.1f} % |")
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
