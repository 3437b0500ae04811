"""Closed-loop evaluation: the expert succeeds, baselines run in workers, bad output is handled."""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from aeroact_ros.policy.baselines import ActionSamplingPolicy, BaselineError, RandomPolicy
from aeroact_ros.training.evaluate import (EvalConfig, EvalError, evaluate, flying_factory, main, policy_factory,
                                          run_episode)


def test_expert_policy_succeeds_and_writes_metrics(tmp_path):
    out = tmp_path / "expert"
    assert main(["--policy", "expert", "--split", "val_unseen", "--episodes", "2", "--seed", "0",
                 "--out", str(out), "--plots"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["episodes"] == 2 and metrics["sr"] >= 50.0 and metrics["parse_failures"] == 0
    for key in ("sr", "osr", "ne", "ndtw", "sdtw", "spl", "collision_rate"):
        assert key in metrics
    assert metrics["endings"] == {"stop": 2, "collision": 0, "forced stop": 0, "step budget": 0}
    assert "| expert | val_unseen | 2 |" in (out / "metrics.md").read_text()
    episodes = sorted((out / "episodes").glob("*.json"))
    assert len(episodes) == 2
    record = json.loads(episodes[0].read_text())
    assert record["actions"][-1]["primitives"] == ["stop"] and len(record["path"]) >= 2
    assert len(list((out / "plots").glob("*.png"))) == 2


def test_baselines_in_spawned_workers(tmp_path):
    counts = tmp_path / "counts.json"
    counts.write_text(json.dumps({"label_counts": {"The next action is move forward 15 units.": 3,
                                                   "The next action is turn left 45 degrees.": 1}}))
    cfg = EvalConfig(split="val_seen", episodes=2, seed=3, image_size=32, max_steps=40,
                     label_counts=str(counts))
    sampled = evaluate("action-sampling", cfg, tmp_path / "as", workers=2)
    assert sampled["episodes"] == 2 and sampled["sr"] <= 50.0
    # Never stopping, action sampling spends the whole budget unless it collides first.
    for path in (tmp_path / "as" / "episodes").glob("*.json"):
        ep = json.loads(path.read_text())
        assert ep["steps"] == 40 or ep["collision"]
        assert ep["ended"] == ("collision" if ep["collision"] else "step budget")  # the simulator's, as long as the loop's
    assert sum(sampled["endings"].values()) == 2 and sampled["endings"]["stop"] == 0
    rnd = evaluate("random", cfg, tmp_path / "rnd", workers=1)
    assert rnd["episodes"] == 2 and (tmp_path / "rnd" / "metrics.md").is_file()


class Babbler:
    """A policy whose output never names an action."""

    def decide(self, frames, instruction, previous=()):
        assert 1 <= len(frames) <= 8
        return "I am not sure."

    def reset(self):
        pass


@pytest.mark.parametrize("fallback", ["turn_right", "hold"])
def test_unparseable_output_counted_and_bounded(fallback):
    from sim_bridge.env import NavEnv
    from sim_bridge.episodes import generate_episodes

    cfg = EvalConfig(split="val_seen", episodes=1, max_steps=12, image_size=16, fallback=fallback)
    episode = generate_episodes("val_seen", 1, 0)[0]
    env = NavEnv(split="val_seen", max_steps=cfg.max_steps, image_size=cfg.image_size)
    result = run_episode(episode, Babbler(), env, cfg)
    # turn_right (the paper's rule) flies the budget as turns in place; hold re-decides like the
    # node (1 + max_decision_retries tries), then ends the episode where it is, never having moved.
    assert result["parse_failures"] == result["decisions"] == (12 if fallback == "turn_right" else 4)
    assert result["steps"] == (12 if fallback == "turn_right" else 1)
    assert result["forced_stop"].startswith("" if fallback == "turn_right" else "4 failed decisions; last: unparseable")
    assert result["forced_stop"] or fallback == "turn_right"
    assert all(point == pytest.approx(episode.start_position) for point in result["path"])


def test_bad_configuration_is_rejected(tmp_path):
    with pytest.raises(EvalError):
        EvalConfig(fallback="panic")
    with pytest.raises(BaselineError):
        ActionSamplingPolicy({})
    with pytest.raises(SystemExit, match="label counts"):
        main(["--policy", "action-sampling", "--label-counts", str(tmp_path / "none.json"),
              "--episodes", "1", "--out", str(tmp_path / "x")])
    assert RandomPolicy(0).decide([], "x").startswith("The next action is")
    with pytest.raises(EvalError, match="perception-oracle"):  # an oracle setting never silently ignored
        policy_factory("random", EvalConfig(oracle_grid=6))


def test_baselines_are_policies_by_name():
    from aeroact_ros.policy import load_policy

    a, b = load_policy("random", seed=4), load_policy("random", seed=4)
    assert [a.decide([], "x") for _ in range(5)] == [b.decide([], "x") for _ in range(5)]
    sampled = load_policy("action-sampling", seed=1)  # the embedded model's training labels
    assert isinstance(sampled, ActionSamplingPolicy) and sampled.decide([], "x") in sampled.labels
    with pytest.raises(FileNotFoundError, match="action-sampling"):
        load_policy("no-such-policy")


def test_ablation_sweep_writes_table(tmp_path):
    import yaml

    from aeroact_ros.training import ablations
    from test_train import TINY_MODEL

    config = tmp_path / "train.yaml"
    config.write_text(yaml.safe_dump({
        "export": {"dir": str(tmp_path / "data"), "episodes": 2, "seed": 1, "image_size": 32, "workers": 1},
        "data": {"num_frames": 4}, "tokenizer": {"vocab_size": 400}, "model": TINY_MODEL,
        "train": {"learning_rate": 3e-3, "max_steps": 4, "batch_size": 4, "num_threads": 1}}))
    eval_config = tmp_path / "eval.yaml"
    eval_config.write_text(yaml.safe_dump({"max_steps": 15}))
    argv = ["--config", str(config), "--out", str(tmp_path / "abl"), "--variants", "full", "deaf",
            "--episodes", "1", "--eval-config", str(eval_config)]
    assert ablations.main(argv) == 0
    table = (tmp_path / "abl" / "ablations.md").read_text()
    assert "### val_unseen" in table and "| deaf | val_unseen | 1 |" in table
    provenance = json.loads((tmp_path / "abl" / "deaf" / "model" / "PROVENANCE.json").read_text())
    assert provenance["config"]["data"]["deaf"] is True
    # A rerun reuses the finished variants instead of training them again.
    stamp = (tmp_path / "abl" / "deaf" / "model" / "model.safetensors").stat().st_mtime_ns
    assert ablations.main(argv) == 0
    assert (tmp_path / "abl" / "deaf" / "model" / "model.safetensors").stat().st_mtime_ns == stamp
    # The CLI flies a trained checkpoint int8-quantized and labels the result so.
    from aeroact_ros.training.evaluate import main as eval_main

    out = tmp_path / "int8"
    assert eval_main(["--policy", str(tmp_path / "abl" / "full" / "model"), "--quantize", "int8", "--episodes", "1",
                      "--config", str(eval_config), "--out", str(out)]) == 0
    summary = json.loads((out / "metrics.json").read_text())
    assert summary["policy"].endswith("(int8)") and summary["config"]["quantize"] == "int8"
    # --decoding sets a model policy's decoding (default: its own, constrained for ours).
    from aeroact_ros.training.evaluate import EvalConfig, EvalError, policy_factory

    model_dir = str(tmp_path / "abl" / "full" / "model")
    for decoding, constrained in ((None, True), ("free", False), ("constrained", True)):
        assert policy_factory(model_dir, EvalConfig(decoding=decoding))(None, 0).constrained is constrained
    with pytest.raises(EvalError, match="decoding"):
        EvalConfig(decoding="beam")
    assert eval_main(["--policy", model_dir, "--decoding", "free", "--episodes", "1", "--config", str(eval_config),
                      "--out", str(out)]) == 0
    assert json.loads((out / "metrics.json").read_text())["policy"].endswith("(free)")


def test_stepwise_accuracy_scores_reference_states(tmp_path, capsys):
    # The expert answers single primitives, so it matches every merged label's primitive kind
    # but not the merged amounts: the two accuracies are measured separately.
    assert main(["--policy", "expert", "--stepwise", "--split", "val_seen", "--episodes", "1",
                 "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "stepwise.json").read_text())
    assert report["kind_accuracy"] == 100.0 and report["exact_accuracy"] < 100.0
    assert sum(v["n"] for v in report["by_action"].values()) == report["decisions"] > 5
    # Transitions: the decisions whose label changes the action just flown, a few per episode.
    moved = report["transitions"]
    assert 0 < moved["n"] < report["decisions"] and moved["kind"] == 100.0
    assert sum(v["n"] for v in moved["by_action"].values()) == moved["n"] and "ascend" not in moved["by_action"]
    # A random policy on the same states is far from the expert.
    assert main(["--policy", "random", "--stepwise", "--deaf", "--split", "val_seen", "--episodes", "1",
                 "--out", str(tmp_path / "random")]) == 0
    random = json.loads((tmp_path / "random" / "stepwise.json").read_text())
    assert random["kind_accuracy"] < 60.0 and random["deaf"] is True


class Says:
    """A policy that always answers `text`."""

    def __init__(self, text):
        self.text = text

    def decide(self, frames, instruction, previous=()):
        return self.text

    def reset(self):
        pass


def test_stepwise_scores_a_sight_policy_on_the_action_after_its_sight(tmp_path):
    from aeroact_ros.policy import register_policy

    # A sight of a landmark no scene has, before always climbing.
    register_policy("pagoda-sayer", lambda **_: Says("The golden pagoda is not in view. The next action is ascend 2 units."))
    assert main(["--policy", "pagoda-sayer", "--stepwise", "--split", "val_seen", "--episodes", "1",
                 "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "stepwise.json").read_text())
    assert report["by_action"]["ascend"]["kind"] == 100.0 and report["by_action"]["ascend"]["exact"] > 0
    assert report["sight"] == {"n": report["decisions"], "exact": 0.0, "name": 0.0, "where": 0.0,
                               "wrong_name": {"not in the instruction": 100.0}}
    # Being told the reference's sight is for checkpoints trained to write one.
    with pytest.raises(SystemExit, match="trained with data.sight"):
        main(["--policy", "pagoda-sayer", "--stepwise", "--given-sight", "--split", "val_seen", "--episodes", "1",
              "--out", str(tmp_path)])
    # Flying, it is told the sight of the part its pointer is at: a policy without parts has none.
    with pytest.raises(SystemExit, match="data.sight and data.parts"):
        main(["--policy", "pagoda-sayer", "--given-sight", "--split", "val_seen", "--episodes", "1", "--out", str(tmp_path)])


class WritesWhatItIsTold:
    """A sight and parts policy (its processor says so): its answer starts with the sight it is
    told, of part 0 at the first decision and of part 1 after it; it climbs three times, then stops."""

    processor = type("SightPartsProcessor", (), {"sight": True, "parts": True, "image_size": 96})()

    def __init__(self):
        self.sights = []

    def decide(self, frames, instruction, previous=(), part=None, told_sight=None):
        self.sights.append(told_sight(min(len(previous), 1)))
        return f"{self.sights[-1]} The next action is {'stop' if len(previous) == 3 else 'ascend 2 units'}."

    def reset(self):
        pass


def test_flying_with_given_sight_tells_the_sight_of_its_own_frame_of_its_parts_landmark(tmp_path):
    from aeroact_ros.policy import register_policy
    from sim_bridge.episodes import generate_episodes
    from sim_bridge.export import renderer_for, scene_for
    from sim_bridge.sights import sight_text

    policy = WritesWhatItIsTold()
    register_policy("told-sayer", lambda **_: policy)
    cfg = EvalConfig(split="val_seen", episodes=2, seed=1, image_size=96, given_sight=True)
    summary = evaluate("told-sayer", cfg, tmp_path)
    assert summary["endings"]["stop"] == 2 and len(policy.sights) == 8
    for episode, sights in zip(generate_episodes("val_seen", 2, 1), (policy.sights[:4], policy.sights[4:])):
        flown = json.loads((tmp_path / "episodes" / f"{episode.episode_id}.json").read_text())
        renderer, scene = renderer_for(episode.scene_seed, 96), scene_for(episode.scene_seed)
        # the landmark of the part it is told of (one segment: the last part is the only one) ...
        landmarks = [s.landmark for s in episode.sub_instructions]
        # ... seen from where it is at each decision: the start, then after each climb
        at = np.cumsum([0] + [len(a["primitives"]) for a in flown["actions"][:-1]])
        assert sights == [sight_text(renderer, scene, np.array(flown["path"][i]), episode.reference_yaw[0],
                                     landmarks[min(n, 1, len(landmarks) - 1)]) for n, i in enumerate(at)]
    assert len(set(policy.sights[4:])) > 1  # the second episode's sights name its second landmark
    # Step-wise, the same policy is told the reference's sight (not flown through PerfectSight).
    policy.sights.clear()
    assert main(["--policy", "told-sayer", "--stepwise", "--given-sight", "--split", "val_seen", "--episodes", "1",
                 "--seed", "1", "--out", str(tmp_path / "stepwise")]) == 0
    episode = generate_episodes("val_seen", 1, 1)[0]
    assert policy.sights[0] == sight_text(renderer_for(episode.scene_seed, 96), scene_for(episode.scene_seed),
                                          np.array(episode.reference_path[0]), episode.reference_yaw[0],
                                          episode.sub_instructions[0].landmark)


def test_given_clearance_flies_an_ascend_instead_of_a_forward_move_into_an_obstacle(tmp_path):
    from aeroact_ros.policy import register_policy

    register_policy("forward-flier", lambda **_: Says("The road is straight ahead. The next action is move forward 15 units."))
    cfg = EvalConfig(split="val_seen", episodes=6, seed=0, image_size=96, max_steps=120)  # depth at 32 px misses poles
    bare = evaluate("forward-flier", cfg, tmp_path / "bare")
    assert bare["endings"]["collision"] >= 1
    reflex = evaluate("forward-flier", replace(cfg, given_clearance=True), tmp_path / "reflex")
    assert reflex["endings"]["collision"] == 0
    texts = [a["text"] for p in (tmp_path / "reflex" / "episodes").glob("*.json") for a in json.loads(p.read_text())["actions"]]
    assert "The road is straight ahead. The next action is ascend 2 units." in texts  # the sentence kept
    assert "The road is straight ahead. The next action is move forward 15 units." in texts  # clear ahead: as it said
    with pytest.raises(EvalError, match="--env sim"):
        flying_factory("forward-flier", replace(cfg, given_clearance=True, env="airsim", episodes_file="x.json"))


def test_a_worker_that_cannot_build_its_policy_ends_the_evaluation_with_the_reason(tmp_path):
    # The pool would respawn a worker whose initializer raised, forever: the error comes back instead.
    with pytest.raises(SystemExit, match="set what the perception-oracle sees"):
        main(["--policy", "random", "--oracle-grid", "6", "--workers", "2", "--split", "val_seen", "--episodes", "2",
              "--out", str(tmp_path)])


class SaysDoneAtEveryStep:
    """A parts policy (its processor says so) that says "Done." before always climbing."""

    processor = type("PartsProcessor", (), {"parts": True})()

    def __init__(self):
        self.told = []

    def decide(self, frames, instruction, previous=(), part=0):
        self.told.append(part)
        return "Done. The next action is ascend 2 units."

    def reset(self):
        pass


def test_stepwise_tells_a_parts_policy_the_reference_part_and_scores_its_done(tmp_path):
    from aeroact_ros.actions import merge_actions
    from aeroact_ros.policy import register_policy
    from aeroact_ros.training.dataset import part_pointers
    from sim_bridge.episodes import generate_episodes

    policy = SaysDoneAtEveryStep()
    register_policy("done-sayer", lambda **_: policy)
    assert main(["--policy", "done-sayer", "--stepwise", "--split", "val_seen", "--episodes", "2",
                 "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "stepwise.json").read_text())
    episodes = generate_episodes("val_seen", 2, 0)  # an easy one-part episode and a moderate one
    pointers = [p for e in episodes for p in part_pointers(e, merge_actions(list(e.actions)))]
    assert policy.told == [p for p, _ in pointers]
    ends = sum(d for _, d in pointers)
    assert ends == sum(len(e.sub_instructions) - 1 for e in episodes) > 0
    assert report["done"] == {"at_part_ends": {"n": ends, "right": 100.0},
                              "elsewhere": {"n": len(pointers) - ends, "right": 0.0}}
    assert report["by_action"]["ascend"]["kind"] == 100.0 and "sight" not in report  # "Done." is no sight


class Spinner:
    """Turns in place for ever."""

    def decide(self, frames, instruction, previous=()):
        return "The next action is turn left 90 degrees."

    def reset(self):
        pass


def test_the_airvln_repetition_rule_ends_an_episode_offline_as_in_the_node():
    from sim_bridge.env import NavEnv
    from sim_bridge.episodes import generate_episodes

    cfg = EvalConfig(split="val_seen", episodes=1, max_steps=200, image_size=16)
    episode = generate_episodes("val_seen", 1, 0)[0]
    env = NavEnv(split="val_seen", max_steps=cfg.max_steps, image_size=cfg.image_size)
    result = run_episode(episode, Spinner(), env, cfg)
    assert result["forced_stop"] == "forced stop: 30 turns in a row" and result["steps"] == 31  # 30 turns, then the stop
    assert result["ended"] == "forced stop"
    off = run_episode(episode, Spinner(), env, EvalConfig(split="val_seen", image_size=16, max_steps=60,
                                                           repeat_stop_turns=0, repeat_stop_identical=0))
    # without the rule the step limit ends it, as the node's max_episode_steps does (then the stop)
    assert off["forced_stop"] == "forced stop: reached max_episode_steps 60" and off["steps"] == 61


def test_a_sight_is_scored_whole_by_its_name_and_by_where():
    from types import SimpleNamespace

    from aeroact_ros.training.evaluate import sight_match, wrong_name

    truth = "The river is slightly to your left, about 60 metres away."
    assert sight_match(truth, truth) == (True, True, True)
    assert sight_match("The river is slightly to your left, about 30 metres away.", truth) == (False, True, True)
    assert sight_match("The park is not in view.", truth) == (False, False, False)
    episode = SimpleNamespace(instruction="Climb above the red tower, then fly to the river and on to the park.",
                              sub_instructions=[SimpleNamespace(landmark="the river"), SimpleNamespace(landmark="the park")])
    assert wrong_name("The park is not in view.", episode) == "another segment's landmark"
    assert wrong_name("The red tower is straight ahead, about 20 metres away.", episode) == \
        "named in the instruction, no segment's"
    assert wrong_name("The blue stadium is below you.", episode) == "not in the instruction"
