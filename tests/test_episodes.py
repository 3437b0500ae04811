"""Episode generation: determinism, route constraints, grounded text, QA geometry."""
import math

import numpy as np
import pytest

from aeroact_ros.actions import ACTION_SPACES
from sim_bridge import instructions as ins
from sim_bridge.episodes import (MIN_STEPS, RADIUS, STANDOFFS, Episode, EpisodeError, episode_from_id, target_point,
                                 first_box_ahead, generate_episode, generate_episodes, line_of_sight, local_landmarks,
                                 relative_bearing, scene_for, visible, where_answer)
from sim_bridge.uav import UAV, UAVState, wrap_angle
from sim_bridge.world import Box, Landmark, Scene


@pytest.fixture(scope="module")
def episodes() -> list[Episode]:
    return generate_episodes("train", 12, 3) + generate_episodes("val_unseen", 8, 3)


def test_deterministic_and_independent_of_count():
    a = generate_episodes("val_seen", 2, 11)
    b = generate_episodes("val_seen", 2, 11)
    assert [e.to_json() for e in a] == [e.to_json() for e in b]
    assert generate_episode("val_seen", 11, 1).to_json() == a[1].to_json()
    assert generate_episodes("val_seen", 1, 12)[0].instruction != a[0].instruction


def test_json_round_trip(episodes):
    e = episodes[0]
    assert Episode.from_json(e.to_json()) == e
    with pytest.raises(EpisodeError):
        Episode.from_json({"episode_id": "x"})


def test_route_constraints(episodes):
    for e in episodes:
        assert MIN_STEPS <= len(e.actions) <= 200 and e.actions[-1] == "stop" and "stop" not in e.actions[:-1]
        assert 1 <= len(e.sub_instructions) <= 5
        assert len(e.reference_path) == len(e.reference_yaw) == len(e.actions)
        assert e.start_position[2] <= 2.0  # starts on the street
        bounds = [(s.start, s.end) for s in e.sub_instructions]
        assert bounds[0][0] == 0 and bounds[-1][1] == len(e.actions)
        assert all(a[1] == b[0] and a[0] < a[1] for a, b in zip(bounds, bounds[1:]))


def test_reference_replays_collision_free_to_goal(episodes):
    space = ACTION_SPACES["aerialvln"]
    for e in episodes:
        uav = UAV(scene_for(e.scene_seed), UAVState(np.array(e.start_position), e.start_yaw), RADIUS)
        for name, pos, yaw in zip(e.actions, e.reference_path, e.reference_yaw):
            np.testing.assert_allclose(uav.state.position, pos, atol=1e-6)
            assert abs(wrap_angle(uav.state.yaw - yaw)) < 1e-9
            assert not uav.apply(space.primitive(name))
        assert np.linalg.norm(uav.state.position - np.array(e.goal)) < 4.0


def test_openfly_replans_the_same_waypoints():
    aerial = generate_episode("train", 5, 0)
    fly = generate_episode("train", 5, 0, space="openfly")
    assert fly.waypoints == aerial.waypoints and fly.instruction == aerial.instruction
    assert set(fly.actions) <= set(ACTION_SPACES["openfly"].names)
    assert fly.actions != aerial.actions and MIN_STEPS <= len(fly.actions) <= 200
    with pytest.raises(EpisodeError):
        generate_episodes("train", 1, 0, space="airsim")


def test_levels_by_index_and_one_segment_episodes(episodes):
    eps = generate_episodes("val_unseen", 9, 0)
    assert [e.difficulty for e in eps] == ["easy", "moderate", "hard"] * 3
    assert all(len(e.actions) - 1 < 30 for e in eps[::3])
    assert any(len(e.sub_instructions) == 1 for e in eps)


def test_text_states_every_stop_and_pass_point(episodes):
    """What a camera policy cannot see must be in the text: the stand-off or the distance of every
    approach / stop / pass leg, the side of every pass and of every u-turn."""
    for e in episodes:
        for s in e.sub_instructions:
            spec, stated = s.spec, s.spec["stated"]
            assert spec["landmark"] == s.landmark
            if spec["kind"] in ("approach", "stop_near", "past"):
                assert "gap" in stated or "d" in stated, s.text
            if "gap" in stated:
                assert stated["gap"] in STANDOFFS and f"{stated['gap']} metres" in s.text
            if spec["kind"] == "past":
                assert f"your {stated['side']}" in s.text
            if spec["turn"]["kind"] == "turn_around":
                assert spec["turn"]["side"] in s.text
            if spec["altitude"] and "h" in spec["altitude"]:
                assert f"{spec['altitude']['h']} metres" in s.text
    for kind in ("approach", "past", "stop_near"):
        assert all("{gap}" in t or "{d}" in t for t in ins.TEMPLATES[kind])
    assert all("{side}" in t for t in ins.TEMPLATES["turn_around"])


def test_episode_from_id_gives_the_episode_back(episodes):
    for e in episodes[::5]:
        again = episode_from_id(e.episode_id)
        assert (again.episode_id, again.instruction, again.actions) == (e.episode_id, e.instruction, e.actions)


