"""One background thread for policy calls, so a hung model can never pile up threads.

The navigator's control timer must never wait on inference, and a call that overruns
`decision_timeout` cannot be killed (Python threads cannot be interrupted). So: exactly one
daemon thread runs calls one at a time; a call the caller gives up on is *abandoned* — its
result is discarded and counted as late when it finally returns — and no new call is accepted
until the thread is free again. Nothing queues behind a hung call, and process exit never
waits on it (daemon thread). Pure Python, no rclpy. `ThreadDecider` and `InlineDecider` are the
two ways `episode.EpisodeController` gets its decisions: on this thread (the node) or at once.
"""
from __future__ import annotations

import queue
import threading
from dataclasses import dataclass, field
from typing import Any, Callable


@dataclass
class Call:
    """One submitted call; `done` is set once `value` or `error` is filled in."""

    fn: Callable[..., Any]
    args: tuple[Any, ...]
    done: threading.Event = field(default_factory=threading.Event)
    value: Any = None
    error: BaseException | None = None
    abandoned: bool = False

    def run(self) -> None:
        try:
            self.value = self.fn(*self.args)
        except BaseException as exc:  # noqa: BLE001 - the caller decides; the thread must survive anything
            self.error = exc
        self.done.set()


class DecisionWorker:
    """Runs at most one call at a time on a single daemon thread.

    `submit` returns the `Call`, or None while the thread is still busy (with an abandoned call,
    or with a call not yet collected). `abandon` gives up on the current call. `late_results`
    counts abandoned calls that returned after all (their results were thrown away).
    """

    def __init__(self, name: str = "aeroact-policy") -> None:
        self._late = 0
        self._current: Call | None = None  # the call whose result is wanted
        self._abandoned: Call | None = None  # a call given up on that is still running
        self._jobs: queue.Queue[Call | None] = queue.Queue(maxsize=1)
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while (call := self._jobs.get()) is not None:
            call.run()

    @property
    def busy(self) -> bool:
        """True while a call occupies the thread (abandoned or not yet finished)."""
        self._reap()
        return self._abandoned is not None or (self._current is not None and not self._current.done.is_set())

    @property
    def late_results(self) -> int:
        self._reap()
        return self._late

    def submit(self, fn: Callable[..., Any], *args: Any) -> Call | None:
        """Start `fn(*args)` on the thread, or return None when it is busy (nothing is queued)."""
        if self.busy:
            return None
        self._current = Call(fn, args)
        self._jobs.put_nowait(self._current)  # cannot block: the thread is idle and the queue empty
        return self._current

    def take(self) -> Call | None:
        """The finished current call (and forget it), or None while it runs / when there is none."""
        call = self._current
        if call is None or not call.done.is_set():
            return None
        self._current = None
        return call

    def abandon(self) -> None:
        """Give up on the current call: a running one is discarded when it returns."""
        call, self._current = self._current, None
        if call is not None and not call.done.is_set():
            call.abandoned = True
            self._abandoned = call
        self._reap()

    def _reap(self) -> None:
        if self._abandoned is not None and self._abandoned.done.is_set():
            self._abandoned = None
            self._late += 1

    def shutdown(self) -> None:
        """Stop the thread after the running call (without waiting for it)."""
        self.abandon()
        try:
            self._jobs.put_nowait(None)
        except queue.Full:  # a call is queued/running; the daemon thread dies with the process
            pass


def _decide(policy: Any, frames: list, instruction: str, previous: list[str], reset: bool) -> Any:
    """On the caller's thread or the worker's: reset and decide can never overlap."""
    if reset:
        policy.reset()
    return policy.decide(frames, instruction, previous)


class ThreadDecider:
    """`episode.Decider` on the node's policy thread, which the query desk shares: it only ever
    takes or abandons its own call."""

    def __init__(self, worker: DecisionWorker, policy: Any) -> None:
        self.worker, self.policy = worker, policy
        self._call: Call | None = None

    @property
    def late_results(self) -> int:
        return self.worker.late_results

    def submit(self, frames: list, instruction: str, previous: list[str], reset: bool) -> bool:
        self._call = self.worker.submit(_decide, self.policy, frames, instruction, previous, reset)
        return self._call is not None

    def poll(self) -> Call | None:
        call = self._call
        if call is None or not call.done.is_set():
            return None
        self.worker.take()
        self._call = None
        return call

    def abandon(self) -> None:
        if self._call is not None:
            self.worker.abandon()
            self._call = None


class InlineDecider:
    """`episode.Decider` that decides at once, on the caller's thread (evaluation, DAgger)."""

    late_results = 0

    def __init__(self, policy: Any) -> None:
        self.policy = policy
        self._done: Call | None = None

    def submit(self, frames: list, instruction: str, previous: list[str], reset: bool) -> bool:
        self._done = Call(_decide, (self.policy, frames, instruction, previous, reset))
        self._done.run()
        return True

    def poll(self) -> Call | None:
        call, self._done = self._done, None
        return call

    def abandon(self) -> None:
        self._done = None
