"""Training samples: step tuples, history strategies, SP/TR tasks, weights, lazy frames."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from aeroact_ros.actions import action_weights, expand_merged, merge_actions, parse_action
from aeroact_ros.prompts import IMAGE_TOKEN
from aeroact_ros.training.dataset import (
    DEAF_INSTRUCTION,
    AeroActDataset,
    DataConfig,
    DatasetError,
    FrameStore,
    build_samples,
    frame_path,
    navigation_samples,
    select_history,
    trajectory_samples,
)

DEMO = Path("/work/shared/data/aerialvln_demo")


@dataclass
class Record:
    episode_id: str
    instruction: str
    actions: list[str]


def _record(n_forward: int = 20) -> Record:
    actions = ["ascend", "ascend"] + ["turn_left"] * 4 + ["forward"] * n_forward + ["stop"]
    return Record("ep0", "Take off, turn left and fly to the red tower.", actions)


def test_navigation_tuples_follow_merged_boundaries():
    rec = _record()
    samples = navigation_samples(rec, DataConfig())
    merged = merge_actions(rec.actions, max_merge=3)
    assert [s.answer for s in samples] == [m.text for m in merged]
    starts = [m.start for m in merged]
    for t, s in enumerate(samples):
        assert s.frames[-1] == starts[t]  # the current frame is the decision's frame
        assert s.frames[0] == 0  # the first frame is always kept
        assert set(s.frames) <= set(starts[: t + 1])  # history only from keyframes so far
        assert len(s.frames) == min(t + 1, 8) == s.prompt.count(IMAGE_TOKEN)
        assert rec.instruction in s.prompt


def test_real_aerialvln_triples_are_reproduced():
    """Merging the primitives behind AeroAct's released triples gives back their timesteps and labels."""
    triples = json.loads((DEMO / "train_merged_triple.json").read_text())
    names = [p.name for t in triples for p in parse_action(t["action"], max_primitives=100)]
    merged = merge_actions(names, max_merge=3)
    assert [(m.start, m.start + m.count, m.text) for m in merged] == [
        (t["timestep"], t["next_timestep"], t["action"]) for t in triples]


def test_ablation_switches():
    rec = _record()
    no_am = navigation_samples(rec, DataConfig(max_merge=1))
    assert len(no_am) == len(rec.actions)
    assert expand_merged(merge_actions(rec.actions, 1)) == rec.actions
    # Without keyframe selection the history is drawn from every frame up to the current one.
    no_ks = navigation_samples(rec, DataConfig(keyframe_selection=False))
    assert any(set(s.frames) - {m.start for m in merge_actions(rec.actions)} for s in no_ks)
    fifo = navigation_samples(rec, DataConfig(history="fifo"))
    assert fifo[-1].frames[0] != 0 and len(fifo[-1].frames) == 8
    current = navigation_samples(rec, DataConfig(history="current"))
    assert all(len(s.frames) == 1 for s in current)
    deaf = navigation_samples(rec, DataConfig(deaf=True))
    assert all(DEAF_INSTRUCTION in s.prompt and rec.instruction not in s.prompt for s in deaf)


def test_select_history_rejects_bad_input():
    assert select_history(range(20), "fifo", 8) == list(range(12, 20))
    assert select_history([3, 5], "current", 8) == [5]
    with pytest.raises(DatasetError):
        select_history([], "uniform", 8)
    with pytest.raises(DatasetError):
        DataConfig(history="lifo")
    with pytest.raises(DatasetError):
        DataConfig.from_dict({"max_merge": 3, "typo": 1})


def test_trajectory_samples_from_real_segments():
    segments = json.loads((DEMO / "labeled_segments.json").read_text())
    (episode_id,) = segments
    out = trajectory_samples(segments, {episode_id}, DataConfig())
    subs = [s["sub_instruction"].strip() for s in sorted(segments[episode_id], key=lambda s: s["seg_id"])]
    # Two segments: each alone plus their composition (max_compose 3 cannot exceed 2 here).
    assert [s.answer for s in out] == [subs[0], subs[1], f"{subs[0]} {subs[1]}"]
    assert all(s.weight == 0.5 and s.task == "tr" and len(s.frames) == 8 for s in out)
    composed = out[2]
    assert composed.frames[0] == 0 and composed.frames[-1] == 60  # spans both segments
    assert trajectory_samples(segments, {"other"}, DataConfig()) == []
    with pytest.raises(DatasetError):
        trajectory_samples({"e": [{"seg_id": 1}]}, {"e"}, DataConfig())


