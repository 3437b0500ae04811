"""Training samples: step tuples, history strategies, SP/TR tasks, weights, lazy frames."""
from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pytest

from aeroact_ros.actions import action_weights, expand_merged, merge_actions, parse_action
from aeroact_ros.prompts import IMAGE_TOKEN, climb_prompt, landmark_prompt
from aeroact_ros.training.dataset import (
    DEAF_INSTRUCTION,
    LEVEL_OFF,
    AeroActDataset,
    DataConfig,
    DatasetError,
    FrameStore,
    NOTE,
    build_samples,
    climb_notes,
    climb_samples,
    config_from_dict,
    landmark_name,
    landmark_samples,
    mirror_text,
    navigation_samples,
    part_pointers,
    reweight,
    sight_parts,
)
from aeroact_ros.keyframes import select_history

from demo_data import DEMO


@dataclass
class Record:
    episode_id: str
    instruction: str
    actions: list[str]
    frames: list[Path] = field(default_factory=list)
    keyframes: list[list[int]] = field(default_factory=list)
    sub_instructions: list = field(default_factory=list)
    qa: list = field(default_factory=list)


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


def test_turns_can_be_left_unmerged_while_the_rest_merges():
    answers = [s.answer for s in navigation_samples(_record(6), DataConfig(merge_turns=False, mirror=False))]
    assert answers == ["The next action is ascend 4 units."] + ["The next action is turn left 15 degrees."] * 4 + [
        "The next action is move forward 15 units."] * 2 + ["The next action is stop."]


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
    with pytest.raises(ValueError):
        select_history([], "uniform", 8)
    with pytest.raises(DatasetError):
        DataConfig(history="lifo")
    with pytest.raises(DatasetError):
        config_from_dict(DataConfig, {"max_merge": 3, "typo": 1}, "data", DatasetError)


def test_real_aerialvln_demo_gives_trajectory_samples():
    """AeroAct's released demo folder (frames + labeled segments, no actions) through load_dataset."""
    from sim_bridge.export import load_dataset

    (record,) = load_dataset(DEMO, "train")
    built = build_samples([record], DataConfig())
    subs = [s.text.strip() for s in record.sub_instructions]
    # Two segments: each alone plus their composition (max_compose 3 cannot exceed 2 here).
    assert [s.answer for s in built.samples] == [subs[0], subs[1], f"{subs[0]} {subs[1]}"]
    assert all(s.weight == 0.5 and s.task == "tr" and len(s.frames) == 8 for s in built.samples)
    composed = built.samples[2]
    assert composed.frames[0] == 0 and composed.frames[-1] == 60  # spans both segments
    assert FrameStore([record], 32).get(record.episode_id, 60).shape == (32, 32, 3)


@pytest.fixture(scope="module")
def export_dir(tmp_path_factory):
    from sim_bridge.export import export

    out = tmp_path_factory.mktemp("export")
    export("train", 3, out, seed=0, image_size=32, progress=False)
    return out


def test_build_samples_on_simulator_export(export_dir):
    from sim_bridge.export import load_dataset

    records = load_dataset(export_dir, "train")
    built = build_samples(records, DataConfig())
    n_nav = sum(len(merge_actions(r.actions)) for r in records)
    n_tr = sum(len(r.sub_instructions) for r in records)
    assert built.task_counts["nav"] == n_nav and built.task_counts["tr"] >= n_tr
    assert built.task_counts["sp"] == sum(len(r.qa) for r in records) > 0
    weights = action_weights(built.label_counts)
    for s in built.samples:
        expected = {"nav": weights.get(s.answer), "sp": 1.0, "tr": 0.5}[s.task]
        assert s.weight == pytest.approx(expected)
    # A rare label outweighs the most frequent one.
    common = max(built.label_counts, key=built.label_counts.get)
    rare = min(built.label_counts, key=built.label_counts.get)
    assert weights[rare] > weights[common]
    flat = build_samples(records, DataConfig(reweight=False, spatial=False, trajectory=False))
    assert {s.weight for s in flat.samples} == {1.0} and set(flat.task_counts) == {"nav"}


def test_sample_frames_must_exist():
    rec = _record()
    rec.frames, rec.keyframes, rec.sub_instructions, rec.qa = [Path("f.jpg")] * 3, [], [], []
    with pytest.raises(DatasetError, match="frames"):
        build_samples([rec], DataConfig())


