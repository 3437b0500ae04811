"""Weighted multi-task loss and a tiny end-to-end training run (export -> train -> save -> load)."""
from __future__ import annotations

import json
import math

import pytest
import torch
import yaml

from aeroact_ros.training.dagger import DaggerConfig
from aeroact_ros.training.train import (
    PROVENANCE,
    RunConfig,
    TrainConfigError,
    apply_overrides,
    load_config,
    train,
    weighted_causal_lm_loss,
)

torch.set_num_threads(1)


def test_weighted_loss_matches_hand_computation():
    # Two samples, vocabulary of 3; logits at position i predict label i+1.
    logits = torch.log(torch.tensor([
        [[0.7, 0.2, 0.1], [0.1, 0.8, 0.1], [0.3, 0.3, 0.4], [1 / 3, 1 / 3, 1 / 3]],
        [[0.5, 0.25, 0.25], [0.2, 0.2, 0.6], [0.9, 0.05, 0.05], [1 / 3, 1 / 3, 1 / 3]],
    ]))
    labels = torch.tensor([[-100, 0, 1, 2], [-100, -100, 2, 0]])
    weights = torch.tensor([2.0, 0.5])
    # Sample 0 supervises tokens 0, 1, 2 from positions 0, 1, 2; sample 1 tokens 2, 0 from 1, 2.
    ce0 = -(math.log(0.7) + math.log(0.8) + math.log(0.4)) / 3
    ce1 = -(math.log(0.6) + math.log(0.9)) / 2
    expected = (2.0 * ce0 + 0.5 * ce1) / 2
    assert weighted_causal_lm_loss(logits, labels, weights).item() == pytest.approx(expected, rel=1e-6)
    # A sample with nothing supervised contributes zero rather than NaN.
    empty = torch.full_like(labels, -100)
    assert weighted_causal_lm_loss(logits, empty, weights).item() == 0.0


def test_config_validation_and_overrides(tmp_path):
    raw = {"data": {"max_merge": 3}, "train": {"learning_rate": 1e-3}}
    merged = apply_overrides(raw, ["data.history=fifo", "train.max_steps=7", "model.preset=embedded"])
    cfg = RunConfig.from_dict(merged)
    assert cfg.data.history == "fifo" and cfg.optim.max_steps == 7 and cfg.model == {"preset": "embedded"}
    assert raw["data"] == {"max_merge": 3}  # overrides never mutate the loaded YAML
    with pytest.raises(TrainConfigError):
        apply_overrides(raw, ["nodot=1"])
    with pytest.raises(TrainConfigError):
        RunConfig.from_dict({"train": {"learning_rat": 1.0}})
    with pytest.raises(TrainConfigError):
        load_config(tmp_path / "absent.yaml")
    for data in ({"sight": True}, {"landmarks": True}, {"parts": True, "action_history": 6}):
        with pytest.raises(TrainConfigError, match="states carry no sights and no part of the route"):
            RunConfig.from_dict({"data": data, "dagger": {"rounds": 1}})
    # The sight teacher relabels a sight model's parts, and nothing else.
    sight = {"rounds": 1, "teacher": "sight", "beta": 0}
    for data in ({"sight": True}, {"parts": True, "action_history": 6},
                 {"sight": True, "parts": True, "action_history": 6, "landmarks": True}):
        with pytest.raises(TrainConfigError, match="dagger.teacher: sight labels a sight model's parts"):
            RunConfig.from_dict({"data": data, "dagger": sight})
    assert RunConfig.from_dict({"data": {"sight": True, "parts": True, "action_history": 6}, "dagger": sight}).dagger == \
        DaggerConfig(**sight)
    with pytest.raises(TrainConfigError, match="data.takeoff_height .* needs data.part_odometry"):
        RunConfig.from_dict({"data": {"parts": True, "action_history": 6, "takeoff_height": 1.5}})


TINY_MODEL = {
    "preset": "embedded",
    "vision": {"hidden_size": 32, "num_hidden_layers": 1, "num_attention_heads": 2, "intermediate_size": 64,
               "image_size": 32, "patch_size": 16},
    "text": {"hidden_size": 64, "num_hidden_layers": 1, "num_attention_heads": 2, "num_key_value_heads": 1,
             "intermediate_size": 128},
}


def tiny_recipe(tmp_path, episodes: int, out: str = "model", run: str = "run", **train_keys) -> dict:
    """A training config for the tiny model on `episodes` exported episodes, as a YAML mapping."""
    return {
        "export": {"dir": str(tmp_path / "data"), "episodes": episodes, "seed": 1, "image_size": 32, "workers": 1},
        "data": {"num_frames": 4},
        "tokenizer": {"vocab_size": 400},
        "model": TINY_MODEL,
        "train": {"output_dir": str(tmp_path / out), "work_dir": str(tmp_path / run), "learning_rate": 3e-3,
                  "batch_size": 4, "num_threads": 1, **train_keys},
    }


