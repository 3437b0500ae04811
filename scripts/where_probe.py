#!/usr/bin/env python
"""Can "where is <landmark>?" be read from the frozen tower's patch tokens at all?

A structured, language-conditioned linear probe: each of a frame's patch tokens is scored against
the named landmark (a colour vector plus a kind vector, shared over positions), the scores are
pooled per image column, the tokens are averaged with the scores as attention and read out
linearly (what the tokens say about where their landmark is, finer than a column), and a small
head picks one of the six answers ("It is not in view.", "It is slightly to your left.", ...).
With a few thousand parameters it cannot memorise frames, so its val_unseen accuracy bounds what a
readout of these tokens can get without learning more than where the landmark's patches are.
Trained on the export's "where" questions, scored on `--episodes` val_unseen episodes (seed 0).

    .venv/bin/python scripts/where_probe.py runs/embedded_turns_warm2 [--random-init]

`--pixels` scores no tower: it answers from the exact pixels of the named landmark, as the perception
oracle reads them (`sights.pixel_bearing`): not in view when they cover under 0.5 % of the frame, else by the bearing of
their mean point. How far that agrees with the answers (which come from geometry: the landmark's
centre, one line of sight) bounds any reader of the image.

    .venv/bin/python scripts/where_probe.py --pixels
"""
import argparse
import collections
import json
import re
import time
from pathlib import Path

import numpy as np
import torch

from aeroact_ros.policy.modeling import AeroActForCausalLM
from aeroact_ros.policy.processing import preprocess_frames
from aeroact_ros.training.dataset import FrameStore
from sim_bridge.env import NavEnv
from sim_bridge.episodes import generate_episodes, where_answer
from sim_bridge.export import load_dataset
from sim_bridge.sights import pixel_bearing
from sim_bridge.world import PALETTE

PATTERN = re.compile(r"(?:Where is|In which direction is|Is) the (.+?)(?: to your left, to your right or straight ahead)?\?$")


def landmark(question: str) -> tuple[str, str]:
    """(colour or "none", kind) of the landmark a "where" question names: "tall red tower" -> (red, tower)."""
    words = PATTERN.match(question).group(1).split()
    colour = words[0] if words[0] in PALETTE else "none"
    return colour, " ".join(w for w in words if w not in PALETTE and w != "tall")


def patch_tokens(model, frames: list[np.ndarray], image_size: int) -> torch.Tensor:
    with torch.no_grad():
        return torch.cat([model.vision_tower(pixel_values=preprocess_frames(frames[i:i + 128], image_size)).last_hidden_state
                          for i in range(0, len(frames), 128)])


class WhereProbe(torch.nn.Module):
    """Patch scores against (colour + kind) vectors, log-sum-exp per column, plus a linear read-out
    of the score-weighted mean token, then a 6-way head."""

    def __init__(self, colours: int, kinds: int, width: int, side: int, answers: int, readout: int = 4) -> None:
        super().__init__()
        self.colour = torch.nn.Parameter(torch.zeros(colours, width))
        self.kind = torch.nn.Parameter(0.01 * torch.randn(kinds, width))
        self.side = side
        self.readout = torch.nn.Linear(width, readout)
        self.head = torch.nn.Linear(side + 1 + readout, answers)

    def forward(self, tokens: torch.Tensor, colour: torch.Tensor, kind: torch.Tensor) -> torch.Tensor:
        flat = torch.einsum("ntd,nd->nt", tokens, self.colour[colour] + self.kind[kind])
        columns = torch.logsumexp(flat.view(-1, self.side, self.side), 1)
        pooled = torch.einsum("nt,ntd->nd", flat.softmax(1), tokens)
        return self.head(torch.cat([columns, torch.logsumexp(columns, 1, keepdim=True), self.readout(pooled)], 1))


def pixel_answer(env: NavEnv, episode, question: dict) -> str:
    """The answer the named landmark's exact pixels give (see --pixels)."""
    name = "the " + PATTERN.match(question["question"]).group(1)
    return where_answer(pixel_bearing(env.renderer(episode.scene_seed), env.scene,
                                      np.array(episode.reference_path[question["frame"]]),
                                      episode.reference_yaw[question["frame"]], name))


def report(title: str, predicted: torch.Tensor, truth: torch.Tensor, answers: list[str]) -> None:
    print(f"{title}: val_unseen {100 * float((predicted == truth).float().mean()):.1f} % ({len(truth)})")
    for i, answer in enumerate(answers):
        mask = truth == i
        recall = 100 * float((predicted[mask] == i).float().mean()) if mask.any() else 0.0
        print(f"  {answer:32s} n={int(mask.sum()):3d} recall {recall:.0f} %")


