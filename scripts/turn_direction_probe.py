#!/usr/bin/env python
"""Does a checkpoint read a turn's direction? At the first turn of the first training episodes
(the reference's keyframes, the checkpoint's own prompt format) it prints, per episode:

- the label, the model's choice, and its choice with "left" and "right" swapped in the instruction
  (a model that reads the direction from the words changes its choice);
- the logit of " left" minus " right" after "The next action is turn", and how much of the
  gradient x input of that difference falls on the visual tokens and on the text tokens;

then a summary (first turns right, decisions that follow the swapped words) and, with
`--turn-words N`, how well the model answers the text-only turn-word task (`data.turns`) on the
instructions of the first N episodes of the split: all turns in order, and the first turn.

    .venv/bin/python scripts/turn_direction_probe.py runs/mirror_1700 --episodes 12 --seed 2028
"""
from __future__ import annotations

import argparse

import numpy as np
import torch

from aeroact_ros.actions import merge_actions
from aeroact_ros.keyframes import select_history
from aeroact_ros.policy import load_policy
from aeroact_ros.policy.decoding import action_candidates, candidate_token_logprobs
from aeroact_ros.training.dataset import mirror_text
from aeroact_ros.training.evaluate import turn_word_answers
from sim_bridge.env import NavEnv
from sim_bridge.episodes import generate_episodes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("policy", help="an AeroAct checkpoint directory (or 'embedded')")
    ap.add_argument("--split", default="train")
    ap.add_argument("--seed", type=int, default=2028, help="episode seed (2028: config/train_embedded.yaml's export)")
    ap.add_argument("--episodes", type=int, default=12, help="episodes to look at (those with a turn are probed)")
    ap.add_argument("--turn-words", type=int, default=0, metavar="N",
                    help="also score the turn-word task on the instructions of the first N episodes")
    args = ap.parse_args()
    torch.set_num_threads(1)
    policy = load_policy(args.policy)
    model, proc = policy.model, policy.processor
    left, right = (proc.tokenizer(w, add_special_tokens=False)["input_ids"][0] for w in (" left", " right"))
    candidates = action_candidates()
    env = NavEnv(split=args.split, image_size=proc.image_size)

    def choice(frames: list, instruction: str, previous: list[str]) -> str:
        _, lps = candidate_token_logprobs(model, proc, frames, instruction, candidates, None, previous)
        return candidates[int(torch.stack([lp.sum() for lp in lps]).argmax())].removeprefix("The next action is ")

    right_turns = followed = probed = 0
    for episode in generate_episodes(args.split, args.episodes, args.seed):
        steps = merge_actions(list(episode.actions), max_merge=3)
        t = next((i for i, s in enumerate(steps) if s.name in ("turn_left", "turn_right")), None)
        if t is None:
            continue
        env.reset(episode)
        render = env.renderer(episode.scene_seed).render
        keyframes = [render(np.array(episode.reference_path[m.start]), episode.reference_yaw[m.start])
                     for m in steps[:t + 1]]
        frames = [keyframes[i] for i in select_history(range(t + 1), "uniform", 8)]
        previous = [m.text for m in steps[:t]]
        chosen = choice(frames, episode.instruction, previous)
        swapped = choice(frames, mirror_text(episode.instruction), previous)
        prompt = proc.navigation_prompt(episode.instruction, len(frames), previous)
        ids = torch.tensor(proc.encode_prompt(prompt, len(frames)) + proc.encode_answer("The next action is turn")[:-1])
        pixels = proc(prompt, frames)["pixel_values"][None]
        embeds = model.embed_inputs(ids[None], pixel_values=pixels).detach().requires_grad_(True)
        logits = model(inputs_embeds=embeds).logits[0, -1]
        difference = logits[left] - logits[right]
        difference.backward()
        attribution = (embeds.grad[0] * embeds[0]).sum(-1).abs().detach()
        probed += 1
        right_turns += f"turn {steps[t].name.split('_')[1]}" in chosen
        followed += chosen != swapped
        visual = ids == proc.image_token_id
        print(f"{episode.episode_id} {steps[t].name:10s} chose {chosen:24s} swapped-instruction {swapped:24s} "
              f"L-R logit {difference.item():+.2f}  attribution visual {attribution[visual].sum():.3f} "
              f"text {attribution[~visual].sum():.3f}")

    print(f"first turns: {right_turns} of {probed} in the labelled direction; {followed} of {probed} decisions "
          f"change with left and right swapped in the instruction")
    if args.turn_words:
        episodes = generate_episodes(args.split, args.turn_words, args.seed)
        scores = [turn_word_answers(model, proc, episode.instruction) for episode in episodes]
        lists = sum(in_order for in_order, _ in scores)
        firsts = sum(bool(first) for _, first in scores)
        with_turns = sum(first is not None for _, first in scores)
        print(f"turn-word task: all turns in order {lists} of {len(episodes)}, first turn {firsts} of {with_turns}")


if __name__ == "__main__":
    main()
