"""Shared ROS fixtures: a private DDS domain per test, an rclpy context, node subprocesses.

Every test that touches DDS gets its own ROS_DOMAIN_ID (120-169 by default; a test module can
claim another range with a module-level `ROS_DOMAINS = range(...)`) and
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, in this process and in every subprocess it starts, so
nothing leaves loopback. Each pytest run starts at its own (pid-derived) place in the range, so
two runs on one machine (a developer's and CI's) walk the domains out of step and rarely meet.
"""
from __future__ import annotations

from collections.abc import Sequence

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import pytest

DEFAULT_DOMAINS = range(120, 170)
_domains: dict[range, Iterator[int]] = {}
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def ros_env(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """This test's DDS environment (also applied to os.environ for in-process nodes)."""
    domains = getattr(request.module, "ROS_DOMAINS", DEFAULT_DOMAINS)
    if domains not in _domains:
        start = os.getpid() % len(domains)
        _domains[domains] = itertools.cycle([*domains[start:], *domains[:start]])
    cycle = _domains[domains]
    monkeypatch.setenv("ROS_DOMAIN_ID", str(next(cycle)))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    return dict(os.environ)


@pytest.fixture
def ros_context(ros_env: dict[str, str]) -> Iterator[Any]:
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


def spin_until(executor: Any, done: Callable[[], bool], timeout: float, what: str = "condition") -> None:
    """Spin `executor` until `done()` or fail after `timeout` wall seconds."""
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        executor.spin_once(timeout_sec=0.05)


def ros_args(params: dict[str, Any]) -> list[str]:
    args = ["--ros-args"]
    for name, value in params.items():
        text = json.dumps(value) if isinstance(value, (bool, str)) else repr(value)
        args += ["-p", f"{name}:={text}"]
    return args


class NodeProcess:
    """A node (`python -m module`) in its own process, logging to a file shown on failure."""

    def __init__(self, module: str, params: dict[str, Any], env: dict[str, str], log: Path) -> None:
        self.log = log
        self._file = open(log, "w")
        self.proc = subprocess.Popen([sys.executable, "-m", module, *ros_args(params)], cwd=REPO, env=env,
                                     stdout=self._file, stderr=subprocess.STDOUT)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def output(self) -> str:
        self._file.flush()
        return self.log.read_text()

    def stop(self) -> int:
        if self.alive():
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._file.close()
        return self.proc.returncode


@pytest.fixture
def launch(ros_env: dict[str, str], tmp_path: Path) -> Iterator[Callable[..., NodeProcess]]:
    """launch(module, params) starts a node process in this test's domain; all are stopped after."""
    started: list[NodeProcess] = []

    def start(module: str, params: dict[str, Any]) -> NodeProcess:
        node = NodeProcess(module, params, ros_env, tmp_path / f"{module}.{len(started)}.log")
        started.append(node)
        return node

    yield start
    for node in started:
        node.stop()


class ImagePolicy:
    """A deterministic test policy that really looks at the current frame: it turns towards the
    brighter image half (forward when balanced) after taking off, and says stop after `stop_after` decisions.

    Registered by the tests only (the package has no fake policies); same frames in, same text out.
    """

    def __init__(self, stop_after: int = 8, margin: float = 3.0) -> None:
        self.stop_after = stop_after
        self.margin = margin
        self.calls: list[tuple[int, str]] = []  # (number of frames, text) per decision
        self.reset()

    def reset(self) -> None:
        self.decisions = 0

    def decide(self, frames: list, instruction: str, previous: Sequence[str] = ()) -> str:
        assert frames and instruction
        frame = frames[-1].astype(float)
        half = frame.shape[1] // 2
        balance = frame[:, :half].mean() - frame[:, half:].mean()
        self.decisions += 1
        if self.decisions == 1:
            text = "The next action is ascend 10 units."  # take off: clear of ground clutter
        elif self.decisions > self.stop_after:
            text = "The next action is stop."
        elif balance > self.margin:
            text = "The next action is turn left 30 degrees."
        elif balance < -self.margin:
            text = "The next action is turn right 15 degrees."
        else:
            text = "The next action is move forward 10 units."
        self.calls.append((len(frames), text))
        return text


class TopicProbe:
    """A node that collects what the navigator and the sim publish."""

    def __init__(self, context: Any) -> None:
        from geometry_msgs.msg import TwistStamped
        from rclpy.node import Node
        from std_msgs.msg import String

        from aeroact_ros.interface import LATCHED_QOS

        self.node = Node("probe", context=context)
        self.actions: list[str] = []
        self.cmd_vel: list[tuple[float, float, float, float]] = []
        self.stamped_cmd_vel: list[tuple[float, tuple[float, float, float, float]]] = []  # (header stamp s, cmd)
        self.states: list[dict] = []
        self.answers: list[dict] = []
        self.progress: list[dict] = []
        self.result: dict | None = None
        sub = self.node.create_subscription
        sub(String, "/aeroact/answer", lambda m: self.answers.append(json.loads(m.data)), 100)
        sub(String, "/aeroact/progress", lambda m: self.progress.append(json.loads(m.data)), 100)
        sub(String, "/aeroact/action", lambda m: self.actions.append(m.data), 100)
        sub(String, "/aeroact/state", lambda m: self.states.append(json.loads(m.data)), 100)
        sub(String, "/aeroact/sim/episode", self._on_episode, LATCHED_QOS)
        sub(TwistStamped, "cmd_vel", self._on_cmd_vel, 100)

    def _on_cmd_vel(self, msg: Any) -> None:
        t, v = msg.twist, msg.header.stamp
        self.cmd_vel.append((t.linear.x, t.linear.y, t.linear.z, t.angular.z))
        self.stamped_cmd_vel.append((v.sec + v.nanosec * 1e-9, self.cmd_vel[-1]))

    def _on_episode(self, msg: Any) -> None:
        self.result = json.loads(msg.data)

    @property
    def state(self) -> str:
        return self.states[-1]["state"] if self.states else ""


def make_navigator(context: Any, injected: Any, **params: Any) -> Any:
    """An in-process Navigator with an injected policy and parameter overrides (`policy=` is the
    parameter: the spec whose PROVENANCE.json the node reads)."""
    from rclpy.parameter import Parameter

    from aeroact_ros.navigator import Navigator

    return Navigator(policy=injected, context=context,
                     parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])