def test_tiny_training_run_learns_saves_and_loads(tmp_path):
    from aeroact_ros.policy.modeling import AeroActForCausalLM
    from aeroact_ros.policy.processing import AeroActProcessor

    cfg = RunConfig.from_dict(tiny_recipe(tmp_path, 4, max_steps=40, logging_steps=5, save_steps=20))
    provenance = train(cfg)
    assert provenance["final_logged_loss"] < 0.8 * provenance["first_logged_loss"]
    saved = json.loads((tmp_path / "model" / PROVENANCE).read_text())
    assert saved["data_seed"] == 1 and saved["steps"] == 40 and saved["samples"]["nav"] > 0
    assert saved["config"]["data"]["num_frames"] == 4
    assert list((tmp_path / "model").glob("*.safetensors"))
    model = AeroActForCausalLM.from_pretrained(tmp_path / "model")
    processor = AeroActProcessor.from_pretrained(tmp_path / "model")
    assert processor.image_size == 32 and model.config.vision_config.image_size == 32
    assert not processor.sight
    # Resuming from the last checkpoint with a larger budget continues at step 40.
    longer = RunConfig.from_dict({**yaml.safe_load(yaml.safe_dump(cfg.to_dict())),
                                  "train": {**cfg.to_dict()["train"], "max_steps": 42}})
    assert train(longer, resume=True)["steps"] == 42


def test_export_is_reused_only_with_matching_settings(tmp_path):
    from aeroact_ros.training.train import ExportConfig, ensure_export

    cfg = ExportConfig(dir=str(tmp_path), episodes=1, seed=4, image_size=16, workers=1)
    out = ensure_export(cfg)
    stamp = (out / "train.json").stat().st_mtime_ns
    assert ensure_export(cfg) == out and (out / "train.json").stat().st_mtime_ns == stamp
    # An export from before sights.json existed gets it for a data.sight run, without re-rendering.
    sights = (out / "sights.json").read_text()
    (out / "sights.json").unlink()
    assert ensure_export(cfg) == out and not (out / "sights.json").exists()  # a run without data.sight: untouched
    assert ensure_export(cfg, sights=True) == out and (out / "sights.json").read_text() == sights
    # So does one whose sights.json is of the older, geometric kind (a bare episode -> sentences map).
    (out / "sights.json").write_text(json.dumps(json.loads(sights)["episodes"]))
    assert ensure_export(cfg, sights=True) == out and (out / "sights.json").read_text() == sights
    assert (out / "train.json").stat().st_mtime_ns == stamp
    with pytest.raises(TrainConfigError, match="exported with"):
        ensure_export(ExportConfig(dir=str(tmp_path), episodes=1, seed=5, image_size=16))


def test_recovery_flights_are_exported_beside_the_export_and_train_navigation(tmp_path):
    from aeroact_ros.training.train import build_training_set, flights_dir

    data = tmp_path / "data"
    cfg = RunConfig.from_dict({**tiny_recipe(tmp_path, 2), "export": {"dir": str(data), "episodes": 2, "seed": 4,
                                                                       "image_size": 16, "workers": 1, "recovery": 1}})
    data_dir, records, built = build_training_set(cfg)
    flights = [r for r in records if r.noise]
    assert data_dir == data and (data / "train.json").is_file() and len(flights) >= 1
    assert flights_dir(cfg.export, "recovery") == f"{data}-recovery"
    assert {r.episode_id for r in flights} <= {f"{r.episode_id}-r0" for r in records if not r.noise}
    # The demonstrations' export is the one a run without recovery flights reuses (same marker).
    assert json.loads((data / "EXPORT.json").read_text())["train"].get("recovery") is None
    assert json.loads((tmp_path / "data-recovery" / "EXPORT.json").read_text())["train"]["recovery"] == 1
    assert any(s.episode_id.endswith("-r0") for s in built.samples if s.task == "nav")
    assert not any(s.episode_id.endswith("-r0") for s in built.samples if s.task != "nav")


def test_teacher_flights_replace_the_demonstrations_navigation_and_keep_their_auxiliary_tasks(tmp_path):
    from aeroact_ros.training.train import build_training_set, flights_dir

    data = tmp_path / "data"
    recipe = tiny_recipe(tmp_path, 4)
    cfg = RunConfig.from_dict({**recipe, "data": {**recipe["data"], "sight": True},
                               "export": {"dir": str(data), "episodes": 4, "seed": 4, "image_size": 32, "workers": 1,
                                          "teacher": True}})
    data_dir, records, built = build_training_set(cfg)
    taught = [r for r in records if r.episode_id.endswith("-t")]
    assert data_dir == data and flights_dir(cfg.export, "teacher") == f"{data}-teacher" and taught
    assert json.loads((data / "EXPORT.json").read_text())["train"].get("teacher") is None
    assert json.loads((tmp_path / "data-teacher" / "EXPORT.json").read_text())["train"]["teacher"] is True
    nav = {s.episode_id for s in built.samples if s.task == "nav"}
    assert nav == {r.episode_id for r in taught}  # the expert's labels are not trained
    assert {s.episode_id for s in built.samples if s.task != "nav"} <= {r.episode_id for r in records
                                                                          if not r.episode_id.endswith("-t")}
    with pytest.raises(TrainConfigError, match="sights"):  # a flights export's sights are written with it
        (tmp_path / "data-teacher" / "sights.json").unlink()
        build_training_set(cfg)


