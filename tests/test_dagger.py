"""DAgger: expert relabelling of visited states and a tiny fine-tuning run with one round."""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from aeroact_ros.actions import merge_actions
from aeroact_ros.training.dagger import (DaggerConfig, DaggerPilot, DaggerRecord, Relabel, TeacherPilot,
                                         dagger_samples, expert_label)
from aeroact_ros.training.dataset import DataConfig
from aeroact_ros.training.train import PROVENANCE, RunConfig, TrainConfigError, train
from sim_bridge.env import NavEnv
from sim_bridge.episodes import generate_episode, generate_episodes, scene_for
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
    assert pilot.relabels == {0: Relabel((), expert_label(env.scene, ep, env.uav.state), ())}
    assert pilot.expert_flown == 0 and not pilot.relabels[0].agrees(pilot.said[0])
    expert = DaggerPilot(learner, env, beta=1.0, max_merge=3, rng=np.random.default_rng(0))
    assert expert.decide([env.observe().rgb], ep.instruction) == expert.relabels[0].label and learner.calls == 2


class _TeacherCopy:
    """A parts "learner" that answers what its own sight teacher would, as a sight model writes it."""

    def __init__(self, env) -> None:
        from sim_bridge.teacher import SightTeacherPolicy

        self.teacher = SightTeacherPolicy(
            lambda: (env.renderer(env.episode.scene_seed), env.scene, env.episode, env.uav.state))
        self.dones: list[bool] = []

    def pointer(self, step: int) -> int:
        return sum(self.dones[:step])

    def decide(self, frames, instruction, previous=()):
        from aeroact_ros.actions import parse_action

        if previous:
            self.teacher.follow(self.dones[len(previous) - 1], [p.name for p in parse_action(previous[-1])])
        else:
            self.teacher.reset()
        done, sight, text = self.teacher.label(3)
        self.dones[len(previous):] = [done]
        return f"{'Done. ' if done else ''}{sight} {text}"

    def reset(self) -> None:
        self.dones.clear()


def test_the_sight_teacher_relabels_in_the_learners_part_and_agrees_with_a_learner_that_copies_it():
    from aeroact_ros.training.dagger import flight_config
    from aeroact_ros.training.evaluate import run_episode
    from sim_bridge.export import renderer_for
    from sim_bridge.teacher import teacher_flight

    ep = generate_episodes("train", 1, 3)[0]  # the teacher's own flight of it reaches the goal
    env = NavEnv(split="train", image_size=96)
    pilot = TeacherPilot(_TeacherCopy(env), env, ep.space, max_merge=3)
    pilot.reset()
    result = run_episode(ep, pilot, env, flight_config(DataConfig(), 96, split="train", episodes=1, max_steps=200))
    # Its labels are its own flight's: the copy flies the teacher's flight and agrees with every label.
    assert [p for a in result["actions"] for p in a["primitives"]] == list(teacher_flight(
        ep, renderer_for(ep.scene_seed, 96)).actions)
    assert result["success"] == 1.0
    relabels = [pilot.relabels[len(a["previous"])] for a in result["actions"]]
    assert all(r.agrees(pilot.said[len(r.previous)]) for r in relabels)
    # Each relabel holds the part the learner's prompt quoted and the part starts before it.
    dones = [r.done for r in relabels]
    assert sum(dones) == len(ep.sub_instructions) - 1
    assert [r.part for r in relabels] == [sum(dones[:k]) for k in range(len(relabels))]
    assert all(r.starts == tuple(dones[:len(r.previous)]) for r in relabels)
    assert all(r.sight and " is " in r.sight for r in relabels)


def test_sight_teacher_rounds_fly_the_learner_only():
    with pytest.raises(ValueError, match="beta: 0"):
        DaggerConfig(teacher="sight", beta=0.5)
    with pytest.raises(ValueError, match="dagger.teacher"):
        DaggerConfig(teacher="oracle")


def test_dagger_samples_use_the_demonstration_weights(tmp_path):
    rec = DaggerRecord("d-1", "fly to the red tower", [tmp_path / "a.jpg"] * 3,
                       [Relabel((0,), "The next action is ascend 6 units.", ()),
                        Relabel((0, 1, 2), "The next action is stop.", ("The next action is ascend 6 units.",))])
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
                        [Relabel((0,), "The next action is turn left 30 degrees.",
                                 ("The next action is turn right 15 degrees.",))])
    plain, mirrored = dagger_samples([turn], {}, DataConfig(mirror=True, action_history=4))
    assert not plain.mirrored and mirrored.mirrored and mirrored.answer == "The next action is turn right 30 degrees."
    assert "turn right at the tower" in mirrored.prompt and "Last actions: turn left 15 degrees." in mirrored.prompt


