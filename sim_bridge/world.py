"""Seeded procedural aerial city: buildings, landmarks and ground patches on a street grid.

Everything is in ENU metres (x east, y north, z up). A scene is a flat list of
axis-aligned boxes (buildings, towers, the water tank and its legs, stadium stands,
the bridge deck, trees) over ground patches (roads, grass, water, parking, park).
Landmarks name the boxes/patches an instruction can refer to ("the tall red tower").
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

PALETTE: dict[str, tuple[int, int, int]] = {
    "red": (196, 48, 43),
    "blue": (46, 92, 196),
    "yellow": (230, 196, 52),
    "green": (62, 150, 72),
    "white": (236, 236, 230),
    "grey": (138, 140, 144),
    "orange": (232, 126, 36),
    "purple": (124, 66, 162),
    "brown": (128, 86, 52),
    "beige": (214, 196, 160),
    "pink": (228, 140, 172),
    "black": (44, 44, 50),
}

# Ordinary buildings lean towards muted colours so that coloured landmarks stand out.
_BUILDING_COLORS = ("grey", "white", "beige", "brown", "red", "blue", "yellow", "green", "orange", "purple", "pink", "black")
_BUILDING_WEIGHTS = np.array([5, 4, 4, 2, 1, 1, 1, 1, 1, 1, 1, 1], dtype=float)
_LANDMARK_COLORS = ("red", "blue", "yellow", "orange", "purple", "white", "pink")

PATCH_KINDS = ("road", "grass", "water", "parking", "park")

# Street grid: 6 x 6 blocks of 52 m between 12 m roads -> a 400 m x 400 m city.
_BLOCKS = 6
_BLOCK = 52.0
_ROAD = 12.0
_PITCH = _BLOCK + _ROAD
_HALF = 200.0
_RIVER_WIDTH = 34.0
_BRIDGE_CLEARANCE = 6.0
_BRIDGE_DECK = 1.5

SPLITS: dict[str, tuple[int, ...]] = {
    "train": tuple(range(16)),
    "val_seen": tuple(range(16)),
    "val_unseen": (1000, 1001, 1002, 1003),
}


class WorldError(ValueError):
    """Invalid scene data, split name or seed."""


@dataclass(frozen=True)
class Box:
    """Axis-aligned obstacle: footprint centre/size in the xy plane, vertical extent z_min..z_max."""

    center: tuple[float, float]
    size: tuple[float, float]
    z_min: float
    z_max: float
    color: str
    kind: str
    name: str = ""

    def __post_init__(self) -> None:
        if self.size[0] <= 0 or self.size[1] <= 0 or self.z_max <= self.z_min:
            raise WorldError(f"degenerate box {self.name!r}: size={self.size} z={self.z_min}..{self.z_max}")
        if self.color not in PALETTE:
            raise WorldError(f"box {self.name!r}: unknown colour {self.color!r}")

    @property
    def rgb(self) -> tuple[int, int, int]:
        return PALETTE[self.color]

    @property
    def top(self) -> float:
        return self.z_max

    @property
    def bounds(self) -> tuple[float, float, float, float, float, float]:
        """(xmin, ymin, zmin, xmax, ymax, zmax)."""
        hx, hy = self.size[0] / 2, self.size[1] / 2
        return (self.center[0] - hx, self.center[1] - hy, self.z_min, self.center[0] + hx, self.center[1] + hy, self.z_max)

    def contains(self, x: float, y: float, z: float, margin: float = 0.0) -> bool:
        x0, y0, z0, x1, y1, z1 = self.bounds
        return x0 - margin <= x <= x1 + margin and y0 - margin <= y <= y1 + margin and z0 - margin <= z <= z1 + margin


@dataclass(frozen=True)
class Patch:
    """Flat ground area (drawn on the ground plane, never an obstacle)."""

    kind: str
    xmin: float
    ymin: float
    xmax: float
    ymax: float

    def __post_init__(self) -> None:
        if self.kind not in PATCH_KINDS:
            raise WorldError(f"unknown patch kind {self.kind!r}; expected one of {PATCH_KINDS}")
        if self.xmax <= self.xmin or self.ymax <= self.ymin:
            raise WorldError(f"degenerate {self.kind} patch {self.xmin},{self.ymin}..{self.xmax},{self.ymax}")

    @property
    def center(self) -> tuple[float, float]:
        return ((self.xmin + self.xmax) / 2, (self.ymin + self.ymax) / 2)


@dataclass(frozen=True)
class Landmark:
    """Something an instruction can name; refers to boxes and/or patches of its scene by index."""

    name: str
    kind: str
    color: str
    center: tuple[float, float]
    height: float
    box_ids: list[int] = field(default_factory=list)
    patch_ids: list[int] = field(default_factory=list)


@dataclass
class Scene:
    seed: int
    extent: tuple[float, float, float, float]
    boxes: list[Box]
    patches: list[Patch]
    landmarks: list[Landmark]

    def __post_init__(self) -> None:
        for lm in self.landmarks:
            if any(not 0 <= i < len(self.boxes) for i in lm.box_ids) or any(
                not 0 <= i < len(self.patches) for i in lm.patch_ids
            ):
                raise WorldError(f"landmark {lm.name!r} refers to a missing box or patch")
        names = [lm.name for lm in self.landmarks]
        if len(set(names)) != len(names):
            raise WorldError(f"landmark names are not unique: {names}")

    @cached_property
    def box_lo(self) -> np.ndarray:
        """(N, 3) lower corners; with box_hi the vectorised form used by every per-step query."""
        return np.array([b.bounds[:3] for b in self.boxes], dtype=np.float64).reshape(-1, 3)

    @cached_property
    def box_hi(self) -> np.ndarray:
        return np.array([b.bounds[3:] for b in self.boxes], dtype=np.float64).reshape(-1, 3)

    def in_extent(self, x: float, y: float) -> bool:
        x0, y0, x1, y1 = self.extent
        return x0 <= x <= x1 and y0 <= y <= y1

    def collides(self, p: Sequence[float], radius: float = 0.0) -> bool:
        """True if a sphere at p touches the ground or a box. Leaving the extent is not a collision."""
        p = np.asarray(p, dtype=np.float64)
        if p[2] <= radius:
            return True
        gap = np.maximum(np.maximum(self.box_lo - p, p - self.box_hi), 0.0)
        return bool(np.any(np.einsum("ij,ij->i", gap, gap) <= radius * radius))

    def segment_collides(self, a: Sequence[float], b: Sequence[float], radius: float = 0.0) -> bool:
        """Collision anywhere along the straight move a->b (sampled finer than the radius)."""
        a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
        step = max(radius, 0.2) / 2
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / step)) + 1)
        pts = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
        if np.any(pts[:, 2] <= radius):
            return True
        gap = np.maximum(np.maximum(self.box_lo[None] - pts[:, None], pts[:, None] - self.box_hi[None]), 0.0)
        return bool(np.any(np.einsum("pij,pij->pi", gap, gap) <= radius * radius))

    def height_at(self, x: float, y: float) -> float:
        """Top of the highest obstacle whose footprint contains (x, y); 0 over open ground."""
        lo, hi = self.box_lo, self.box_hi
        inside = (lo[:, 0] <= x) & (x <= hi[:, 0]) & (lo[:, 1] <= y) & (y <= hi[:, 1])
        return float(hi[inside, 2].max()) if inside.any() else 0.0

    def landmark(self, name: str) -> Landmark:
        for lm in self.landmarks:
            if lm.name == name:
                return lm
        raise WorldError(f"scene {self.seed} has no landmark {name!r}; have {[lm.name for lm in self.landmarks]}")

    def to_json(self) -> dict:
        return {
            "seed": self.seed,
            "extent": list(self.extent),
            "boxes": [asdict(b) for b in self.boxes],
            "patches": [asdict(p) for p in self.patches],
            "landmarks": [asdict(lm) for lm in self.landmarks],
        }

    @classmethod
    def from_json(cls, d: dict) -> "Scene":
        try:
            return cls(
                seed=int(d["seed"]),
                extent=tuple(float(v) for v in d["extent"]),
                boxes=[
                    Box(**{**b, "center": tuple(b["center"]), "size": tuple(b["size"])}) for b in d["boxes"]
                ],
                patches=[Patch(**p) for p in d["patches"]],
                landmarks=[
                    Landmark(**{**lm, "center": tuple(lm["center"]), "box_ids": list(lm["box_ids"]),
                                "patch_ids": list(lm["patch_ids"])})
                    for lm in d["landmarks"]
                ],
            )
        except (KeyError, TypeError) as exc:
            raise WorldError(f"malformed scene JSON: {exc!r}") from exc

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json()))

    @classmethod
    def load(cls, path: str | Path) -> "Scene":
        try:
            return cls.from_json(json.loads(Path(path).read_text()))
        except json.JSONDecodeError as exc:
            raise WorldError(f"{path}: not JSON: {exc}") from exc


def scene_seeds(split: str) -> list[int]:
    if split not in SPLITS:
        raise WorldError(f"unknown split {split!r}; expected one of {sorted(SPLITS)}")
    return list(SPLITS[split])


def _road_centers() -> np.ndarray:
    return -_HALF + _ROAD / 2 + 2.0 + _PITCH * np.arange(_BLOCKS + 1)


def _block_bounds(i: int, j: int) -> tuple[float, float, float, float]:
    c = _road_centers()
    return (c[i] + _ROAD / 2, c[j] + _ROAD / 2, c[i + 1] - _ROAD / 2, c[j + 1] - _ROAD / 2)


class _Builder:
    """Accumulates boxes/patches/landmarks with the index bookkeeping landmarks need."""

    def __init__(self) -> None:
        self.boxes: list[Box] = []
        self.patches: list[Patch] = []
        self.landmarks: list[Landmark] = []

    def box(self, x0: float, y0: float, x1: float, y1: float, z0: float, z1: float, color: str, kind: str, name: str = "") -> int:
        self.boxes.append(Box(((x0 + x1) / 2, (y0 + y1) / 2), (x1 - x0, y1 - y0), z0, z1, color, kind, name))
        return len(self.boxes) - 1

    def patch(self, kind: str, x0: float, y0: float, x1: float, y1: float) -> int:
        self.patches.append(Patch(kind, x0, y0, x1, y1))
        return len(self.patches) - 1

    def landmark(self, name: str, kind: str, color: str, box_ids: Iterable[int] = (), patch_ids: Iterable[int] = ()) -> None:
        box_ids, patch_ids = list(box_ids), list(patch_ids)
        if box_ids:
            lo = np.min([self.boxes[i].bounds[:2] for i in box_ids], axis=0)
            hi = np.max([self.boxes[i].bounds[3:5] for i in box_ids], axis=0)
            height = max(self.boxes[i].z_max for i in box_ids)
        else:
            lo = np.min([(self.patches[i].xmin, self.patches[i].ymin) for i in patch_ids], axis=0)
            hi = np.max([(self.patches[i].xmax, self.patches[i].ymax) for i in patch_ids], axis=0)
            height = 0.0
        center = (round(float(lo[0] + hi[0]) / 2, 3), round(float(lo[1] + hi[1]) / 2, 3))
        self.landmarks.append(Landmark(name, kind, color, center, float(height), box_ids, patch_ids))


def _streets(b: _Builder, river_row: int, bridge_col: int) -> tuple[float, float]:
    """Roads on the grid; north-south roads stop at the river except the bridged one."""
    c = _road_centers()
    _, ry0, _, ry1 = _block_bounds(0, river_row)
    rc = (ry0 + ry1) / 2
    w0, w1 = rc - _RIVER_WIDTH / 2, rc + _RIVER_WIDTH / 2
    span = (c[0] - _ROAD / 2, c[-1] + _ROAD / 2)
    for y in c:
        b.patch("road", span[0], y - _ROAD / 2, span[1], y + _ROAD / 2)
    for i, x in enumerate(c):
        if i == bridge_col:
            b.patch("road", x - _ROAD / 2, span[0], x + _ROAD / 2, span[1])
        else:
            b.patch("road", x - _ROAD / 2, span[0], x + _ROAD / 2, w0)
            b.patch("road", x - _ROAD / 2, w1, x + _ROAD / 2, span[1])
    b.patch("grass", -_HALF, ry0, _HALF, ry1)  # river banks
    return w0, w1


def _lot_building(b: _Builder, rng: np.random.Generator, x0: float, y0: float, x1: float, y1: float) -> None:
    sx0, sy0, sx1, sy1 = rng.uniform(1.5, 6.0, size=4)
    height = float(np.clip(5.0 + 75.0 * rng.beta(1.3, 3.2), 5.0, 80.0))
    color = str(rng.choice(_BUILDING_COLORS, p=_BUILDING_WEIGHTS / _BUILDING_WEIGHTS.sum()))
    b.box(x0 + sx0, y0 + sy0, x1 - sx1, y1 - sy1, 0.0, round(height, 1), color, "building", f"building_{len(b.boxes):03d}")


def _city_block(b: _Builder, rng: np.random.Generator, bounds: tuple[float, float, float, float],
                reserved: set[int]) -> list[tuple[float, float, float, float]]:
    """Fill a block with buildings on a 2x2 lot grid; returns the bounds of reserved lots (for landmarks)."""
    x0, y0, x1, y1 = bounds
    xm, ym = (x0 + x1) / 2, (y0 + y1) / 2
    lots = [(x0, y0, xm, ym), (xm, y0, x1, ym), (x0, ym, xm, y1), (xm, ym, x1, y1)]
    kept = [lots[k] for k in sorted(reserved)]
    free = [k for k in range(4) if k not in reserved]
    # Sometimes two side-by-side free lots merge into one long building (varied footprints).
    if {0, 1} <= set(free) and rng.random() < 0.3:
        _lot_building(b, rng, x0, y0, x1, ym)
        free = [k for k in free if k not in (0, 1)]
    for k in free:
        if rng.random() < 0.08:
            b.patch("grass", *lots[k])
        else:
            _lot_building(b, rng, *lots[k])
    return kept


def _water_tank(b: _Builder, lot: tuple[float, float, float, float], color: str) -> None:
    cx, cy = (lot[0] + lot[2]) / 2, (lot[1] + lot[3]) / 2
    z0, z1, h = 18.0, 28.0, 6.0
    tank = b.box(cx - h, cy - h, cx + h, cy + h, z0, z1, color, "water_tank", f"the {color} water tank")
    legs = [
        b.box(cx + sx * (h - 1.5) - 0.5, cy + sy * (h - 1.5) - 0.5, cx + sx * (h - 1.5) + 0.5, cy + sy * (h - 1.5) + 0.5,
              0.0, z0, "grey", "leg", f"the {color} water tank")
        for sx in (-1, 1)
        for sy in (-1, 1)
    ]
    b.landmark(f"the {color} water tank", "water_tank", color, [tank, *legs])


def _stadium(b: _Builder, bounds: tuple[float, float, float, float], color: str) -> None:
    x0, y0, x1, y1 = (v + d for v, d in zip(bounds, (3.0, 3.0, -3.0, -3.0)))
    t, h, name = 7.0, 16.0, f"the {color} stadium"
    stands = [
        b.box(x0, y0, x1, y0 + t, 0.0, h, color, "stadium", name),
        b.box(x0, y1 - t, x1, y1, 0.0, h, color, "stadium", name),
        b.box(x0, y0 + t, x0 + t, y1 - t, 0.0, h, color, "stadium", name),
        b.box(x1 - t, y0 + t, x1, y1 - t, 0.0, h, color, "stadium", name),
    ]
    pitch = b.patch("grass", x0 + t, y0 + t, x1 - t, y1 - t)
    b.landmark(name, "stadium", color, stands, [pitch])


def _park(b: _Builder, rng: np.random.Generator, bounds: tuple[float, float, float, float]) -> None:
    x0, y0, x1, y1 = bounds
    patch = b.patch("park", x0, y0, x1, y1)
    trees = []
    for tx, ty in rng.uniform((x0 + 5, y0 + 5), (x1 - 5, y1 - 5), size=(int(rng.integers(6, 11)), 2)):
        trees.append(b.box(tx - 0.4, ty - 0.4, tx + 0.4, ty + 0.4, 0.0, 3.0, "brown", "tree", "tree"))
        r = float(rng.uniform(2.0, 3.2))
        trees.append(b.box(tx - r, ty - r, tx + r, ty + r, 3.0, 3.0 + 2 * r + 2, "green", "tree", "tree"))
    b.landmark("the park", "park", "green", trees, [patch])


def generate_scene(seed: int) -> Scene:
    """A city fully determined by `seed`."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise WorldError(f"scene seed must be an int, got {seed!r}")
    rng = np.random.default_rng(int(seed))
    b = _Builder()
    river_row = int(rng.integers(1, _BLOCKS - 1))
    bridge_col = int(rng.integers(1, _BLOCKS))
    w0, w1 = _streets(b, river_row, bridge_col)
    river = b.patch("water", -_HALF, w0, _HALF, w1)
    b.landmark("the river", "river", "blue", patch_ids=[river])
    bx = _road_centers()[bridge_col]
    bridge_color = str(rng.choice(["grey", "red", "orange"]))
    deck = b.box(bx - _ROAD / 2, w0 - 3, bx + _ROAD / 2, w1 + 3, _BRIDGE_CLEARANCE, _BRIDGE_CLEARANCE + _BRIDGE_DECK,
                 bridge_color, "bridge", "the bridge over the river")
    b.landmark("the bridge over the river", "bridge", bridge_color, [deck])

    blocks = [(i, j) for i in range(_BLOCKS) for j in range(_BLOCKS) if j != river_row]
    order = rng.permutation(len(blocks))
    park_blk, lot_blk, stadium_blk, tank_blk, tower1_blk, tower2_blk = (blocks[k] for k in order[:6])
    colors = [str(c) for c in rng.permutation(_LANDMARK_COLORS)]
    tower_colors, tank_color, stadium_color = colors[:2], colors[2], colors[3]
    # Reserve one lot in each landmark-bearing city block: towers and the water tank stand there.
    reserve = {tank_blk: int(rng.integers(4)), tower1_blk: int(rng.integers(4)), tower2_blk: int(rng.integers(4))}
    special: dict[tuple[int, int], tuple[float, float, float, float]] = {}
    for blk in blocks:
        bounds = _block_bounds(*blk)
        if blk == park_blk:
            _park(b, rng, bounds)
        elif blk == lot_blk:
            b.landmark("the parking lot", "parking_lot", "grey", patch_ids=[b.patch("parking", *bounds)])
        elif blk == stadium_blk:
            _stadium(b, bounds, stadium_color)
        else:
            kept = _city_block(b, rng, bounds, {reserve[blk]} if blk in reserve else set())
            if kept:
                special[blk] = kept[0]
    _water_tank(b, special[tank_blk], tank_color)
    for blk, color in zip((tower1_blk, tower2_blk), tower_colors):
        x0, y0, x1, y1 = special[blk]
        cx, cy, half = (x0 + x1) / 2, (y0 + y1) / 2, 7.0
        name = f"the tall {color} tower"
        top = round(float(rng.uniform(95.0, 120.0)), 1)
        tower = b.box(cx - half, cy - half, cx + half, cy + half, 0.0, top, color, "tower", name)
        b.landmark(name, "tower", color, [tower])
    return Scene(int(seed), (-_HALF, -_HALF, _HALF, _HALF), b.boxes, b.patches, b.landmarks)