def _tiny_export(tmp_path: Path, rec: Record) -> Path:
    rng = np.random.default_rng(0)
    for i in range(len(rec.actions)):
        path = frame_path(tmp_path, rec.episode_id, i)
        path.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(rng.integers(0, 255, (40, 40, 3), dtype=np.uint8)).save(path)
    (tmp_path / "spatial_qa.json").write_text(json.dumps([
        {"episode_id": rec.episode_id, "frame": 3, "question": "What is ahead?", "answer": "A red tower."},
        {"episode_id": "elsewhere", "frame": 0, "question": "Q?", "answer": "A."}]))
    (tmp_path / "labeled_segments.json").write_text(json.dumps({rec.episode_id: [
        {"seg_id": 1, "keyimstep": [0, 1, 2, 6], "sub_instruction": "Take off and turn left."},
        {"seg_id": 2, "keyimstep": [6, 9, 12], "sub_instruction": "Fly to the red tower."}]}))
    return tmp_path


def test_build_samples_mixture_and_weights(tmp_path):
    rec = _record()
    built = build_samples([rec], _tiny_export(tmp_path, rec), DataConfig())
    assert built.task_counts == {"nav": len(merge_actions(rec.actions)), "sp": 1, "tr": 3}
    weights = action_weights(built.label_counts)
    for s in built.samples:
        expected = {"nav": weights.get(s.answer), "sp": 1.0, "tr": 0.5}[s.task]
        assert s.weight == pytest.approx(expected)
    # The rare ascend label outweighs the frequent "forward 15".
    assert weights["The next action is ascend 4 units."] > weights["The next action is move forward 15 units."]
    flat = build_samples([rec], tmp_path, DataConfig(reweight=False, spatial=False, trajectory=False))
    assert {s.weight for s in flat.samples} == {1.0} and set(flat.task_counts) == {"nav"}


def test_missing_annotations_raise(tmp_path):
    with pytest.raises(DatasetError, match="spatial_qa.json"):
        build_samples([_record()], tmp_path, DataConfig())


def test_frame_store_lazy_resized_cached(tmp_path):
    rec = _record(5)
    _tiny_export(tmp_path, rec)
    store = FrameStore(tmp_path, 24)
    assert len(store) == 0
    a = store.get("ep0", 2)
    assert a.shape == (24, 24, 3) and a.dtype == np.uint8 and len(store) == 1
    assert store.get("ep0", 2) is a
    assert not FrameStore(tmp_path, 24, blind=True).get("ep0", 2).any()
    with pytest.raises(DatasetError, match="missing"):
        store.get("ep0", 999)


def test_torch_dataset_and_collate(tmp_path):
    from aeroact_ros.policy.processing import AeroActProcessor
    from aeroact_ros.policy.tokenizer import build_tokenizer

    rec = _record(8)
    built = build_samples([rec], _tiny_export(tmp_path, rec), DataConfig())
    texts = [s.prompt for s in built.samples] + [s.answer for s in built.samples]
    processor = AeroActProcessor(build_tokenizer(texts, vocab_size=400), image_size=32, patch_size=16)
    ds = AeroActDataset(built.samples, processor, FrameStore(tmp_path, 32))
    items = [ds[i] for i in range(len(ds))]
    batch = ds.collate(items)
    assert batch["pixel_values"].shape[:2] == (len(ds), max(len(s.frames) for s in built.samples))
    assert batch["weight"].tolist() == pytest.approx([s.weight for s in built.samples])
    # The sp sample has one real frame; the rest of its row is padding.
    sp = next(i for i, s in enumerate(built.samples) if s.task == "sp")
    assert batch["image_mask"][sp].sum() == 1
    supervised = batch["labels"][sp][batch["labels"][sp] != -100]
    assert processor.tokenizer.decode(supervised[:-1]) == built.samples[sp].answer
