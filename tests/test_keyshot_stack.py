"""Space-time stack: cell tracking along the motion, Gaussian integration, streaming == batch."""
from __future__ import annotations

import numpy as np
import pytest

from keyshot_torch.errors import ShapeError
from keyshot_torch.keyshot.stack import (
    SpaceTimeStack,
    cell_centres,
    cells_at,
    gaussian_weights,
    homogeneous,
    integrate_stack,
    track_cells,
    window_transforms,
)

GRID = (8, 6)  # columns, rows
SIZE = (64, 48)  # width, height: cells of 8 x 8 pixels
CELL = 8.0


def translation(tx: float, ty: float) -> np.ndarray:
    return np.array([[1.0, 0.0, tx], [0.0, 1.0, ty]])


def flat(i: int, j: int) -> int:
    return i * GRID[0] + j


def test_cell_centres_and_lookup_round_trip():
    centres = cell_centres(GRID, SIZE)
    assert centres.shape == (48, 2)
    assert np.allclose(centres[0], [3.5, 3.5]) and np.allclose(centres[-1], [59.5, 43.5])
    assert np.array_equal(cells_at(centres, GRID, SIZE), np.arange(48))
    outside = np.array([[-0.6, 10.0], [63.6, 10.0], [10.0, -0.6], [10.0, 47.6]])
    assert np.all(cells_at(outside, GRID, SIZE) == -1)
    # the nearest pixel decides: x = 7.4 is pixel 7 (cell 0), x = 7.6 is pixel 8 (cell 1)
    assert cells_at(np.array([[7.4, 0.0], [7.6, 0.0]]), GRID, SIZE).tolist() == [0, 1]


@pytest.mark.parametrize("k", [1, 2])
def test_pure_translation_of_k_cells_maps_cell_i_j_to_i_minus_k_j(k):
    # the scene moves k cells down between frames: cell (i, j) now showed at (i - k, j) in the previous frame
    motions = np.stack([homogeneous(translation(0.0, k * CELL))] * 3)
    transforms = window_transforms(motions, centre=1)
    cells = track_cells(transforms, GRID, SIZE)
    columns, rows = GRID
    for i in range(rows):
        for j in range(columns):
            before = flat(i - k, j) if i - k >= 0 else -1
            after = flat(i + k, j) if i + k < rows else -1
            assert cells[0, flat(i, j)] == before
            assert cells[1, flat(i, j)] == flat(i, j)
            assert cells[2, flat(i, j)] == after


def test_sideways_translation_and_continuous_tracks():
    # 3 pixels a frame to the right: a per-step snapped track would never move; the carried one moves a cell
    # after about 8 / 3 frames
    motions = np.stack([homogeneous(translation(3.0, 0.0))] * 7)
    cells = track_cells(window_transforms(motions, centre=3), GRID, SIZE)
    start = flat(2, 4)  # centre x = 35.5
    columns_seen = [c % GRID[0] for c in cells[:, start]]
    assert columns_seen == [3, 3, 4, 4, 4, 5, 5]  # x = 26.5, 29.5, 32.5, 35.5, 38.5, 41.5, 44.5


def test_window_transforms_compose_forward_and_invert_backward():
    rng = np.random.default_rng(3)
    motions = []
    for _ in range(5):
        angle, scale = rng.uniform(-0.1, 0.1), rng.uniform(0.9, 1.1)
        a, b = scale * np.cos(angle), scale * np.sin(angle)
        motions.append(homogeneous(np.array([[a, -b, rng.normal()], [b, a, rng.normal()]])))
    motions = np.stack(motions)
    T = window_transforms(motions, centre=2)
    assert np.allclose(T[2], np.eye(3))
    assert np.allclose(T[3], motions[3]) and np.allclose(T[4], motions[4] @ motions[3])
    assert np.allclose(T[1], np.linalg.inv(motions[2]))
    assert np.allclose(T[0], np.linalg.inv(motions[2] @ motions[1]))


def test_gaussian_integration_of_a_constant_is_the_constant():
    n, value = 30, 0.37
    similarities = np.full((n, GRID[1], GRID[0]), value)
    motions = np.stack([translation(0.0, 0.0)] * n)
    out = integrate_stack(similarities, motions, SIZE, delta=6, sigma=3.0)
    assert np.allclose(out, value)  # ends included: the weights are renormalised over the frames that exist


def test_integration_is_the_normalised_gaussian_mean_and_out_of_view_counts_zero():
    n, delta, sigma = 21, 4, 2.0
    values = np.linspace(0.2, 0.9, n)
    similarities = np.broadcast_to(values[:, None, None], (n, GRID[1], GRID[0])).copy()
    out = integrate_stack(similarities, np.stack([translation(0.0, 0.0)] * n), SIZE, delta, sigma)
    w = gaussian_weights(delta, sigma)
    assert np.allclose(out[10], w @ values[6:15] / w.sum())
    assert np.allclose(out[0], w[4:] @ values[:5] / w[4:].sum())
    # one cell (8 px) to the right per frame: the scene point of column j is in view at t + τ for
    # -j <= τ <= 7 - j only, and counts 0 elsewhere
    shifted = integrate_stack(np.ones((n, GRID[1], GRID[0])), np.stack([translation(CELL, 0.0)] * n), SIZE,
                              delta, sigma)
    tau = np.arange(-delta, delta + 1)
    for j in range(GRID[0]):
        in_view = (tau >= -j) & (tau <= GRID[0] - 1 - j)
        assert np.allclose(shifted[10, :, j], w[in_view].sum() / w.sum())


