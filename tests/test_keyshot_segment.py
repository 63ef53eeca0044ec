"""Segments, key-shots and key-frames from a consistency curve; the similarity matrix."""
from __future__ import annotations

import math

import numpy as np
import pytest

from keyshot_torch.errors import InputError, ShapeError
from keyshot_torch.keyshot.segment import (
    SegmentParams,
    StreamingSegmenter,
    appearance_similarity_matrix,
    segment_consistency,
    smooth,
)

PARAMS = SegmentParams(boundary_window=10, boundary_depth=0.25, boundary_sigma=0.0, peak_window=10,
                       peak_sigma=2.0, max_gap=None, seed=0)


def bump(n: int, centre: float, width: float) -> np.ndarray:
    return np.exp(-0.5 * ((np.arange(n) - centre) / width) ** 2)


def curve_with_known_minima() -> np.ndarray:
    """Deep dips at 40, 90 and 150, a shallow one (0.1) at 120, peaks near 20, 65, 110 and 175."""
    n = 200
    c = 0.6 + 0.2 * sum(bump(n, p, 6) for p in (20, 65, 110, 175))
    c -= 0.5 * sum(bump(n, m, 4) for m in (40, 90, 150))
    c -= 0.1 * bump(n, 120, 4)
    return c


def test_known_minima_give_the_boundaries_and_peaks_the_keyshots():
    curve = curve_with_known_minima()
    segments, keyframes = segment_consistency(curve, PARAMS)
    assert [s.start for s in segments] == [0, 40, 90, 150]
    assert [s.end for s in segments] == [39, 89, 149, 199]
    highest = [s.start + int(np.argmax(curve[s.start:s.end + 1])) for s in segments]
    assert np.allclose(highest, [20, 65, 110, 175], atol=1)
    # key-frames are the peaks of z (smoothed, σ = 2): the key-shot, the segment's key-frame of highest
    # consistency, is within a frame of the raw maximum; without smoothing it is the maximum
    assert np.allclose([s.keyshot for s in segments], highest, atol=1)
    unsmoothed = SegmentParams(10, 0.25, 0.0, 10, 0.0, None, 0)
    assert [s.keyshot for s in segment_consistency(curve, unsmoothed)[0]] == highest
    assert set(s.keyshot for s in segments) <= set(keyframes)
    assert keyframes == sorted(keyframes)


def test_shallow_or_unrisen_minima_and_too_short_segments_are_not_boundaries():
    n = 120
    # a dip at 60 whose right side never rises back by the depth within the window
    c = np.where(np.arange(n) < 60, 0.9, 0.55) - 0.2 * bump(n, 60, 2)
    assert [s.start for s in segment_consistency(c, PARAMS)[0]] == [0]
    c = np.where(np.arange(n) < 60, 0.9, 0.55) - 0.3 * bump(n, 60, 2)  # rises by 0.3 after it: a boundary
    assert [s.start for s in segment_consistency(c, PARAMS)[0]] == [0, 60]
    # 0.3 deep on the left, 0.2 on the right: a boundary only when the shallower side may be 0.15 deep
    c = np.where(np.arange(n) < 60, 0.9, 0.8) - 0.2 * bump(n, 60, 2)
    assert [s.start for s in segment_consistency(c, PARAMS)[0]] == [0]
    one_sided = SegmentParams(10, 0.25, 0.0, 10, 2.0, None, 0, boundary_depth_both=0.15)
    assert [s.start for s in segment_consistency(c, one_sided)[0]] == [0, 60]
    c = np.where(np.arange(n) < 60, 0.9, 0.7) - 0.1 * bump(n, 60, 2)  # 0.1 on the right: still none
    assert [s.start for s in segment_consistency(c, one_sided)[0]] == [0]
    # a whip pan: 15 frames of consistency near 0, longer than the window; only with a floor is the rise after
    # it seen, and the boundary is at the floor's first frame
    frames = np.arange(n)
    c = np.where((frames >= 50) & (frames < 65), 0.02 + 0.005 * (frames % 2), 0.9)
    assert [s.start for s in segment_consistency(c, PARAMS)[0]] == [0]
    floored = SegmentParams(10, 0.25, 0.0, 10, 2.0, None, 0, boundary_floor=0.05)
    assert [s.start for s in segment_consistency(c, floored)[0]] == [0, 50]
    assert StreamingSegmenter(floored).latency == PARAMS.peak_window + 2 * PARAMS.boundary_window
    # two deep dips 6 frames apart (closer than the 10-frame window): one boundary, at the lower one
    c = 0.9 - 0.6 * bump(n, 50, 1.5) - 0.5 * bump(n, 56, 1.5)
    assert [s.start for s in segment_consistency(c, PARAMS)[0]] == [0, 50]
    # a deep dip 5 frames after the start would leave a too short first segment
    c = 0.9 - 0.6 * bump(n, 5, 1.5)
    assert [s.start for s in segment_consistency(c, PARAMS)[0]] == [0]


