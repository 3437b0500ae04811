import math

import numpy as np

from sim_bridge.episodes import episode_from_id, generate_episodes, landmark_rect, local_landmarks, scene_for, target_point
from sim_bridge.export import renderer_for
from sim_bridge.sights import episode_sights, pixel_bearing, sight_text


def _tower_case():
    """An episode's scene, a tower near its start, and a pose 30 m beyond its +x edge, level with it."""
    ep = generate_episodes("train", 1, 2028)[0]
    scene = scene_for(ep.scene_seed)
    lm = next(lm for lm in local_landmarks(scene, np.array(ep.start_position)[:2]) if lm.kind == "tower")
    lo, hi = landmark_rect(scene, lm)
    seen = np.array([hi[0] + 30.0, (lo[1] + hi[1]) / 2, 0.0])
    seen[2] = target_point(scene, lm, seen[:2])[2]
    return ep, scene, lm, (lo, hi), seen


def test_sight_text_reads_where_from_the_landmarks_pixels_and_how_far_its_edge_is():
    ep, scene, lm, (lo, hi), seen = _tower_case()
    renderer = renderer_for(ep.scene_seed, 96)
    name = lm.name
    assert sight_text(renderer, scene, np.array([*(lo + hi) / 2, 130.0]), 0.0, name).endswith(" is below you.")
    assert sight_text(renderer, scene, seen, math.pi, name).endswith(" is straight ahead, about 30 metres away.")
    assert sight_text(renderer, scene, seen, 0.0, name).endswith(" is not in view.")  # it is behind
    # Turned 30 degrees to the right of it, its pixels are on the left of the frame.
    assert abs(pixel_bearing(renderer, scene, seen, math.pi - math.radians(30), name) - 30.0) < 8.0
    assert sight_text(renderer, scene, seen, math.pi - math.radians(30), name).endswith(" is to your left, about 30 metres away.")
    assert sight_text(renderer, scene, seen, math.pi, "the golden pagoda") == "The golden pagoda is not in view."


def test_episode_sights_name_each_frames_segment_landmark():
    ep = generate_episodes("train", 1, 2028)[0]
    sights = episode_sights(renderer_for(ep.scene_seed, 32), scene_for(ep.scene_seed), ep)
    assert len(sights) == len(ep.actions)
    for sub in ep.sub_instructions:
        name = sub.landmark[:1].upper() + sub.landmark[1:]
        assert all(s.startswith(name + " is ") for s in sights[sub.start:sub.end])


def test_over_a_wide_landmark_the_sight_says_below_you_only_near_its_middle():
    # val_unseen-0-00003's purple stadium fills x 73..119, y -119..-73: its edge is 23 m from its
    # centre, the goal of "fly over the purple stadium and stop there", past the success radius.
    ep = episode_from_id("val_unseen-0-00003")
    scene, renderer = scene_for(ep.scene_seed), renderer_for(ep.scene_seed, 96)
    name = "the purple stadium"
    over_edge = np.array([76.0, -96.0, 25.0])  # over its west stand, the centre 20 m east
    assert sight_text(renderer, scene, over_edge, 0.0, name) == "The purple stadium is straight ahead, about 20 metres away."
    assert sight_text(renderer, scene, np.array([90.0, -96.0, 25.0]), 0.0, name) == "The purple stadium is below you."
    assert sight_text(renderer, scene, np.array([60.0, -96.0, 25.0]), 0.0, name).endswith(" about 15 metres away.")  # its edge