def test_frame_store_lazy_resized_cached(export_dir):
    from sim_bridge.export import load_dataset

    records = load_dataset(export_dir, "train")
    eid = records[0].episode_id
    store = FrameStore(records, 24)
    assert len(store) == 0
    a = store.get(eid, 2)
    assert a.shape == (24, 24, 3) and a.dtype == np.uint8 and a.any() and len(store) == 1
    assert store.get(eid, 2) is a
    assert not FrameStore(records, 24, blind=True).get(eid, 2).any()
    with pytest.raises(DatasetError, match="no frame"):
        store.get(eid, 10_000)


def test_torch_dataset_and_collate(export_dir):
    from aeroact_ros.policy.processing import AeroActProcessor
    from aeroact_ros.policy.tokenizer import build_tokenizer
    from sim_bridge.export import load_dataset

    records = load_dataset(export_dir, "train")[:1]
    built = build_samples(records, DataConfig())
    texts = [s.prompt for s in built.samples] + [s.answer for s in built.samples]
    processor = AeroActProcessor(build_tokenizer(texts, vocab_size=400), image_size=32, patch_size=16)
    ds = AeroActDataset(built.samples, processor, FrameStore(records, 32))
    items = [ds[i] for i in range(len(ds))]
    batch = ds.collate(items)
    assert batch["pixel_values"].shape[:2] == (len(ds), 8)
    assert batch["weight"].tolist() == pytest.approx([s.weight for s in built.samples])
    # The sp sample has one real frame; the rest of its row is padding.
    sp = next(i for i, s in enumerate(built.samples) if s.task == "sp")
    assert batch["image_mask"][sp].sum() == 1
    supervised = batch["labels"][sp][batch["labels"][sp] != -100]
    assert processor.tokenizer.decode(supervised[:-1]) == built.samples[sp].answer


def test_navigation_gets_its_weight_and_the_prompt_states_the_drones_progress(export_dir):
    from sim_bridge.export import load_dataset

    records = load_dataset(export_dir, "train")
    cfg = DataConfig(normalize_weights=True, sp_fraction=0.25, tr_fraction=0.5, action_history=2, prompt_style="short")
    built = build_samples(records, cfg)
    nav = [s for s in built.samples if s.task == "nav"]
    assert np.mean([s.weight for s in nav]) == pytest.approx(1.0)
    paper = build_samples(records, DataConfig())
    assert built.task_counts["sp"] < paper.task_counts["sp"] and built.task_counts["tr"] < paper.task_counts["tr"]
    shares = built.weight_shares()
    assert sum(shares.values()) == pytest.approx(1.0) and shares["nav"] > paper.weight_shares()["nav"]
    # Relative label weights stay the paper's.
    a, b = sorted(built.label_weights)[:2]
    assert built.label_weights[a] / built.label_weights[b] == pytest.approx(paper.label_weights[a] / paper.label_weights[b])
    merged = merge_actions(records[0].actions)
    first, third = nav[0], nav[2]
    assert "You have not moved yet." in first.prompt and first.prompt.startswith("Frames ")
    last = merged[1].text.removeprefix("The next action is ").rstrip(".")
    assert f"Last actions: {merged[0].text.removeprefix('The next action is ').rstrip('.')}; {last}." in third.prompt
    assert all("Last actions" not in s.prompt and "not moved" not in s.prompt for s in paper.samples if s.task == "nav")