def test_every_segment_has_a_keyframe_and_events_respect_the_latency():
    rng = np.random.default_rng(7)
    params = SegmentParams(8, 0.15, 1.0, 6, 2.0, 30, 1)
    for _ in range(5):
        curve = smooth(rng.uniform(0, 1, 300), 3.0)
        segmenter = StreamingSegmenter(params)
        for k, value in enumerate(curve):
            for event in segmenter.push(value):
                assert k - event.index <= segmenter.latency
        segmenter.finish()
        segments, keyframes = segmenter.segments, segmenter.keyframes
        assert segments[0].start == 0 and segments[-1].end == 299
        assert all(a.end + 1 == b.start for a, b in zip(segments, segments[1:]))
        assert all(b.start - a.start > params.boundary_window for a, b in zip(segments, segments[1:]))
        for s in segments:
            inside = [k for k in keyframes if s.start <= k <= s.end]
            assert inside and s.keyshot == max(inside, key=lambda k: (curve[k], -k))


def test_latency_formula():
    params = SegmentParams(15, 0.25, 1.0, 15, 5.0, None, 0)
    assert StreamingSegmenter(params).latency == 15 + max(15, 15 + 3)


def test_intermediate_keyframes_in_a_long_constant_segment_are_seeded():
    params = SegmentParams(10, 0.25, 0.0, 10, 0.0, 40, seed=3)
    segments, keyframes = segment_consistency(np.full(400, 0.8), params)
    assert len(segments) == 1 and segments[0].keyshot == 0  # a flat curve peaks at its first frame
    gaps = np.diff(keyframes)
    assert keyframes[0] == 0 and len(keyframes) >= 400 // 40
    assert np.all((gaps >= math.ceil(40 / 2)) & (gaps <= 40))
    assert segment_consistency(np.full(400, 0.8), params)[1] == keyframes  # same seed, same draws
    other = SegmentParams(10, 0.25, 0.0, 10, 0.0, 40, seed=4)
    assert segment_consistency(np.full(400, 0.8), other)[1] != keyframes
    no_draws = SegmentParams(10, 0.25, 0.0, 10, 0.0, None, seed=3)
    assert segment_consistency(np.full(400, 0.8), no_draws)[1] == [0]


def test_single_frame_empty_and_bad_values():
    segments, keyframes = segment_consistency(np.array([0.4]), PARAMS)
    assert [(s.start, s.end, s.keyshot) for s in segments] == [(0, 0, 0)] and keyframes == [0]
    assert segment_consistency(np.zeros(0), PARAMS) == ([], [])
    segmenter = StreamingSegmenter(PARAMS)
    with pytest.raises(ShapeError, match="frame 0"):
        segmenter.push(float("nan"))
    segmenter.finish()
    with pytest.raises(InputError, match="finished"):
        segmenter.push(0.5)
    with pytest.raises(InputError, match="boundary_depth"):
        SegmentParams(10, 0.0, 0.0, 10, 0.0, None, 0)
    with pytest.raises(InputError, match="boundary_floor"):
        SegmentParams(10, 0.2, 0.0, 10, 0.0, None, 0, boundary_floor=-0.1)
    with pytest.raises(InputError, match="boundary_depth_both"):
        SegmentParams(10, 0.2, 0.0, 10, 0.0, None, 0, boundary_depth_both=0.3)


