"""Perception oracle: the benchmark's upper bound for a camera policy (`load_policy("perception-oracle")`).

It decides from what the current frame shows and from what it has done, never from the route:
- the frame, read perfectly: which pixels show each landmark the instruction names (exact
  segmentation) and how far away they are (the depth layer), and whether something is within a
  forward step ahead;
- its own state: the altimeter and compass at take-off, then dead reckoning of the primitives it
  has chosen (exact, as they run open loop);
- the instruction as `Episode.sub_instructions[*].spec`: what each segment's text states (the
  climb, the turn side, the landmark, the stated stand-off or distance), i.e. perfect parsing.

Each segment is flown like the planner's expert, but to a waypoint rebuilt at every decision from
the landmark's extent *as seen so far* (`episodes.leg_waypoint` on the seen rectangle). If this
policy cannot reach the goals, the episodes cannot be solved from the camera and the fault is the
benchmark's, not the learner's.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from aeroact_ros.actions import ACTION_SPACES, action_text
from aeroact_ros.policy import Policy
from sim_bridge.episodes import HFOV_DEG, ROOF_MARGIN, RADIUS, Episode, leg_waypoint, local_landmarks, rect_anchor
from sim_bridge.expert import greedy_action, tolerances
from sim_bridge.render import Renderer, RenderLayers
from sim_bridge.uav import UAV, NoObstacles, UAVState
from sim_bridge.world import Landmark, Scene

_FAR = 1e9  # the river's seen rectangle is unbounded along it: its ends are rarely in view


@dataclass(frozen=True)
class Sight:
    """What one frame shows: body-frame (forward, left, up) points of each named landmark's
    pixels, whether an obstacle is within a forward step ahead, and how far a forward move can fly
    (`corridor_distance`: the training labels of the clearance head)."""

    points: dict[str, np.ndarray]
    blocked: bool
    clear: float = math.inf


def _in_patches(scene: Scene, lm: Landmark, xy: np.ndarray) -> np.ndarray:
    inside = np.zeros(len(xy), bool)
    for i in lm.patch_ids:
        p = scene.patches[i]
        inside |= (p.xmin <= xy[:, 0]) & (xy[:, 0] <= p.xmax) & (p.ymin <= xy[:, 1]) & (xy[:, 1] <= p.ymax)
    return inside


def perceive(renderer: Renderer, scene: Scene, position: np.ndarray, yaw: float, names: Sequence[str],
             reach: float, stride: int = 2, grid: int = 0, cover: float = 0.5,
             layers: RenderLayers | None = None) -> Sight:
    """Read the frame at the camera pose: the pose only renders the view, it is not returned
    (`layers`: that frame's layers, when the caller has rendered them already).

    `grid` > 0 reads it as a vision tower's patch tokens can at best: grid x grid cells, each one
    point of the surface that fills most of it, and one point of each named landmark that covers at
    least `cover` of it (`_pooled`; 0: any pixel), on the cell centre's ray."""
    layers = renderer.render_layers(position, yaw) if layers is None else layers
    h, w = layers.depth.shape
    sampled = (np.arange(h)[:, None] % stride == 0) & (np.arange(w)[None] % stride == 0)
    keep = sampled & np.isfinite(layers.depth)
    depth = layers.depth[keep]
    ids = layers.box_index[keep]
    rays = renderer.ray_directions(yaw)[keep.ravel()]
    offset = depth[:, None] * rays  # ENU, camera to pixel point
    masks = {}
    for name, lm in named_landmarks(scene, position, names):
        mask = np.isin(ids, lm.box_ids)
        if lm.patch_ids:
            ground = ids == -1
            mask[ground] |= _in_patches(scene, lm, position[:2] + offset[ground, :2])
        masks[name] = mask
    if grid > 0:
        cells = (np.arange(h)[:, None] * grid // h) * grid + np.arange(w)[None] * grid // w
        return sight_of(*_pooled(depth, masks, cells[keep], np.bincount(cells[sampled], minlength=grid * grid), cover,
                                 cell_rays(grid, renderer.camera.hfov_deg)), reach)
    body = _to_body(offset, yaw)
    return sight_of(body, {name: body[mask] for name, mask in masks.items()}, reach)


def _to_body(offset: np.ndarray, yaw: float) -> np.ndarray:
    """ENU camera-to-point offsets -> body-frame (forward, left, up) points."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.column_stack([c * offset[:, 0] + s * offset[:, 1], -s * offset[:, 0] + c * offset[:, 1], offset[:, 2]])


#: Half the width and height of the corridor a forward move sweeps: the UAV's radius and a metre.
CORRIDOR_MARGIN = RADIUS + 1.0


def corridor_distance(body: np.ndarray) -> float:
    """How far ahead the nearest of the body-frame points in the forward corridor is, less the
    margin (inf: none): a forward move of d metres is blocked when this is at most d."""
    inside = (body[:, 0] > 0) & (np.abs(body[:, 1]) <= CORRIDOR_MARGIN) & (np.abs(body[:, 2]) <= CORRIDOR_MARGIN)
    return float(body[inside, 0].min()) - CORRIDOR_MARGIN if inside.any() else math.inf


def named_landmarks(scene: Scene, position: np.ndarray, names: Sequence[str]) -> list[tuple[str, Landmark]]:
    """The `names` that mean a landmark near `position`, with it (what the instruction's words refer to)."""
    known = {lm.name: lm for lm in local_landmarks(scene, np.asarray(position)[:2])}
    return [(name, known[name]) for name in names if name in known]


def sight_of(surfaces: np.ndarray, landmarks: dict[str, np.ndarray], reach: float) -> Sight:
    """Body-frame points of what the frame shows and each named landmark's own points (among them or
    beside them) -> the landmarks in view, and whether any point is within a forward step ahead."""
    clear = min(corridor_distance(body) for body in (surfaces, *landmarks.values()))
    return Sight({name: pts for name, pts in landmarks.items() if len(pts)}, clear <= reach, clear)


def cell_rays(grid: int, hfov_deg: float = HFOV_DEG) -> np.ndarray:
    """(grid*grid, 3) body-frame (forward, left, up) unit rays through the cell centres, row-major."""
    t = math.tan(math.radians(hfov_deg) / 2)
    c = ((np.arange(grid) + 0.5) / grid * 2 - 1) * t
    up, right = np.meshgrid(-c, c, indexing="ij")
    rays = np.stack([np.ones_like(up), -right, up], -1).reshape(-1, 3)
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def _medians(cell: np.ndarray, depth: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cells that hold points, each one's point count and the index of its median-depth point."""
    count = np.bincount(cell, minlength=n)
    used = np.flatnonzero(count)
    order = np.lexsort((depth, cell))  # by cell, then by depth
    first = np.concatenate([[0], np.cumsum(count)[:-1]])
    return used, count[used], order[first[used] + count[used] // 2]


def _pooled(depth: np.ndarray, masks: dict[str, np.ndarray], cell: np.ndarray, pixels: np.ndarray,
            cover: float, rays: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Per-pixel ranges and landmark masks -> points on the cell centres' rays (a token says how far,
    not where inside its patch): per cell with a finite pixel, its median range (the surface that
    fills most of the cell; a mean would float between a landmark's edge and what is behind it), and
    per named landmark covering at least `cover` of the cell's pixels (sky too) the median range of
    the landmark's own pixels there, so a token can say "the red tower, this far" when the tower is a
    sliver of its patch. `rays`: `cell_rays` of the grid."""
    n = len(pixels)
    used, _, median = _medians(cell, depth, n)
    landmarks = {}
    for name, mask in masks.items():
        shown = np.flatnonzero(mask)
        cells, count, own = _medians(cell[shown], depth[shown], n)
        ok = count >= cover * pixels[cells]
        landmarks[name] = rays[cells[ok]] * depth[shown[own[ok]], None]
    return rays[used] * depth[median, None], landmarks


@dataclass
class _Seen:
    """A landmark's extent seen so far, in the dead-reckoning frame (xy rectangle and top)."""

    lo: np.ndarray
    hi: np.ndarray
    top: float

    def add(self, pts: np.ndarray) -> None:
        self.lo = np.minimum(self.lo, pts[:, :2].min(axis=0))
        self.hi = np.maximum(self.hi, pts[:, :2].max(axis=0))
        self.top = max(self.top, float(pts[:, 2].max()))


Situation = Callable[[], "tuple[Renderer, Scene, Episode, UAVState] | None"]
#: Another reader of the frame: (frame, scene, position, names, reach) -> Sight. The scene and
#: position only say which landmarks the names mean nearby (what the words refer to).
Reader = Callable[[np.ndarray, Scene, np.ndarray, Sequence[str], float], Sight]


class PerceptionOraclePolicy(Policy):
    """One primitive per decision. `situation()` gives the renderer, scene, episode and true state:
    the state only places the camera and, at the first decision, reads the altimeter and compass."""

    def __init__(self, situation: Situation, space: str = "aerialvln", grid: int = 0, reader: Reader | None = None,
                 cover: float = 0.5) -> None:
        self._situation = situation
        self._space = ACTION_SPACES[space]
        self._grid, self._cover = grid, cover  # grid > 0: see the frame as grid x grid cells (`perceive`)
        self._reader = reader  # None: the renderer's exact layers
        self.reset()

    def reset(self) -> None:
        self._uav: UAV | None = None
        self._segment = 0
        self._leg_start = np.zeros(2)
        self._leg_z = 0.0
        self._leg_yaw = 0.0
        self._floor = -math.inf
        self._seen: dict[str, _Seen] = {}

    def decide(self, frames: Sequence[np.ndarray], instruction: str, previous: Sequence[str] = ()) -> str:
        known = self._situation()
        if known is None:
            raise RuntimeError("perception oracle has no camera pose yet")
        renderer, scene, episode, state = known
        if self._uav is None:  # take-off: altimeter and compass; horizontal position is the origin
            self._uav = UAV(NoObstacles(), UAVState(np.array([0.0, 0.0, state.position[2]]), state.yaw), RADIUS)
            self._begin_segment()
        specs = [s.spec for s in episode.sub_instructions]
        if not all(specs):
            raise ValueError(f"episode {episode.episode_id} has no segment specs (generated by an older version)")
        names = {specs[self._segment]["landmark"]}
        altitude = specs[self._segment]["altitude"] or {}
        if altitude.get("kind") == "climb_roof":
            names.add(altitude["x"])
        reach = self._space.steps["forward"]
        sight = (self._reader(frames[-1], scene, state.position, sorted(names), reach) if self._reader else
                 perceive(renderer, scene, state.position, state.yaw, sorted(names), reach, grid=self._grid,
                          cover=self._cover))
        self._remember(sight)
        name = self._next(specs)
        if name == "forward" and sight.blocked:
            # Something is within a step ahead: climb over it, as a pilot would, and stay above
            # the height it was seen at for the rest of the segment.
            name = "ascend"
            self._floor = float(self._uav.state.position[2]) + self._space.steps["ascend"]
        if name != "stop":
            self._uav.apply(self._space.primitive(name))
        return action_text(name, 1, self._space)

    # ------------------------------------------------------------------ internals

    def _begin_segment(self) -> None:
        st = self._uav.state
        self._leg_start, self._leg_z, self._leg_yaw = st.position[:2].copy(), float(st.position[2]), st.yaw
        self._floor = -math.inf

    def _remember(self, sight: Sight) -> None:
        st = self._uav.state
        c, s = math.cos(st.yaw), math.sin(st.yaw)
        for name, body in sight.points.items():
            world = np.column_stack([st.position[0] + c * body[:, 0] - s * body[:, 1],
                                     st.position[1] + s * body[:, 0] + c * body[:, 1],
                                     st.position[2] + body[:, 2]])
            if name in self._seen:
                self._seen[name].add(world)
            else:
                self._seen[name] = _Seen(world[:, :2].min(axis=0), world[:, :2].max(axis=0), float(world[:, 2].max()))

    def _target_altitude(self, altitude: dict[str, Any] | None) -> float | None:
        """The altitude the segment's climb clause asks for (None: its roof is not seen yet)."""
        if not altitude:
            return self._leg_z
        if altitude["kind"] == "climb_by":
            return self._leg_z + float(altitude["h"])
        if altitude["kind"] in ("climb_to", "descend"):
            return float(altitude["h"])
        seen = self._seen.get(altitude["x"])
        return None if seen is None else seen.top + ROOF_MARGIN

    def _waypoint(self, spec: dict[str, Any]) -> np.ndarray | None:
        """The segment's horizontal waypoint from the seen landmark (None: not seen yet)."""
        seen = self._seen.get(spec["landmark"])
        if seen is None:
            return None
        stated, kind, start = spec["stated"], spec["kind"], self._leg_start
        river = spec["landmark"] == "the river"
        lo, hi = seen.lo.copy(), seen.hi.copy()
        if river:
            lo[0], hi[0] = -_FAR, _FAR
        if kind == "along":  # on the centre line, the stated distance away, in the x direction faced
            dy = (lo[1] + hi[1]) / 2 - start[1]
            dx = math.sqrt(max(float(stated["d"]) ** 2 - dy ** 2, 0.0))
            return np.array([start[0] + (dx if math.cos(self._leg_yaw) >= 0 else -dx), start[1] + dy])
        if "gap" not in stated and "d" in stated:  # "move forward about d metres towards Y"
            anchor = rect_anchor(lo, hi, river, start)
            u = (anchor - start) / max(float(np.linalg.norm(anchor - start)), 1e-6)
            return start + float(stated["d"]) * u
        return leg_waypoint(lo, hi, river, start, kind, stated.get("side", "left"), float(stated.get("gap", 0.0)))

    def _next(self, specs: list[dict[str, Any]]) -> str:
        st = self._uav.state
        while True:
            spec = specs[self._segment]
            z = self._target_altitude(spec["altitude"])
            if z is None:
                return "ascend"  # the roof to climb to is above the view
            z = max(z, self._floor)
            if abs(z - st.position[2]) > tolerances(self._space)[1]:
                return "ascend" if z > st.position[2] else "descend"
            w = self._waypoint(spec)
            if w is None:  # look for the landmark on the side the instruction names
                return "turn_right" if spec["turn"].get("side") == "right" else "turn_left"
            name = greedy_action(st.position, st.yaw, np.array([w[0], w[1], z]), self._space)
            if name is not None:
                return name
            if self._segment == len(specs) - 1:
                return "stop"
            self._segment += 1
            self._begin_segment()
