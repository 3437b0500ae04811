"""Ask the drone (/aeroact/query -> /aeroact/answer) and hear its progress (/aeroact/progress):
through real nodes, with exact content from a scripted policy and well-formed output from the
embedded model; plus the desk's use of the one policy thread."""
from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
import pytest
from conftest import TalkingPolicy, TextPolicy

from aeroact_ros.queries import DeskSettings, QueryDesk
from aeroact_ros.worker import DecisionWorker

FORWARD = "The next action is move forward 10 units."


def test_a_question_gets_an_answer_about_the_current_frame(harness: Any) -> None:
    h = harness(TalkingPolicy(FORWARD))
    h.until(lambda: h.nav.controller.frame is not None, "a camera frame")
    h.ask("What colour is the building ahead?")
    h.until(lambda: h.probe.answers, "the answer")
    reply = h.probe.answers[0]
    assert reply["answer"] == "What colour is the building ahead? | frame 48x32"
    assert reply["question"] == "What colour is the building ahead?"
    assert reply["frame_stamp"] > 0 and reply["latency_ms"] >= 0 and "refused" not in reply
    h.until(lambda: h.probe.states and h.counters()["queries_answered"] == 1, "the counter")


def test_questions_are_refused_with_a_reason(harness: Any) -> None:
    h = harness(TalkingPolicy(FORWARD), query_min_period=30.0, query_max_frame_age=0.3)
    h.until(lambda: h.nav.controller.frame is not None, "a camera frame")
    h.ask("Where is the red tower?")
    h.until(lambda: h.probe.answers, "the first answer")
    h.ask("And now?")
    h.ask("   ")
    h.until(lambda: len(h.probe.answers) == 3, "two refusals")
    assert "rate limited" in h.probe.answers[1]["refused"] and "empty" in h.probe.answers[2]["refused"]
    h.camera_on = False
    h.nav._desk._last_query = -1e9  # past the rate limit: the stale frame is what refuses now
    time.sleep(0.5)
    h.ask("Where is the red tower?")
    h.until(lambda: len(h.probe.answers) == 4, "the stale-frame refusal")
    assert "no camera frame in the last 0.3 s" in h.probe.answers[3]["refused"]
    h.until(lambda: h.probe.states and h.counters()["queries_refused"] == 3, "the counter")


def test_queries_off_and_a_policy_that_cannot_answer(harness: Any) -> None:
    off = harness(TalkingPolicy(FORWARD), queries_enabled=False)
    off.until(lambda: off.nav.controller.frame is not None, "a camera frame")
    off.ask("What is ahead?")
    off.until(lambda: off.probe.answers, "the refusal")
    assert "queries are off" in off.probe.answers[0]["refused"]
    mute = harness(TextPolicy(FORWARD))
    mute.until(lambda: mute.nav.controller.frame is not None, "a camera frame")
    mute.ask("What is ahead?")
    mute.until(lambda: mute.probe.answers, "the refusal")
    assert "cannot answer" in mute.probe.answers[-1]["refused"]


def test_progress_after_each_decision(harness: Any) -> None:
    h = harness(TalkingPolicy(FORWARD, FORWARD, "The next action is stop."))
    h.instruct("fly forward twice and stop")
    h.until(lambda: h.probe.state == "STOPPED" and len(h.probe.progress) == 2, "two progress reports")
    first, second = h.probe.progress
    assert first["completed"] == "1 keyframes of 'fly forward twice and stop'" and first["episode_step"] == 0
    assert second["completed"].startswith("2 keyframes") and second["episode_step"] == 2
    assert first["episode_id"] == second["episode_id"] == 1
    quiet = harness(TalkingPolicy("The next action is stop."), progress_enabled=False)
    quiet.instruct("stop")
    quiet.until(lambda: quiet.probe.state == "STOPPED", "the stop")
    time.sleep(0.3)
    assert not quiet.probe.progress


def test_the_embedded_model_answers_and_reports_through_the_node(harness: Any) -> None:
    from aeroact_ros.policy import load_policy

    h = harness(load_policy("embedded"), camera_timeout=5.0)
    h.until(lambda: h.nav.controller.frame is not None, "a camera frame")
    h.ask("What is straight ahead of you?")
    h.until(lambda: h.probe.answers, "the answer", timeout=60.0)
    reply = h.probe.answers[0]
    assert "refused" not in reply and isinstance(reply["answer"], str) and reply["answer"]
    h.instruct("Take off and fly to the red tower.")
    h.until(lambda: h.probe.progress, "a progress report", timeout=60.0)
    assert isinstance(h.probe.progress[0]["completed"], str) and h.probe.progress[0]["keyframes"] == 1


def test_navigation_goes_first_and_waits_for_at_most_one_side_call() -> None:
    worker = DecisionWorker()
    gate = threading.Event()
    desk = QueryDesk(DeskSettings(query_min_period=0.0), TalkingPolicy(FORWARD))
    frame = np.zeros((4, 6, 3), np.uint8)
    decision = worker.submit(gate.wait, 5.0)  # a decision holds the thread
    assert desk.ask("What is ahead?", 10.0, frame, 9.9) is None
    desk.dispatch(worker)
    assert desk.collect(worker, 10.0) is None  # not started: the decision runs
    gate.set()
    decision.done.wait(5.0)
    worker.take()
    desk.dispatch(worker)  # the thread is free: the question goes now
    deadline = time.monotonic() + 5.0
    while (reply := desk.collect(worker, 10.5)) is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert reply == ("answer", {"question": "What is ahead?", "frame_stamp": 9.9, "latency_ms": 500.0,
                                "stamp": 10.5, "answer": "What is ahead? | frame 6x4"})
    assert desk.ask("Again?", 11.0, frame, 10.9) is None and desk.ask("Twice?", 11.0, frame, 10.9)["refused"].startswith("busy")
    worker.shutdown()


@pytest.mark.parametrize("question", [None, 42, "x" * 501])
def test_bad_questions_are_refused(question: Any) -> None:
    desk = QueryDesk(DeskSettings(), TalkingPolicy(FORWARD))
    reply = desk.ask(question, 1.0, np.zeros((2, 2, 3), np.uint8), 1.0)
    assert reply is not None and reply["refused"] and desk.refused == 1


def test_a_policy_with_only_the_base_class_methods_is_refused_at_once_and_sends_no_progress() -> None:
    from aeroact_ros.policy import load_policy

    desk = QueryDesk(DeskSettings(query_min_period=0.0), load_policy("random", seed=0))
    reply = desk.ask("What is ahead?", 1.0, np.zeros((2, 2, 3), np.uint8), 1.0)
    assert reply is not None and "RandomPolicy cannot answer" in reply["refused"]
    desk.report_progress([np.zeros((2, 2, 3), np.uint8)], "go", 1, 0, 1.0)
    assert desk._progress is None  # nothing queued for the policy thread
