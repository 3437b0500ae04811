"""AeroAct's keyframe sampler and the bounded KeyframeBuffer."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aeroact_ros.keyframes import KeyframeBuffer, sample_keyframe_indices


def _aeroact_sampler(n: int, k: int) -> list[int]:
    # The released code, verbatim in spirit: uniform over history, current frame appended.
    return list(np.linspace(0, n - 1, k - 1, endpoint=False).astype(int)) + [n - 1]


def _tag(i: int) -> np.ndarray:
    return np.full((2, 2, 3), i % 251, dtype=np.uint8) + np.array([i // 251 % 256, 0, 0], dtype=np.uint8)


def test_small_cases_by_hand():
    assert sample_keyframe_indices(0) == []
    assert sample_keyframe_indices(5) == [0, 1, 2, 3, 4]
    assert sample_keyframe_indices(8) == [0, 1, 2, 3, 4, 5, 6, 7]
    # n = 15: linspace(0, 14, 7, endpoint=False) = 0, 2, 4, ..., 12
    assert sample_keyframe_indices(15) == [0, 2, 4, 6, 8, 10, 12, 14]
    # n = 20: steps of 19/7 = 2.714 -> 0, 2, 5, 8, 10, 13, 16 then 19
    assert sample_keyframe_indices(20) == [0, 2, 5, 8, 10, 13, 16, 19]
    assert sample_keyframe_indices(10, k=2) == [0, 9]
    assert sample_keyframe_indices(10, k=1) == [9]


@pytest.mark.parametrize("bad", [-1, 1.5, True, "3"])
def test_sampler_rejects_bad_n(bad):
    with pytest.raises(ValueError):
        sample_keyframe_indices(bad)


def test_sampler_rejects_bad_k():
    with pytest.raises(ValueError):
        sample_keyframe_indices(5, 0)


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 100_000), st.integers(2, 16))
def test_sampler_is_aeroacts_and_keeps_first_and_current(n, k):
    got = sample_keyframe_indices(n, k)
    if n >= k:
        assert got == _aeroact_sampler(n, k)
        assert len(got) == k
    else:
        assert got == list(range(n))
    assert got[0] == 0 and got[-1] == n - 1 and got == sorted(set(got))


@pytest.mark.parametrize("k", [2, 3, 8])
def test_buffer_equals_keep_all_for_every_n(k):
    buf = KeyframeBuffer(k)
    n_max = 2000 if k == 8 else 600
    for n in range(1, n_max + 1):
        buf.add(_tag(n - 1), stamp=0.5 * (n - 1))
        frames, stamps = buf.sample_with_stamps()
        want = sample_keyframe_indices(n, k)
        assert stamps == [0.5 * i for i in want]
        assert all(np.array_equal(f, _tag(i)) for f, i in zip(frames, want))
        lowest = want[1] if n >= k else 1
        # held = frame 0 plus every index from the smallest future selection on
        assert buf.stored == (n if n < k else 1 + n - lowest)
    assert len(buf) == n_max and buf.exact


def test_every_held_frame_is_still_selectable():
    # The buffer is minimal: each frame it keeps is picked by some later sample.
    k, buf = 8, KeyframeBuffer(8)
    for n in range(1, 301):
        buf.add(_tag(n - 1), float(n))
    held = list(buf._held)
    for i in held:
        assert any(i in sample_keyframe_indices(m, k) for m in range(300, 300 + (i + 1) * (k - 1) + 2))


def test_memory_grows_as_fraction_k_minus_2_over_k_minus_1():
    buf = KeyframeBuffer(8)
    frame = np.zeros((224, 224, 3), np.uint8)
    for i in range(700):
        buf.add(frame, float(i))
    assert buf.stored == 1 + 700 - 99  # floor(699 / 7) = 99
    assert buf.nbytes == buf.stored * frame.nbytes


def test_cap_bounds_memory_and_keeps_first_and_current():
    buf = KeyframeBuffer(8, max_frames=20)
    for i in range(500):
        buf.add(_tag(i), float(i))
        assert buf.stored <= 20
        frames, stamps = buf.sample_with_stamps()
        assert stamps[0] == 0.0 and stamps[-1] == float(i)
        assert stamps == sorted(stamps) and len(frames) == min(i + 1, 8)
    assert not buf.exact
    # a served frame is never farther from the requested one than the widest held gap
    gap = max(b - a for a, b in zip(buf._held, buf._held[1:]))
    for want, got in zip(buf.sampled_indices(), buf.sample_with_stamps()[1]):
        assert abs(want - got) <= gap


def test_cap_large_enough_stays_exact():
    buf = KeyframeBuffer(8, max_frames=64)
    for i in range(60):
        buf.add(_tag(i), float(i))
    assert buf.exact and buf.sample_with_stamps()[1] == [float(i) for i in sample_keyframe_indices(60)]


def test_frames_are_copied_on_add():
    buf = KeyframeBuffer(8)
    frame = np.zeros((4, 4, 3), np.uint8)
    buf.add(frame, 0.0)
    frame[:] = 255
    assert buf.sample()[0].max() == 0


def test_bad_input_rejected_and_clear_resets():
    buf = KeyframeBuffer(8)
    assert buf.sample() == [] and len(buf) == 0
    with pytest.raises(ValueError):
        buf.add([[1, 2, 3]], 0.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        buf.add(np.zeros((0, 3)), 0.0)
    buf.add(np.zeros((2, 2, 3), np.uint8), 5.0)
    for stamp in (4.0, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            buf.add(np.zeros((2, 2, 3), np.uint8), stamp)
    assert len(buf) == 1
    buf.clear()
    assert len(buf) == 0 and buf.stored == 0 and buf.sample() == []
    buf.add(np.zeros((2, 2, 3), np.uint8), 1.0)  # stamps may restart after clear
    for k, cap in ((1, None), (8, 7), (8, 2.5)):
        with pytest.raises(ValueError):
            KeyframeBuffer(k, max_frames=cap)  # type: ignore[arg-type]


@pytest.mark.parametrize("strategy, held", [("fifo", 8), ("current", 1)])
def test_buffer_serves_the_fifo_and_current_histories_from_the_newest_frames(strategy: str, held: int) -> None:
    from aeroact_ros.keyframes import select_history

    buf = KeyframeBuffer(k=8, strategy=strategy)
    for i in range(30):
        buf.add(np.full((2, 2, 3), i, np.uint8), float(i))
        picked = [int(f[0, 0, 0]) for f in buf.sample()]
        assert picked == select_history(list(range(i + 1)), strategy, 8)
        assert buf.stored <= held and buf.exact
    with pytest.raises(ValueError, match="history"):
        KeyframeBuffer(k=8, strategy="lifo")