def bag_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "aeroact_ros.bag", *args]


FAST = {"control_rate": 50.0, "linear_speed": 25.0, "vertical_speed": 10.0, "yaw_rate_deg": 300.0,
        "max_linear_speed": 30.0, "max_vertical_speed": 10.0, "max_yaw_rate_deg": 300.0, "odom_topic": "",
        "camera_timeout": 0.5, "state_rate": 10.0}


class TextPolicy:
    """Replies with the given texts in turn (the last one repeats)."""

    def __init__(self, *texts: str) -> None:
        self.texts = list(texts)
        self.calls = 0

    def reset(self) -> None:
        self.calls = 0

    def decide(self, frames: list, instruction: str, previous: Sequence[str] = ()) -> str:
        self.calls += 1
        return self.texts[min(self.calls, len(self.texts)) - 1]


class TalkingPolicy(TextPolicy):
    """Scripted decisions; answers and progress reports that show exactly what they were given."""

    def answer(self, frame: np.ndarray, question: str) -> str:
        return f"{question} | frame {frame.shape[1]}x{frame.shape[0]}"

    def progress(self, frames: Sequence[np.ndarray], instruction: str) -> str:
        return f"{len(frames)} keyframes of {instruction!r}"


class Harness:
    """Navigator + probe + a 20 Hz camera and an instruction publisher, on one executor."""

    def __init__(self, context: Any, policy: Any, **params: Any) -> None:
        from rclpy.executors import SingleThreadedExecutor
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import Image
        from std_msgs.msg import Empty, String

        from aeroact_ros.interface import LATCHED_QOS
        from msg_adapters.image import rgb_to_image

        self.nav = make_navigator(context, policy, **{**FAST, **params})
        self.probe = TopicProbe(context)
        node = self.probe.node
        self.camera_on = True
        self.bad_images: list[Any] = []
        self._image_pub = node.create_publisher(Image, "camera/image_raw", 10)
        self._rng = np.random.default_rng(0)

        def publish_frame() -> None:
            if self.bad_images:
                self._image_pub.publish(self.bad_images.pop())
            if self.camera_on:
                frame = self._rng.integers(0, 255, (32, 48, 3), dtype=np.uint8)
                self._image_pub.publish(rgb_to_image(frame, node.get_clock().now().to_msg()))

        node.create_timer(0.05, publish_frame)
        self._instruction = node.create_publisher(String, "/aeroact/instruction", LATCHED_QOS)
        self._cancel = node.create_publisher(Empty, "/aeroact/cancel", 10)
        self._query = node.create_publisher(String, "/aeroact/query", 10)
        self._odom = node.create_publisher(Odometry, "odom", 10)
        self._string, self._empty, self._odometry = String, Empty, Odometry
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.nav)
        self.executor.add_node(node)

    def instruct(self, text: str) -> None:
        """Publish once the navigator listens (the latched topic keeps only the last message)."""
        self.instruct_raw(self._string(data=text))

    def instruct_raw(self, msg: Any) -> None:
        """Publish a String, or serialized CDR bytes (e.g. invalid UTF-8 a typed publisher can't send)."""
        self.until(lambda: self._instruction.get_subscription_count() > 0, "the navigator's subscription")
        self._instruction.publish(msg)

    def publish_odom(self, x: float, y: float, z: float) -> None:
        """One ENU pose (yaw 0) on odom, delivered before returning."""
        self.until(lambda: self._odom.get_subscription_count() > 0, "the navigator's odom subscription")
        msg = self._odometry()
        msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = x, y, z
        msg.pose.pose.orientation.w = 1.0
        self._odom.publish(msg)
        self.until(lambda: self.nav.controller.odom is not None and self.nav.controller.odom.y == y, "the odometry")

    def cancel(self) -> None:
        self._cancel.publish(self._empty())

    def ask(self, question: str) -> None:
        self.until(lambda: self._query.get_subscription_count() > 0, "the navigator's query subscription")
        self._query.publish(self._string(data=question))

    def until(self, done: Any, what: str, timeout: float = 15.0) -> None:
        spin_until(self.executor, done, timeout, what)

    def counters(self) -> dict[str, int]:
        return self.probe.states[-1]["counters"]

    def close(self) -> None:
        self.executor.shutdown()
        self.nav.destroy_node()
        self.probe.node.destroy_node()


@pytest.fixture
def harness(ros_context: Any) -> Iterator[Any]:
    made: list[Harness] = []

    def make(policy: Any, **params: Any) -> Harness:
        made.append(Harness(ros_context, policy, **params))
        return made[-1]

    yield make
    for h in made:
        h.close()


def moving(probe: TopicProbe) -> list[tuple[float, float, float, float]]:
    return [v for v in probe.cmd_vel if any(v)]
