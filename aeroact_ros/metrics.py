"""Aerial VLN metrics: NE, SR, OSR, nDTW, SDTW, SPL (paper, "Evaluation Metrics").

Default conventions (3-D throughout): NE is the 3-D distance from the final position to the goal;
success when NE <= the success radius; oracle success when any visited point is that close;
nDTW = exp(-DTW(P, R) / (|R| * d_th)) with exact DTW over 3-D Euclidean distances, d_th the
success radius, and consecutive duplicate points removed from both paths; SDTW = success * nDTW;
SPL = success * L_ref / max(L_pred, L_ref) with L_ref the reference path's length.

`airvln_compat=True` follows AirVLN's evaluation code instead (for comparing with published
tables): NE, success and oracle success on XY only; DTW by FastDTW (radius 1, reimplemented
here: `fastdtw`) with duplicates removed from the agent path only; SPL's shortest length is the
3-D straight line from start to goal.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

Point = Sequence[float]


class MetricsError(ValueError):
    """A path, goal or episode list that metrics cannot be computed from."""


def _points(path: Iterable[Point], what: str) -> np.ndarray:
    try:
        arr = np.asarray(list(path), dtype=float)
    except (TypeError, ValueError) as err:
        raise MetricsError(f"{what} must be a sequence of (x, y, z) points: {err}") from None
    if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) == 0:
        raise MetricsError(f"{what} must be a non-empty sequence of (x, y, z), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise MetricsError(f"{what} has non-finite coordinates")
    return arr


def dedup_consecutive(points: np.ndarray, tol: float = 0.0) -> np.ndarray:
    """Drop points equal (within `tol` metres) to the point kept before them."""
    keep = [0]
    for i in range(1, len(points)):
        if np.linalg.norm(points[i] - points[keep[-1]]) > tol:
            keep.append(i)
    return points[keep]


def path_length(points: np.ndarray) -> float:
    """Length of the polyline through `points` (3-D)."""
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def dtw(a: np.ndarray, b: np.ndarray) -> float:
    """Exact DTW cost between point sequences with Euclidean step cost, O(len(a) * len(b)).

    Each row is vectorised: D[i, j] = min(T[j], c[j] + D[i, j-1]) with T the diagonal/vertical
    candidates unrolls to D[i] = S + cummin(T - S), S the running sum of the row's costs c.
    """
    cost = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    prev = np.concatenate([[0.0], np.full(len(b), np.inf)])  # row "-1": only D[-1, -1] = 0
    for row in cost:
        best_above = np.minimum(prev[1:], prev[:-1])  # from (i-1, j) or (i-1, j-1)
        running = np.cumsum(row)
        current = running + np.minimum.accumulate(row + best_above - running)
        prev = np.concatenate([[np.inf], current])
    return float(prev[-1])


def _windowed_dtw(x: np.ndarray, y: np.ndarray, window: list[tuple[int, int]] | None):
    # FastDTW's inner DTW: dictionary over allowed cells, ties broken (up, left, diagonal).
    if window is None:
        window = [(i, j) for i in range(len(x)) for j in range(len(y))]
    table: dict[tuple[int, int], tuple[float, int, int]] = {(0, 0): (0.0, 0, 0)}
    inf = (math.inf, -1, -1)
    for i, j in ((i + 1, j + 1) for i, j in window):
        step = float(np.linalg.norm(x[i - 1] - y[j - 1]))
        table[i, j] = min(
            (table.get((i - 1, j), inf)[0] + step, i - 1, j),
            (table.get((i, j - 1), inf)[0] + step, i, j - 1),
            (table.get((i - 1, j - 1), inf)[0] + step, i - 1, j - 1),
            key=lambda cell: cell[0],
        )
    path = []
    i, j = len(x), len(y)
    while not i == j == 0:
        path.append((i - 1, j - 1))
        i, j = table[i, j][1], table[i, j][2]
    path.reverse()
    return table[len(x), len(y)][0], path


def _expand_window(path: list[tuple[int, int]], len_x: int, len_y: int, radius: int):
    near = {(i + a, j + b) for i, j in path for a in range(-radius, radius + 1)
            for b in range(-radius, radius + 1)}
    cells = {(2 * i + a, 2 * j + b) for i, j in near for a in (0, 1) for b in (0, 1)}
    window, start_j = [], 0
    for i in range(len_x):
        new_start = None
        for j in range(start_j, len_y):
            if (i, j) in cells:
                window.append((i, j))
                new_start = j if new_start is None else new_start
            elif new_start is not None:
                break
        start_j = new_start
    return window


def fastdtw(x: np.ndarray, y: np.ndarray, radius: int = 1) -> float:
    """FastDTW cost (Salvador & Chan), as the `fastdtw` package computes it (AirVLN's metric)."""
    def solve(x: np.ndarray, y: np.ndarray):
        if len(x) < radius + 2 or len(y) < radius + 2:
            return _windowed_dtw(x, y, None)
        halve = lambda s: (s[: len(s) - len(s) % 2 : 2] + s[1 : len(s) - len(s) % 2 : 2]) / 2  # noqa: E731
        _, coarse = solve(halve(x), halve(y))
        return _windowed_dtw(x, y, _expand_window(coarse, len(x), len(y), radius))

    return float(solve(x, y)[0])


#: An episode succeeds when it stops within this many metres of the goal (AirVLN's radius).
SUCCESS_RADIUS = 20.0


def episode_metrics(
    path: Iterable[Point],
    reference_path: Iterable[Point],
    goal: Point,
    success_radius: float = SUCCESS_RADIUS,
    airvln_compat: bool = False,
) -> dict[str, float]:
    """Metrics of one episode; `path` is every position the agent visited, start first (ENU m)."""
    pred = _points(path, "path")
    ref = _points(reference_path, "reference_path")
    target = _points([goal], "goal")[0]
    if not (isinstance(success_radius, (int, float)) and 0 < success_radius < math.inf):
        raise MetricsError(f"success_radius must be positive and finite, got {success_radius!r}")
    dims = 2 if airvln_compat else 3
    to_goal = np.linalg.norm(pred[:, :dims] - target[:dims], axis=1)
    ne = float(to_goal[-1])
    success = float(ne <= success_radius)
    length = path_length(pred)
    if airvln_compat:
        agent = dedup_consecutive(pred)
        dtw_cost = fastdtw(agent, ref)
        shortest = float(np.linalg.norm(pred[0] - target))
    else:
        ref = dedup_consecutive(ref, tol=1e-6)
        dtw_cost = dtw(dedup_consecutive(pred, tol=1e-6), ref)
        shortest = path_length(ref)
    ndtw = math.exp(-dtw_cost / (len(ref) * success_radius))
    longest = max(length, shortest)
    return {
        "ne": ne,
        "success": success,
        "oracle_success": float(to_goal.min() <= success_radius),
        "ndtw": ndtw,
        "sdtw": success * ndtw,
        "spl": success * shortest / longest if longest > 0 else 0.0,
        "path_length": length,
    }


#: Difficulty levels of the paper's OpenFly analysis, by the reference's primitive count.
LEVELS = ("easy", "moderate", "hard")


def difficulty(primitives: int) -> str:
    """"easy" below 30 primitives, "moderate" 30-60, "hard" above 60."""
    return "easy" if primitives < 30 else "moderate" if primitives <= 60 else "hard"


def aggregate_by_difficulty(episodes: Sequence[Mapping[str, float]], levels: Sequence[str]) -> dict[str, dict]:
    """`aggregate` per level (`levels[i]` is episode i's); levels without episodes are left out."""
    if len(levels) != len(episodes):
        raise MetricsError(f"{len(levels)} levels for {len(episodes)} episodes")
    return {lv: aggregate([ep for ep, level in zip(episodes, levels) if level == lv]) for lv in LEVELS if lv in levels}


_PERCENT = {"sr": "success", "osr": "oracle_success", "ndtw": "ndtw", "sdtw": "sdtw", "spl": "spl"}


def aggregate(episodes: Sequence[Mapping[str, float]]) -> dict[str, float]:
    """Mean over episodes: sr, osr, ndtw, sdtw, spl (and collision_rate) in percent, ne (and
    path_length, when every episode has it) in metres, plus the episode count. collision_rate
    averages the episodes that carry a "collision" entry."""
    if not episodes:
        raise MetricsError("no episodes to aggregate")
    try:
        out = {key: 100.0 * float(np.mean([ep[src] for ep in episodes])) for key, src in _PERCENT.items()}
        out["ne"] = float(np.mean([ep["ne"] for ep in episodes]))
    except KeyError as err:
        raise MetricsError(f"an episode lacks metric {err}") from None
    if all("path_length" in ep for ep in episodes):
        out["path_length"] = float(np.mean([ep["path_length"] for ep in episodes]))
    collisions = [float(ep["collision"]) for ep in episodes if "collision" in ep]
    if collisions:
        out["collision_rate"] = 100.0 * float(np.mean(collisions))
    out["episodes"] = len(episodes)
    return out
