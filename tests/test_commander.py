"""The blocking client against a real navigator node over loopback DDS."""
from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from conftest import FAST, TalkingPolicy, TextPolicy, make_navigator

from aeroact_ros.commander import Commander, CommanderTimeout

FORWARD = "The next action is move forward 10 units."
STOP = "The next action is stop."


@pytest.fixture
def drone(ros_context: Any) -> Iterator[Any]:
    """(commander, policy factory): a navigator in-process, a 20 Hz camera on the commander's node."""
    from sensor_msgs.msg import Image

    from msg_adapters.image import rgb_to_image

    made: list[Any] = []

    def start(policy: Any, **params: Any) -> Commander:
        nav = make_navigator(ros_context, policy, **{**FAST, "camera_timeout": 5.0, **params})
        commander = Commander(context=ros_context, nodes=[nav])
        camera = commander.node.create_publisher(Image, "camera/image_raw", 10)
        rng = np.random.default_rng(0)
        commander.node.create_timer(0.05, lambda: camera.publish(rgb_to_image(
            rng.integers(0, 255, (32, 48, 3), dtype=np.uint8), commander.node.get_clock().now().to_msg())))
        made.append((commander, nav))
        return commander

    yield start
    for commander, nav in made:
        commander.close()
        nav.destroy_node()


def test_fly_wait_ask_and_progress(drone: Any) -> None:
    c = drone(TalkingPolicy(FORWARD, STOP))
    episode = c.fly("fly forward and stop")
    status = c.wait(timeout=20.0)
    assert status.episode_id == episode == 1 and status.state.value == "STOPPED" and status.counters.decisions == 2
    assert c.actions == [FORWARD, STOP] and c.progress[0]["completed"] == "1 keyframes of 'fly forward and stop'"
    assert c.ask("what is ahead?")["answer"] == "what is ahead? | frame 48x32"


def test_cancel_and_rejection(drone: Any) -> None:
    c = drone(TextPolicy("The next action is move forward 60 units."), linear_speed=2.0)
    c.fly("fly far")
    c.spin_until(lambda: c.feedback().counters.decisions == 1, 10.0, "the first decision")
    status = c.cancel()
    assert status.counters.cancels == 1
    assert c.wait(timeout=5.0).state.value == "ABORTED"
    with pytest.raises(ValueError, match="empty"):
        c.fly("   ")
    with pytest.raises(CommanderTimeout, match="episode 1 to end"):
        c.fly("fly far again")
        c._episode = 1  # waiting for an episode that is over (and not the current one) times out
        c.wait(timeout=0.5)