def test_vision_pretraining_runs_first_and_freezes_the_tower(tmp_path):
    cfg = RunConfig.from_dict({**tiny_recipe(tmp_path, 2, max_steps=4, logging_steps=2, save_steps=4),
                               "vision": {"frames": 120, "steps": 30, "batch_size": 16, "learning_rate": 3e-3,
                                          "workers": 1, "freeze": True}})
    provenance = train(cfg)
    summary = provenance["vision_pretrain"]
    assert summary["after"]["surface_acc"] > summary["before"]["surface_acc"]
    assert json.loads((tmp_path / "run" / "vision_pretrain.json").read_text()) == summary
    assert provenance["config"]["vision"]["freeze"] is True
    # Only the projector and the language model are left to the VLM's optimiser.
    from aeroact_ros.policy.modeling import AeroActForCausalLM
    from aeroact_ros.training.train import _vision_stage

    model = AeroActForCausalLM.from_pretrained(tmp_path / "model")
    assert _vision_stage(cfg, model, tmp_path / "data", 32, tmp_path / "run", fresh=False, resume=False) is None
    assert not any(p.requires_grad for p in model.vision_tower.parameters())
    assert all(p.requires_grad for n, p in model.named_parameters() if not n.startswith("vision_tower"))
    # A second run from scratch (another seed) that takes this run's tower instead of pre-training one.
    shared = RunConfig.from_dict({**tiny_recipe(tmp_path, 2, "model2", "run2", max_steps=2, seed=7),
                                  "vision": {"frames": 120, "freeze": True, "tower_from": str(tmp_path / "model")}})
    record = train(shared)["vision_pretrain"]
    assert record == {"tower_from": str(tmp_path / "model"), "source": summary}
    second = AeroActForCausalLM.from_pretrained(tmp_path / "model2")
    towers = zip(model.vision_tower.state_dict().items(), second.vision_tower.state_dict().items())
    assert all(torch.equal(a, b) for (_, a), (_, b) in towers)
    assert not torch.equal(model.projector.linear_1.weight, second.projector.linear_1.weight)


def test_a_malformed_export_ends_training_with_a_one_line_error(tmp_path, capsys):
    from aeroact_ros.training.train import main

    (tmp_path / "train.json").write_text('{"episodes": [{"episode_id": "e0"}]}')  # no instruction, no frames
    config = tmp_path / "run.yaml"
    config.write_text(f"export: {{dir: {tmp_path}, split: train, episodes: 1}}\n"
                      f"train: {{output_dir: {tmp_path / 'out'}, work_dir: {tmp_path / 'work'}}}\n")
    with pytest.raises(SystemExit) as exc:
        main(["--config", str(config)])
    message = str(exc.value)
    assert message.startswith("aeroact-train:") and "\n" not in message and "e0" in message


def test_a_sight_and_climb_note_run_saves_a_processor_that_decodes_them(tmp_path):
    from aeroact_ros.policy.processing import AeroActProcessor

    recipe = tiny_recipe(tmp_path, 2, max_steps=20, logging_steps=5, save_steps=100)
    recipe["data"].update(sight=True, climb_note="clause", climbs=True, action_history=2, prompt_style="short")
    provenance = train(RunConfig.from_dict(recipe))
    assert provenance["final_logged_loss"] < provenance["first_logged_loss"]
    saved = AeroActProcessor.from_pretrained(tmp_path / "model")
    assert saved.sight and saved.climb_note == "clause" and not saved.parts


def test_a_parts_run_saves_its_pointer_format_and_weighs_the_done_answers(tmp_path, capsys, monkeypatch):
    from aeroact_ros.policy.processing import AeroActProcessor
    from aeroact_ros.training import train as train_module

    recipe = tiny_recipe(tmp_path, 2, max_steps=10, logging_steps=5, save_steps=100)
    recipe["data"].update(parts=True, done_weight=3.0, action_history=2, prompt_style="short", part_odometry=True,
                          takeoff_height=1.5)
    commits = iter(["at-start", "at-end"])  # a commit made while a run trains is not the code it ran
    monkeypatch.setattr(train_module, "git_commit", lambda: next(commits))
    provenance = train(RunConfig.from_dict(recipe))
    assert provenance["git_commit"] == "at-start"
    assert AeroActProcessor.from_pretrained(tmp_path / "model").parts
    saved = AeroActProcessor.from_pretrained(tmp_path / "model")
    assert saved.part_odometry and saved.takeoff_height == 1.5  # its prompt says the part's height gap
    assert "to climb" in saved.navigation_prompt("Climb about 10 metres. Stop.", 1, ["The next action is ascend 2 units."])
    share = provenance["done_share"]
    assert 0 < share["samples"] < share["weight"] < 1  # each "Done." weighs 3 times another answer
    assert 'answers that say "Done."' in capsys.readouterr().out
