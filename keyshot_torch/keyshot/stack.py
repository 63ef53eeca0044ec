"""The space-time (xyt) stack of per-cell similarities and its Gaussian integration (key-shot method, step 3).

Frame ``t`` contributes the ``rows x columns`` map ``S_t`` of cell similarities between frame t and the
previous frame warped onto it. A grid position is carried along with the estimated frame-to-frame motion, so
each cell of frame t follows the scene point it shows through the other frames of the window
``{t-δ..t+δ}``: the cell centre ``p_t`` is at ``p_u = M_u ... M_{t+1} p_t`` in a later frame u and at
``p_u = M_{u+1}^-1 ... M_t^-1 p_t`` in an earlier one (``M_k`` maps frame k-1 pixels to frame k pixels).
The position is composed continuously and only looked up in the grid (the cell holding the pixel nearest to
it); snapping it to a cell at every step would freeze any motion slower than half a cell per frame. A
position outside the image contributes a similarity of 0: the scene point has left the view, and the track
counts 0 from there on. A track is also lost at a step whose motion could not be measured (a cut, a blank or
blurred frame) where the cell is less similar than ``break_below``: without that, a hard cut between two
steady shots would lower the consistency by a single frame's Gaussian weight only.

The accumulated similarity of a cell is the Gaussian-weighted mean of the similarities along its track,
``A_t = Σ_τ w_τ S_{t+τ}(p_{t+τ}) / Σ_τ w_τ`` with ``w_τ = exp(-τ² / 2σ²)``, over the frames of the window
that exist (the weights are renormalised at the ends of a sequence, so a constant integrates to itself). The
consistency of frame t is the mean of ``A_t`` over the grid.

Streaming: :class:`SpaceTimeStack` keeps a ring buffer of the last ``2δ + 1`` similarity maps and motions and
returns frame t's accumulated map when frame ``t + δ`` arrives (its latency is δ), the rest at
:meth:`SpaceTimeStack.finish`.
"""
from __future__ import annotations

import functools
from collections import deque

import numpy as np

from ..errors import InputError, ShapeError
from .config import KeyShotConfig

Grid = tuple[int, int]
Size = tuple[int, int]


@functools.lru_cache(maxsize=8)
def _centre_axes(grid: Grid, size: Size) -> tuple[np.ndarray, np.ndarray]:
    """The x of the cell centres of a grid row and the y of those of a column (:func:`cell_centres`).

    Shape: ``(columns,)``, ``(rows,)``; cached, do not modify.
    """
    columns, rows = grid
    width, height = size
    return (np.arange(columns) + 0.5) * width / columns - 0.5, (np.arange(rows) + 0.5) * height / rows - 0.5


def cell_centres(grid: Grid, size: Size) -> np.ndarray:
    """Pixel coordinates of the cell centres, row by row (pixel centres at integers).

    Cell ``(i, j)`` spans ``[j W / C, (j + 1) W / C)`` horizontally in pixel-edge coordinates, so its centre
    is at ``x = (j + 0.5) W / C - 0.5``.

    Shape: output ``(rows * columns, 2)`` ``(x, y)``.
    """
    xx, yy = np.meshgrid(*_centre_axes(tuple(grid), tuple(size)))
    return np.stack([xx.ravel(), yy.ravel()], -1)


@functools.lru_cache(maxsize=8)
def _axis_cells(grid: Grid, size: Size) -> tuple[np.ndarray, np.ndarray]:
    """Per axis, the cell offset of every pixel as in the grid histograms, framed by a one-pixel border.

    ``rows_lut[py + 1] + columns_lut[px + 1]`` is the flat cell of pixel ``(px, py)``; the border entries are
    so negative that any sum with one of them is below -1. Shape: ``(H + 2,)``, ``(W + 2,)`` int64; read-only.
    """
    columns, rows = grid
    width, height = size
    outside = -2 * rows * columns
    rows_lut = np.full(height + 2, outside, np.int64)
    rows_lut[1:-1] = np.arange(height) * rows // height * columns
    columns_lut = np.full(width + 2, outside, np.int64)
    columns_lut[1:-1] = np.arange(width) * columns // width
    for lut in (rows_lut, columns_lut):
        lut.setflags(write=False)
    return rows_lut, columns_lut


