"""The selection for reconstruction on constructed signals: known motion, stillness, blur and segments."""
from __future__ import annotations

import numpy as np
import pytest

from keyshot_torch.errors import InputError, ShapeError
from keyshot_torch.frames.config import SelectionConfig
from keyshot_torch.frames.overlap import covered_fraction, step_matrices
from keyshot_torch.frames.selection import FrameSignals, auto_bounds, select, select_keyshot, sharpest_per_window, uniform

SIZE = (512, 384)


def signals(shift_px, sharpness=None, segments=None, revisits=None) -> FrameSignals:
    """Analysed frames panning right by ``shift_px[i]`` pixels at step i (0 for the first)."""
    shift_px = np.asarray(shift_px, dtype=float)
    count = len(shift_px)
    motion = np.zeros((count, 4))
    motion[:, 0] = 1.0
    motion[:, 2] = -shift_px  # the view moves right: earlier pixels move left
    return FrameSignals(
        frames=np.arange(count) * 3, t_ns=np.arange(count) * 100_000_000, steps=step_matrices(motion),
        measured=np.ones(count, bool), similarity=np.ones(count),
        sharpness=np.full(count, 100.0) if sharpness is None else np.asarray(sharpness, float),
        segments=np.array([[0, count - 1, count // 2]]) if segments is None else np.asarray(segments),
        revisits=np.zeros((0, 3), np.int64) if revisits is None else np.asarray(revisits), size=SIZE)


def test_covered_fraction_of_known_shifts_and_zoom():
    assert covered_fraction(np.eye(3), SIZE) == pytest.approx(1.0)
    shift = np.eye(3)
    shift[0, 2] = -128  # a quarter of the width
    assert covered_fraction(shift, SIZE) == pytest.approx(0.75, abs=1e-3)
    zoom = np.diag([2.0, 2.0, 1.0])  # moving in: the later frame shows a quarter of the earlier one
    assert covered_fraction(zoom, SIZE) == pytest.approx(0.25, abs=1e-3)
    assert covered_fraction(np.diag([0.5, 0.5, 1.0]), SIZE) == pytest.approx(0.25, abs=1e-3)


def test_consecutive_kept_frames_overlap_by_the_threshold():
    kept = select_keyshot(signals([0] + [10.24] * 99))  # 2 % of the width a step
    overlaps = [k.overlap for k in kept[1:]]
    assert min(overlaps) >= 0.7 - 1e-6
    # 30 % of 512 px is 15 steps: one frame every 8-15 steps
    assert 7 <= len(kept) <= 15, [k.position for k in kept]


def test_a_still_camera_gets_no_frames():
    shifts = [0] + [10.0] * 30 + [0.0] * 60 + [10.0] * 30  # moving, standing still for 6 s, moving
    kept = select_keyshot(signals(shifts, segments=[[0, 120, 10]]))
    still = [k.position for k in kept if 32 <= k.position <= 89]
    assert still == [], [k.position for k in kept]
    budget = select_keyshot(signals(shifts, segments=[[0, 120, 10]]), budget=12)
    assert len(budget) == 12
    assert len([k for k in budget if 33 <= k.position <= 88]) <= 1


def test_the_sharp_frame_next_to_a_blurred_one_is_kept():
    sharpness = np.full(60, 100.0)
    plain = [k.position for k in select_keyshot(signals([0] + [10.24] * 59, sharpness))]
    blurred = np.array(plain[1:-1])
    sharpness[blurred] = 10.0  # every frame the plain rule keeps is now blurred; its neighbours are sharp
    kept = [k.position for k in select_keyshot(signals([0] + [10.24] * 59, sharpness))]
    assert not set(kept) & set(blurred.tolist()), (plain, kept)
    assert len(kept) == len(plain)


@pytest.mark.parametrize("budget", [2, 5, 17, 40])
def test_budget_is_kept_exactly(budget):
    s = signals([0] + list(np.random.default_rng(3).uniform(0, 20, 79)))
    for selector in ("keyshot", "uniform", "sharpest"):
        kept = select(s, selector, budget)
        positions = [k.position for k in kept]
        assert len(kept) == budget and positions == sorted(set(positions)), selector


def test_each_segment_is_covered_and_a_revisit_is_reported_not_added():
    shifts = [0] + [10.0] * 20 + [0.0] * 30 + [10.0] * 20 + [0.0] * 30
    segments = [[0, 20, 10], [21, 50, 35], [51, 70, 60], [71, 100, 85]]
    config = SelectionConfig(min_auto_fraction=0.0)  # no floor: only the segments add frames
    kept = select_keyshot(signals(shifts, segments=segments), config=config)
    for first, last, _ in segments:
        assert any(first <= k.position <= last for k in kept), (first, last, [k.position for k in kept])
    revisited = select_keyshot(signals(shifts, segments=segments, revisits=[[75, 30, 900]]), config=config)
    assert not any(71 <= k.position <= 100 and k.reason == "segment" for k in revisited)
    assert len(revisited) < len(kept)
    assert all("revisit of frame 90" in k.reason for k in revisited if k.position >= 75)


def test_auto_keeps_at_most_a_quarter():
    kept = select_keyshot(signals([0] + [200.0] * 99))  # every step changes most of the view
    assert len(kept) == 25
    config = SelectionConfig()
    assert auto_bounds(50, config) == (5, 12)  # the floor grows with the clip: a tenth of it
    assert auto_bounds(10, config) == (3, 3)  # never fewer than min_frames
    assert auto_bounds(2, config) == (2, 2)
    assert len(select_keyshot(signals([0] * 50))) == 5
    assert len(select_keyshot(signals([0] * 10))) == config.min_frames


def test_frames_the_floor_adds_go_where_the_view_changes():
    shifts = [0] + [0.0] * 60 + [30.0] * 10 + [0.0] * 60  # 12 s still, 1 s of pan, 12 s still
    kept = [k.position for k in select_keyshot(signals(shifts, segments=[[0, 130, 65]]))]
    assert len(kept) == 14
    assert sum(58 <= p <= 73 for p in kept) >= 9, kept


def test_baselines_place_frames_as_their_tools_do():
    s = signals([0] + [5.0] * 99, sharpness=np.arange(100) % 10)
    assert [k.position for k in uniform(s, 5)] == [0, 25, 50, 74, 99]
    assert [k.position for k in sharpest_per_window(s, 5)] == [9, 29, 49, 69, 89]


def test_bad_budgets_and_shapes_are_refused():
    s = signals([0] * 10)
    with pytest.raises(InputError, match="at least 2"):
        select_keyshot(s, budget=1)
    with pytest.raises(InputError, match="11 frames asked for"):
        select(s, "uniform", 11)
    with pytest.raises(InputError, match="needs --budget"):
        select(s, "sharpest", None)
    with pytest.raises(ShapeError, match="sharpness"):
        FrameSignals(s.frames, s.t_ns, s.steps, s.measured, s.similarity, s.sharpness[:3], s.segments, s.revisits, SIZE)


def test_a_budget_below_what_fast_turns_need_spreads_over_the_sequence():
    # whip turns: every step moves a whole width, so no two frames overlap and every frame would be kept
    kept = [k.position for k in select_keyshot(signals([0] + [600.0] * 99), budget=10)]
    assert len(kept) == 10
    assert max(np.diff([0] + kept + [99])) <= 20, kept  # evenly: 11; dropping the first ones: 90