def test_smooth_keeps_constants_and_renormalises_the_ends():
    assert np.allclose(smooth(np.full(50, 0.3), 4.0), 0.3)
    ramp = np.arange(20, dtype=float)
    assert np.allclose(smooth(ramp, 0.0), ramp)
    smoothed = smooth(ramp, 2.0)
    assert np.allclose(smoothed[6:14], ramp[6:14])  # a symmetric kernel keeps a line away from the ends
    assert smoothed[0] > ramp[0]  # at the end only the right half exists


def test_similarity_matrix_is_mean_cell_intersection():
    rng = np.random.default_rng(0)
    histograms = rng.uniform(size=(5, 3, 2, 4))
    histograms /= histograms.sum(-1, keepdims=True)
    matrix = appearance_similarity_matrix(histograms[[1, 3]], histograms, chunk=2)
    assert matrix.shape == (2, 5)
    assert np.allclose(matrix[0, 1], 1.0) and np.allclose(matrix[1, 3], 1.0)
    expected = np.minimum(histograms[1], histograms[4]).sum(-1).mean()
    assert np.isclose(matrix[0, 4], expected)
    disjoint = np.zeros((1, 1, 1, 4))
    disjoint[..., 0] = 1
    other = np.zeros((1, 1, 1, 4))
    other[..., 3] = 1
    assert appearance_similarity_matrix(disjoint, other)[0, 0] == 0.0
    with pytest.raises(ShapeError):
        appearance_similarity_matrix(histograms[:1], histograms[:, :2])


def test_similarity_matrix_temporary_is_bounded_and_the_values_do_not_depend_on_it():
    """Today's default compared 4096 frames with every key-frame at once: K x 4096 x 576 float32 temporaries
    (9.4 MB per key-frame, 9 GB for an hour's 1000 key-frames)."""
    import tracemalloc

    rng = np.random.default_rng(1)
    histograms = rng.uniform(size=(600, 6, 6, 16)).astype(np.float16)
    keys = histograms[::19]  # 32 key-frames: 44 MB of temporaries when compared with all 600 frames at once
    whole = appearance_similarity_matrix(keys, histograms, max_elements=2**40)
    tracemalloc.start()
    try:
        bounded = appearance_similarity_matrix(keys, histograms, max_elements=2**18)  # 1 MB temporaries
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert np.array_equal(bounded, whole) and bounded.dtype == np.float32
    assert peak < 8 * 2**20
    assert np.array_equal(appearance_similarity_matrix(keys, histograms, max_elements=576 * 3), whole)  # 3 keys


@pytest.mark.parametrize("floor", [None, 0.05])
def test_a_segmenter_without_history_decides_exactly_the_same_in_bounded_memory(floor):
    """A long curve of dwells and dips (flat floors too), seeded intermediate key-frames: the segmenter that drops
    the values it no longer reads emits the same events at the same pushes as the one that keeps them all."""
    rng = np.random.default_rng(7)
    n = 6000
    curve = 0.7 + 0.05 * smooth(rng.standard_normal(n), 3.0)
    for m in rng.choice(np.arange(50, n - 50), 60, replace=False):
        curve -= 0.5 * bump(n, m, rng.uniform(2, 8))
    params = SegmentParams(20, 0.25, 2.0, 15, 2.0, 40, seed=5, boundary_depth_both=0.2, boundary_floor=floor)
    full, bounded = StreamingSegmenter(params), StreamingSegmenter(params, keep_history=False)
    held = []
    for value in curve:
        assert full.push(value) == bounded.push(value)
        held.append(bounded.held)
    assert full.finish() == bounded.finish()
    assert (full.segments, full.keyframes, full.boundaries) == (bounded.segments, bounded.keyframes,
                                                                bounded.boundaries)
    assert len(full.segments) > 20 and len(full.keyframes) > 100
    # six per-frame histories (consistency, kinds, sharpness, histograms, two smoothed copies), the range window
    assert full.held == 6 * n + params.range_window
    assert max(held) < 6 * (StreamingSegmenter.DROP_EVERY + 2 * full.latency) + params.range_window
    assert bounded.consistency[n - 1] == curve[-1] and len(bounded.consistency) == n
    with pytest.raises(IndexError, match="dropped|outside"):
        bounded.consistency[0]
