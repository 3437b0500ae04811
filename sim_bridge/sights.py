"""What the camera shows of the landmark being flown to, in words: the sight sentences of `data.sight`.

"The river is slightly to your left, about 60 metres away." Where the landmark is comes from its
own pixels in the frame (the renderer's segmentation, as the perception oracle reads it), so a
sentence never says "not in view" of a river that fills the view, nor places a landmark whose
pixels are elsewhere. The spatial QA's geometric test (the landmark's centre in the view, one line
of sight to it) disagreed with the pixels on about a quarter of its "where" answers. How far it is
is the horizontal distance to its nearest edge, the distance the instruction's stand-offs are
stated to, and "below you" means the drone is over it, within `MIDDLE` of its middle. Over it
farther out (a stadium's edge is 23 m from its centre), the sentence says where and how far the
middle is: a rule reading the sentences then flies on to the goal of hovering above it instead of
stopping at the edge (docs/learner.md, "Where the goals are lost").
"""
from __future__ import annotations

import math

import numpy as np

from aeroact_ros.prompts import sight_sentence, where_words
from sim_bridge import instructions as ins
from sim_bridge.episodes import Episode, landmark_rect, rect_anchor, rect_gap, segment_at
from sim_bridge.oracle import named_landmarks, perceive
from sim_bridge.render import Renderer
from sim_bridge.world import Scene

#: A landmark is in view when its pixels cover this share of the frame: at 96 px, 3 of the 2 304
#: points `perceive` reads, about 10 pixels (a distant bridge or tower is; a stray pixel is not).
#: At 0.005 (12 points) a landmark 80 m away was "not in view", and the sight teacher reading the
#: sentences reached SR 35 on val_unseen against 66 (docs/learner.md, "A teacher that sees what
#: the learner sees").
MIN_SHARE = 0.001
MIDDLE = 10.0  # metres from its middle a landmark below the drone is said "below you": half the success radius
_STRIDE = 2  # `perceive` reads every 2nd row and column


def pixel_bearing(renderer: Renderer, scene: Scene, position: np.ndarray, yaw: float, name: str,
                  min_share: float = MIN_SHARE) -> float | None:
    """Bearing in degrees (left positive) of the mean point of `name`'s pixels in the frame at the
    pose, or None when they cover less than `min_share` of it."""
    points = perceive(renderer, scene, position, yaw, [name], reach=0.0, stride=_STRIDE).points.get(name)
    sampled = math.ceil(renderer.camera.width / _STRIDE) * math.ceil(renderer.camera.height / _STRIDE)
    if points is None or len(points) < min_share * sampled:
        return None
    return math.degrees(math.atan2(float(points[:, 1].mean()), float(points[:, 0].mean())))


def sight_text(renderer: Renderer, scene: Scene, position: np.ndarray, yaw: float, name: str,
               min_share: float = MIN_SHARE) -> str:
    """What the frame at the pose shows of the landmark `name` means near `position`: below the
    drone, or where its pixels are in the view (as the spatial QA's `where_answer`) and how far its
    nearest edge is (over it but farther than `MIDDLE` from its middle: how far the middle is, the
    goal of hovering above it), or not in view."""
    found = named_landmarks(scene, position, [name])
    if not found:
        return sight_sentence(name, "not in view")
    lo, hi = landmark_rect(scene, found[0][1])
    metres = rect_gap(lo, hi, position)  # how far its nearest edge is; over it, how far its middle is
    over = metres == 0.0
    if over:  # the middle: the goal of hovering "above" it
        metres = float(np.linalg.norm(rect_anchor(lo, hi, found[0][1].kind == "river", position[:2]) - position[:2]))
    if over and metres <= MIDDLE:
        return sight_sentence(name, "below you")
    bearing = pixel_bearing(renderer, scene, position, yaw, name, min_share)
    if over and bearing is None:  # no pixels place it: still below
        return sight_sentence(name, "below you")
    return sight_sentence(name, where_words(bearing), ins.round_metres(metres))


def episode_sights(renderer: Renderer, scene: Scene, episode: Episode) -> list[str]:
    """`sight_text` at every reference frame, of the landmark of the segment being flown there."""
    return [sight_text(renderer, scene, np.array(p), yaw, segment_at(episode, f).landmark)
            for f, (p, yaw) in enumerate(zip(episode.reference_path, episode.reference_yaw))]
