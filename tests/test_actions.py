"""Action spaces, label text, the action parser, merging and label weights."""
from __future__ import annotations

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aeroact_ros.actions import (
    ACTION_SPACES,
    AIRVLN_ACTION_IDS,
    PRIMITIVE_NAMES,
    ActionCommand,
    ActionParseError,
    MergedAction,
    Primitive,
    action_text,
    action_weights,
    changes_action,
    climb_within,
    climbing_instead,
    expand_merged,
    forward_metres,
    get_space,
    interpret_action,
    keyframe_indices_for,
    merge_actions,
    names_from_airvln_ids,
    parse_action,
)

from demo_data import DEMO


def _demo_json(name: str):
    path = DEMO / name
    if not path.is_file():
        pytest.skip(f"real AerialVLN demo data not present at {path}")
    return json.loads(path.read_text())


@pytest.fixture(scope="module")
def label_table() -> dict:
    return _demo_json("train_action_prob_weight.json")


# --- spaces and text -----------------------------------------------------------------------

def test_spaces_match_paper():
    air, fly = ACTION_SPACES["aerialvln"], ACTION_SPACES["openfly"]
    assert set(air.names) == set(PRIMITIVE_NAMES)
    assert air.primitive("forward") == Primitive("forward", 5.0)
    assert air.primitive("ascend").amount == 2.0 and air.primitive("turn_left").amount == 15.0
    assert set(fly.names) == set(PRIMITIVE_NAMES) - {"left", "right"}
    assert (fly.steps["forward"], fly.steps["ascend"], fly.steps["turn_right"]) == (3.0, 3.0, 30.0)
    assert [AIRVLN_ACTION_IDS[n] for n in ("stop", "forward", "right")] == [0, 1, 7]
    with pytest.raises(ValueError):
        get_space("habitat")


@pytest.mark.parametrize(
    "name,count,space,expected",
    [
        ("forward", 3, "aerialvln", "The next action is move forward 15 units."),
        ("turn_left", 3, "aerialvln", "The next action is turn left 45 degrees."),
        ("ascend", 3, "aerialvln", "The next action is ascend 6 units."),
        ("left", 2, "aerialvln", "The next action is move left 10 units."),
        ("stop", 1, "aerialvln", "The next action is stop."),
        ("forward", 2, "openfly", "The next action is move forward 6 units."),
        ("turn_right", 3, "openfly", "The next action is turn right 90 degrees."),
    ],
)
def test_action_text(name, count, space, expected):
    assert action_text(name, count, space) == expected


def test_action_text_rejects_bad_input():
    with pytest.raises(KeyError):
        action_text("left", 1, "openfly")
    for count in (0, -1, 1.5, True):
        with pytest.raises(ValueError):
            action_text("forward", count)


# --- parser ----------------------------------------------------------------------------------

def test_every_real_label_parses_and_round_trips(label_table):
    assert len(label_table) == 22
    for label in label_table:
        prims = parse_action(label)
        assert len({p.name for p in prims}) == 1
        assert action_text(prims[0].name, len(prims)) == label


def test_real_merged_triples_parse_to_their_step_span():
    for triple in _demo_json("train_merged_triple.json"):
        assert len(parse_action(triple["action"])) == triple["next_timestep"] - triple["timestep"]


@pytest.mark.parametrize(
    "text,name,count",
    [
        ("The next action is move forward 15 units.", "forward", 3),
        ("Sure. The next action is turn left 45 degrees.", "turn_left", 3),
        ("the NEXT ACTION IS: Turn Right 40 deg", "turn_right", 3),  # rounds up
        ("move forward 12 meters", "forward", 3),
        ("move forward 15 metres", "forward", 3),
        ("MOVE FORWARD 7.5m!!", "forward", 2),
        ("turn right by 30°", "turn_right", 2),
        ("turn to the left 15 degree", "turn_left", 1),
        ("rotate left", "turn_left", 1),
        ("move forward", "forward", 1),  # no amount -> one primitive
        ("ascend 6 units.", "ascend", 3),
        ("go up 3 m", "ascend", 2),
        ("descend 1 unit", "descend", 1),
        ("fly down 4 units", "descend", 2),
        ("move left 10 units.", "left", 2),
        ("Strafe to the right, 5 m", "right", 1),
        ("stop.", "stop", 1),
        ("I will stop now.", "stop", 1),
        ("The next action is stop 5 units.", "stop", 1),
        # chatter before the anchor mentions another action; the text after it decides
        ("I could turn left, but the next action is move forward 5 units.", "forward", 1),
    ],
)
def test_parse_variants(text, name, count):
    prims = parse_action(text)
    assert [p.name for p in prims] == [name] * count
    assert prims[0] == ACTION_SPACES["aerialvln"].primitive(name)


def test_parse_openfly_steps():
    assert parse_action("move forward 9 units", "openfly") == [Primitive("forward", 3.0)] * 3
    assert len(parse_action("turn left 45 degrees", "openfly")) == 2


