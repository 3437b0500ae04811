"""DAgger: expert relabelling of visited states and a tiny fine-tuning run with one round."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from aeroact_ros.actions import merge_actions
from aeroact_ros.training.dagger import DaggerPilot, DaggerRecord, dagger_samples, expert_label
from aeroact_ros.training.dataset import DataConfig
from aeroact_ros.training.train import PROVENANCE, RunConfig, TrainConfigError, train
from sim_bridge.env import NavEnv
from sim_bridge.episodes import generate_episode, scene_for
from sim_bridge.uav import UAVState

torch.set_num_threads(1)


def test_expert_label_on_the_reference_is_the_merged_demonstration():
    ep = generate_episode("train", 3, 0)
    scene = scene_for(ep.scene_seed)
    merged = merge_actions(list(ep.actions), max_merge=3)
    for step in merged[:6]:
        state = UAVState(np.array(ep.reference_path[step.start]), ep.reference_yaw[step.start])
        assert expert_label(scene, ep, state) == step.text
    goal = UAVState(np.array(ep.reference_path[-1]), ep.reference_yaw[-1])
    assert expert_label(scene, ep, goal) == "The next action is stop."


class _Scripted:
    def __init__(self) -> None:
        self.calls = 0

    def decide(self, frames, instruction, previous=()):
        self.calls += 1
        return "The next action is turn left 15 degrees."

    def reset(self) -> None:
        pass


def test_pilot_records_expert_labels_and_flies_the_learner_when_beta_is_zero():
    env = NavEnv(split="train", image_size=32)
    ep = generate_episode("train", 3, 1)
    env.reset(ep)
    learner = _Scripted()
    pilot = DaggerPilot(learner, env, beta=0.0, max_merge=3, rng=np.random.default_rng(0))
    assert pilot.decide([env.observe().rgb], ep.instruction) == "The next action is turn left 15 degrees."
    assert pilot.labels == [expert_label(env.scene, ep, env.uav.state)] and pilot.expert_flown == 0
    expert = DaggerPilot(learner, env, beta=1.0, max_merge=3, rng=np.random.default_rng(0))
    assert expert.decide([env.observe().rgb], ep.instruction) == expert.labels[0] and learner.calls == 2


def test_dagger_samples_use_the_demonstration_weights(tmp_path):
    rec = DaggerRecord("d-1", "fly to the red tower", [tmp_path / "a.jpg"] * 3,
                       [((0,), "The next action is ascend 6 units.", []),
                        ((0, 1, 2), "The next action is stop.", ["The next action is ascend 6 units."])])
    weights = {"The next action is stop.": 2.5}
    samples = dagger_samples([rec], weights, DataConfig())
    assert [s.weight for s in samples] == [1.0, 2.5]
    assert samples[1].frames == (0, 1, 2) and samples[1].prompt.count("<image>") == 3
    assert [s.weight for s in dagger_samples([rec], weights, DataConfig(reweight=False))] == [1.0, 1.0]
    # The stop changes the action just flown: with transition_weight it weighs 3 times more, same total.
    heavy = [s.weight for s in dagger_samples([rec], weights, DataConfig(transition_weight=3.0))]
    assert heavy[1] / heavy[0] == pytest.approx(3 * 2.5) and sum(heavy) == pytest.approx(3.5)
    # With the drone's progress in the prompt, each relabelled state shows the actions flown before it.
    shown = dagger_samples([rec], weights, DataConfig(action_history=4))
    assert "not moved yet" in shown[0].prompt and "Last actions: ascend 6 units." in shown[1].prompt
    # Mirrored like the demonstrations: the same states in the mirror-image city, left <-> right.
    turn = DaggerRecord("d-2", "turn left at the tower", [tmp_path / "a.jpg"] * 2,
                        [((0,), "The next action is turn left 30 degrees.", ["The next action is turn right 15 degrees."])])
    plain, mirrored = dagger_samples([turn], {}, DataConfig(mirror=True, action_history=4))
    assert not plain.mirrored and mirrored.mirrored and mirrored.answer == "The next action is turn right 30 degrees."
    assert "turn right at the tower" in mirrored.prompt and "Last actions: turn left 15 degrees." in mirrored.prompt


def test_one_dagger_round_collects_relabels_and_fine_tunes(tmp_path):
    from tests.test_train import tiny_recipe

    base = tiny_recipe(tmp_path, 2, out="base", run="run0", max_steps=4, logging_steps=2, save_steps=100)
    (tmp_path / "base.yaml").write_text(json.dumps(base))
    cfg = RunConfig.from_dict({
        **tiny_recipe(tmp_path, 2, run="run1", max_steps=4, logging_steps=2, save_steps=100,
                      init_from=str(tmp_path / "base.yaml")),
        "dagger": {"rounds": 1, "episodes": 2, "steps": 3, "max_steps": 12, "workers": 1, "beta": 0.5,
                   "select": "val_seen", "select_episodes": 1},
    })
    provenance = train(cfg)
    # The base recipe was trained first because its output did not exist, and is recorded as the parent.
    assert (tmp_path / "base" / "model.safetensors").is_file()
    assert provenance["init_from"]["steps"] == 4
    r0, r1 = provenance["rounds"]
    assert r0["round"] == 0 and r1["round"] == 1 and r1["steps"] == 3
    assert r1["relabelled_samples"] > 0 and r1["collection"]["episodes"] == 2
    collected = json.loads((tmp_path / "run1" / "dagger-1" / "dagger.json").read_text())
    for flown in collected["episodes"]:
        assert flown["decisions"] and all(label.startswith("The next action is ") for _, label, _ in flown["decisions"])
        assert all(max(frames) < flown["frames"] for frames, _, _ in flown["decisions"])
    assert (tmp_path / "run1" / "round-1" / "model.safetensors").is_file()
    # A round directory is evaluated with the frame size and history it was trained with.
    from aeroact_ros.policy import read_provenance
    from aeroact_ros.training.evaluate import EvalConfig, config_from_training

    flown = config_from_training(EvalConfig(), read_provenance(str(tmp_path / "run1" / "round-1")))
    assert flown.image_size == 32 and flown.num_frames == 4
    # Both rounds were flown on val_seen; the shipped model is the better one, byte for byte.
    assert [s["round"] for s in provenance["selection"]] == [0, 1]
    shipped = provenance["shipped_round"]
    scores = [(s["sr"], s["ndtw"]) for s in provenance["selection"]]
    assert scores[shipped] == max(scores)
    assert (tmp_path / "model" / "model.safetensors").read_bytes() == \
        (tmp_path / "run1" / f"round-{shipped}" / "model.safetensors").read_bytes()
    assert json.loads((tmp_path / "model" / PROVENANCE).read_text())["steps"] == [4, 4 + 3][shipped]
    # train.max_steps 0: DAgger on an existing model; round 0 is that model, untrained.
    cfg = RunConfig.from_dict({
        **tiny_recipe(tmp_path, 2, out="model2", run="run2", max_steps=0, init_from=str(tmp_path / "base")),
        "dagger": {"rounds": 1, "episodes": 1, "steps": 2, "max_steps": 12, "workers": 1},
    })
    assert [r["steps"] for r in train(cfg)["rounds"]] == [0, 2]
    assert (tmp_path / "run2" / "round-0" / "model.safetensors").read_bytes() == \
        (tmp_path / "base" / "model.safetensors").read_bytes()
    with pytest.raises(TrainConfigError, match="max_steps: 0"):
        RunConfig.from_dict(tiny_recipe(tmp_path, 2, max_steps=0))
