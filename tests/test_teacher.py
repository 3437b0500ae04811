"""The sight teacher: a rule on the sentence of the frame, the part's stated spec and its odometry."""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from aeroact_ros.actions import ACTION_SPACES
from aeroact_ros.policy import load_policy
from aeroact_ros.prompts import sight_sentence
from sim_bridge.episodes import RADIUS, SubInstruction, generate_episode, generate_episodes, scene_for
from sim_bridge.export import load_dataset, main, renderer_for
from sim_bridge.sights import sight_text
from sim_bridge.teacher import SUCCESS_RADIUS, teacher_flight
from sim_bridge.uav import UAV, UAVState

EPISODE = generate_episode("train", 3, 0)
LANDMARK = "the red tower"


def _one_part(**spec) -> object:
    """EPISODE with a single part about LANDMARK whose spec is `spec`."""
    sub = SubInstruction(text="Fly to the red tower.", start=0, end=len(EPISODE.actions), landmark=LANDMARK,
                         spec={"kind": "approach", "landmark": LANDMARK, "stated": {"y": LANDMARK, "gap": 20},
                               "altitude": None, "turn": {"kind": "turn", "side": "left"}, **spec})
    return replace(EPISODE, sub_instructions=[sub])


def _teacher(episode, sentences):
    """A teacher told `sentences` in turn (one per decision), flown nowhere: it only decides."""
    said = iter(sentences)
    state = UAVState(np.array(episode.start_position, float), episode.start_yaw)
    teacher = load_policy("sight-teacher", situation=lambda: (None, None, episode, state),
                          sight=lambda frame, name: next(said))
    teacher._blocked = lambda *a: False  # nothing ahead: the rule alone is tested
    return teacher


def _decisions(episode, sentences):
    teacher = _teacher(episode, sentences)
    return [teacher.choose([None]) for _ in sentences]


def test_it_turns_to_the_landmark_then_flies_to_the_stated_stand_off_and_stops():
    at = lambda where, m=None: sight_sentence(LANDMARK, where, m)  # noqa: E731
    names = _decisions(_one_part(), [at("not in view"), at("to your left", 60), at("slightly to your left", 60),
                                     at("straight ahead", 60), at("straight ahead", 30), at("straight ahead", 20)])
    assert names == ["turn_left", "turn_left", "turn_left", "forward", "forward", "stop"]
    # Not in view: it looks on the side the part names.
    assert _decisions(_one_part(turn={"kind": "turn", "side": "right"}), [at("not in view")]) == ["turn_right"]


def test_a_turn_that_would_undo_the_last_one_is_not_flown():
    at = lambda where: sight_sentence(LANDMARK, where, 60)  # noqa: E731
    # The landmark's pixels swing across the band's edge: right, then "slightly left" is straight enough.
    names = _decisions(_one_part(), [at("slightly to your right"), at("slightly to your left"), at("straight ahead")])
    assert names == ["turn_right", "forward", "forward"]
    # Flying towards it, only "to your left" (not "slightly") corrects the heading.
    names = _decisions(_one_part(), [at("straight ahead"), at("slightly to your left"), at("to your left")])
    assert names == ["forward", "forward", "turn_left"]


def test_it_climbs_first_and_flies_a_stated_distance_by_its_odometry():
    ahead = sight_sentence(LANDMARK, "straight ahead", 90)
    part = _one_part(altitude={"kind": "climb_by", "h": 4}, stated={"y": LANDMARK, "d": 10})
    assert _decisions(part, [ahead] * 5) == ["ascend", "ascend", "forward", "forward", "stop"]


def test_above_stops_when_the_landmark_is_below():
    part = _one_part(kind="above", stated={"y": LANDMARK})
    names = _decisions(part, [sight_sentence(LANDMARK, "straight ahead", 10), sight_sentence(LANDMARK, "below you")])
    assert names == ["forward", "stop"]


def test_a_successful_teacher_flight_replays_to_the_goal_and_its_parts_tile_it():
    flights = [(ep, teacher_flight(ep, renderer_for(ep.scene_seed, 96))) for ep in generate_episodes("train", 6, 3)]
    flights = [(ep, f) for ep, f in flights if f is not None]
    assert len(flights) >= 2
    for ep, flown in flights:
        assert flown.episode_id == f"{ep.episode_id}-t" and flown.instruction == ep.instruction
        assert len(flown.actions) == len(flown.reference_path) == len(flown.reference_yaw)
        assert flown.actions[-1] == "stop" and flown.qa == []
        space = ACTION_SPACES[ep.space]
        uav = UAV(scene_for(ep.scene_seed), UAVState(np.array(ep.start_position), ep.start_yaw), RADIUS)
        for i, name in enumerate(flown.actions[:-1]):
            assert np.allclose(uav.state.position, flown.reference_path[i])
            assert not uav.apply(space.primitive(name))
        assert np.linalg.norm(uav.state.position - np.array(ep.goal)) <= SUCCESS_RADIUS
        subs = flown.sub_instructions
        assert subs[0].start == 0 and subs[-1].end == len(flown.actions)
        assert all(a.end == b.start for a, b in zip(subs, subs[1:]))
    # Deterministic: flown again, the same primitives.
    ep, flown = flights[0]
    assert teacher_flight(ep, renderer_for(ep.scene_seed, 96)).actions == flown.actions


def test_its_labels_follow_the_exported_sentences(tmp_path):
    """The sentence each exported frame carries is the last one the teacher read before it chose
    that frame's action (the sentence of the part it chose it in): the labels follow from them."""
    assert main(["--split", "train", "--episodes", "4", "--seed", "3", "--out", str(tmp_path), "--workers", "1",
                 "--image-size", "96", "--teacher"]) == 0
    records = load_dataset(tmp_path, "train")
    assert records and all(r.episode_id.endswith("-t") and not r.qa for r in records)
    assert json.loads((tmp_path / "spatial_qa.json").read_text()) == []
    for record in records:
        ep = generate_episode("train", 3, int(record.episode_id.split("-")[2]))
        renderer, scene, pose = renderer_for(ep.scene_seed, 96), scene_for(ep.scene_seed), UAVState(np.zeros(3), 0.0)
        read: list[str] = []
        teacher = load_policy("sight-teacher", situation=lambda: (renderer, scene, ep, pose),
                              sight=lambda frame, name: read.append(
                                  sight_text(renderer, scene, pose.position, pose.yaw, name)) or read[-1])
        last = []
        for position, yaw, action in zip(record.reference_path, teacher_flight(ep, renderer).reference_yaw,
                                         record.actions):
            pose.position, pose.yaw = np.array(position), yaw
            assert teacher.choose([None]) == action
            last.append(read[-1])
        assert last == record.sights


def test_cli_refuses_recovery_and_teacher_together(tmp_path):
    with pytest.raises(SystemExit):
        main(["--episodes", "1", "--out", str(tmp_path), "--recovery", "1", "--teacher"])