def test_transition_weight_moves_navigations_weight_onto_the_decisions_that_change_the_action(export_dir):
    from sim_bridge.export import load_dataset

    records = load_dataset(export_dir, "train")
    cfg = DataConfig(normalize_weights=True, action_history=2, prompt_style="short")
    plain, emphasised = build_samples(records, cfg), build_samples(records, replace(cfg, transition_weight=4.0))
    nav = [s for s in plain.samples if s.task == "nav"]
    heavy = [s for s in emphasised.samples if s.task == "nav"]
    merged = merge_actions(records[0].actions)
    changed = [t > 0 and merged[t].name != merged[t - 1].name for t in range(len(merged))]
    assert [s.transition for s in nav[:len(merged)]] == changed and 0 < sum(changed) < len(merged)
    # Navigation's total weight and the other tasks' weights do not move ...
    assert sum(s.weight for s in heavy) == pytest.approx(sum(s.weight for s in nav))
    assert [s.weight for s in emphasised.samples if s.task != "nav"] == [s.weight for s in plain.samples if s.task != "nav"]
    # ... while a transition weighs 4 times a continuation of the same label.
    ratio = {(a.transition, a.answer): b.weight / a.weight for a, b in zip(nav, heavy)}
    both = {answer for moved, answer in ratio if (not moved, answer) in ratio}
    assert both and all(ratio[(True, a)] == pytest.approx(4 * ratio[(False, a)]) for a in both)
    assert emphasised.nav_share("transition")[1] > plain.nav_share("transition")[1] and \
        emphasised.nav_share("transition")[0] == plain.nav_share("transition")[0]
    with pytest.raises(DatasetError, match="transition_weight"):
        DataConfig(transition_weight=0.0)


