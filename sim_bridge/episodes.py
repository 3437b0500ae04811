"""Grounded navigation episodes: landmark-anchored routes, expert reference paths, text and QA.

An episode starts on a street, a few metres above the ground. Each of its 1-5 segments is
anchored on a landmark that is in the camera's field of view, unoccluded, when the segment
starts (after climbing and turning towards it): climb to a named height, turn towards Y,
fly to / past / along Y, and the last one stops above or near W. Every point the route stops
at or passes is stated in the text (a stand-off in metres, a distance to fly, "above Y"), and
each segment's `spec` records what its text states, for the perception oracle. Every segment
is flown by the greedy expert (`sim_bridge.expert`) as it is planned, so the reference path is
exactly what the closed-loop expert does from the start, and is collision-free by construction.

Episode i of a split has difficulty level `LEVELS[i % 3]` (the paper's OpenFly analysis: Easy
< 30 primitives, Moderate 30-60, Hard > 60), so every split holds a third of each.
"""
from __future__ import annotations

import math
import zlib
from dataclasses import asdict, dataclass, field, replace
from functools import lru_cache
from typing import Any, Sequence

import numpy as np

from aeroact_ros.actions import ACTION_SPACES
from aeroact_ros.metrics import LEVELS, difficulty
from aeroact_ros.prompts import where_words
from sim_bridge import instructions as ins
from sim_bridge.expert import fly_leg
from sim_bridge.uav import UAV, UAVState, wrap_angle
from sim_bridge.world import Landmark, Scene, generate_scene, scene_seeds

RADIUS = 1.0  # UAV collision radius used for generation (NavEnv's default too)
START_Z = 1.5  # just above the ground-collision height for RADIUS
HFOV_DEG = 90.0  # the renderer's default camera; square images, so the vertical FOV is the same
MAX_ALT = 90.0  # towers (95-120 m) are flown around, never over
CRUISE_MIN = 10.0
CLEARANCE = 4.0  # metres above the highest obstacle near a leg's corridor
CORRIDOR = 6.0  # lateral half-width of a leg's corridor: the greedy path stays within ~7.5 deg of the line
MIN_STEPS, MAX_STEPS = 10, 200
PASS_CLEARANCE = 12.0  # a "past" leg passes this far from the landmark's side
STANDOFFS = (10, 15, 20, 25, 30)  # stand-off / pass distances: values the text states exactly
# Per level: segment counts [lo, hi) and the aerialvln primitive budget the planner aims at
# (openfly, with 3 m forward steps, needs ~1.2x as many, within MAX_STEPS).
_LEVEL_PLAN = {"easy": ((1, 3), 29), "moderate": ((2, 4), 60), "hard": ((3, 6), 160)}


ATTEMPTS = 400  # fresh draws per episode before giving up


class EpisodeError(ValueError):
    """Invalid episode request or record."""


@dataclass(frozen=True)
class SubInstruction:
    """One segment's text, its primitive-index range [start, end), the landmark it is anchored on,
    and what its text states (`spec`: altitude, turn and move clauses with their stated slots)."""

    text: str
    start: int
    end: int
    landmark: str = ""
    spec: dict[str, Any] = field(default_factory=dict)


@dataclass
class Episode:
    episode_id: str
    scene_seed: int
    split: str
    instruction: str
    actions: list[str]  # reference primitive names in `space`, ending with "stop"
    reference_path: list[tuple[float, float, float]]  # position before each primitive
    reference_yaw: list[float]  # yaw before each primitive
    goal: tuple[float, float, float]
    start_position: tuple[float, float, float]
    start_yaw: float
    sub_instructions: list[SubInstruction]
    waypoints: list[tuple[float, float, float]]  # one per segment; the last is the goal
    qa: list[dict[str, Any]] = field(default_factory=list)
    space: str = "aerialvln"

    @property
    def difficulty(self) -> str:
        """"easy" | "moderate" | "hard" by reference primitives (the final stop not counted)."""
        return difficulty(len(self.actions) - 1)

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> "Episode":
        try:
            d = dict(d)
            d["sub_instructions"] = [SubInstruction(**s) for s in d["sub_instructions"]]
            for key in ("goal", "start_position"):
                d[key] = tuple(d[key])
            for key in ("reference_path", "waypoints"):
                d[key] = [tuple(p) for p in d[key]]
            return cls(**d)
        except (KeyError, TypeError) as exc:
            raise EpisodeError(f"malformed episode record: {exc!r}") from exc


