"""The clearance head reads how far a forward move can fly; the policy climbs instead of flying into it."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from aeroact_ros.policy.clearance_head import REACHES, ClearanceHead, reach_class

FORWARD = "The next action is move forward 15 units."
FITTED = "Fly to the park."


def forced(head: ClearanceHead, probabilities: list[float]) -> ClearanceHead:
    """`head` made to give these class probabilities for any frame."""
    last = head.out[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.log(torch.tensor(probabilities)))
    return head.eval()


def test_a_distance_falls_in_the_first_reach_that_covers_it():
    assert [reach_class(c) for c in (-1.0, 5.0, 5.1, 10.0, 15.0, 15.1, math.inf)] == [0, 0, 1, 1, 2, 3, 3]
    assert reach_class(7.0, (2.0, 4.0)) == 2


def test_a_move_is_judged_at_the_reach_that_covers_it():
    head = forced(ClearanceHead(8, 4), [0.1, 0.3, 0.2, 0.4])  # within 5 m 0.1, 10 m 0.4, 15 m 0.6
    tokens = torch.randn(4, 8)
    assert [head.blocked(tokens, m) for m in (5.0, 7.0, 10.0, 15.0, 40.0)] == [False, False, False, True, True]
    assert forced(ClearanceHead(8, 4, threshold=0.35), [0.1, 0.3, 0.2, 0.4]).blocked(tokens, 10.0)


def test_a_saved_head_loads_and_reads_the_same(tmp_path):
    head = ClearanceHead(8, 4, threshold=0.4).eval()
    head.save(tmp_path)
    loaded = ClearanceHead.load(tmp_path)
    tokens = torch.randn(3, 4, 8)
    assert torch.allclose(loaded(tokens), head(tokens)) and loaded.threshold == 0.4 and loaded.reaches == list(REACHES)
    assert ClearanceHead.load(tmp_path / "nothing") is None


def test_a_policy_flies_a_forward_move_its_head_sees_blocked_as_a_climb(tmp_path):
    from tiny_model import fitted_model

    from aeroact_ros.policy import AeroActPolicy

    model, proc, frames = fitted_model({FITTED: FORWARD})
    model.save_pretrained(tmp_path)
    proc.save_pretrained(tmp_path)
    assert AeroActPolicy(tmp_path).decide(frames, FITTED) == FORWARD  # no head: the model's move
    vision = model.config.vision_config
    head = ClearanceHead(vision.hidden_size, (vision.image_size // vision.patch_size) ** 2)
    forced(head, [0.1, 0.1, 0.5, 0.3]).save(tmp_path)  # blocked within 15 m
    policy = AeroActPolicy(tmp_path)
    assert policy.decide(frames, FITTED) == "The next action is ascend 2 units." and policy.climbs_instead == 1
    assert AeroActPolicy(tmp_path, clearance=False).decide(frames, FITTED) == FORWARD
    forced(head, [0.1, 0.1, 0.1, 0.7]).save(tmp_path)  # clear beyond 15 m
    assert AeroActPolicy(tmp_path).decide(frames, FITTED) == FORWARD


def test_the_labels_are_the_oracles_corridor_test():
    from sim_bridge.oracle import CORRIDOR_MARGIN, corridor_distance, sight_of

    body = np.array([[12.0, 0.5, -0.5], [4.0, 5.0, 0.0], [-3.0, 0.0, 0.0], [20.0, 0.0, 1.0]])
    assert corridor_distance(body) == pytest.approx(12.0 - CORRIDOR_MARGIN)  # beside or behind: not in the way
    assert corridor_distance(body[1:3]) == math.inf
    for reach in (5.0, 9.0, 10.0, 15.0):
        assert sight_of(body, {}, reach).blocked == (corridor_distance(body) <= reach)
    assert sight_of(body, {}, 5.0).clear == corridor_distance(body)


def test_a_head_trains_on_a_learners_flights_and_is_saved_beside_the_checkpoint(tmp_path):
    from tiny_model import tiny_model

    from aeroact_ros.policy import AeroActPolicy
    from aeroact_ros.training.clearance_head import main
    from aeroact_ros.training.evaluate import EvalConfig, evaluate

    flights = tmp_path / "flights"
    evaluate("random", EvalConfig(split="train", episodes=2, seed=0, image_size=32, max_steps=15), flights)
    model, proc = tiny_model(FITTED, 0)
    model.save_pretrained(tmp_path / "ckpt")
    proc.save_pretrained(tmp_path / "ckpt")
    (tmp_path / "ckpt" / "PROVENANCE.json").write_text(json.dumps({"steps": 7}))
    assert main(["--policy", str(tmp_path / "ckpt"), "--flights", str(flights), "--episodes", "2", "--views", "20",
                 "--steps", "10"]) == 0
    assert AeroActPolicy(tmp_path / "ckpt").clearance_head is not None
    entry = json.loads((tmp_path / "ckpt" / "PROVENANCE.json").read_text())["clearance_head"]
    assert entry["steps"] == 10 and entry["flights"] == str(flights) and entry["rendered"] > 20
    assert {"class", "precision_15m", "recall_15m", "blocked_5m"} <= set(entry["held_out"])
    with pytest.raises(SystemExit):
        main(["--policy", str(tmp_path / "ckpt"), "--views", "0"])


def test_an_evaluation_turns_the_checkpoints_aids_off_when_asked(tmp_path):
    from dataclasses import replace

    from tiny_model import fitted_model

    from aeroact_ros.training.evaluate import EvalConfig, policy_factory

    model, proc, _ = fitted_model({FITTED: FORWARD}, steps=1)
    model.save_pretrained(tmp_path)
    proc.save_pretrained(tmp_path)
    ClearanceHead(model.config.vision_config.hidden_size, 9).save(tmp_path)
    cfg = EvalConfig(split="val_seen", episodes=1, image_size=48)
    assert policy_factory(str(tmp_path), cfg)(None, 0).clearance_head is not None
    for off in (replace(cfg, clearance=False), replace(cfg, given_clearance=True)):  # the true test replaces the head's
        assert policy_factory(str(tmp_path), off)(None, 0).clearance_head is None