def test_sight_answers_say_what_the_frame_shows_before_the_action(export_dir):
    from sim_bridge.export import load_dataset

    records = load_dataset(export_dir, "train")
    cfg = DataConfig(action_history=2, prompt_style="short", sight=True, mirror=True)
    nav = navigation_samples(records[0], cfg)
    plain, mirrored = nav[:len(nav) // 2], nav[len(nav) // 2:]
    merged = merge_actions(records[0].actions)
    assert [s.answer for s in plain] == [m.text for m in merged]  # labels (and so their weights) unchanged
    assert [s.target for s in plain] == [f"{records[0].sights[m.start]} {m.text}" for m in merged]
    assert [s.sight for s in mirrored] == [mirror_text(s.sight) for s in plain]
    assert all(s.target == s.answer for s in navigation_samples(records[0], replace(cfg, sight=False)))
    bare = replace(records[0], sights=[])
    with pytest.raises(DatasetError, match="sights-only"):
        navigation_samples(bare, cfg)


def test_landmark_words_name_the_landmark_flown_to_at_every_step_from_text_alone(export_dir):
    from sim_bridge.export import load_dataset

    assert landmark_name("The bridge over the river is slightly to your left, about 50 metres away.") == \
        "The bridge over the river."
    assert sight_parts("The river is below you.") == ("The river", "below you")
    assert sight_parts("The park is straight ahead, about 30 metres away.") == ("The park", "straight ahead")
    assert sight_parts("The next action is stop.") == ("The next action", "stop") and sight_parts("ascend") is None
    with pytest.raises(DatasetError, match="not a sight sentence"):
        landmark_name("move forward")
    records = load_dataset(export_dir, "train")
    cfg = DataConfig(action_history=2, prompt_style="short", mirror=True, landmarks=True, lambda_landmarks=0.5)
    words = landmark_samples(records[0], cfg)
    nav = navigation_samples(records[0], cfg)
    merged = merge_actions(records[0].actions)
    assert len(words) == len(nav) == 2 * len(merged)
    assert [s.answer for s in words[:len(merged)]] == [landmark_name(records[0].sights[m.start]) for m in merged]
    assert all(s.frames == () and IMAGE_TOKEN not in s.prompt and s.prompt.endswith("Landmark now?") and s.weight == 0.5
               for s in words)
    assert words[0].prompt == landmark_prompt(records[0].instruction, [], 2)
    assert words[2].prompt == landmark_prompt(records[0].instruction, [m.text for m in merged[:2]], 2)
    assert [s.prompt for s in words[len(merged):]] == [mirror_text(s.prompt) for s in words[:len(merged)]]
    built = build_samples(records, cfg)
    assert built.task_counts["landmarks"] == sum(len(landmark_samples(r, cfg)) for r in records)
    assert built.weight_shares()["landmarks"] > 0
    assert "landmarks" not in build_samples(records, replace(cfg, deaf=True)).task_counts  # the words are the instruction's
    with pytest.raises(DatasetError, match="data.landmarks needs the export's sights.json"):
        landmark_samples(replace(records[0], sights=[]), cfg)


def test_climb_words_climb_on_level_off_and_come_back_from_past_the_height():
    actions = ["ascend"] * 4 + ["turn_left"] * 2 + ["forward"] * 3 + ["descend"] * 2 + ["forward", "stop"]
    rec = Record("ep0", "Climb about 8 metres, turn left, fly on and drop down to roughly 4 metres.", actions,
                 frames=[Path(f"{i}.png") for i in range(len(actions) + 1)])  # never read: build_samples checks indices
    cfg = DataConfig(action_history=6, prompt_style="short", climbs=True, lambda_climbs=0.5, overshoot=2)
    samples = climb_samples(rec, cfg)
    assert [s.answer for s in samples] == [
        "Ascend 6 units.", "Ascend 2 units.", LEVEL_OFF, "Descend 2 units.", "Descend 4 units.",  # the climb
        "Descend 4 units.", LEVEL_OFF, "Ascend 2 units.", "Ascend 4 units."]  # the descent
    assert all(s.task == "climbs" and s.frames == () and IMAGE_TOKEN not in s.prompt and s.weight == 0.5 for s in samples)
    flown = [m.text for m in merge_actions(actions)]
    assert samples[0].prompt == climb_prompt(rec.instruction, [], 6)
    assert samples[0].prompt.endswith("You have not moved yet. Climb on?")
    assert samples[2].prompt == climb_prompt(rec.instruction, flown[:2], 6)  # levelling at 8 m
    # 1 and 2 primitives past it: the climb as one run, re-merged as a policy would have flown it
    assert "Last actions: ascend 6 units; ascend 4 units. Climbed 10 m" in samples[3].prompt
    assert "Last actions: ascend 6 units; ascend 6 units. Climbed 12 m" in samples[4].prompt
    assert "Last actions: ascend 6 units; ascend 2 units; turn left 30 degrees; move forward 15 units; descend 6 units. " \
        "Climbed 2 m" in samples[7].prompt  # 2 m past the descent -> back up 2
    assert len(climb_samples(rec, replace(cfg, overshoot=0))) == 5  # 2 climbing, 1 descending, 2 levelling
    assert len(climb_samples(rec, replace(cfg, mirror=True))) == 2 * len(samples)
    built = build_samples([rec], cfg)
    assert built.task_counts["climbs"] == len(samples) and built.weight_shares()["climbs"] > 0
    assert "climbs" not in build_samples([rec], replace(cfg, deaf=True)).task_counts
    assert "climbs" not in build_samples([rec], replace(cfg, climbs=False)).task_counts
    with pytest.raises(DatasetError, match="overshoot"):
        DataConfig(overshoot=-1)


def test_climb_notes_copy_the_stated_height_before_the_action():
    from sim_bridge.episodes import SubInstruction

    actions = ["ascend"] * 4 + ["turn_left"] * 2 + ["forward"] * 3 + ["ascend"] * 2 + ["forward", "stop"]
    subs = [SubInstruction("Take off and ascend to roughly 10 metres, then turn left.", 0, 9),
            SubInstruction("Go up about 4 metres and fly on to the park.", 9, len(actions))]
    rec = Record("ep0", " ".join(s.text for s in subs), actions, frames=[Path(f"{i}.png") for i in range(len(actions) + 1)],
                 sub_instructions=subs)
    cfg = DataConfig(action_history=6, prompt_style="short", climb_note="height", climbs=True, overshoot=1)
    merged = merge_actions(actions)  # ascend 6, ascend 2, turn left 30, forward 15, ascend 4, forward 5, stop
    # climbing and the step after each climb; the note comes from the segment the climb is in
    assert climb_notes(rec, cfg) == {0: "To 10 m.", 1: "To 10 m.", 2: "To 10 m.", 4: "Up 4 m.", 5: "Up 4 m."}
    nav = navigation_samples(rec, cfg)
    assert [s.target for s in nav[:4]] == ["To 10 m. " + merged[0].text, "To 10 m. " + merged[1].text,
                                           "To 10 m. " + merged[2].text, merged[3].text]
    assert [s.answer for s in nav] == [m.text for m in merged]  # labels (and so their weights) unchanged
    assert [s.answer for s in climb_samples(rec, cfg)] == [
        "To 10 m. Ascend 6 units.", "To 10 m. Ascend 2 units.", "To 10 m. Level off.", "To 10 m. Descend 2 units.",
        "Up 4 m. Ascend 4 units.", "Up 4 m. Level off.", "Up 4 m. Descend 2 units."]
    with_sight = replace(nav[0], sight="The park is not in view.")
    assert with_sight.target == f"The park is not in view. To 10 m. {merged[0].text}"
    assert NOTE.sub("", "The park is not in view. Up 10 m. ") == "The park is not in view."  # as said before the action
    sight = "The park is straight ahead, about 30 metres away."
    assert NOTE.sub("", sight) == sight
    assert climb_notes(replace(rec, sub_instructions=[]), cfg) == {}  # no segments (or no stated height): no notes
    assert all(not s.note for s in navigation_samples(rec, replace(cfg, climb_note="")))
    # the clause's own words, as the instruction writes them
    assert climb_notes(rec, replace(cfg, climb_note="clause"))[4] == "Height: Go up about 4 metres."
    assert climb_notes(rec, replace(cfg, climb_note="clause"))[0] == "Height: ascend to roughly 10 metres."
    assert NOTE.sub("", "The park is not in view. Height: go up about 4 metres.") == "The park is not in view."
    with pytest.raises(DatasetError, match="climb_note must be one of"):
        DataConfig(climb_note="yes")


def test_mirror_adds_the_same_flight_in_the_mirrored_city(export_dir):
    from sim_bridge.export import load_dataset

    assert mirror_text("Turn left, keep it on your right. Left of the tower") == \
        "Turn right, keep it on your left. Right of the tower"
    assert mirror_text("the leftmost bright tower") == "the leftmost bright tower"  # whole words only
    records = load_dataset(export_dir, "train")[:1]
    cfg = DataConfig(action_history=6, prompt_style="short", mirror=True)
    nav = navigation_samples(records[0], cfg)
    plain, mirrored = nav[:len(nav) // 2], nav[len(nav) // 2:]
    assert [s.mirrored for s in nav] == [False] * len(plain) + [True] * len(plain)
    for a, b in zip(plain, mirrored):
        assert (b.answer, b.prompt, b.frames) == (mirror_text(a.answer), mirror_text(a.prompt), a.frames)
    counts = build_samples(records, cfg).label_counts
    lefts = {k.replace("left", "right"): v for k, v in counts.items() if "turn left" in k}
    assert lefts == {k: v for k, v in counts.items() if "turn right" in k}  # balanced in every amount
    store = FrameStore(records, 24)
    eid = records[0].episode_id
    assert np.array_equal(store.get(eid, 3, mirrored=True), store.get(eid, 3)[:, ::-1])


def test_turn_words_teach_reading_the_turns_from_text_only(export_dir):
    from aeroact_ros.policy.processing import AeroActProcessor
    from aeroact_ros.policy.tokenizer import build_tokenizer
    from aeroact_ros.training.dataset import turn_samples, turn_words
    from sim_bridge.export import load_dataset

    text = ("Take off, then the river should be right in front of you. Turn back over your right until you see "
            "the park, rotate slightly left to face the tower, then hover right above the tower.")
    assert turn_words(text) == ["right", "left"]  # "right in front", "right above" are not turns
    records = load_dataset(export_dir, "train")[:2]
    record = records[0]
    samples = turn_samples(record, DataConfig(mirror=True))
    turns = turn_words(record.instruction)
    assert len(samples) == 2 * (1 + len(turns)) and all(s.frames == () for s in samples)
    assert samples[0].answer == (", then ".join(f"turn {w}" for w in turns) + "." if turns else "no turns.")
    assert [s.answer for s in samples[1:1 + len(turns)]] == [f"turn {w}." for w in turns]
    mirrored = samples[1 + len(turns):]
    assert [s.answer for s in mirrored] == [mirror_text(s.answer) for s in samples[:1 + len(turns)]]
    # off by default; with it on, text-only samples batch beside framed ones
    assert "turns" not in build_samples(records, DataConfig()).task_counts
    built = build_samples(records, DataConfig(turns=True, spatial=False, trajectory=False))
    assert built.task_counts["turns"] == sum(1 + len(turn_words(r.instruction)) for r in records)
    texts = [s.prompt for s in built.samples] + [s.answer for s in built.samples]
    processor = AeroActProcessor(build_tokenizer(texts, vocab_size=400), image_size=32, patch_size=16)
    ds = AeroActDataset(built.samples, processor, FrameStore(records, 32))
    first_turns = next(i for i, s in enumerate(built.samples) if s.task == "turns")
    batch = ds.collate([ds[0], ds[first_turns]])
    assert batch["image_mask"][1].sum() == 0 and batch["image_mask"][0].sum() > 0


def test_parts_point_at_the_segment_flown_and_say_done_when_it_ends():
    from sim_bridge.episodes import SubInstruction

    actions = ["ascend"] * 4 + ["turn_left"] * 2 + ["forward"] * 3 + ["forward"] * 2 + ["turn_right", "stop"]
    subs = [SubInstruction("Take off and climb about 8 metres, then turn left.", 0, 6),
            SubInstruction("Fly towards the park. Then fly on.", 6, 9),
            SubInstruction("Turn right to face the river and stop.", 9, len(actions))]
    rec = Record("ep0", " ".join(s.text for s in subs), actions, frames=[Path(f"{i}.png") for i in range(len(actions) + 1)],
                 sub_instructions=subs)
    cfg = DataConfig(action_history=6, prompt_style="short", parts=True, mirror=True)
    merged = merge_actions(actions)  # ascend 6, ascend 2, turn left 30, forward 15, forward 10, turn right 15, stop
    # the first step of each later segment says "Done." and moves the pointer on
    assert part_pointers(rec, merged) == [(0, False), (0, False), (0, False), (0, True), (1, True), (2, False),
                                          (2, False)]
    nav = [s for s in navigation_samples(rec, cfg) if not s.mirrored]
    assert [s.target for s in nav[2:6]] == [merged[2].text, "Done. " + merged[3].text, "Done. " + merged[4].text,
                                            merged[5].text]
    assert [s.answer for s in nav] == [m.text for m in merged]  # labels (and so their weights) unchanged
    assert 'Task: "Take off and climb about 8 metres, then turn left.". Then: "Fly towards the park. Then fly on."' \
        in nav[3].prompt
    assert 'Task: "Fly towards the park. Then fly on.". Then: "Turn right' in nav[4].prompt
    assert 'Task: "Turn right to face the river and stop.". Then: nothing more.' in nav[6].prompt
    # a merged step whose primitives reach into the next segment: its part ends at the step after it
    late = replace(rec, sub_instructions=[subs[0], replace(subs[1], end=8), replace(subs[2], start=8)])
    assert part_pointers(late, merged)[3:6] == [(0, True), (1, True), (2, False)]
    assert part_pointers(late, merge_actions(actions, max_merge=1))[8:10] == [(1, True), (2, False)]
    # part_odometry: the climb since the part began, its first action marked as the policy marks it
    counted = [s for s in navigation_samples(rec, replace(cfg, part_odometry=True)) if not s.mirrored]
    assert "Climbed 8 m, 8 m of it in this part;" in counted[2].prompt
    assert "Climbed 8 m, 0 m of it in this part;" in counted[4].prompt
    assert "Last actions: ascend 6 units; ascend 2 units; turn left 30 degrees; move forward 15 units." in counted[4].prompt
    assert [s.target for s in counted] == [s.target for s in nav]
    mirrored = [s for s in navigation_samples(rec, cfg) if s.mirrored]
    assert 'Task: "Take off and climb about 8 metres, then turn right.".' in mirrored[0].prompt
    assert not any(s.done for s in navigation_samples(rec, replace(cfg, parts=False)))
    with pytest.raises(DatasetError, match="splits into 1 parts, not its 3 segments"):
        part_pointers(replace(rec, instruction="Fly to the park."), merged)
    for bad in (dict(deaf=True), dict(action_history=None)):
        with pytest.raises(DatasetError, match="data.parts needs"):
            replace(cfg, **bad)
    # done_weight: the answers that say "Done." weigh that many times the others, same total
    plain, heavy = (reweight(nav, {}, done_weight=w) for w in (1.0, 5.0))
    assert sum(x.weight for x in heavy) == pytest.approx(sum(x.weight for x in plain))
    said = [x.weight for x in heavy if x.done]
    assert len(said) == 2 and all(w == pytest.approx(5 * x.weight) for w in said for x in heavy if not x.done)
    with pytest.raises(DatasetError, match="done_weight"):
        replace(cfg, done_weight=0.0)