def test_streaming_equals_batch_and_latency_is_delta():
    rng = np.random.default_rng(0)
    n, delta = 25, 5
    similarities = rng.uniform(0.3, 1.0, (n, GRID[1], GRID[0]))
    motions = np.stack([translation(*rng.normal(0, 2, 2)) for _ in range(n)])
    batch = integrate_stack(similarities, motions, SIZE, delta, 2.5)
    stack = SpaceTimeStack(GRID, SIZE, delta, 2.5)
    assert stack.latency == delta
    got = {}
    for k in range(n):
        for t, accumulated in stack.push(similarities[k], motions[k]):
            assert t == k - delta
            got[t] = accumulated
    for t, accumulated in stack.finish():
        got[t] = accumulated
    assert sorted(got) == list(range(n))
    assert np.allclose(np.stack([got[t] for t in range(n)]), batch)
    assert len(stack._similarities) <= 2 * delta + 1  # the ring buffer stays bounded



def test_delta_zero_returns_the_frame_to_frame_similarities_unchanged():
    # a window of one frame: each frame's cells are tracked to themselves only, whatever the motion
    rng = np.random.default_rng(1)
    n, grid, size = 10, (8, 6), (160, 120)  # cells of 20 x 20 pixels
    similarities = rng.uniform(0.3, 1.0, (n, grid[1], grid[0]))
    shifts = np.stack([translation(40.0, 0.0)] * n)  # two cells a frame
    np.testing.assert_array_equal(integrate_stack(similarities, shifts, size, 0, 1.0), similarities)
    turns = np.stack([[[np.cos(a), -np.sin(a), 30.0], [np.sin(a), np.cos(a), -20.0]]
                      for a in rng.uniform(-0.3, 0.3, n)])
    measured = rng.random(n) > 0.5  # nor do unmeasured steps matter to a window of one frame
    np.testing.assert_array_equal(integrate_stack(similarities, turns, size, 0, 1.0, measured), similarities)


def test_single_frame_and_empty_input():
    one = integrate_stack(np.full((1, GRID[1], GRID[0]), 0.5), np.stack([translation(0, 0)]), SIZE, 4, 2.0)
    assert np.allclose(one, 0.5)
    empty = integrate_stack(np.zeros((0, GRID[1], GRID[0])), np.zeros((0, 2, 3)), SIZE, 4, 2.0)
    assert empty.shape == (0, GRID[1], GRID[0])


def test_bad_shapes_raise():
    stack = SpaceTimeStack(GRID, SIZE, 3, 1.0)
    with pytest.raises(ShapeError, match="similarity"):
        stack.push(np.ones((5, 5)), translation(0, 0))
    with pytest.raises(ShapeError, match="motion"):
        stack.push(np.ones((GRID[1], GRID[0])), np.eye(3))
    with pytest.raises(ShapeError, match="motions"):
        integrate_stack(np.ones((3, GRID[1], GRID[0])), np.zeros((2, 2, 3)), SIZE, 3, 1.0)


def test_a_track_is_lost_at_a_cut_and_stays_lost_out_of_view():
    n, delta, sigma = 21, 4, 2.0
    w = gaussian_weights(delta, sigma)
    still = np.stack([translation(0.0, 0.0)] * n)
    similarities = np.ones((n, GRID[1], GRID[0]))
    similarities[10] = 0.2  # frame 10 looks nothing like frame 9 ...
    measured = np.ones(n, bool)
    measured[10] = False  # ... and no motion could be measured: a cut
    out = integrate_stack(similarities, still, SIZE, delta, sigma, measured)
    assert np.allclose(out[9], (w[:5].sum() + 0.2 * w[5]) / w.sum())  # frames 11.. are beyond the cut
    assert np.allclose(out[10], (0.2 * w[4] + w[5:].sum()) / w.sum())  # frames ..9 are behind it
    # a measured step keeps the track whatever its similarity (a fast but tracked change)
    kept = integrate_stack(similarities, still, SIZE, delta, sigma)
    assert np.allclose(kept[9], (w.sum() - 0.8 * w[5]) / w.sum())
    # a track that leaves the view and comes back counts 0 after leaving: 2 cells right, then back
    motions = np.stack([translation(0.0, 0.0)] * n)
    motions[11, 0, 2], motions[13, 0, 2] = 2 * CELL, -2 * CELL
    out = integrate_stack(np.ones((n, GRID[1], GRID[0])), motions, SIZE, delta, sigma)
    last = GRID[0] - 1
    assert np.allclose(out[10, :, last], w[:5].sum() / w.sum())  # out of view from frame 11 on, for good
    assert np.allclose(out[10, :, 0], 1.0)  # the left column stays in view
