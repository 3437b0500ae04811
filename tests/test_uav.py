"""Kinematic UAV: primitives, velocity integration, swept collision."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from aeroact_ros.actions import ACTION_SPACES, Primitive
from sim_bridge.uav import UAV, UAVError, UAVState, wrap_angle
from sim_bridge.world import Box, Scene

AV = ACTION_SPACES["aerialvln"]


def scene(*boxes: Box) -> Scene:
    return Scene(0, (-500.0, -500.0, 500.0, 500.0), list(boxes), [], [])


def uav_at(x=0.0, y=0.0, z=10.0, yaw=0.0, world=None, radius=1.0) -> UAV:
    return UAV(world or scene(), UAVState(np.array([x, y, z]), yaw), radius)


@pytest.mark.parametrize("name, yaw, delta", [
    ("forward", 0.0, (5, 0, 0)),
    ("forward", math.pi / 2, (0, 5, 0)),
    ("left", 0.0, (0, 5, 0)),
    ("right", 0.0, (0, -5, 0)),
    ("left", math.pi / 2, (-5, 0, 0)),
    ("ascend", 1.0, (0, 0, 2)),
    ("descend", 1.0, (0, 0, -2)),
])
def test_translations_follow_heading(name, yaw, delta):
    uav = uav_at(yaw=yaw)
    assert uav.apply(AV.primitive(name)) is False
    np.testing.assert_allclose(uav.state.position, np.array([0, 0, 10]) + delta, atol=1e-9)


def test_turns_are_ccw_positive_and_wrap():
    uav = uav_at(yaw=math.radians(175))
    uav.apply(AV.primitive("turn_left"))
    assert math.isclose(uav.state.yaw, math.radians(-170), abs_tol=1e-9)
    uav.apply(AV.primitive("turn_right"))
    uav.apply(AV.primitive("turn_right"))
    assert math.isclose(uav.state.yaw, math.radians(160), abs_tol=1e-9)
    np.testing.assert_allclose(uav.state.position, [0, 0, 10])


def test_forward_step_cannot_tunnel_through_thin_tower():
    tower = Box((3.0, 0.0), (0.4, 0.4), 0.0, 100.0, "red", "tower", "thin")
    uav = uav_at(world=scene(tower))
    assert uav.apply(AV.primitive("forward")) is True
    assert uav.collided
    assert uav.state.position[0] <= 3.0 - 0.2 - 1.0 + 1e-9  # stopped before touching it


def test_collision_ends_the_flight():
    uav = uav_at(z=2.5)
    assert uav.apply(AV.primitive("descend")) is True  # ground at z <= radius
    frozen = uav.state.copy()
    assert uav.apply(AV.primitive("ascend")) is True
    assert uav.integrate((1.0, 0.0, 1.0), 0.3, 1.0) is True
    np.testing.assert_allclose(uav.state.position, frozen.position)


def test_radius_is_configurable():
    wall = Box((0.0, 4.2), (20.0, 1.0), 0.0, 50.0, "grey", "building")  # y from 3.7
    assert uav_at(world=scene(wall), radius=0.5).apply(Primitive("left", 2.5)) is False
    assert uav_at(world=scene(wall), radius=1.5).apply(Primitive("left", 2.5)) is True


def test_integrate_straight_and_arc():
    uav = uav_at()
    uav.integrate((2.0, 0.0, 0.5), 0.0, 1.5)
    np.testing.assert_allclose(uav.state.position, [3.0, 0.0, 10.75], atol=1e-9)
    arc = uav_at()
    arc.integrate((1.0, 0.0, 0.0), math.pi / 2, 1.0)  # quarter circle of radius 2/pi
    np.testing.assert_allclose(arc.state.position[:2], [2 / math.pi, 2 / math.pi], atol=1e-3)
    assert math.isclose(arc.state.yaw, math.pi / 2, abs_tol=1e-9)


def test_integrate_detects_collision_mid_motion():
    wall = Box((10.0, 0.0), (1.0, 40.0), 0.0, 50.0, "grey", "building")
    uav = uav_at(world=scene(wall))
    assert uav.integrate((5.0, 0.0, 0.0), 0.0, 4.0) is True
    assert uav.state.position[0] < 10.0 - 0.5 - 1.0 + 1e-9


@pytest.mark.parametrize("bad", [Primitive("forward", float("nan")), Primitive("forward", -1.0), Primitive("jump", 1.0)])
def test_bad_primitives_raise(bad):
    with pytest.raises(UAVError):
        uav_at().apply(bad)


def test_bad_velocity_commands_raise():
    with pytest.raises(UAVError):
        uav_at().integrate((float("inf"), 0, 0), 0.0, 0.1)
    with pytest.raises(UAVError):
        uav_at().integrate((1, 0, 0), 0.0, -0.1)
    with pytest.raises(UAVError):
        UAV(scene(), UAVState(), radius=0.0)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.sampled_from(["forward", "left", "right", "ascend", "turn_left", "turn_right"]), max_size=12),
       st.floats(-math.pi, math.pi))
def test_primitives_then_their_inverses_return_home(names, yaw):
    inverse = {"forward": None, "left": "right", "right": "left", "ascend": "descend",
               "turn_left": "turn_right", "turn_right": "turn_left"}
    uav = uav_at(z=60.0, yaw=yaw)
    start = uav.state.copy()
    names = [n for n in names if inverse[n]]
    for n in names:
        uav.apply(AV.primitive(n))
    for n in reversed(names):
        uav.apply(AV.primitive(inverse[n]))
    np.testing.assert_allclose(uav.state.position, start.position, atol=1e-6)
    assert abs(wrap_angle(uav.state.yaw - start.yaw)) < 1e-9