def cells_at(points_xy: np.ndarray, grid: Grid, size: Size) -> np.ndarray:
    """Flat index ``row * columns + column`` of the cell holding the pixel nearest to each point; -1 outside.

    A pixel ``(px, py)`` belongs to cell ``(py * rows // H, px * columns // W)``, as in the grid histograms.

    Shape: points_xy ``(..., 2)`` -> ``(...)`` int64.
    """
    return _cells_at_xy(points_xy[..., 0], points_xy[..., 1], grid, size)


def _cells_at_xy(x: np.ndarray, y: np.ndarray, grid: Grid, size: Size) -> np.ndarray:
    width, height = size
    rows_lut, columns_lut = _axis_cells(tuple(grid), tuple(size))
    # the nearest pixel is floor(p + 0.5); one more for the border, where everything outside lands
    column = np.clip(x + 1.5, 0, width + 1).astype(np.intp)
    row = np.clip(y + 1.5, 0, height + 1).astype(np.intp)
    return np.maximum(rows_lut.take(row) + columns_lut.take(column), -1)


def homogeneous(matrix: np.ndarray) -> np.ndarray:
    """``(2, 3)`` affine -> ``(3, 3)``."""
    matrix = np.asarray(matrix, dtype=np.float64)
    if matrix.shape != (2, 3) or not np.isfinite(matrix).all():
        raise ShapeError(f"motion matrix: expected a finite (2, 3) affine, got shape {matrix.shape}")
    return np.vstack([matrix, [0.0, 0.0, 1.0]])


def window_transforms(motions: np.ndarray, centre: int) -> np.ndarray:
    """Maps from the centre frame's pixels to every frame of a window.

    Args:
        motions: ``motions[k]`` maps window frame ``k - 1`` to window frame ``k`` (``motions[0]`` is unused).
        centre: the window index of the frame whose cells are tracked.

    Shape:
        motions: ``(K, 3, 3)``; output ``(K, 3, 3)``, ``output[centre]`` is the identity.
    """
    count = len(motions)
    if not 0 <= centre < count:
        raise ShapeError(f"window_transforms: centre {centre} outside the window of {count} frames")
    out = np.empty((count, 3, 3))
    out[centre] = np.eye(3)
    for k in range(centre + 1, count):
        out[k] = motions[k] @ out[k - 1]
    if centre > 0:
        inverses = np.linalg.inv(motions[1:centre + 1])  # inverses[k] undoes motions[k + 1]
        for k in range(centre - 1, -1, -1):
            out[k] = inverses[k] @ out[k + 1]
    return out


def track_cells(transforms: np.ndarray, grid: Grid, size: Size) -> np.ndarray:
    """The cell every cell centre of the centre frame is at in each frame of the window (-1 out of view).

    Shape: transforms ``(K, 3, 3)`` -> ``(K, rows * columns)`` int64.
    """
    x, y = _centre_axes(tuple(grid), tuple(size))
    # cell centres lie on a grid, so each coordinate is a column term plus a row term (and elementwise
    # arithmetic avoids small BLAS calls, whose threads spin against the decoding thread)
    a = transforms[:, :2, :, None]
    points_x = (a[:, 0, 0] * x + a[:, 0, 2])[:, None, :] + (a[:, 0, 1] * y)[:, :, None]
    points_y = (a[:, 1, 0] * x + a[:, 1, 2])[:, None, :] + (a[:, 1, 1] * y)[:, :, None]
    count = len(transforms)
    return _cells_at_xy(points_x.reshape(count, -1), points_y.reshape(count, -1), grid, size)


def gaussian_weights(delta: int, sigma: float) -> np.ndarray:
    """``exp(-τ² / 2σ²)`` for ``τ = -δ..δ``. Shape: ``(2δ + 1,)``."""
    if delta < 0 or not sigma > 0:
        raise InputError(f"gaussian_weights: expected delta >= 0 and sigma > 0, got {delta}, {sigma}")
    tau = np.arange(-delta, delta + 1, dtype=np.float64)
    return np.exp(-0.5 * (tau / sigma) ** 2)