@pytest.mark.parametrize(
    "text,space,reason",
    [
        ("", "aerialvln", "no action phrase"),
        ("I am not sure what to do.", "aerialvln", "no action phrase"),
        ("go left", "aerialvln", "no action phrase"),  # a turn or a lateral move: refuse to guess
        ("The next action is banana.", "aerialvln", "no action phrase"),
        ("move left 10 units", "openfly", "not in the openfly action space"),
        ("turn left 45 units", "aerialvln", "does not fit"),
        ("move forward 10 degrees", "aerialvln", "does not fit"),
        ("move forward 0 units", "aerialvln", "must be positive"),
        ("move forward -5 units", "aerialvln", "must be positive"),
        # number-like amounts the grammar cannot read are errors, never a single primitive
        ("move forward 1e308 units", "aerialvln", "malformed amount"),
        ("turn left NaN degrees", "aerialvln", "malformed amount"),
        ("ascend inf units", "aerialvln", "malformed amount"),
        ("move forward 1,000 m", "aerialvln", "malformed amount"),
    ],
)
def test_parse_failures_are_typed(text, space, reason):
    with pytest.raises(ActionParseError) as err:
        parse_action(text, space)
    assert err.value.text == text and reason in err.value.reason
    assert isinstance(err.value, ValueError)


def test_parse_rejects_non_string():
    with pytest.raises(ActionParseError):
        parse_action(None)  # type: ignore[arg-type]


def test_cap_clips_and_interpret_shows_request():
    assert len(parse_action("move forward 100 units")) == 12
    assert len(parse_action("move forward 100 units", max_primitives=4)) == 4
    assert interpret_action("move forward 100 units") == ActionCommand("forward", 20)
    assert len(parse_action("forward 1" + "0" * 400 + " units")) == 12  # overflows float to inf
    with pytest.raises(ValueError):
        parse_action("stop", max_primitives=0)


@settings(max_examples=300, deadline=None)
@given(st.text())
def test_parser_only_raises_parse_error(text):
    for space in ACTION_SPACES:
        try:
            prims = parse_action(text, space)
        except ActionParseError as err:
            assert err.text == text
        else:
            assert 1 <= len(prims) <= 12
            assert all(p.name in ACTION_SPACES[space].steps for p in prims)


_WORDS = st.sampled_from(
    ["the next action is", "move", "forward", "turn", "left", "right", "ascend", "descend", "stop",
     "by", "15", "-3", "0", "4.5", "units", "m", "degrees", "°", ",", ".", "go up", "to the", "sure"]
)


@settings(max_examples=300, deadline=None)
@given(st.lists(_WORDS, max_size=8).map(" ".join))
def test_parser_on_action_like_text(text):
    try:
        prims = parse_action(text)
    except ActionParseError:
        return
    assert 1 <= len(prims) <= 12


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(sorted(ACTION_SPACES)), st.data())
def test_label_text_round_trips(space, data):
    spec = ACTION_SPACES[space]
    name = data.draw(st.sampled_from(spec.names))
    count = 1 if name == "stop" else data.draw(st.integers(1, 12))
    assert parse_action(action_text(name, count, space), space) == [spec.primitive(name)] * count


# --- merging ---------------------------------------------------------------------------------

def test_merge_seven_forwards():
    merged = merge_actions(["forward"] * 7 + ["turn_left", "turn_left", "stop"])
    assert [(m.name, m.count, m.start) for m in merged] == [
        ("forward", 3, 0), ("forward", 3, 3), ("forward", 1, 6), ("turn_left", 2, 7), ("stop", 1, 9)]
    assert [m.text for m in merged[:3]] == [
        "The next action is move forward 15 units.", "The next action is move forward 15 units.",
        "The next action is move forward 5 units."]
    assert merged[3].text == "The next action is turn left 30 degrees."


def test_changes_action_marks_the_decisions_that_end_what_was_being_done():
    merged = merge_actions(["ascend"] * 4 + ["turn_left"] * 2 + ["forward"] * 4 + ["stop"])
    texts = [m.text for m in merged]
    assert [changes_action(texts[:t], texts[t]) for t in range(len(texts))] == [
        False, False, True, True, False, True]  # ascend 3, ascend 1, turn, forward 3, forward 1, stop
    assert changes_action(["The next action is turn left 30 degrees."], "The next action is turn right 15 degrees.")
    with pytest.raises(ActionParseError):
        changes_action(["The next action is ascend 2 units."], "fly somewhere")


def test_merge_validates():
    assert merge_actions([]) == []
    with pytest.raises(ValueError):
        merge_actions(["forward", "left"], space="openfly")
    with pytest.raises(ValueError):
        merge_actions(["forward"], max_merge=0)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from(PRIMITIVE_NAMES), max_size=60), st.integers(1, 5))