def pixels_only(episodes: int) -> None:
    env = NavEnv(split="val_unseen", image_size=96)
    truth, predicted = [], []
    for episode in generate_episodes("val_unseen", episodes, 0):
        env.reset(episode)
        for q in (q for q in episode.qa if q["kind"] == "where"):
            truth.append(q["answer"])
            predicted.append(pixel_answer(env, episode, q))
    answers = sorted(set(truth) | set(predicted))
    report("where from the exact landmark pixels", torch.tensor([answers.index(a) for a in predicted]),
           torch.tensor([answers.index(a) for a in truth]), answers)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("policy", nargs="?", help="an AeroAct checkpoint directory (its vision tower is probed)")
    ap.add_argument("--pixels", action="store_true", help="no tower: answer from the exact landmark pixels")
    ap.add_argument("--data", default="data/sim_train_v4", help="training export (its spatial_qa.json and frames)")
    ap.add_argument("--episodes", type=int, default=60, help="val_unseen episodes scored")
    ap.add_argument("--random-init", action="store_true", help="probe a randomly initialised tower of the same shape")
    ap.add_argument("--steps", type=int, default=600)
    args = ap.parse_args()
    if args.pixels:
        return pixels_only(args.episodes)
    if not args.policy:
        ap.error("give a checkpoint directory, or --pixels")
    torch.set_num_threads(2)
    torch.manual_seed(0)
    started = time.time()
    model = AeroActForCausalLM.from_pretrained(args.policy).eval()
    if args.random_init:
        model = AeroActForCausalLM(model.config).eval()
    size = model.config.vision_config.image_size
    train = [q for q in json.loads((Path(args.data) / "spatial_qa.json").read_text()) if q["kind"] == "where"]
    store = FrameStore(load_dataset(args.data, "train"), size)
    env = NavEnv(split="val_unseen", image_size=size)
    unseen, frames = [], []
    for episode in generate_episodes("val_unseen", args.episodes, 0):
        render = env.renderer(episode.scene_seed).render
        for q in (q for q in episode.qa if q["kind"] == "where"):
            frames.append(render(np.array(episode.reference_path[q["frame"]]), episode.reference_yaw[q["frame"]]))
            unseen.append(q)
    x_train = patch_tokens(model, [store.get(q["episode_id"], q["frame"]) for q in train], size)
    mean, std = x_train.mean((0, 1)), x_train.std((0, 1)) + 1e-5
    x_train, x_unseen = (x_train - mean) / std, (patch_tokens(model, frames, size) - mean) / std
    answers = sorted({q["answer"] for q in train})
    colours = sorted({landmark(q["question"])[0] for q in train + unseen})
    kinds = sorted({landmark(q["question"])[1] for q in train + unseen})

    def encode(qs):
        named = [landmark(q["question"]) for q in qs]
        return (torch.tensor([colours.index(c) for c, _ in named]), torch.tensor([kinds.index(k) for _, k in named]),
                torch.tensor([answers.index(q["answer"]) for q in qs]))

    c_train, k_train, y_train = encode(train)
    c_unseen, k_unseen, y_unseen = encode(unseen)
    probe = WhereProbe(len(colours), len(kinds), x_train.shape[-1], int(x_train.shape[1] ** 0.5), len(answers))
    optimizer = torch.optim.Adam(probe.parameters(), lr=3e-3, weight_decay=1e-4)
    for _ in range(args.steps):
        batch = torch.randperm(len(y_train))[:1024]
        loss = torch.nn.functional.cross_entropy(probe(x_train[batch], c_train[batch], k_train[batch]), y_train[batch])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        on_train = 100 * float((probe(x_train, c_train, k_train).argmax(1) == y_train).float().mean())
        predicted = probe(x_unseen, c_unseen, k_unseen).argmax(1)
    prior = collections.Counter(y_train.tolist()).most_common(1)[0][0]
    tower = "random" if args.random_init else "trained"
    print(f"training questions {on_train:.1f} % ({len(y_train)}); prior {100 * float((y_unseen == prior).float().mean()):.1f} "
          f"% on val_unseen; {time.time() - started:.0f} s")
    report(f"where-probe, {args.policy} ({tower} tower)", predicted, y_unseen, answers)


if __name__ == "__main__":
    main()