def accumulate(similarities: np.ndarray, cells: np.ndarray, weights: np.ndarray, centre: int,
               measured: np.ndarray | None = None, break_below: float = KeyShotConfig.track_break) -> np.ndarray:
    """Weighted mean of the similarities along the tracks; a lost scene point counts 0.

    A track is followed outwards from the centre frame until the scene point is lost: its position leaves
    the view, or a step whose motion could not be measured (a cut, a blank or blurred frame) finds the cell
    less similar than ``break_below``. The step that loses it counts with its similarity (0 out of view),
    every step beyond it with 0, even if the position comes back into view.

    Args:
        similarities: per-frame cell similarity maps of the window's frames that exist, flattened;
            ``similarities[k]`` compares window frame k with frame k-1.
        cells: their track cells (:func:`track_cells`), -1 out of view.
        weights: the frames' weights (not normalised).
        centre: the window index of the frame whose cells are tracked.
        measured: per frame, whether the motion into it was measured (None: all were).
        break_below: see above.

    Shape:
        similarities ``(K, rows * columns)``, cells ``(K, rows * columns)``, weights ``(K,)``,
        measured ``(K,)`` -> ``(rows * columns,)``.
    """
    count, size = similarities.shape
    lost = cells < 0
    along = similarities.take(np.maximum(cells, 0) + np.arange(0, count * size, size)[:, None])
    along[lost] = 0.0
    if measured is not None:
        unmeasured = np.flatnonzero(~np.asarray(measured, dtype=bool))
        lost[unmeasured] |= along[unmeasured] < break_below
    kept = ~lost
    # later frames: the step into frame k counts if no step after the centre and before k lost the point
    along[centre + 2:] *= np.cumprod(kept[centre + 1:-1], axis=0, dtype=bool)
    # earlier frames: frame k is reached from the centre through the steps centre, centre-1, ..., k+1
    if centre > 0:
        along[centre - 1::-1] *= np.cumprod(kept[centre:0:-1], axis=0, dtype=bool)
    return np.einsum("k,kc->c", weights, along) / weights.sum()


