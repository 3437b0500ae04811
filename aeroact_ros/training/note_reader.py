"""Train a climb-note checkpoint's note reader (`aeroact_ros.policy.note_reader`) on an export.

    .venv/bin/python -m aeroact_ros.training.note_reader --policy runs/shipped_note --data data/sim_train_v4

Each sub-instruction of the export's training episodes is a sample; its label is the climb note
the training answers carry for it (`dataset.climb_note(text, "height")`). 10 % of the episodes are
held out and scored: the whole note right. The reader is saved beside the checkpoint
(`note_reader.safetensors` + `note_reader.json`), where `AeroActPolicy` finds it, and its figures go
into the checkpoint's PROVENANCE.json.
"""
from __future__ import annotations

import argparse
import json
import random
import time
from pathlib import Path

import torch
from tqdm import tqdm

from aeroact_ros.policy import PROVENANCE
from aeroact_ros.policy.note_reader import KINDS, NoteReader, words_of
from aeroact_ros.training.dataset import climb_note
from aeroact_ros.training.sight_head import held_out
from aeroact_ros.training.train import git_commit


def note_label(text: str) -> tuple[int, int | None]:
    """(index in KINDS, the stated height or None) of the note the answers carry for `text`."""
    note = climb_note(text, "height")
    if not note:
        return 0, None
    kind, metres, _ = note.split()
    return KINDS.index(kind), int(metres)


def loss_of(reader: NoteReader, text: str) -> torch.Tensor:
    words = words_of(text)
    kind, metres = note_label(text)
    logits, at, scores = reader(words)
    loss = torch.nn.functional.cross_entropy(logits[None], torch.tensor([kind]))
    right = [j for j, i in enumerate(at) if metres is not None and int(words[i]) == metres]
    if right:  # any position of the stated number is right
        loss = loss + torch.logsumexp(scores, 0) - torch.logsumexp(scores[right], 0)
    return loss


def accuracy(reader: NoteReader, texts: list[str]) -> float:
    """Share (%) of `texts` whose note the reader writes exactly."""
    return 100.0 * sum(reader.read(t) == climb_note(t, "height") for t in texts) / max(1, len(texts))


def fit_reader(texts: list[str], epochs: int = 4, lr: float = 0.05) -> NoteReader:
    """A reader fitted to the notes of `texts` (one text a step, shuffled each epoch)."""
    reader, texts = NoteReader(), list(texts)
    opt = torch.optim.Adam(reader.parameters(), lr)
    for _ in tqdm(range(epochs), desc="note reader", unit="epoch", disable=None):
        random.shuffle(texts)
        for text in texts:
            opt.zero_grad()
            loss_of(reader, text).backward()
            opt.step()
    return reader.eval()


def train_note_reader(data_dir: str | Path, epochs: int = 4, lr: float = 0.05, seed: int = 0
                      ) -> tuple[NoteReader, dict[str, float]]:
    from sim_bridge.export import load_dataset

    random.seed(seed)
    torch.manual_seed(seed)
    split: dict[bool, list[str]] = {False: [], True: []}
    for record in load_dataset(data_dir, "train"):
        split[held_out(record.episode_id)] += [s.text for s in record.sub_instructions]
    train, held = split[False], split[True]
    if not train:
        raise SystemExit(f"{data_dir} has no training sub-instructions: export it first (aeroact-sim-export)")
    reader = fit_reader(train, epochs, lr)
    stated = [t for t in held if climb_note(t, "height")]
    figures = {"held_out": accuracy(reader, held), "held_out_stated": accuracy(reader, stated),
               "texts": len(train), "held_out_texts": len(held)}
    return reader, figures


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", required=True, help="the climb-note checkpoint directory to save the reader beside")
    ap.add_argument("--data", required=True, help="the export directory (its train split)")
    ap.add_argument("--epochs", type=int, default=4)
    args = ap.parse_args(argv)
    commit, began = git_commit(), time.time()
    reader, figures = train_note_reader(args.data, args.epochs)
    reader.save(args.policy)
    provenance = Path(args.policy) / PROVENANCE
    record = json.loads(provenance.read_text()) if provenance.is_file() else {}
    record["note_reader"] = {**figures, "data": str(args.data), "epochs": args.epochs,
                             "seconds": round(time.time() - began, 1), "git_commit": commit}
    provenance.write_text(json.dumps(record, indent=1))
    print(json.dumps(record["note_reader"], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