def test_merge_re_expands(names, max_merge):
    merged = merge_actions(names, max_merge)
    assert expand_merged(merged) == names
    assert all(1 <= m.count <= max_merge for m in merged)
    assert [m.start for m in merged] == [sum(x.count for x in merged[:i]) for i in range(len(merged))]
    # segments are maximal: two neighbours of the same name only when the first is full
    for a, b in zip(merged, merged[1:]):
        assert a.name != b.name or a.count == (1 if a.name == "stop" else max_merge)
    for m in merged:
        assert parse_action(m.text, max_primitives=max_merge) == [
            ACTION_SPACES["aerialvln"].primitive(m.name)] * m.count


def test_keyframe_indices_for():
    merged = merge_actions(["ascend", "turn_right", "turn_right", "turn_right", "forward", "stop"])
    assert keyframe_indices_for(merged, 6) == [0, 1, 4, 5]
    assert keyframe_indices_for(merged, 7) == [0, 1, 4, 5, 6]
    with pytest.raises(ValueError):
        keyframe_indices_for(merged, 3)
    with pytest.raises(ValueError):
        keyframe_indices_for([], 0)
    assert keyframe_indices_for([], 1) == [0]


def test_real_merged_triples_match_merging():
    triples = _demo_json("train_merged_triple.json")
    names = [n for t in triples for n in [parse_action(t["action"])[0].name] * (t["next_timestep"] - t["timestep"])]
    merged = merge_actions(names)
    # AeroAct's file splits the same way as merge_actions (max 3 per segment)
    assert [(m.start, m.text) for m in merged] == [(t["timestep"], t["action"]) for t in triples]


def test_names_from_airvln_ids():
    assert names_from_airvln_ids([1, 2, 0]) == ["forward", "turn_left", "stop"]
    for bad in ([8], [-1], [True], ["1"]):
        with pytest.raises(ValueError):
            names_from_airvln_ids(bad)


def test_merged_action_is_frozen():
    m = MergedAction("forward", 1, 0, action_text("forward"))
    with pytest.raises(AttributeError):
        m.count = 2  # type: ignore[misc]


# --- label weights ---------------------------------------------------------------------------

def test_weights_formula_by_hand():
    w = action_weights({"a": 1, "b": 3})  # p = 1/4, 3/4; 1/p = 4, 4/3; mean = 8/3
    assert w["a"] == pytest.approx(math.sqrt(4 / (8 / 3)))
    assert w["b"] == pytest.approx(math.sqrt((4 / 3) / (8 / 3)))
    assert action_weights({"a": 5, "b": 5}) == {"a": 1.0, "b": 1.0}
    for bad in ({}, {"a": 0}, {"a": -1}, {"a": float("nan")}, {"a": float("inf")}):
        with pytest.raises(ValueError):
            action_weights(bad)


def test_weights_against_real_table(label_table):
    probs = {label: row["prob"] for label, row in label_table.items()}
    w = action_weights(probs)
    # mean of w^2 is 1 by construction (the Eq. divides by the mean of 1/p)
    assert sum(v * v for v in w.values()) / len(w) == pytest.approx(1.0)
    for label, row in label_table.items():
        # AeroAct's "norm_weight" is the term under the paper's square root ...
        assert w[label] ** 2 == pytest.approx(row["norm_weight"], rel=1e-9)
        # ... and its "weight" is sqrt(1/p), i.e. w(a) up to one global factor sqrt(mean 1/p).
        assert row["weight"] == pytest.approx(math.sqrt(1 / row["prob"]), rel=1e-9)
    ratios = {w[label] / row["weight"] for label, row in label_table.items()}
    assert max(ratios) == pytest.approx(min(ratios), rel=1e-9)
    # rarer labels weigh more
    ordered = sorted(probs, key=probs.get)
    assert [w[k] for k in ordered] == sorted(w.values(), reverse=True)


def test_a_climb_or_descent_is_cut_at_the_height_still_to_go():
    sight = "The river is not in view. "
    assert climb_within(sight + action_text("ascend", 3), 4.0) == sight + action_text("ascend", 2)
    assert climb_within("Done. " + action_text("descend", 3), -2.0) == "Done. " + action_text("descend", 1)
    unchanged = [(action_text("ascend", 2), 4.0), (action_text("ascend", 3), 0.0), (action_text("descend", 3), 4.0),
                 (action_text("forward", 3), 4.0), (action_text("ascend", 3), 1.0), ("no action at all", 4.0)]
    assert [climb_within(text, to_go) for text, to_go in unchanged] == [text for text, _ in unchanged]


def test_a_forward_move_is_measured_and_can_become_a_climb():
    sight = "The river is straight ahead, about 40 metres away. "
    assert forward_metres(sight + "The next action is move forward 15 units.") == 15.0
    assert forward_metres("The next action is turn left 15 degrees.") == 0.0
    assert forward_metres("no action at all") == 0.0
    assert climbing_instead(sight + "The next action is move forward 15 units.") == sight + action_text("ascend")
    assert climbing_instead("move forward") == action_text("ascend")
