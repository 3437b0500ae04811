"""Task prompts and instruction cleanup."""
from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from aeroact_ros.prompts import (
    IMAGE_TOKEN,
    MAX_INSTRUCTION_CHARS,
    PromptError,
    clean_text,
    count_image_tokens,
    instruction_parts,
    navigation_prompt,
    spatial_prompt,
    trajectory_prompt,
)


def test_navigation_prompt_is_aeroacts_wording():
    prompt = navigation_prompt("  fly to the   red tower\n", 3)
    assert prompt == (
        "Imagine you are a robot programmed for navigation tasks. You have been given a video of "
        "historical observations <image><image> and current observation <image>. Your assigned task "
        'is: "fly to the red tower". Analyze this series of images to decide your next action, which '
        "could be turning left or right by a specific degree, moving forward a certain distance, "
        "ascend or descend a certain distance, or stop if the task is completed."
    )


@pytest.mark.parametrize("k", [1, 2, 8, 16])
def test_one_image_token_per_frame(k):
    assert count_image_tokens(navigation_prompt("go", k)) == k
    assert count_image_tokens(trajectory_prompt(k)) == k
    assert navigation_prompt("go", k).count("current observation <image>") == 1


def test_spatial_and_trajectory_prompts():
    sp = spatial_prompt("What is on the right side of the image?")
    assert sp.endswith("current observation <image>. What is on the right side of the image?")
    assert count_image_tokens(sp) == 1
    tr = trajectory_prompt(4, "take off. turn right.")
    assert 'Your assigned task is: "take off. turn right."' in tr
    assert "which sub-instruction has been completed" in tr
    assert "assigned task" not in trajectory_prompt(4)


def test_clean_text_errors():
    for bad in ("", "   \n\t", IMAGE_TOKEN, None, 3):
        with pytest.raises(PromptError):
            clean_text(bad)  # type: ignore[arg-type]
    with pytest.raises(PromptError):
        navigation_prompt("x" * (MAX_INSTRUCTION_CHARS + 1), 8)
    for frames in (0, -1, 1.0, True):
        with pytest.raises(PromptError):
            navigation_prompt("go", frames)  # type: ignore[arg-type]
    with pytest.raises(PromptError):
        spatial_prompt(" ")
    assert isinstance(PromptError("x"), ValueError)


@given(st.text(max_size=300), st.integers(1, 10))
def test_user_text_cannot_add_image_tokens(text, k):
    try:
        prompt = navigation_prompt(text + IMAGE_TOKEN, k)
    except PromptError:
        return
    assert count_image_tokens(prompt) == k


def test_navigation_prompt_with_the_drones_progress():
    previous = ["The next action is ascend 6 units.", "The next action is turn left 30 degrees.",
                "The next action is move forward 15 units.", "The next action is move forward 10 units."]
    text = navigation_prompt("fly to the red tower", 2, previous, "paper", history=2)
    assert "Last actions: move forward 15 units; move forward 10 units." in text
    assert "Climbed 6 m; 25 m forward since the last turn or climb." in text
    assert count_image_tokens(text) == 2
    short = navigation_prompt("fly to the red tower", 2, [], "short")
    assert "You have not moved yet." in short and len(short) < len(navigation_prompt("fly to the red tower", 2))
    assert navigation_prompt("x", 1) == navigation_prompt("x", 1, None, "paper")
    with pytest.raises(PromptError):
        navigation_prompt("x", 1, style="long")


def test_instruction_parts_are_sentences_joined_by_the_ones_that_go_on():
    text = "Take off and climb about 10 metres, then turn left towards the red tower. Next, fly towards it and " \
           "stop about 20 metres before it.  Turn right to face the bridge. Then stop above the bridge."
    assert instruction_parts(text) == [
        "Take off and climb about 10 metres, then turn left towards the red tower. Next, fly towards it and stop "
        "about 20 metres before it.", "Turn right to face the bridge. Then stop above the bridge."]
    assert instruction_parts("fly to the tower") == ["fly to the tower"]  # any text: at least one part
    with pytest.raises(PromptError):
        instruction_parts("   ")


def test_simulator_instructions_split_into_their_segments():
    from sim_bridge.episodes import generate_episodes

    for episode in generate_episodes("val_unseen", 30, 0):
        assert instruction_parts(episode.instruction) == [s.text for s in episode.sub_instructions]


def test_navigation_prompt_quotes_the_part_being_flown_and_the_next():
    text = "Climb about 10 metres. Turn left to face the river. Stop above the river."
    previous = ["The next action is ascend 6 units."]
    assert 'Task: "Turn left to face the river.". Then: "Stop above the river.". Last actions' in \
        navigation_prompt(text, 2, previous, "short", part=1)
    last = navigation_prompt(text, 2, previous, "short", part=2)
    assert 'Task: "Stop above the river.". Then: nothing more. ' in last
    assert navigation_prompt(text, 2, previous, "short", part=7) == last  # a pointer past the end stays at the end
    assert navigation_prompt(text, 2, previous, "short") == navigation_prompt(text, 2, previous, "short", part=None)
    assert text in navigation_prompt(text, 2, previous, "short")  # without a part: the whole instruction
    for bad in (-1, True, 1.5):
        with pytest.raises(PromptError, match="part"):
            navigation_prompt(text, 2, previous, "short", part=bad)


