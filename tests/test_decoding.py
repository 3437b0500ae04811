"""Greedy and constrained decoding, and the load_policy entry points for our model."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import aeroact_ros.policy as policy_pkg
from aeroact_ros.actions import action_text, parse_action
from aeroact_ros.policy import AeroActPolicy, Policy, load_policy, register_policy
from aeroact_ros.policy.decoding import (
    action_candidates,
    answer,
    candidate_logprobs,
    candidate_token_logprobs,
    grammar_greedy,
    generate,
    token_trie,
    trie_allowed,
    trie_greedy,
)
from aeroact_ros.policy.processing import IGNORE_INDEX, FrameError
from aeroact_ros.prompts import navigation_prompt
from tiny_model import random_frames, tiny_model

torch.set_num_threads(1)
INSTRUCTION = "turn left at the blue building and land on the roof"


@pytest.fixture(scope="module")
def tiny():
    return tiny_model(INSTRUCTION, 1)


def frames(k: int) -> list[np.ndarray]:
    return random_frames(k, 40, 56)


def test_candidates_cover_grammar_and_parse():
    cands = action_candidates("aerialvln")
    assert len(cands) == 7 * 3 + 1 and len(set(cands)) == len(cands)
    assert action_text("turn_left", 3) in cands and action_text("stop") in cands
    for text in cands:
        assert parse_action(text)
    assert len(action_candidates("openfly")) == 5 * 3 + 1


def test_trie_masks_to_valid_continuations():
    trie = token_trie([[1, 2, 9], [1, 3, 9]])
    assert trie_allowed(trie, [], 9) == [1]
    assert sorted(trie_allowed(trie, [1], 9)) == [2, 3]
    assert trie_allowed(trie, [1, 2, 9], 9) == [9]  # complete: only eos
    assert trie_allowed(trie, [7], 9) == [9]  # off the trie: end now


def test_cached_candidate_scores_equal_full_forward(tiny):
    model, proc = tiny
    fr, cands = frames(3), action_candidates()
    scores = candidate_logprobs(model, proc, fr, INSTRUCTION, cands)
    prompt = navigation_prompt(INSTRUCTION, 3)
    with torch.no_grad():
        for text, score in zip(cands, scores):
            s = proc(prompt, fr, answer=text)
            logits = model(input_ids=s["input_ids"][None], pixel_values=s["pixel_values"][None]).logits[0]
            logp = torch.log_softmax(logits[:-1], -1).gather(-1, s["input_ids"][1:, None])[:, 0]
            assert float(score) == pytest.approx(float(logp[s["labels"][1:] != IGNORE_INDEX].sum()), abs=1e-4)


def test_generate_greedy_is_deterministic_and_constrained_is_valid(tiny):
    model, proc = tiny
    fr = frames(4)
    free = generate(model, proc, fr, INSTRUCTION, max_new_tokens=8)
    assert isinstance(free, str) and free == generate(model, proc, fr, INSTRUCTION, max_new_tokens=8)
    text = generate(model, proc, fr, INSTRUCTION, constrained=True)
    seqs, token_lps = candidate_token_logprobs(model, proc, fr, INSTRUCTION, action_candidates())
    assert text == action_candidates()[grammar_greedy(seqs, token_lps)]
    assert parse_action(text)
    scores = candidate_logprobs(model, proc, fr, INSTRUCTION, action_candidates())
    torch.testing.assert_close(scores, torch.stack([lp.sum() for lp in token_lps]))
    best = generate(model, proc, fr, INSTRUCTION, constrained=True, selection="likelihood")
    assert best == action_candidates()[int(scores.argmax())]
    with pytest.raises(ValueError, match="selection"):
        generate(model, proc, fr, INSTRUCTION, constrained=True, selection="beam")
    assert parse_action(generate(model, proc, fr, INSTRUCTION, constrained=True, space="openfly"), "openfly")
    with pytest.raises(FrameError):
        generate(model, proc, [], INSTRUCTION)


def test_the_trie_walk_picks_what_grammar_greedy_picks_from_every_score(tiny):
    from aeroact_ros.policy.decoding import _prefill

    model, proc = tiny
    rng = np.random.default_rng(0)
    picks = set()
    for k in range(1, 7):
        fr = random_frames(k, 40, 56)
        cands = [c for c in action_candidates() if rng.random() < 0.7]
        seqs, token_lps = candidate_token_logprobs(model, proc, fr, INSTRUCTION, cands)
        with torch.no_grad():
            logits, cache = _prefill(model, proc, fr, INSTRUCTION)
            walked = trie_greedy(model, seqs, logits[-1], cache)
        assert walked == grammar_greedy(seqs, token_lps)
        picks.add(cands[walked])
    assert len(picks) > 1  # the frames changed the pick: not one branch taken by default


def test_greedy_generate_continues_a_forced_answer_start(tiny):
    from aeroact_ros.policy.decoding import greedy_generate

    model, proc = tiny
    frames = random_frames(3)
    forced = "The next action is"
    text = greedy_generate(model, proc, frames, INSTRUCTION, 6, answer_prefix=forced)
    # The same as feeding the forced tokens after the prompt and decoding greedily from there.
    sample = proc(navigation_prompt(INSTRUCTION, 3), frames)
    ids = torch.cat([sample["input_ids"], torch.tensor(proc.encode_answer(forced)[:-1])])
    out = []
    with torch.no_grad():
        for _ in range(6):
            token = int(model(input_ids=torch.cat([ids, torch.tensor(out, dtype=torch.long)])[None],
                              pixel_values=sample["pixel_values"][None]).logits[0, -1].argmax())
            if token == proc.tokenizer.eos_token_id:
                break
            out.append(token)
    assert text == forced + proc.tokenizer.decode(out, skip_special_tokens=True)


def test_load_policy_local_dir_and_registry(tiny, tmp_path, monkeypatch):
    model, proc = tiny
    model.save_pretrained(tmp_path)
    proc.save_pretrained(tmp_path)
    pol = load_policy(str(tmp_path))
    assert isinstance(pol, AeroActPolicy)
    assert parse_action(pol.decide(frames(2), INSTRUCTION))

    class Fixed(Policy):
        def decide(self, frames, instruction, previous=()):
            return action_text("stop")

    register_policy("fixed-test", Fixed)
    assert load_policy("fixed-test").decide([], "") == action_text("stop")
    with pytest.raises(FileNotFoundError):
        load_policy(str(tmp_path / "nope"))
    monkeypatch.setattr(policy_pkg, "EMBEDDED_DIR", tmp_path / "empty")
    with pytest.raises(FileNotFoundError, match="aeroact-train --config config/train_embedded.yaml"):
        load_policy("embedded")


def test_grammar_greedy_follows_the_likeliest_token_not_the_likeliest_text():
    # "move" (p 0.6) splits into two labels of 0.3 each; "turn" (p 0.4) has one label.
    seqs = [[1, 2, 9], [1, 3, 9], [4, 5, 9]]
    lps = [torch.log(torch.tensor(p)) for p in ([0.6, 0.5, 1.0], [0.6, 0.5, 1.0], [0.4, 1.0, 1.0])]
    assert int(torch.stack([lp.sum() for lp in lps]).argmax()) == 2  # whole-text likelihood: "turn"
    assert grammar_greedy(seqs, lps) in (0, 1)  # greedy: "move", as free decoding would


def test_constrained_equals_free_greedy_whenever_free_is_valid_on_a_trained_model():
    # The shipped checkpoint writes a sight before its action, so it decodes free: a model fitted
    # to write labels shows the property instead.
    from tiny_model import fitted_model

    labels = action_candidates()
    answers = dict(zip(("turn left at the blue building", "fly up to the roof", "go ahead to the bridge",
                        "stop at the park"), labels[::max(1, len(labels) // 4)]))
    model, proc, frames = fitted_model(answers, steps=120)
    for instruction, label in answers.items():
        free = generate(model, proc, frames, instruction, max_new_tokens=16)
        assert free == label
        assert generate(model, proc, frames, instruction, max_new_tokens=16, constrained=True) == free


def test_answer_to_the_navigation_prompt_is_free_greedy_decoding(tiny):
    # `answer` takes any task prompt; on the navigation prompt it must be exactly free decoding.
    model, proc = tiny
    for k in (1, 3):
        assert answer(model, proc, frames(k), navigation_prompt(INSTRUCTION, k), max_new_tokens=8) == \
            generate(model, proc, frames(k), INSTRUCTION, max_new_tokens=8)


def test_spatial_qa_accuracy_of_a_checkpoint(tiny, tmp_path):
    from aeroact_ros.training.evaluate import main
    from sim_bridge.episodes import generate_episode

    model, proc = tiny
    model.save_pretrained(tmp_path / "model")
    proc.save_pretrained(tmp_path / "model")
    assert main(["--policy", str(tmp_path / "model"), "--spatial-qa", "--split", "val_seen", "--episodes", "1",
                 "--out", str(tmp_path / "out")]) == 0
    report = json.loads((tmp_path / "out" / "spatial_qa.json").read_text())
    qa = generate_episode("val_seen", 0, 0).qa
    assert report["questions"] == len(qa) == sum(v["n"] for v in report["by_kind"].values())
    assert set(report["by_kind"]) == {q["kind"] for q in qa} and 0.0 <= report["accuracy"] <= 100.0
    with pytest.raises(SystemExit, match="needs an AeroAct checkpoint"):
        main(["--policy", "random", "--spatial-qa", "--episodes", "1", "--out", str(tmp_path / "r")])
