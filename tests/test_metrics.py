"""Episode metrics and their aggregation, against hand-computed cases."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from aeroact_ros.metrics import (
    MetricsError,
    aggregate,
    dedup_consecutive,
    dtw,
    episode_metrics,
    fastdtw,
)


def _naive_dtw(a, b):
    d = np.full((len(a) + 1, len(b) + 1), np.inf)
    d[0, 0] = 0.0
    for i in range(1, len(a) + 1):
        for j in range(1, len(b) + 1):
            d[i, j] = np.linalg.norm(a[i - 1] - b[j - 1]) + min(d[i - 1, j], d[i, j - 1], d[i - 1, j - 1])
    return d[-1, -1]


def test_perfect_episode():
    ref = [(0, 0, 5), (5, 0, 5), (10, 0, 5)]
    m = episode_metrics(ref, ref, goal=(10, 0, 5))
    assert m == {"ne": 0.0, "success": 1.0, "oracle_success": 1.0, "ndtw": 1.0, "sdtw": 1.0,
                 "spl": 1.0, "path_length": 10.0}


def test_hand_computed_offset_path():
    ref = [(0, 0, 0), (10, 0, 0), (20, 0, 0)]
    path = [(0, 0, 0), (0, 0, 0), (10, 3, 0), (20, 3, 4)]  # duplicate start is removed for DTW
    m = episode_metrics(path, ref, goal=(20, 0, 0), success_radius=20.0)
    assert m["ne"] == pytest.approx(5.0)
    assert m["success"] == 1.0 and m["oracle_success"] == 1.0
    # DTW aligns point to point: 0 + 3 + 5 = 8; nDTW = exp(-8 / (3 * 20))
    assert m["ndtw"] == pytest.approx(math.exp(-8 / 60))
    assert m["sdtw"] == pytest.approx(m["ndtw"])
    pred_len = math.hypot(10, 3) + math.hypot(10, 4)
    assert m["path_length"] == pytest.approx(pred_len)
    assert m["spl"] == pytest.approx(20.0 / pred_len)


def test_failure_but_oracle_success():
    ref = [(0, 0, 0), (30, 0, 0)]
    path = [(0, 0, 0), (30, 0, 0), (30, 40, 0)]
    m = episode_metrics(path, ref, goal=(30, 0, 0))
    assert m["ne"] == pytest.approx(40.0)
    assert (m["success"], m["oracle_success"], m["sdtw"], m["spl"]) == (0.0, 1.0, 0.0, 0.0)
    # DTW: (0,0)->0, (30,0)->0, (30,40) vs (30,0) -> 40
    assert m["ndtw"] == pytest.approx(math.exp(-40 / (2 * 20)))


def test_success_radius_is_inclusive_and_3d():
    ref = [(0, 0, 0), (0, 0, 20)]
    assert episode_metrics([(0, 0, 0)], ref, goal=(0, 0, 20))["success"] == 1.0
    assert episode_metrics([(0, 0, 0)], ref, goal=(0, 0, 20.5))["success"] == 0.0


def test_airvln_compat_conventions():
    ref = [(0, 0, 0), (0, 0, 0), (10, 0, 0)]  # duplicate kept in compat: |R| = 3
    path = [(0, 0, 0), (10, 0, 30)]  # 30 m above the goal
    goal = (10, 0, 0)
    ours = episode_metrics(path, ref, goal)
    compat = episode_metrics(path, ref, goal, airvln_compat=True)
    assert ours["ne"] == pytest.approx(30.0) and ours["success"] == 0.0
    assert compat["ne"] == 0.0 and compat["success"] == 1.0  # XY only
    # fastdtw: (0)->(0),(0) = 0, (10,0,30)->(10,0,0) = 30; normalised by 3 points
    assert compat["ndtw"] == pytest.approx(math.exp(-30 / (3 * 20)))
    assert ours["ndtw"] == pytest.approx(math.exp(-30 / (2 * 20)))
    # SPL's shortest length is the 3-D start-goal line (10 m) over the flown 31.6 m
    assert compat["spl"] == pytest.approx(10.0 / math.hypot(10, 30))


def test_dedup():
    pts = np.array([[0, 0, 0], [0, 0, 0], [1, 0, 0], [1, 0, 1e-9], [0, 0, 0]], float)
    assert len(dedup_consecutive(pts)) == 4
    assert len(dedup_consecutive(pts, tol=1e-6)) == 3


_PATHS = arrays(np.float64, st.tuples(st.integers(1, 9), st.just(3)),
                elements=st.floats(-50, 50, allow_nan=False, width=32))


@settings(max_examples=150, deadline=None)
@given(_PATHS, _PATHS)
def test_vectorised_dtw_equals_textbook(a, b):
    assert dtw(a, b) == pytest.approx(_naive_dtw(a, b), rel=1e-9, abs=1e-7)
    assert dtw(a, b) == pytest.approx(dtw(b, a), rel=1e-9, abs=1e-7)
    assert fastdtw(a, b) >= dtw(a, b) - 1e-7  # FastDTW only restricts the warping window


def test_fastdtw_matches_package():
    package = pytest.importorskip("fastdtw")
    rng = np.random.default_rng(0)
    for _ in range(30):
        a = np.cumsum(rng.normal(size=(rng.integers(1, 60), 3)) * 5, axis=0)
        b = np.cumsum(rng.normal(size=(rng.integers(1, 60), 3)) * 5, axis=0)
        want = package.fastdtw(a, b, dist=lambda p, q: np.linalg.norm(q - p, ord=2))[0]
        assert fastdtw(a, b) == pytest.approx(want, rel=1e-12)


def test_bad_input_is_typed():
    ok = [(0, 0, 0)]
    for path in ([], [(0, 0)], [(0, 0, float("nan"))], "abc", [(0, 0, "x")], None):
        with pytest.raises(MetricsError):
            episode_metrics(path, ok, (0, 0, 0))
    with pytest.raises(MetricsError):
        episode_metrics(ok, ok, (0, 0))
    for radius in (0, -1, float("inf")):
        with pytest.raises(MetricsError):
            episode_metrics(ok, ok, (0, 0, 0), success_radius=radius)


def test_aggregate():
    eps = [
        {"ne": 10.0, "success": 1.0, "oracle_success": 1.0, "ndtw": 0.8, "sdtw": 0.8, "spl": 0.5,
         "path_length": 100.0, "collision": False},
        {"ne": 50.0, "success": 0.0, "oracle_success": 1.0, "ndtw": 0.2, "sdtw": 0.0, "spl": 0.0,
         "path_length": 60.0, "collision": True},
    ]
    out = aggregate(eps)
    assert out == pytest.approx({"sr": 50.0, "osr": 100.0, "ne": 30.0, "ndtw": 50.0, "sdtw": 40.0,
                                 "spl": 25.0, "path_length": 80.0, "collision_rate": 50.0,
                                 "episodes": 2})
    for ep in eps:
        del ep["collision"]
    assert "collision_rate" not in aggregate(eps)
    del eps[0]["path_length"]
    assert "path_length" not in aggregate(eps)
    with pytest.raises(MetricsError):
        aggregate([])
    with pytest.raises(MetricsError):
        aggregate([{"ne": 1.0}])


def test_difficulty_levels_and_per_level_aggregate():
    from aeroact_ros.metrics import aggregate_by_difficulty, difficulty

    assert [difficulty(n) for n in (1, 29, 30, 60, 61, 200)] == ["easy", "easy", "moderate", "moderate", "hard", "hard"]
    eps = [{"ne": 1.0, "success": 1.0, "oracle_success": 1.0, "ndtw": 1.0, "sdtw": 1.0, "spl": 1.0, "collision": 0.0},
           {"ne": 9.0, "success": 0.0, "oracle_success": 1.0, "ndtw": 0.5, "sdtw": 0.0, "spl": 0.0, "collision": 1.0}]
    by = aggregate_by_difficulty(eps, ["easy", "hard"])
    assert set(by) == {"easy", "hard"} and by["easy"]["sr"] == 100.0 and by["hard"]["sr"] == 0.0
    assert by["hard"]["collision_rate"] == 100.0 and by["easy"]["episodes"] == 1
    with pytest.raises(MetricsError):
        aggregate_by_difficulty(eps, ["easy"])
