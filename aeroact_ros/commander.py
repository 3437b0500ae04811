"""A small blocking client of a running navigator, in the style of nav2_simple_commander:

    from aeroact_ros.commander import Commander

    with Commander() as drone:
        drone.fly("take off, climb about 20 metres and fly to the red tower")
        status = drone.wait(timeout=300.0)        # a NavigatorStatus: STOPPED or ABORTED, and why
        print(status.state, status.reason, status.counters.decisions)
        print(drone.ask("where is the red tower?"))  # the /aeroact/answer JSON, as a dict

It owns one node and one executor; `nodes=` adds in-process nodes (a Navigator) to that executor,
so one thread spins everything. Nothing here flies on its own: it publishes the instruction,
the cancel and questions, and reads `/aeroact/state`, `/aeroact/action`, `/aeroact/answer` and
`/aeroact/progress` (docs/ros.md).
"""
from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable
from typing import Any

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import Empty, String

from aeroact_ros.interface import ACTION, ANSWER, CANCEL, INSTRUCTION, LATCHED_QOS, PROGRESS, QUERY, STATE
from aeroact_ros.state import NavigatorStatus


class CommanderTimeout(TimeoutError):
    """The navigator did not get there in time; the message says what was awaited and the last state."""


class Commander:
    """Instruct, watch, cancel and question a navigator over ROS."""

    def __init__(self, context: Any = None, nodes: Iterable[Node] = (), name: str = "aeroact_commander") -> None:
        self._own_context = context is None and not rclpy.ok()
        if self._own_context:
            rclpy.init()
        self.node = Node(name, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        for node in (self.node, *nodes):
            self.executor.add_node(node)
        self.states: list[NavigatorStatus] = []
        self.actions: list[str] = []
        self.answers: list[dict[str, Any]] = []
        self.progress: list[dict[str, Any]] = []
        sub = self.node.create_subscription
        sub(String, STATE, lambda m: self.states.append(NavigatorStatus.from_json(m.data)), 100)
        sub(String, ACTION, lambda m: self.actions.append(m.data), 100)
        sub(String, ANSWER, lambda m: self.answers.append(json.loads(m.data)), 100)
        sub(String, PROGRESS, lambda m: self.progress.append(json.loads(m.data)), 100)
        # Latched: a navigator that starts after `fly` still gets the instruction.
        self._instruction = self.node.create_publisher(String, INSTRUCTION, LATCHED_QOS)
        self._cancel = self.node.create_publisher(Empty, CANCEL, 10)
        self._query = self.node.create_publisher(String, QUERY, 10)
        self._episode = 0  # the episode `fly` started

    # ---------------------------------------------------------------- waiting

    def spin(self, seconds: float) -> None:
        """Process callbacks for `seconds` (wall)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    def spin_until(self, done: Callable[[], bool], timeout: float, what: str) -> None:
        """Spin until `done()`; CommanderTimeout after `timeout` wall seconds."""
        deadline = time.monotonic() + timeout
        while not done():
            if time.monotonic() > deadline:
                last = self.feedback()
                shown = f"{last.state.value} {last.reason!r}" if last else "no state received"
                raise CommanderTimeout(f"waited {timeout:g} s for {what}; navigator: {shown}")
            self.executor.spin_once(timeout_sec=0.05)

    def wait_for_navigator(self, timeout: float = 60.0) -> NavigatorStatus:
        """Block until a navigator publishes its state (it is up, its model loaded)."""
        self.spin_until(lambda: bool(self.states), timeout, "a navigator on " + STATE)
        return self.states[-1]

    # ---------------------------------------------------------------- commands

    def fly(self, instruction: str, timeout: float = 60.0) -> int:
        """Send `instruction` and block until the navigator has started it; returns its episode id."""
        before = self.wait_for_navigator(timeout)
        previous, rejected = before.episode_id, before.counters.rejected_instructions
        self.spin_until(lambda: self._instruction.get_subscription_count() > 0, timeout, "the instruction subscription")
        self._instruction.publish(String(data=instruction))
        self.spin_until(lambda: self.states[-1].episode_id > previous
                        or self.states[-1].counters.rejected_instructions > rejected, timeout, "the episode to start")
        status = self.states[-1]
        if status.episode_id <= previous:
            raise ValueError(f"the navigator rejected the instruction: {status.last_rejection}")
        self._episode = status.episode_id
        return self._episode

    def wait(self, timeout: float) -> NavigatorStatus:
        """Block until the episode `fly` started has ended (STOPPED / ABORTED); its final status."""
        self.spin_until(lambda: (s := self.feedback()) is not None and s.episode_id == self._episode and s.terminal,
                        timeout, f"episode {self._episode} to end")
        final = self.states[-1]
        # Topics are not ordered with each other: let the model texts behind the final state arrive.
        c = final.counters
        texts = c.decisions + c.parse_failures + c.geofence_refusals
        deadline = time.monotonic() + 1.0
        while len(self.actions) < texts and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
        return final

    def cancel(self, timeout: float = 10.0) -> NavigatorStatus:
        """Stop the current episode (zero velocity at once); its status after the cancel."""
        before = self.wait_for_navigator(timeout).counters.cancels
        self._cancel.publish(Empty())
        self.spin_until(lambda: self.states[-1].counters.cancels > before or self.states[-1].terminal, timeout,
                        "the cancel")
        return self.states[-1]

    def feedback(self) -> NavigatorStatus | None:
        """The navigator's latest status (None before the first); call `spin` to refresh it."""
        return self.states[-1] if self.states else None

    def ask(self, question: str, timeout: float = 30.0) -> dict[str, Any]:
        """Ask about the current view; the `/aeroact/answer` message (with "answer" or "refused")."""
        self.spin_until(lambda: self._query.get_subscription_count() > 0, timeout, "the query subscription")
        seen = len(self.answers)
        self._query.publish(String(data=question))
        self.spin_until(lambda: len(self.answers) > seen, timeout, "the answer")
        return self.answers[seen]

    # ---------------------------------------------------------------- lifetime

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        if self._own_context:
            rclpy.try_shutdown()

    def __enter__(self) -> Commander:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