@lru_cache(maxsize=64)
def scene_for(seed: int) -> Scene:
    """Scenes are deterministic in their seed; generating one per episode would dominate."""
    return generate_scene(seed)


# ---------------------------------------------------------------- geometry (vectorised over boxes)

def landmark_rect(scene: Scene, lm: Landmark) -> tuple[np.ndarray, np.ndarray]:
    """xy bounding rectangle (lo, hi) of a landmark's boxes and patches."""
    los = [scene.box_lo[i, :2] for i in lm.box_ids]
    his = [scene.box_hi[i, :2] for i in lm.box_ids]
    for i in lm.patch_ids:
        p = scene.patches[i]
        los.append(np.array([p.xmin, p.ymin]))
        his.append(np.array([p.xmax, p.ymax]))
    return np.min(los, axis=0), np.max(his, axis=0)


def anchor_point(scene: Scene, lm: Landmark, from_xy: np.ndarray) -> np.ndarray:
    """The point of `lm` one flies to: its centre, or for the (long) river the nearest centre-line point."""
    return rect_anchor(*landmark_rect(scene, lm), lm.kind == "river", from_xy)


def rect_anchor(lo: np.ndarray, hi: np.ndarray, river: bool, from_xy: np.ndarray) -> np.ndarray:
    """`anchor_point` for a landmark seen as the xy rectangle (lo, hi)."""
    centre = (lo + hi) / 2
    if river:
        return np.array([float(np.clip(from_xy[0], lo[0] + 40, hi[0] - 40)), centre[1]])
    return centre


def rect_gap(lo: np.ndarray, hi: np.ndarray, xy: np.ndarray) -> float:
    """Horizontal metres from `xy` to the xy rectangle (lo, hi)'s nearest edge; 0 over it."""
    return float(np.linalg.norm(np.clip(xy[:2], lo, hi) - xy[:2]))


def target_point(scene: Scene, lm: Landmark, from_xy: np.ndarray) -> np.ndarray:
    """The 3-D point looked at when checking visibility: well inside the landmark's volume."""
    z = 0.6 * lm.height if lm.box_ids and lm.kind != "park" else 0.5
    return np.array([*anchor_point(scene, lm, from_xy), z])


def line_of_sight(scene: Scene, a: np.ndarray, b: np.ndarray, ignore: Sequence[int] = (), step: float = 2.0) -> bool:
    """No box (other than `ignore`) contains a sample of the segment a->b."""
    n = max(2, int(np.linalg.norm(b - a) / step) + 1)
    pts = a + np.linspace(0.0, 1.0, n)[:-1, None] * (b - a)
    inside = np.all((scene.box_lo[None] <= pts[:, None]) & (pts[:, None] <= scene.box_hi[None]), axis=2)
    inside[:, list(ignore)] = False
    return not bool(inside.any())


def relative_bearing(position: np.ndarray, yaw: float, xy: np.ndarray) -> float:
    """Angle (rad, CCW+) of `xy` from the heading; positive = on the left."""
    return wrap_angle(math.atan2(xy[1] - position[1], xy[0] - position[0]) - yaw)


def visible(scene: Scene, position: np.ndarray, yaw: float, lm: Landmark, margin_deg: float = 5.0) -> bool:
    """`lm`'s centre projects inside the camera image and the ray to it is not blocked."""
    target = target_point(scene, lm, position[:2])
    half = math.radians(HFOV_DEG / 2 - margin_deg)
    d = float(np.hypot(*(target[:2] - position[:2])))
    elevation = math.atan2(target[2] - position[2], d)
    if abs(relative_bearing(position, yaw, target[:2])) > half or abs(elevation) > half:
        return False
    return line_of_sight(scene, np.asarray(position, float), target, lm.box_ids)


