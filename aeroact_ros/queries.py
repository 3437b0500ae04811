"""Questions about the view (`/aeroact/query` -> `/aeroact/answer`) and progress reports
(`/aeroact/progress`), run on the navigator's one policy thread without starving navigation.

The model learnt both as AeroAct's auxiliary tasks: spatial perception (a question about the
current frame) and trajectory reasoning (which sub-instruction the keyframes have completed).
Navigation has priority: the node submits its decision first in each control tick and the desk
only uses the thread when it is idle afterwards, so a decision waits for at most one side call,
which costs about one decision. Pure Python, no rclpy: the node publishes what `collect` returns.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from aeroact_ros.policy import Policy
from aeroact_ros.prompts import PromptError, clean_text
from aeroact_ros.worker import Call, DecisionWorker


@dataclass(frozen=True)
class DeskSettings:
    """Node parameters of the desk (docs/ros.md); periods and ages in node-clock seconds."""

    queries: bool = True
    query_min_period: float = 1.0  # queries closer together than this are refused
    query_max_frame_age: float = 1.0  # refuse when the newest frame is older than this
    max_question_chars: int = 500
    progress: bool = True
    progress_min_period: float = 0.0  # 0: a report after every decision


def _implements(policy: Any, method: str) -> bool:
    """Whether `policy` really has `method`: not at all, or only `Policy`'s default (which raises
    NotImplementedError), is no."""
    own = getattr(type(policy), method, None)
    return callable(own) and own is not getattr(Policy, method)


@dataclass
class _Job:
    kind: str  # "answer" | "progress"
    payload: dict[str, Any]  # what the published JSON starts with
    fn: Callable[..., str]
    args: tuple[Any, ...]
    asked_at: float


class QueryDesk:
    """Accepts queries and progress requests, runs them when the policy thread is free, and
    turns their results (or refusals) into the JSON messages of `/aeroact/answer` and `/aeroact/progress`."""

    def __init__(self, settings: DeskSettings, policy: Any) -> None:
        self.settings = settings
        self.policy = policy
        self._query: _Job | None = None  # waiting for the thread
        self._progress: _Job | None = None  # waiting; a newer report replaces it
        self._running: tuple[_Job, Call] | None = None
        self._last_query = -float("inf")
        self._last_progress = -float("inf")
        self.answered = self.refused = self.reports = 0

    def ask(self, question: Any, now: float, frame: np.ndarray | None, frame_stamp: float) -> dict[str, Any] | None:
        """Queue a question about the newest frame; a refusal message (to publish now) or None."""
        refusal, text = self._query_refusal(question, now, frame, frame_stamp)
        if refusal:
            self.refused += 1
            return {"question": question if isinstance(question, str) else repr(question), "refused": refusal,
                    "stamp": now}
        self._last_query = now
        self._query = _Job("answer", {"question": text, "frame_stamp": frame_stamp},
                           self.policy.answer, (frame, text), now)
        return None

    def _query_refusal(self, question: Any, now: float, frame: np.ndarray | None,
                       frame_stamp: float) -> tuple[str, str]:
        """(why the question is refused, "") or ("", the cleaned question)."""
        s = self.settings
        if not s.queries:
            return "queries are off (parameter queries_enabled)", ""
        if not _implements(self.policy, "answer"):
            return f"policy {type(self.policy).__name__} cannot answer questions", ""
        try:
            text = clean_text(question, "question", s.max_question_chars)
        except PromptError as exc:
            return str(exc), ""
        if self._query is not None or (self._running is not None and self._running[0].kind == "answer"):
            return "busy: the previous question is not answered yet", ""
        if now - self._last_query < s.query_min_period:
            return f"rate limited: at most one question per {s.query_min_period:g} s (query_min_period)", ""
        if frame is None or now - frame_stamp > s.query_max_frame_age:
            return f"no camera frame in the last {s.query_max_frame_age:g} s (query_max_frame_age)", ""
        return "", text

    def report_progress(self, frames: Sequence[np.ndarray], instruction: str, episode_id: int, step: int,
                        now: float) -> None:
        """After a decision at primitive step `step`: which part of the instruction the keyframes
        it saw have completed."""
        s = self.settings
        if not s.progress or not _implements(self.policy, "progress"):
            return
        if now - self._last_progress < s.progress_min_period:
            return
        self._last_progress = now
        self._progress = _Job("progress", {"episode_id": episode_id, "episode_step": step, "keyframes": len(frames)},
                              self.policy.progress, (list(frames), instruction), now)

    def drop_progress(self) -> None:
        """A new episode: a report about the old one is no longer wanted."""
        self._progress = None

    def dispatch(self, worker: DecisionWorker) -> None:
        """Start the next waiting job (question first) if the policy thread is free."""
        if self._running is not None or worker.busy:
            return
        job = self._query or self._progress
        if job is None:
            return
        call = worker.submit(job.fn, *job.args)
        if call is None:
            return
        if job is self._query:
            self._query = None
        else:
            self._progress = None
        self._running = (job, call)

    def collect(self, worker: DecisionWorker, now: float) -> tuple[str, dict[str, Any]] | None:
        """("answer" | "progress", message) once the running job has finished, else None."""
        if self._running is None:
            return None
        job, call = self._running
        if call.abandoned:  # the navigator gave up on the thread (decision timeout): drop it
            self._running = None
            return job.kind, {**job.payload, "refused": "abandoned: the policy thread timed out", "stamp": now}
        if not call.done.is_set():
            return None
        worker.take()
        self._running = None
        message = {**job.payload, "latency_ms": round(1000.0 * (now - job.asked_at), 1), "stamp": now}
        if call.error is not None:
            self.refused += job.kind == "answer"
            return job.kind, {**message, "refused": f"policy error: {type(call.error).__name__}: {call.error}"}
        text = call.value if isinstance(call.value, str) else repr(call.value)
        if job.kind == "answer":
            self.answered += 1
            return job.kind, {**message, "answer": text.strip()}
        self.reports += 1
        return job.kind, {**message, "completed": text.strip()}
