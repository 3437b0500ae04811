"""The sight tracker checks the head's sentences of one spot against each other (policy/sight_tracker.py)."""
from __future__ import annotations

from aeroact_ros.policy.sight_tracker import SightTracker, spot_heading

LEFT, RIGHT, FORWARD, UP = "turn left 15 degrees", "turn right 15 degrees", "move forward 5 units", "ascend 2 units"
PLACED_LEFT = "The river is to your left, about 80 metres away."
UNSEEN = "The river is not in view."


def fly(tracker: SightTracker, steps: list[tuple[str, str]]) -> list[str]:
    """The tracker's sentences of a flight: (the head's sentence, the action flown after it) per decision."""
    previous: list[str] = []
    out = []
    for sentence, action in steps:
        out.append(tracker.track(previous, sentence))
        previous.append(action)
    return out


def test_headings_are_counted_from_the_turns_since_the_last_move():
    assert spot_heading([]) == (0, 0)
    assert spot_heading([LEFT, "turn left 30 degrees", RIGHT]) == (0, 30)
    assert spot_heading([RIGHT]) == (0, 345)
    assert spot_heading([LEFT, FORWARD, "Done. turn right 45 degrees"]) == (1, 315)
    assert spot_heading([LEFT, UP, LEFT]) == (1, 15)
    assert spot_heading([FORWARD, UP, LEFT]) == (2, 15)


def test_a_placement_the_next_turn_contradicts_is_followed_once_then_refuted():
    # The head places the river to the left where it is not, and calls it not in view after the turn
    # towards it: the cycle "left, not in view (turn right), left, ..." of a forced stop.
    said = fly(SightTracker(), [(PLACED_LEFT, LEFT), (UNSEEN, LEFT), (UNSEEN, RIGHT), (UNSEEN, RIGHT),
                                (PLACED_LEFT, RIGHT), (UNSEEN, RIGHT)])
    assert said == [PLACED_LEFT,
                    "The river is slightly to your left, about 80 metres away.",  # turned 15 towards it: ~19 degrees
                    UNSEEN,  # still unseen one more turn on: the placement is refuted
                    UNSEEN,
                    UNSEEN,  # back at the refuted heading: the head's placement no longer stands
                    UNSEEN]


def test_a_landmark_the_head_misses_after_a_turn_towards_it_is_kept_in_view():
    said = fly(SightTracker(), [(PLACED_LEFT, LEFT), (UNSEEN, LEFT),
                                ("The river is straight ahead, about 80 metres away.", FORWARD)])
    assert said[1] == "The river is slightly to your left, about 80 metres away."
    assert said[2] == "The river is straight ahead, about 80 metres away."


def test_sentences_that_agree_are_left_as_the_head_wrote_them():
    tracker = SightTracker()
    flight = [(PLACED_LEFT, RIGHT), (UNSEEN, RIGHT),  # turned away: out of view, as the head says
              ("The river is slightly to your right, about 60 metres away.", RIGHT),
              ("The river is to your left, about 60 metres away.", LEFT),  # a place: always the head's
              ("The river is below you.", "stop")]
    assert fly(tracker, flight) == [s for s, _ in flight]
    assert tracker.corrections == 0


def test_a_move_forgets_the_spot():
    said = fly(SightTracker(), [(PLACED_LEFT, LEFT), (UNSEEN, FORWARD), (UNSEEN, LEFT), (UNSEEN, LEFT)])
    assert said[2:] == [UNSEEN, UNSEEN]  # the placement was of the spot before the move


def test_each_landmark_is_tracked_on_its_own():
    said = fly(SightTracker(), [(PLACED_LEFT, LEFT), ("The park is not in view.", LEFT)])
    assert said[1] == "The park is not in view."


def test_a_retried_decision_is_decided_again_as_the_first_time():
    tracker = SightTracker()
    previous = [LEFT]
    tracker.track([], PLACED_LEFT)
    first = tracker.track(previous, UNSEEN)
    assert tracker.track(previous, UNSEEN) == first == "The river is slightly to your left, about 80 metres away."
    assert tracker.corrections == 2


def test_a_new_episode_starts_with_nothing_remembered():
    tracker = SightTracker()
    fly(tracker, [(PLACED_LEFT, LEFT), (UNSEEN, LEFT), (UNSEEN, LEFT)])
    assert fly(tracker, [(PLACED_LEFT, LEFT), (UNSEEN, LEFT)])[1].startswith("The river is slightly to your left")


def test_text_that_is_not_a_sight_sentence_passes_through():
    assert SightTracker().track([LEFT], "The next action is stop.") == "The next action is stop."


def test_a_sight_head_policy_gives_the_model_the_trackers_sentence(tmp_path):
    from tiny_model import fitted_model

    from aeroact_ros.policy import AeroActPolicy
    from aeroact_ros.policy.sight_head import SightHead

    task = "Turn left to face the park."
    model, proc, frames = fitted_model({task: "The park is not in view. The next action is turn left 15 degrees."},
                                       sight=True)
    model.save_pretrained(tmp_path)
    proc.save_pretrained(tmp_path)
    vision = model.config.vision_config
    SightHead(vision.hidden_size, (vision.image_size // vision.patch_size) ** 2, ["red"], ["park"], [80]).save(tmp_path)
    policy = AeroActPolicy(tmp_path)
    heads = iter(["The park is to your left, about 80 metres away.", "The park is not in view."])
    policy.sight_head.read = lambda tokens, name: next(heads)
    assert policy.decide(frames, task).startswith("The park is to your left, about 80 metres away. ")
    assert policy.decide(frames, task, [LEFT]).startswith("The park is slightly to your left, about 80 metres away. ")
    assert policy.tracker.corrections == 1
    assert AeroActPolicy(tmp_path, sight_tracker=False).tracker is None