class SpaceTimeStack:
    """Streaming Gaussian integration of cell similarities along motion-compensated tracks.

    Args:
        grid: ``(columns, rows)`` of the similarity maps.
        size: ``(width, height)`` of the images the motions are in (working resolution).
        delta: half-width δ of the window, in frames; the latency.
        sigma: the Gaussian's standard deviation in frames.
        break_below: an unmeasured motion step with a cell similarity below this loses the track
            (:func:`accumulate`).

    :meth:`push` takes frame n's similarity map and the motion from frame n-1 to n (the identity for the first
    frame) and returns ``(t, accumulated)`` for every frame t that became complete (``t = n - δ``); :meth:`finish`
    returns the remaining frames, integrated over the part of their window that exists.

    The buffer holds the frames of the next window to integrate, each with the map from the window's centre
    frame to it (:func:`window_transforms`, kept up to date rather than recomposed for every window: a new
    frame's map is its motion times the previous frame's, and moving the centre on one frame multiplies every
    map by the inverse of the motion into the new centre).
    """

    def __init__(self, grid: Grid, size: Size, delta: int, sigma: float,
                 break_below: float = KeyShotConfig.track_break):
        self.grid = tuple(grid)
        self.break_below = float(break_below)
        self.size = tuple(size)
        self.delta = int(delta)
        self.weights = gaussian_weights(self.delta, sigma)
        self.latency = self.delta
        self._similarities: deque[np.ndarray] = deque()
        self._motions: deque[np.ndarray] = deque()
        self._measured: deque[bool] = deque()
        self._from_centre = np.zeros((0, 3, 3))  # the map from frame self._next to each buffered frame
        self._first = 0  # frame index of the oldest buffered frame
        self._next = 0  # the next frame to integrate
        self._count = 0  # frames pushed

    def push(self, similarity: np.ndarray, motion: np.ndarray, measured: bool = True
             ) -> list[tuple[int, np.ndarray]]:
        """Take the next frame: its similarity map, the motion into it and whether that was measured.

        Shape: similarity ``(rows, columns)``, motion ``(2, 3)``; outputs ``(rows, columns)``.
        """
        columns, rows = self.grid
        similarity = np.asarray(similarity, dtype=np.float64)
        if similarity.shape != (rows, columns):
            raise ShapeError(f"SpaceTimeStack.push: similarity: expected shape ({rows}, {columns}), "
                             f"got {similarity.shape}")
        motion = homogeneous(motion)
        self._similarities.append(similarity.ravel())
        self._motions.append(motion)
        self._measured.append(bool(measured))
        if self._next < self._count:
            latest = motion @ self._from_centre[-1]
        else:  # all pushed frames are integrated (none yet, or δ = 0): the new one is the next centre
            if len(self._from_centre):
                self._from_centre = np.einsum("kij,jl->kil", self._from_centre, np.linalg.inv(motion))
            latest = np.eye(3)
        self._from_centre = np.concatenate([self._from_centre, latest[None]])
        self._count += 1
        out = []
        while self._next + self.delta < self._count:
            out.append(self._integrate(self._next))
        return out

    def finish(self) -> list[tuple[int, np.ndarray]]:
        """Integrate the frames still waiting for their look-ahead."""
        out = []
        while self._next < self._count:
            out.append(self._integrate(self._next))
        return out

    def _integrate(self, t: int) -> tuple[int, np.ndarray]:
        lo = max(0, t - self.delta)
        hi = min(self._count - 1, t + self.delta)
        while self._first < lo:  # drop what no later window needs
            for buffer in (self._similarities, self._motions, self._measured):
                buffer.popleft()
            self._from_centre = self._from_centre[1:]
            self._first += 1
        # the buffer now holds exactly the window lo..hi
        similarities = np.stack(self._similarities)
        measured = np.fromiter(self._measured, bool, len(self._measured))
        cells = track_cells(self._from_centre, self.grid, self.size)
        weights = self.weights[lo - t + self.delta:hi - t + self.delta + 1]
        accumulated = accumulate(similarities, cells, weights, t - lo, measured, self.break_below)
        self._next = t + 1
        if self._next < self._count:  # move the centre on to the next frame (push does it when it arrives)
            centre = self._next - self._first
            undo = np.linalg.inv(self._motions[centre])
            self._from_centre = np.einsum("kij,jl->kil", self._from_centre, undo)
            self._from_centre[centre] = np.eye(3)
        columns, rows = self.grid
        return t, accumulated.reshape(rows, columns)


def integrate_stack(similarities: np.ndarray, motions: np.ndarray, size: Size, delta: int, sigma: float,
                    measured: np.ndarray | None = None, break_below: float = KeyShotConfig.track_break
                    ) -> np.ndarray:
    """Batch form of :class:`SpaceTimeStack`: the accumulated similarity of every frame.

    Shape: similarities ``(N, rows, columns)``, motions ``(N, 2, 3)``, measured ``(N,)`` (None: all) ->
    ``(N, rows, columns)``.
    """
    similarities = np.asarray(similarities, dtype=np.float64)
    if similarities.ndim != 3:
        raise ShapeError(f"integrate_stack: similarities: expected (N, rows, columns), got {similarities.shape}")
    motions = np.asarray(motions, dtype=np.float64)
    if motions.shape != (len(similarities), 2, 3):
        raise ShapeError(f"integrate_stack: motions: expected ({len(similarities)}, 2, 3), got {motions.shape}")
    measured = np.ones(len(similarities), bool) if measured is None else np.asarray(measured, dtype=bool)
    if measured.shape != (len(similarities),):
        raise ShapeError(f"integrate_stack: measured: expected ({len(similarities)},), got {measured.shape}")
    rows, columns = similarities.shape[1:]
    stack = SpaceTimeStack((columns, rows), size, delta, sigma, break_below)
    out = np.empty_like(similarities)
    for similarity, motion, ok in zip(similarities, motions, measured):
        for t, accumulated in stack.push(similarity, motion, ok):
            out[t] = accumulated
    for t, accumulated in stack.finish():
        out[t] = accumulated
    return out
