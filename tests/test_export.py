"""Export round-trip in AerialVLN layout, and loading AeroAct's released demo folder."""
import json
import math

import numpy as np
import pytest
from PIL import Image

from aeroact_ros.actions import AIRVLN_ACTION_IDS, merge_actions
from sim_bridge.episodes import generate_episodes
from aeroact_ros.training.dataset import DatasetError
from sim_bridge.export import load_dataset, main, quaternion_to_yaw, yaw_to_quaternion

from demo_data import DEMO


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("export")
    assert main(["--split", "val_unseen", "--episodes", "2", "--out", str(out), "--seed", "4",
                 "--workers", "2", "--image-size", "32"]) == 0
    return out


def test_split_json_layout(exported):
    data = json.loads((exported / "val_unseen.json").read_text())
    expected = generate_episodes("val_unseen", 2, 4)
    assert [e["episode_id"] for e in data["episodes"]] == [e.episode_id for e in expected]
    for rec, ep in zip(data["episodes"], expected):
        assert rec["instruction"]["instruction_text"] == ep.instruction
        assert rec["scene_id"] == ep.scene_seed
        assert rec["actions"] == [AIRVLN_ACTION_IDS[a] for a in ep.actions]
        assert rec["goals"][0]["position"] == list(ep.goal)
        assert math.isclose(quaternion_to_yaw(rec["start_rotation"]), ep.start_yaw, abs_tol=1e-9)
        assert np.allclose(rec["reference_path"], ep.reference_path)
        frames = sorted((exported / ep.episode_id / "rgb").glob("frame_*.jpg"))
        assert len(frames) == len(ep.actions)
        assert Image.open(frames[0]).size == (32, 32)


def test_segments_and_qa_files(exported):
    segments = json.loads((exported / "labeled_segments.json").read_text())
    qa = json.loads((exported / "spatial_qa.json").read_text())
    for ep in generate_episodes("val_unseen", 2, 4):
        segs = segments[ep.episode_id]
        assert [s["seg_id"] for s in segs] == list(range(1, len(ep.sub_instructions) + 1))
        for seg, sub in zip(segs, ep.sub_instructions):
            assert seg["sub_instruction"] == sub.text and seg["keyimstep"][0] == sub.start
            assert seg["keyimstep"] == sorted(set(seg["keyimstep"]))
        # Consecutive segments share their boundary keyframe, as in AeroAct's files.
        assert all(a["keyimstep"][-1] == b["keyimstep"][0] for a, b in zip(segs, segs[1:]))
        assert segs[-1]["keyimstep"][-1] == len(ep.actions) - 1
        assert [q["question"] for q in qa if q["episode_id"] == ep.episode_id] == [q["question"] for q in ep.qa]


def test_load_dataset_round_trip(exported):
    records = load_dataset(exported, "val_unseen")
    for rec, ep in zip(records, generate_episodes("val_unseen", 2, 4)):
        assert rec.episode_id == ep.episode_id and rec.instruction == ep.instruction
        assert rec.actions == ep.actions and np.allclose(rec.reference_path, ep.reference_path)
        assert rec.goal == pytest.approx(ep.goal) and rec.start_yaw == pytest.approx(ep.start_yaw)
        assert [(s.text, s.start, s.end) for s in rec.sub_instructions] == [(s.text, s.start, s.end) for s in ep.sub_instructions]
        assert len(rec.frames) == len(ep.actions) and len(rec.qa) == len(ep.qa)


def test_sights_per_frame_and_sights_only_rewrites_them(exported):
    from sim_bridge.episodes import scene_for
    from sim_bridge.export import renderer_for
    from sim_bridge.sights import episode_sights

    records = load_dataset(exported, "val_unseen")
    size = Image.open(records[0].frames[0]).width
    for rec, ep in zip(records, generate_episodes("val_unseen", 2, 4)):
        scene = scene_for(ep.scene_seed)
        assert rec.sights == episode_sights(renderer_for(ep.scene_seed, size), scene, ep)
        assert len(rec.sights) == len(ep.actions)
    written = (exported / "sights.json").read_text()
    (exported / "sights.json").unlink()
    assert main(["--split", "val_unseen", "--episodes", "2", "--out", str(exported), "--seed", "4", "--workers", "1",
                 "--sights-only"]) == 0
    assert json.loads((exported / "sights.json").read_text()) == json.loads(written)
    with pytest.raises(SystemExit, match="export the episodes first"):
        main(["--split", "train", "--episodes", "1", "--out", str(exported), "--sights-only"])


@pytest.mark.skipif(not DEMO.is_dir(), reason="AeroAct demo data not present")
def test_load_real_aerialvln_demo_folder():
    (rec,) = load_dataset(DEMO, "train")
    assert rec.episode_id == "3018Q3ZVORO4Z811ZR054U1M3ODARH"
    assert len(rec.frames) == 190 and rec.frames[0].name == "frame_000.jpg"
    assert [(s.start, s.end) for s in rec.sub_instructions] == [(0, 27), (27, 61)]
    assert rec.instruction.startswith("take off to first floor height") and rec.actions == []


def test_quaternion_round_trip():
    for yaw in (-3.0, -0.5, 0.0, 1.2, 3.1):
        q = yaw_to_quaternion(yaw)
        assert math.isclose(sum(v * v for v in q), 1.0) and math.isclose(quaternion_to_yaw(q), yaw, abs_tol=1e-12)


def test_bad_dataset_dirs(tmp_path):
    with pytest.raises(DatasetError):
        load_dataset(tmp_path / "missing", "train")
    with pytest.raises(DatasetError):
        load_dataset(tmp_path, "train")
    (tmp_path / "train.json").write_text("{not json")
    with pytest.raises(DatasetError):
        load_dataset(tmp_path, "train")
    (tmp_path / "train.json").write_text(json.dumps({"episodes": [{"episode_id": "a", "actions": [9]}]}))
    with pytest.raises(DatasetError):
        load_dataset(tmp_path, "train")


def test_cli_rejects_bad_arguments(tmp_path):
    with pytest.raises(SystemExit):
        main(["--episodes", "0", "--out", str(tmp_path)])


def test_second_split_keeps_the_first(exported):
    before = json.loads((exported / "labeled_segments.json").read_text())
    qa_before = json.loads((exported / "spatial_qa.json").read_text())
    main(["--split", "val_seen", "--episodes", "1", "--out", str(exported), "--workers", "1", "--image-size", "16"])
    after = json.loads((exported / "labeled_segments.json").read_text())
    assert set(before) < set(after)
    qa_after = json.loads((exported / "spatial_qa.json").read_text())
    assert [q for q in qa_after if q["episode_id"] in before] == qa_before
    assert len(load_dataset(exported, "val_seen")) == 1 and len(load_dataset(exported, "val_unseen")) == 2


def test_ambiguity_counts_look_alike_steps_with_other_labels():
    from sim_bridge.export import ambiguous_steps

    ep = generate_episodes("train", 1, 0)[0]
    n = len(ep.actions)
    same = [np.full((8, 8, 3), 100, np.uint8)] * n
    bad, steps = ambiguous_steps(ep, same)
    labels = [m.text for m in merge_actions(ep.actions)]
    assert steps == len(labels) and bad == sum(a != b for a, b in zip(labels, labels[1:])) > 0
    distinct = [np.full((8, 8, 3), 10 * (i % 20), np.uint8) for i in range(n)]
    assert ambiguous_steps(ep, distinct)[0] < bad