def test_height_clause_reads_the_height_every_climb_states(episodes):
    """`height_clause` (the climb notes' labels) finds the kind and metres the generator stated."""
    checked = 0
    for e in episodes:
        for s in e.sub_instructions:
            altitude = s.spec["altitude"]
            stated = (altitude["kind"], altitude["h"]) if altitude and "h" in altitude else None
            found = ins.height_clause(s.text)
            assert (found and found[:2]) == (stated or None), s.text
            assert found is None or found[2] in s.text
            checked += stated is not None
    assert checked >= 10
    for kind in ("climb_by", "climb_to", "descend"):
        for template in ins.TEMPLATES[kind]:
            clause = template.format(h=35)
            assert ins.height_clause("Take off, " + clause + ", then turn left.") == (kind, 35, clause)
    assert ins.height_clause("Climb to the roof height of the red tower.") is None  # seen, not stated
    assert ins.height_clause("Fly about 40 metres, then climb about 10 metres.") == ("climb_by", 10, "climb about 10 metres")


def test_reference_paths_do_not_zigzag(episodes):
    """No turn -> forward -> opposite turn: the expert accepts a waypoint within tolerance."""
    opposite = {"turn_left": "turn_right", "turn_right": "turn_left"}
    for e in episodes:
        a = e.actions
        assert not any(a[i] in opposite and a[i + 1] == "forward" and a[i + 2] == opposite[a[i]]
                       for i in range(len(a) - 2)), e.episode_id


def test_instructions_name_landmarks_and_vary(episodes):
    assert ins.template_count() >= 51
    assert len({e.instruction for e in episodes}) == len(episodes)
    first_words = {s.text.split()[0] for e in episodes for s in e.sub_instructions}
    assert len(first_words) >= 6
    for e in episodes:
        for s in e.sub_instructions:
            assert s.landmark and s.landmark in s.text
        assert e.instruction == " ".join(s.text for s in e.sub_instructions)


def test_anchor_landmark_is_in_view_when_the_segment_starts_moving(episodes):
    seen = total = 0
    for e in episodes:
        scene = scene_for(e.scene_seed)
        for s in e.sub_instructions:
            i = next(k for k in range(s.start, s.end) if e.actions[k] == "forward")
            pos = np.array(e.reference_path[i])
            named = {lm.name: lm for lm in local_landmarks(scene, np.array(e.reference_path[s.start][:2]))}
            seen += visible(scene, pos, e.reference_yaw[i], named[s.landmark], margin_deg=0.0)
            total += 1
    assert seen >= 0.95 * total


def test_visibility_geometry():
    wall = Box((50.0, 0.0), (2.0, 40.0), 0.0, 40.0, "grey", "building")
    tower = Box((100.0, 0.0), (10.0, 10.0), 0.0, 40.0, "red", "tower", "the red tower")
    scene = Scene(0, (-500, -500, 500, 500), [wall, tower], [], [])
    lm = Landmark("the red tower", "tower", "red", (100.0, 0.0), 40.0, [1], [])
    assert not line_of_sight(scene, np.array([0.0, 0, 20]), np.array([100.0, 0, 20]), [1])
    assert not visible(scene, np.array([0.0, 0, 20]), 0.0, lm)  # behind the wall
    assert visible(scene, np.array([0.0, 0, 80]), 0.0, lm)  # over it
    assert not visible(scene, np.array([0.0, 0, 80]), math.pi, lm)  # looking away
    assert relative_bearing(np.zeros(3), 0.0, np.array([0.0, 10.0])) > 0  # left is positive
    assert first_box_ahead(scene, np.array([0.0, 0, 20]), 0.0) == 0
    assert first_box_ahead(scene, np.array([0.0, 0, 20]), math.pi / 2) is None


def test_qa_is_consistent_with_geometry(episodes):
    kinds = set()
    for e in episodes:
        scene = scene_for(e.scene_seed)
        for q in e.qa:
            kinds.add(q["kind"])
            assert 0 <= q["frame"] < len(e.actions) and q["question"].endswith("?") and q["answer"]
            pos, yaw = np.array(e.reference_path[q["frame"]]), e.reference_yaw[q["frame"]]
            if q["kind"] == "colour":
                assert scene.boxes[first_box_ahead(scene, pos, yaw)].color in q["answer"]
            if q["kind"] == "higher":
                names = {lm.name: lm.height for lm in local_landmarks(scene, pos[:2])}
                mentioned = sorted((n for n in names if n in q["question"]), key=len)[-2:]
                assert max(mentioned, key=names.get).lower() in q["answer"].lower()
            if q["kind"] == "where":
                # The question names the landmark of the segment being flown at that frame.
                segment = next(s for s in e.sub_instructions if s.start <= q["frame"] < s.end)
                assert segment.landmark in q["question"]
                lm = next(lm for lm in local_landmarks(scene, pos[:2]) if lm.name == segment.landmark)
                if not visible(scene, pos, yaw, lm):
                    assert q["answer"] == "It is not in view."
                else:
                    bearing = math.degrees(relative_bearing(pos, yaw, target_point(scene, lm, pos[:2])[:2]))
                    assert q["answer"] == where_answer(bearing)
    assert {"left", "right", "ahead", "colour", "distance", "higher", "where"} <= kinds


def test_where_answer_bins_match_the_turn_primitive():
    assert where_answer(None) == "It is not in view."
    assert where_answer(5.0) == where_answer(-7.5) == "It is straight ahead."
    assert where_answer(15.0) == "It is slightly to your left." and where_answer(-20.0) == "It is slightly to your right."
    assert where_answer(40.0) == "It is to your left." and where_answer(-44.0) == "It is to your right."


