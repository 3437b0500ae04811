"""One background thread for policy calls, so a hung model can never pile up threads.

The navigator's control timer must never wait on inference, and a call that overruns
`decision_timeout` cannot be killed (Python threads cannot be interrupted). So: exactly one
daemon thread runs calls one at a time; a call the caller gives up on is *abandoned* — its
result is discarded and counted as late when it finally returns — and no new call is accepted
until the thread is free again. Nothing queues behind a hung call, and process exit never
waits on it (daemon thread). Pure Python, no rclpy.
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