def corridor_height(scene: Scene, a_xy: np.ndarray, b_xy: np.ndarray, half_width: float = CORRIDOR) -> float:
    """Highest obstacle top whose footprint, grown by `half_width`, meets the segment a->b."""
    n = max(2, int(np.linalg.norm(b_xy - a_xy) / 2.0) + 1)
    pts = a_xy + np.linspace(0.0, 1.0, n)[:, None] * (b_xy - a_xy)
    lo, hi = scene.box_lo[:, :2] - half_width, scene.box_hi[:, :2] + half_width
    hit = np.any(np.all((lo[None] <= pts[:, None]) & (pts[:, None] <= hi[None]), axis=2), axis=0)
    return float(scene.box_hi[hit, 2].max()) if hit.any() else 0.0


def _points_to_segments(pts: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(P, S) distances from points (P, D) to segments a[s]->b[s] (S, D)."""
    ab = b - a
    denom = np.maximum(np.einsum("sj,sj->s", ab, ab), 1e-12)
    t = np.clip(np.einsum("psj,sj->ps", pts[:, None] - a[None], ab) / denom, 0.0, 1.0)
    return np.linalg.norm(pts[:, None] - (a[None] + t[..., None] * ab[None]), axis=2)


def revisits(route: Sequence[np.ndarray], w: np.ndarray, gap: float = 15.0) -> bool:
    """The cruise of a new leg from route[-1] to waypoint w (3-D, flown at w's altitude) comes
    within `gap` metres of an earlier leg's cruise (past its own first `gap` metres): the
    closed-loop expert, which locates itself by the nearest leg, would be ambiguous there."""
    nodes = np.asarray(route, dtype=float)
    a = np.array([nodes[-1][0], nodes[-1][1], w[2]])
    length = float(np.linalg.norm(w - a))
    if len(nodes) < 2 or length <= gap:
        return False
    pts = a + np.linspace(gap / length, 1.0, max(2, int(length / 4)))[:, None] * (w - a)
    corners = np.column_stack([nodes[:-1, :2], nodes[1:, 2]])
    return bool(_points_to_segments(pts, corners, nodes[1:]).min() < gap)


def first_box_ahead(scene: Scene, position: np.ndarray, yaw: float, max_range: float = 150.0) -> int | None:
    """Index of the first box hit by the camera's optical axis (horizontal), if any."""
    ray = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    pts = position + np.arange(1.0, max_range, 1.0)[:, None] * ray
    inside = np.all((scene.box_lo[None] <= pts[:, None]) & (pts[:, None] <= scene.box_hi[None]), axis=2)
    rows = np.flatnonzero(inside.any(axis=1))
    return int(np.flatnonzero(inside[rows[0]])[0]) if rows.size else None


def local_landmarks(scene: Scene, xy: np.ndarray, radius: float = 250.0) -> list[Landmark]:
    """The scene's landmarks plus buildings whose colour is unique within `radius` (named by colour)."""
    result = list(scene.landmarks)
    near = [i for i, b in enumerate(scene.boxes) if b.kind == "building" and np.hypot(*(np.array(b.center) - xy)) <= radius]
    by_colour: dict[str, list[int]] = {}
    for i in near:
        by_colour.setdefault(scene.boxes[i].color, []).append(i)
    for colour, ids in by_colour.items():
        if len(ids) == 1 and scene.boxes[ids[0]].z_max >= 12.0:
            b = scene.boxes[ids[0]]
            size = "tall " if b.z_max >= 40 else "low " if b.z_max < 18 else ""
            result.append(Landmark(f"the {size}{colour} building", "building", colour, b.center, b.z_max, [ids[0]], []))
    return result


# ---------------------------------------------------------------- route planning

@dataclass
class _Leg:
    waypoint: np.ndarray
    lead: list[str]  # climb / turn clauses; the move clause is phrased last (see `text`)
    kind: str
    slots: dict[str, object]
    altitude: dict[str, object] | None  # what the climb clause states (None: keep the altitude)
    turn: dict[str, object]

    def text(self, rng: np.random.Generator) -> tuple[str, dict[str, Any]]:
        """The segment's sentence and its spec (everything the sentence states)."""
        move, stated = ins.stated_clause(rng, self.kind, **self.slots)
        spec = {"kind": self.kind, "landmark": self.slots["y"], "stated": stated,
                "altitude": self.altitude, "turn": self.turn}
        return ins.sentence([*self.lead, move], rng), spec


def _rect_exit(lo: np.ndarray, hi: np.ndarray, u: np.ndarray) -> float:
    """Distance from the rectangle's centre to its edge along unit vector u."""
    half = (hi - lo) / 2
    return float(min(half[i] / abs(u[i]) if abs(u[i]) > 1e-9 else math.inf for i in range(2)))


def leg_waypoint(lo: np.ndarray, hi: np.ndarray, river: bool, pos: np.ndarray, kind: str, side: str,
                 gap: float) -> np.ndarray | None:
    """Horizontal waypoint for a leg of `kind` from `pos`, anchored on a landmark whose xy rectangle
    is (lo, hi), or None if it does not fit. The planner passes the true rectangle, the
    perception oracle the one it has seen."""
    anchor = rect_anchor(lo, hi, river, pos[:2])
    d = anchor - pos[:2]
    if np.linalg.norm(d) < 1e-6:
        return None
    u = d / np.linalg.norm(d)
    if kind == "above":
        return anchor
    if kind in ("approach", "stop_near"):
        return anchor - u * (_rect_exit(lo, hi, u) + gap)
    if kind == "past":
        right = np.array([u[1], -u[0]])
        sign = 1.0 if side == "left" else -1.0  # landmark on the left -> pass on its right
        return anchor + sign * right * (_rect_exit(lo, hi, right) + PASS_CLEARANCE) + u * (_rect_exit(lo, hi, u) + gap)
    if kind == "along":
        return np.array([float(np.clip(pos[0] + gap, lo[0] + 30, hi[0] - 30)), anchor[1]])
    raise EpisodeError(f"unknown leg kind {kind!r}")


ROOF_MARGIN = 2.0  # "climb to the roof height of X" flies this far above X's roof


def _altitude_clause(rng: np.random.Generator, scene: Scene, pos: np.ndarray, yaw: float, need: float,
                     first: bool, used: set[str]) -> tuple[float, str | None, dict[str, object] | None]:
    """Leg altitude >= `need`, the clause that asks for it and what the clause states
    (None, None: keep the current altitude)."""
    z = float(pos[2])
    if need <= z and not (z - need > 20 and rng.random() < 0.4):
        return z, None, None
    if need <= z:
        alt = 5.0 * math.ceil(need / 5.0)
        return alt, ins.clause(rng, "descend", h=int(alt)), {"kind": "descend", "h": int(alt)}
    prefix = ins.pick(rng, ins.TAKEOFF) if first else ""
    roofs = [lm for lm in local_landmarks(scene, pos[:2])
             if lm.box_ids and lm.name not in used and need <= lm.height + ROOF_MARGIN <= min(need + 25.0, MAX_ALT)
             and visible(scene, pos, yaw, lm)]
    if roofs and rng.random() < 0.6:
        lm = roofs[int(rng.integers(len(roofs)))]
        return (lm.height + ROOF_MARGIN, prefix + ins.clause(rng, "climb_roof", x=lm.name),
                {"kind": "climb_roof", "x": lm.name})
    if rng.random() < 0.5:
        h = 5.0 * math.ceil((need - z) / 5.0)
        return z + h, prefix + ins.clause(rng, "climb_by", h=int(h)), {"kind": "climb_by", "h": int(h)}
    alt = 5.0 * math.ceil(need / 5.0)
    return alt, prefix + ins.clause(rng, "climb_to", h=int(alt)), {"kind": "climb_to", "h": int(alt)}


def _turn_clause(rng: np.random.Generator, relative_deg: float, name: str) -> tuple[str, dict[str, object]]:
    """The turn clause and what it states: its kind and the side to turn to."""
    if abs(relative_deg) < 10:
        return ins.clause(rng, "ahead", y=name), {"kind": "ahead", "side": ""}
    direction, side = ins.turn_words(relative_deg)
    if abs(relative_deg) > 150:  # the side still matters: it decides which way round the turn goes
        return ins.clause(rng, "turn_around", y=name, side=side), {"kind": "turn_around", "side": side}
    slots: dict[str, object] = {"dir": direction, "y": name}
    if rng.random() < 0.5:
        slots.update(side=side, deg=int(15 * round(abs(relative_deg) / 15)))
    return ins.clause(rng, "turn", **slots), {"kind": "turn", "side": side}


def _plan_leg(rng: np.random.Generator, scene: Scene, uav: UAV, final: bool, first: bool,
              used: set[str], budget: int, route: list[np.ndarray]) -> tuple[_Leg, list] | None:
    """Pick a visible landmark and a leg towards it that the expert flies collision-free."""
    pos, yaw = uav.state.position, uav.state.yaw
    space = ACTION_SPACES["aerialvln"]
    candidates = [lm for lm in local_landmarks(scene, pos[:2]) if lm.name not in used]
    if not candidates:
        return None
    # The river is visible from almost everywhere: without a lower weight it anchors most legs.
    weights = np.array([0.1 if lm.kind == "river" else 1.0 for lm in candidates])
    for idx in rng.choice(len(candidates), len(candidates), replace=False, p=weights / weights.sum()):
        lm = candidates[int(idx)]
        if final:
            kind = "above" if rng.random() < 0.5 else "stop_near"
        elif lm.kind == "river":
            kind = "along"
        else:  # "approach" legs can become the last one ("stop before Y") if no further leg fits
            kind = "approach" if rng.random() < 0.6 else "past"
        if kind == "along" and abs(pos[1] - anchor_point(scene, lm, pos[:2])[1]) > 30:
            kind = "approach"
        side = "left" if rng.random() < 0.5 else "right"
        if kind == "along":  # signed run along the (east-west) river, in the direction faced
            gap = float(rng.uniform(60, 150)) * (1.0 if math.cos(yaw) >= 0 else -1.0)
        else:  # stand-off in front of / beyond the landmark, stated exactly in the text
            gap = float(STANDOFFS[int(rng.integers(len(STANDOFFS)))])
        w = leg_waypoint(*landmark_rect(scene, lm), lm.kind == "river", pos, kind, side, gap)
        if w is None:
            continue
        dist = float(np.hypot(*(w - pos[:2])))
        if not 30.0 <= dist <= min(220.0, 4.0 * budget) or not scene.in_extent(*w):
            continue
        need = max(corridor_height(scene, pos[:2], w) + CLEARANCE, CRUISE_MIN)
        if need > MAX_ALT:
            continue
        alt, climb, altitude = _altitude_clause(rng, scene, pos, yaw, need, first, used)
        if revisits(route, np.array([w[0], w[1], alt])):
            continue
        heading = math.atan2(w[1] - pos[1], w[0] - pos[0])
        # 10 deg margin: the flown heading is within 9 deg of the planned one.
        if not visible(scene, np.array([pos[0], pos[1], alt]), heading, lm, margin_deg=10.0):
            continue
        trial = UAV(scene, uav.state, uav.radius)
        steps = fly_leg(trial, (w[0], w[1], alt), space, budget)
        if steps is None:
            continue
        turn, turn_spec = _turn_clause(rng, math.degrees(wrap_angle(heading - yaw)), lm.name)
        lead = [climb, turn] if climb else [turn]
        slots = {"y": lm.name, "side": side, "d": ins.round_metres(dist), "gap": ins.round_metres(abs(gap))}
        uav.state = trial.state
        return _Leg(np.array([w[0], w[1], alt]), lead, kind, slots, altitude, turn_spec), steps
    return None


def _start_state(rng: np.random.Generator, scene: Scene) -> UAVState | None:
    roads = [p for p in scene.patches if p.kind == "road"]
    road = roads[int(rng.integers(len(roads)))]
    wide_x = road.xmax - road.xmin > road.ymax - road.ymin
    cx, cy = road.center
    x = float(rng.uniform(road.xmin + 20, road.xmax - 20)) if wide_x else cx
    y = cy if wide_x else float(rng.uniform(road.ymin + 20, road.ymax - 20))
    # Nothing overhead (the bridge deck spans a road) and nothing within a few metres.
    if corridor_height(scene, np.array([x, y]), np.array([x, y]), half_width=3.0) > 0.0:
        return None
    return UAVState(np.array([x, y, START_Z]), float(np.radians(rng.integers(0, 24) * 15.0)))


def _rollout(scene: Scene, start: UAVState, waypoints: list[np.ndarray], space: str
             ) -> tuple[list[str], list[tuple[float, float, float]], list[float], list[int]] | None:
    """Fly the waypoints in `space`: (names incl. the final stop, positions and yaws before each
    primitive, segment start indices), or None if the expert cannot fly them."""
    uav = UAV(scene, start, RADIUS)
    steps: list[tuple[str, UAVState]] = []
    starts: list[int] = []
    for w in waypoints:
        starts.append(len(steps))
        leg = fly_leg(uav, w, ACTION_SPACES[space], MAX_STEPS)
        if leg is None:
            return None
        steps.extend(leg)
    steps.append(("stop", uav.state.copy()))
    path = [tuple(float(v) for v in st.position) for _, st in steps]
    return [n for n, _ in steps], path, [st.yaw for _, st in steps], starts


def _episode_rng(split: str, seed: int, index: int, attempt: int) -> np.random.Generator:
    return np.random.default_rng([zlib.crc32(split.encode()), seed, index, attempt])


def _try_episode(rng: np.random.Generator, scene_seed: int, level: str) -> tuple[UAVState, list[_Leg]] | None:
    scene = scene_for(scene_seed)
    start = _start_state(rng, scene)
    if start is None:
        return None
    uav = UAV(scene, start, RADIUS)
    legs: list[_Leg] = []
    steps = 0
    (lo, hi), plan_budget = _LEVEL_PLAN[level]
    n_segments = int(rng.integers(lo, hi))
    used: set[str] = set()
    while len(legs) < n_segments:
        remaining = n_segments - len(legs)
        planned = _plan_leg(rng, scene, uav, final=remaining == 1, first=not legs, used=used,
                            budget=(plan_budget - steps) // remaining,
                            route=[start.position, *(leg.waypoint for leg in legs)])
        if planned is None:
            if len(legs) >= max(1, lo) and legs[-1].kind == "approach":
                legs[-1].kind = "stop_near"  # same waypoint: "stop N metres before Y"
                break
            if remaining == 1 or not legs:
                return None  # the caller retries with a fresh draw
            n_segments = len(legs) + 1  # no room for more: make the next leg the last one
            continue
        leg, leg_steps = planned
        legs.append(leg)
        used.add(str(leg.slots["y"]))
        steps += len(leg_steps)
    return start, legs


def generate_episodes(split: str, n: int, seed: int, space: str = "aerialvln") -> list[Episode]:
    """`n` episodes on `split`'s scenes; episode i depends only on (split, seed, i, space)."""
    if n < 0:
        raise EpisodeError(f"episode count must be >= 0, got {n}")
    return [generate_episode(split, seed, i, space) for i in range(n)]


def generate_episode(split: str, seed: int, index: int, space: str = "aerialvln") -> Episode:
    """Episode `index` of (split, seed), of level `LEVELS[index % 3]`: independent of how many are
    generated, so workers can generate disjoint indices in parallel."""
    if space not in ACTION_SPACES:
        raise EpisodeError(f"unknown action space {space!r}; expected one of {sorted(ACTION_SPACES)}")
    seeds = scene_seeds(split)
    level = LEVELS[index % len(LEVELS)]
    for attempt in range(ATTEMPTS):
        rng = _episode_rng(split, seed, index, attempt)
        scene_seed = seeds[int(rng.integers(len(seeds)))]
        planned = _try_episode(rng, scene_seed, level)
        if planned is None:
            continue
        start, legs = planned
        waypoints = [leg.waypoint for leg in legs]
        scene = scene_for(scene_seed)
        rollouts = {s: _rollout(scene, start, waypoints, s) for s in ("aerialvln", "openfly")}
        if any(r is None or not MIN_STEPS <= len(r[0]) <= MAX_STEPS for r in rollouts.values()):
            continue
        if difficulty(len(rollouts["aerialvln"][0]) - 1) != level:
            continue
        names, path, yaws, starts = rollouts[space]
        ends = [*starts[1:], len(names)]
        texts = [leg.text(rng) for leg in legs]
        subs = [SubInstruction(t, s, e, str(leg.slots["y"]), spec)
                for (t, spec), leg, s, e in zip(texts, legs, starts, ends)]
        episode = Episode(
            episode_id=f"{split}-{seed}-{index:05d}", scene_seed=scene_seed, split=split,
            instruction=" ".join(t for t, _ in texts), actions=names, reference_path=path,
            reference_yaw=yaws, goal=tuple(float(v) for v in waypoints[-1]),
            start_position=tuple(float(v) for v in start.position), start_yaw=start.yaw,
            sub_instructions=subs, waypoints=[tuple(float(v) for v in w) for w in waypoints], space=space,
        )
        episode.qa = spatial_qa(scene, episode, rng)
        return episode
    raise EpisodeError(f"could not generate {level} episode {index} of {split} (seed {seed}) in {ATTEMPTS} attempts")


# ---------------------------------------------------------------- spatial-perception QA

def capitalised(text: str) -> str:
    """`text` with its first letter upper-case ("the river" -> "The river")."""
    return text[:1].upper() + text[1:]


def where_answer(bearing_deg: float | None) -> str:
    """Where a landmark is in the view, at the granularity of the turn primitives (15 degrees)."""
    return f"It is {where_words(bearing_deg)}."


def flown_episode(episode: Episode, suffix: str, names: Sequence[str], states: Sequence[UAVState],
                  starts: Sequence[int]) -> Episode:
    """`episode` as another flight of its route (a recovery or teacher flight): id "<id>-<suffix>",
    the primitives `names` as its actions, the `states` (one per primitive) as its reference,
    segment k from `starts[k]` to the next start, and no spatial QA."""
    ends = [*starts[1:], len(names)]
    return replace(episode, episode_id=f"{episode.episode_id}-{suffix}", actions=list(names),
                   reference_path=[tuple(float(v) for v in s.position) for s in states],
                   reference_yaw=[s.yaw for s in states], qa=[],
                   sub_instructions=[replace(s, start=a, end=b) for s, a, b in zip(episode.sub_instructions, starts, ends)])


def episode_from_id(episode_id: str, space: str = "aerialvln") -> Episode:
    """The episode `generate_episode` gives the id "split-seed-index" (as evaluation records name it)."""
    split, seed, index = episode_id.rsplit("-", 2)
    return generate_episode(split, int(seed), int(index), space)


def segment_at(episode: Episode, frame: int) -> SubInstruction:
    """The segment being flown at reference frame `frame` (the last one at the final frame)."""
    return next((s for s in episode.sub_instructions if s.start <= frame < s.end), episode.sub_instructions[-1])


def qa_at(scene: Scene, position: np.ndarray, yaw: float, rng: np.random.Generator,
          named: Sequence[str] = ()) -> list[dict[str, str]]:
    """Ground-truth QA about what the camera sees at a pose (geometry, not pixels).

    `named` landmarks (the ones the instruction refers to here) get a "where is X?" question even
    when they are out of view: finding a named landmark in the image is what following a
    "turn towards X" clause needs, and the other questions only go from pixels to names.
    """
    seen = []
    landmarks = local_landmarks(scene, position[:2])
    for lm in landmarks:
        if visible(scene, position, yaw, lm):
            target = target_point(scene, lm, position[:2])
            seen.append((lm, math.degrees(relative_bearing(position, yaw, target[:2])),
                         float(np.linalg.norm(target - position))))
    out: list[dict[str, str]] = []
    bearings = {lm.name: b for lm, b, _ in seen}
    known = {lm.name for lm in landmarks}
    for name in dict.fromkeys(n for n in named if n in known):
        out.append({"kind": "where", "question": ins.qa_question(rng, "where", a=name),
                    "answer": where_answer(bearings.get(name))})
    for kind, lo, hi in (("left", 15.0, 45.0), ("ahead", -15.0, 15.0), ("right", -45.0, -15.0)):
        inside = sorted((s for s in seen if lo <= s[1] <= hi), key=lambda s: s[2])
        if inside:
            out.append({"kind": kind, "question": ins.qa_question(rng, kind), "answer": capitalised(inside[0][0].name) + "."})
    tall = [s for s in seen if s[0].box_ids and s[0].height > 0]
    if len(tall) >= 2:
        a, b = (tall[int(i)][0] for i in rng.choice(len(tall), 2, replace=False))
        if abs(a.height - b.height) > 5.0:
            higher = a if a.height > b.height else b
            out.append({"kind": "higher", "question": ins.qa_question(rng, "higher", a=a.name, b=b.name),
                        "answer": f"{capitalised(higher.name)} is higher."})
    box = first_box_ahead(scene, position, yaw)
    if box is not None and scene.boxes[box].kind in ("building", "tower", "stadium"):
        b = scene.boxes[box]
        out.append({"kind": "colour", "question": ins.qa_question(rng, "colour", thing=b.kind), "answer": f"It is {b.color}."})
    if seen:
        lm, _, d = seen[int(rng.integers(len(seen)))]
        out.append({"kind": "distance", "question": ins.qa_question(rng, "distance", a=lm.name),
                    "answer": f"About {ins.round_metres(d)} metres."})
    return out


QA_EXTRA_FRAMES = 6  # reference frames with QA besides each segment's first and the final one


def spatial_qa(scene: Scene, episode: Episode, rng: np.random.Generator) -> list[dict[str, Any]]:
    """QA at each segment's first frame, the final frame and a few random reference frames (mostly
    mid-segment, where the named landmark moves across the view), tagged with the frame index.
    "Where" questions ask for the landmark of the segment being flown."""
    last = len(episode.actions) - 1
    extra = rng.choice(last + 1, size=min(QA_EXTRA_FRAMES, last + 1), replace=False)
    frames = sorted({s.start for s in episode.sub_instructions} | {last} | {int(f) for f in extra})
    out = []
    for f in frames:
        segment = segment_at(episode, f)
        named = [segment.landmark] if segment.landmark else []
        for qa in qa_at(scene, np.array(episode.reference_path[f]), episode.reference_yaw[f], rng, named):
            out.append({"frame": f, **qa})
    return out


def load_episode(split: str, seed: int, index: int) -> tuple[Scene, Episode]:
    """The (scene, episode) of `generate_episodes(split, ..., seed)[index]`."""
    if index < 0:
        raise ValueError(f"episode_index must be >= 0, got {index}")
    episode = generate_episodes(split, index + 1, seed)[index]
    return scene_for(episode.scene_seed), episode