def test_sight_teacher_samples_quote_the_part_mark_its_start_and_say_done_and_the_sight(tmp_path):
    rec = DaggerRecord("d-3", "Climb about 10 metres. Fly to the red tower on your left.", [tmp_path / "a.jpg"] * 2,
                       [Relabel((0, 1), "The next action is turn left 15 degrees.", ("The next action is ascend 6 units.",
                                "The next action is ascend 4 units."), 1, (False, True),
                                "The red tower is to your left, about 80 metres away.", False)])
    cfg = DataConfig(parts=True, sight=True, part_odometry=True, action_history=6, prompt_style="short", mirror=True,
                     done_weight=5.0)
    plain, mirrored = dagger_samples([rec], {}, cfg)
    assert plain.prompt.count('"') == 2 and '"Fly to the red tower on your left."' in plain.prompt
    assert "Climbed 10 m, 4 m of it in this part" in plain.prompt
    assert plain.target == "The red tower is to your left, about 80 metres away. The next action is turn left 15 degrees."
    assert mirrored.target == "The red tower is to your right, about 80 metres away. The next action is turn right 15 degrees."
    done = dagger_samples([DaggerRecord("d-4", rec.instruction, rec.frames, [replace(rec.decisions[0], part=0, done=True)])],
                          {}, cfg)[0]
    assert done.target.startswith("Done. The red tower") and '"Climb about 10 metres."' in done.prompt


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
        assert flown["decisions"] and all(d["label"].startswith("The next action is ") for d in flown["decisions"])
        assert all(max(d["frames"]) < flown["frames"] for d in flown["decisions"])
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


def test_a_round_weighs_its_mixture_by_the_mixtures_own_labels():
    from aeroact_ros.training.dataset import Sample, weigh

    def nav(answer: str) -> Sample:
        return Sample("nav", "e", (0,), "p", answer)

    # A relabel made common ("B", as descents) weighs by its frequency in the mixture, not in the flights.
    weighed, counts, weights = weigh([nav("A")] * 3 + [nav("B"), Sample("sp", "e", (0,), "q", "a", 0.25)],
                                     DataConfig(normalize_weights=True))
    assert counts == {"A": 3, "B": 1} and weights["B"] / weights["A"] == pytest.approx(3 ** 0.5)
    assert sum(s.weight for s in weighed if s.task == "nav") == pytest.approx(4.0) and weighed[-1].weight == 0.25


def test_a_resumed_selection_rescores_rounds_scored_on_another_number_of_episodes(tmp_path, monkeypatch):
    from aeroact_ros.training import evaluate as evaluate_module
    from aeroact_ros.training.dagger import select_round

    flown = []

    def fake_evaluate(model_dir, cfg, out, workers):
        flown.append((model_dir, cfg.episodes))
        return {"sr": 50.0 if model_dir.endswith("round-1") else 10.0, "ndtw": 0.0, "ne": 0.0,
                "collision_rate": 0.0, "episodes": cfg.episodes}

    monkeypatch.setattr(evaluate_module, "evaluate", fake_evaluate)
    rounds = [tmp_path / f"round-{r}" for r in range(2)]
    for r, directory in enumerate(rounds):  # both scored on 40 episodes before; round 0 then looked best
        (directory / "val_seen").mkdir(parents=True)
        (directory / "val_seen" / "metrics.json").write_text(json.dumps(
            {"sr": 40.0 - 30 * r, "ndtw": 0.0, "ne": 0.0, "collision_rate": 0.0, "episodes": 40}))
    cfg = DaggerConfig(rounds=1, select="val_seen", select_episodes=40)
    assert select_round(rounds, cfg, DataConfig(), 64, resume=True)[0] == 0 and flown == []
    chosen, scores = select_round(rounds, replace(cfg, select_episodes=100), DataConfig(), 64, resume=True)
    assert chosen == 1 and [n for _, n in flown] == [100, 100] and scores[1]["sr"] == 50.0