def test_part_odometry_counts_the_climb_since_the_marked_start_of_the_part():
    from aeroact_ros.prompts import mark_part_starts, progress_text

    previous = ["The next action is ascend 6 units.", "The next action is turn left 15 degrees.",
                "The next action is ascend 4 units.", "The next action is ascend 2 units."]
    marked = mark_part_starts(previous, [False, False, True, False])
    assert marked[2] == "Done. The next action is ascend 4 units."
    text = progress_text(marked, 2, part_odometry=True)
    assert text == ("Last actions: ascend 4 units; ascend 2 units. Climbed 12 m, 6 m of it in this part; "
                    "0 m forward since the last turn or climb.")
    assert progress_text(previous, 2, part_odometry=True).startswith("Last actions: ascend 4 units; ascend 2 units. "
                                                                     "Climbed 12 m, 12 m of it in this part")
    assert progress_text(marked, 2) == progress_text(previous, 2)  # without it, the marks change nothing


def test_stated_height_reads_the_simulators_height_clauses_and_plain_ones():
    from aeroact_ros.prompts import stated_height
    from sim_bridge.episodes import generate_episodes
    from sim_bridge.instructions import TEMPLATES

    for kind, absolute in (("climb_by", False), ("climb_to", True), ("descend", True)):
        for template in TEMPLATES[kind]:
            assert stated_height(f"Take off and {template.format(h=15)}, then turn left.") == (absolute, 15.0), template
    for template in TEMPLATES["climb_roof"]:  # a roof's height is seen, not stated
        assert stated_height(template.format(x="the red tower") + " and fly about 40 metres towards it.") is None
    assert stated_height("Descend 10 meters and land.") == (False, -10.0)
    assert stated_height("Fly about 40 metres towards the river.") is None
    assert stated_height("Climb to the roof, then fly 30 m on.") is None  # the number is another clause's
    for episode in generate_episodes("val_unseen", 30, 0):  # every part's clause, as the episode states it
        for sub in episode.sub_instructions:
            altitude = sub.spec.get("altitude") or {}
            want = {"climb_by": (False, altitude.get("h")), "climb_to": (True, altitude.get("h")),
                    "descend": (True, altitude.get("h"))}.get(altitude.get("kind"))
            assert stated_height(sub.text) == (None if want is None else (want[0], float(want[1])))


def test_height_gap_counts_the_vertical_steps_to_the_parts_stated_height():
    from aeroact_ros.prompts import height_gap, height_to_go, mark_part_starts, progress_text

    up = "The next action is ascend 6 units."
    assert height_gap([], "Climb about 10 metres.", 1.5) == "10 m to climb"
    assert height_gap([up], "Climb about 10 metres.", 1.5) == "4 m to climb"
    assert height_gap([up, "The next action is ascend 4 units."], "Climb about 10 metres.", 1.5) == "at its height"
    assert height_gap([up, up], "Climb about 10 metres.", 1.5) == "2 m to descend"
    # above the ground: counted from the take-off height; within half a step (1 m) is there
    assert height_gap([up], "Ascend to roughly 10 metres.", 1.5) == "2 m to climb"  # 2.5 m short: one more step
    assert height_gap([up, "The next action is ascend 2 units."], "Ascend to roughly 10 metres.", 1.5) == "at its height"
    assert height_gap([up], "Descend to about 5 metres.", 0.0) == "at its height"
    # a change counts from the part's first action; a part that states no height has no gap
    marked = mark_part_starts([up, up, "The next action is ascend 4 units."], [False, False, True])
    assert height_gap(marked, "Climb about 10 metres.", 1.5) == "6 m to climb"
    assert height_gap(marked, "Ascend to roughly 10 metres.", 1.5) == "8 m to descend"
    assert height_gap(marked, "Turn left to face the river.", 1.5) == ""
    assert [height_to_go(marked, t, 1.5) for t in ("Climb about 10 metres.", "Ascend to roughly 10 metres.",
                                                    "Turn left.")] == [6.0, -8.0, None]
    # the next action begins the part: nothing climbed in it yet, the ground as before
    assert [height_to_go(marked, t, 1.5, starting=True) for t in ("Climb about 10 metres.",
                                                                   "Ascend to roughly 10 metres.")] == [10.0, -8.0]
    text = progress_text(marked, 1, part_odometry=True, stated=("Climb about 10 metres.", 1.5))
    assert text == ("Last actions: ascend 4 units. Climbed 16 m, 4 m of it in this part, 6 m to climb; "
                    "0 m forward since the last turn or climb.")
    assert progress_text([], 1, True, ("Climb about 10 metres.", 1.5)) == "You have not moved yet, 10 m to climb."
    assert progress_text(marked, 1, part_odometry=True) == progress_text(marked, 1, True, ("Turn left.", 1.5))


def test_navigation_prompt_says_the_gap_of_the_part_being_flown():
    text = "Take off and climb about 10 metres. Turn left to face the river. Climb about 4 metres and stop."
    previous = ["The next action is ascend 6 units.", "Done. The next action is turn left 15 degrees."]
    assert "6 m of it in this part, 4 m to climb;" in navigation_prompt(text, 2, previous[:1], "short", 6, 0, True, 1.5)
    assert "0 m of it in this part;" in navigation_prompt(text, 2, previous, "short", 6, 1, True, 1.5)
    assert "0 m of it in this part, 4 m to climb;" in navigation_prompt(text, 2, previous, "short", 6, 2, True, 1.5)
    # without a take-off height (the checkpoints before it) the prompt is as it was
    assert "to climb" not in navigation_prompt(text, 2, previous[:1], "short", 6, 0, True)


def test_answer_sight_reads_the_sight_an_answer_opens_with():
    from aeroact_ros.prompts import answer_sight

    assert answer_sight("Done. The river is below you. The next action is stop.") == ("The river", "below you", None)
    assert answer_sight(" The tall red tower is slightly to your left, about 40 metres away. The next action is "
                        "turn left 15 degrees.") == ("The tall red tower", "slightly to your left", 40)
    assert answer_sight("The next action is move forward 15 units.") is None  # an action-only answer
    assert answer_sight("The park is somewhere. The next action is stop.") is None  # not a sight sentence
