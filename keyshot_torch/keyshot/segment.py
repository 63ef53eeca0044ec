"""Consistency -> segments, key-shots and key-frames; the key-frame x frame similarity matrix (key-shot method, step 4).

The input is the per-frame consistency ``c`` (the mean accumulated similarity of the space-time stack), one
value at a time. Everything is decided with a bounded look-ahead, in frame order:

* **Boundaries.** ``y`` is ``c`` smoothed by a Gaussian of σ ``boundary_sigma`` (0: ``y = c``). Frame m starts
  a new segment when ``y[m]`` is the lowest value within ``± boundary_window`` (strictly lower than the
  frames before it, so the first of equal values wins), and both segments it separates are longer than
  ``boundary_window``. Its depth is measured on both sides: below the highest ``y`` of the segment it closes
  and below the highest ``y`` in the ``boundary_window`` frames after it. The deeper side must reach
  ``boundary_depth`` and the shallower ``boundary_depth_both`` (None: ``boundary_depth`` too). A walk between
  two items is itself a low, inconsistent stretch, so the turn out of an item (or into the next) is deep on
  the item's side and shallower on the walk's. With ``boundary_floor`` (not None) a minimum may be the start
  of a flat floor (a whip pan: at least ``boundary_window // 2`` frames within ``boundary_floor`` of the
  minimum); the "after" side is then measured in the ``boundary_window`` frames after the floor (counted up to
  ``boundary_window`` frames long), which doubles the boundary look-ahead. So boundaries are local minima with a two-sided depth
  (prominence) and segments are at least ``boundary_window + 1`` frames long.
* **Key-frames.** ``z`` is ``c`` smoothed by a Gaussian of σ ``peak_sigma``. Frame d is a key-frame (a peak)
  when ``z[d]`` is the highest within ``± peak_window`` *inside its own segment* (strictly higher than the
  frames before it). The segment's highest ``z`` is therefore always a peak: every segment has a key-frame.
  Within a segment, if no peak came ``g`` frames after the previous key-frame (or the segment start), frame
  ``previous + g`` becomes an intermediate key-frame, ``g`` drawn uniformly from
  ``[ceil(max_gap / 2), max_gap]`` by a seeded generator (one draw per gap, in frame order); while ``z``
  still rises within ``peak_window`` frames ahead (a peak is coming) the intermediate key-frame waits.
* **Key-shots.** A segment's key-shot is its key-frame of highest consistency ``c`` (the first on ties),
  fixed when the segment closes. With ``peak_sigma = 0`` (``z = c``) that is the segment's consistency
  maximum; with smoothing it can sit a frame or two from it.

Smoothing uses a truncated (±3σ) Gaussian renormalised at the ends of the sequence. A frame's key-frame
decision needs ``z`` up to ``peak_window`` frames ahead and the boundaries up to there, so the latency from
a consistency value to the last decision it affects is ``peak_window + max(r_z, L + r_y)`` with ``L`` the
boundary look-ahead (``boundary_window``, twice that with a floor) and ``r`` the smoothing radii (:attr:`StreamingSegmenter.latency`). The segmenter keeps the consistency and
its two smoothed copies as O(N) scalars, nothing per cell; with ``keep_history=False`` only the values its
decisions still look back to (a window of a few hundred frames), so its memory stays flat over a long stream.

The similarity matrix (:func:`appearance_similarity_matrix`) compares key-frames with every frame by the
mean, over the cells of a grid, of the histogram intersection of their (unwarped) grid histograms.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError, ShapeError
from .result import KeyShotEvent, Segment


@dataclass(frozen=True)
class SegmentParams:
    """The segmenter's settings, in frames (see the module docstring); the pipeline derives them from a
    :class:`~keyshot_torch.keyshot.config.KeyShotConfig` at the sequence's frame rate."""

    boundary_window: int
    boundary_depth: float
    boundary_sigma: float
    peak_window: int
    peak_sigma: float
    max_gap: int | None
    seed: int
    boundary_depth_both: float | None = None
    boundary_floor: float | None = None

    @property
    def boundary_lookahead(self) -> int:
        return self.boundary_window * (1 if self.boundary_floor is None else 2)

    def __post_init__(self):
        if self.boundary_window < 1 or self.peak_window < 1:
            raise InputError(f"SegmentParams: boundary_window and peak_window must be >= 1 frame, got "
                             f"{self.boundary_window} and {self.peak_window}")
        if not 0 < self.boundary_depth <= 1:
            raise InputError(f"SegmentParams.boundary_depth: expected a value in (0, 1], got {self.boundary_depth}")
        if self.boundary_depth_both is not None and not 0 < self.boundary_depth_both <= self.boundary_depth:
            raise InputError(f"SegmentParams.boundary_depth_both: expected None or a value in (0, boundary_depth], "
                             f"got {self.boundary_depth_both}")
        if self.boundary_floor is not None and not 0 <= self.boundary_floor < 1:
            raise InputError(f"SegmentParams.boundary_floor: expected None or a value in [0, 1), got "
                             f"{self.boundary_floor}")
        if self.boundary_sigma < 0 or self.peak_sigma < 0:
            raise InputError("SegmentParams: smoothing sigmas must be >= 0")
        if self.max_gap is not None and self.max_gap < 1:
            raise InputError(f"SegmentParams.max_gap: expected None or >= 1 frame, got {self.max_gap}")


def _radius(sigma: float) -> int:
    return int(math.ceil(3.0 * sigma)) if sigma > 0 else 0


def _kernel(sigma: float) -> np.ndarray:
    radius = _radius(sigma)
    if radius == 0:
        return np.ones(1)
    tau = np.arange(-radius, radius + 1, dtype=np.float64)
    return np.exp(-0.5 * (tau / sigma) ** 2)


def smooth(curve: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing truncated at ±3σ and renormalised at the ends (σ = 0 returns a copy).

    Shape: ``(N,)`` -> ``(N,)``.
    """
    curve = np.asarray(curve, dtype=np.float64)
    kernel = _kernel(sigma)
    if len(kernel) == 1:
        return curve.copy()
    weights = np.convolve(np.ones_like(curve), kernel, mode="same")
    return np.convolve(curve, kernel, mode="same") / weights


class _Smoother:
    """Streaming :func:`smooth`: values in, smoothed values out once their right half-window exists."""

    def __init__(self, sigma: float, source: list[float]):
        self.kernel = _kernel(sigma)
        self.radius = _radius(sigma)
        self.source = source
        self.out: list[float] = []

    def advance(self, finished: bool) -> None:
        n = len(self.source)
        while len(self.out) < n and (finished or len(self.out) + self.radius < n):
            t = len(self.out)
            lo, hi = max(0, t - self.radius), min(n, t + self.radius + 1)
            weights = self.kernel[lo - t + self.radius:hi - t + self.radius]
            self.out.append(float(np.dot(weights, self.source[lo:hi]) / weights.sum()))


class History:
    """A growing sequence of values indexed from 0 whose oldest values can be dropped: indices stay absolute,
    ``len`` counts every value appended, and reading a dropped value raises ``IndexError``."""

    def __init__(self):
        self._values: list[float] = []
        self.start = 0  # the absolute index of self._values[0]

    def __len__(self) -> int:
        return self.start + len(self._values)

    def append(self, value: float) -> None:
        self._values.append(value)

    def __getitem__(self, key):
        if isinstance(key, slice):
            if key.step is not None:
                raise IndexError("History: slices take no step")
            lo = 0 if key.start is None else key.start
            hi = len(self) if key.stop is None else min(key.stop, len(self))
            if hi <= lo:
                return []
            if lo < self.start:
                raise IndexError(f"History: values before {self.start} were dropped, asked from {lo}")
            return self._values[lo - self.start:hi - self.start]
        if not self.start <= key < len(self):
            raise IndexError(f"History: index {key} outside the kept {self.start}..{len(self) - 1}")
        return self._values[key - self.start]

    def drop_before(self, index: int) -> None:
        """Forget the values before absolute ``index``."""
        if index > self.start:
            del self._values[:index - self.start]
            self.start = index


class StreamingSegmenter:
    """Segments, key-frames and key-shots of a consistency curve, decided as it streams in.

    :meth:`push` takes the next frame's consistency and returns the events that became final: one
    ``"keyframe"`` event per key-frame (``frame`` = the key-frame) and one ``"segment"`` event per closed
    segment (``frame`` = its last frame), in frame order, each at most :attr:`latency` values after its frame.
    :meth:`finish` decides the rest at the end of the sequence.

    Args:
        params: the settings.
        keep_history: keep every value pushed in :attr:`consistency` (and the smoothed copies); False drops the
            values no decision looks back to any more (:class:`History`), so memory stays bounded.

    Attributes:
        latency: look-ahead in frames (see the module docstring).
        consistency: every value pushed (the recent ones without ``keep_history``: a :class:`History`, indexed
            by frame); keyframes, segments, boundaries: what was decided so far.
    """

    DROP_EVERY = 256
    """Without ``keep_history``, values are dropped in blocks of at least this many."""

    def __init__(self, params: SegmentParams, keep_history: bool = True):
        self.params = params
        self.latency = params.peak_window + max(_radius(params.peak_sigma),
                                                params.boundary_lookahead + _radius(params.boundary_sigma))
        self.keep_history = keep_history
        self.consistency: list[float] | History = [] if keep_history else History()
        self._y = _Smoother(params.boundary_sigma, self.consistency)
        self._z = _Smoother(params.peak_sigma, self.consistency)
        if not keep_history:
            self._y.out, self._z.out = History(), History()
        self._rng = np.random.default_rng(params.seed)
        self._finished = False
        self.boundaries: list[int] = [0]  # segment starts
        self.keyframes: list[int] = []
        self.segments: list[Segment] = []
        # boundary decisions
        self._next_m = 1
        self._segment_max = -math.inf
        # key-frame decisions
        self._next_d = 0
        self._segment_index = 0  # index in self.boundaries of the segment being decided
        self._segment_keyframes: list[tuple[int, float]] = []  # (frame, consistency) of its key-frames
        self._due: int | None = None

    @property
    def decided(self) -> int:
        """Frames ``0..decided-1`` have their final key-frame decision."""
        return self._next_d

    def push(self, value: float) -> list[KeyShotEvent]:
        if self._finished:
            raise InputError("StreamingSegmenter.push: the segmenter was finished; create a new one")
        value = float(value)
        if not math.isfinite(value):
            raise ShapeError(f"StreamingSegmenter.push: consistency of frame {len(self.consistency)} is {value}")
        self.consistency.append(value)
        return self._advance()

    def finish(self) -> list[KeyShotEvent]:
        if self._finished:
            return []
        self._finished = True
        return self._advance()

    # ------------------------------------------------------------------------------------------------------
    def _advance(self) -> list[KeyShotEvent]:
        self._y.advance(self._finished)
        self._z.advance(self._finished)
        self._decide_boundaries()
        events: list[KeyShotEvent] = []
        while self._keyframe_decidable(self._next_d):
            events += self._decide_keyframe(self._next_d)
            self._next_d += 1
        if not self.keep_history:
            self._drop_history()
        return events

    @property
    def held(self) -> int:
        """Values held in memory: the consistency and its two smoothed copies."""
        return sum(len(h) - getattr(h, "start", 0) for h in (self.consistency, self._y.out, self._z.out))

    def _drop_history(self) -> None:
        """Drop the values before the earliest one a later decision or smoothing step reads."""
        params = self.params
        keep = min(self._next_m - params.boundary_window, self._next_d - params.peak_window,
                   len(self._y.out) - self._y.radius, len(self._z.out) - self._z.radius)
        if keep - self.consistency.start >= self.DROP_EVERY:
            for history in (self.consistency, self._y.out, self._z.out):
                history.drop_before(keep)

    def _decide_boundaries(self) -> None:
        y = self._y.out
        window, depth = self.params.boundary_window, self.params.boundary_depth
        both = depth if self.params.boundary_depth_both is None else self.params.boundary_depth_both
        floor, lookahead = self.params.boundary_floor, self.params.boundary_lookahead
        while self._next_m + window < len(y) and (self._finished or self._next_m + lookahead < len(y)):
            m = self._next_m
            self._segment_max = max(self._segment_max, y[m - 1])  # over the segment's frames before m
            before = y[max(0, m - window):m]
            after = y[m + 1:m + window + 1]
            floor_end = m
            while (floor is not None and floor_end - m < window and floor_end + 1 < len(y)
                   and y[floor_end + 1] <= y[m] + floor):
                floor_end += 1
            if floor_end - m < window // 2:  # a dip, not a floor
                floor_end = m
            rise = y[m + 1:floor_end + window + 1]
            sides = sorted((self._segment_max - y[m], max(rise) - y[m]))
            if (m - self.boundaries[-1] > window and y[m] < min(before) and y[m] <= min(after)
                    and sides[1] >= depth and sides[0] >= both):
                self.boundaries.append(m)
                self._segment_max = -math.inf
            self._next_m += 1
        if self._finished:  # a minimum without its full look-ahead would leave too short a segment
            self._next_m = len(y)

    def _keyframe_decidable(self, d: int) -> bool:
        n = len(self.consistency)
        if d >= n:
            return False
        if self._finished:
            return True
        ahead = d + self.params.peak_window
        return ahead < len(self._z.out) and ahead < self._next_m

    def _segment_end(self) -> int:
        """The first frame after the segment being decided (or past the sequence when not known yet)."""
        following = self._segment_index + 1
        return self.boundaries[following] if following < len(self.boundaries) else len(self.consistency)

    def _draw_gap(self) -> int | None:
        gap = self.params.max_gap
        return None if gap is None else int(self._rng.integers(math.ceil(gap / 2), gap + 1))

    def _decide_keyframe(self, d: int) -> list[KeyShotEvent]:
        z, window = self._z.out, self.params.peak_window
        start, end = self.boundaries[self._segment_index], self._segment_end()
        if d == start:
            self._segment_keyframes = []
            gap = self._draw_gap()
            self._due = None if gap is None else start + gap
        before = z[max(start, d - window):d]
        after = z[d + 1:min(end, d + window + 1)]
        peak = (not before or z[d] > max(before)) and (not after or z[d] >= max(after))
        rising = bool(after) and max(after) > z[d]  # a peak is coming: an intermediate key-frame waits
        events = []
        if peak or (self._due is not None and d >= self._due and not rising):
            self.keyframes.append(d)
            self._segment_keyframes.append((d, self.consistency[d]))
            gap = self._draw_gap()
            self._due = None if gap is None else d + gap
            events.append(KeyShotEvent("keyframe", d))
        if d + 1 == end and (end < len(self.consistency) or self._finished):
            keyshot = max(self._segment_keyframes, key=lambda kc: (kc[1], -kc[0]))[0]
            segment = Segment(start, d, keyshot)
            self.segments.append(segment)
            events.append(KeyShotEvent("segment", d, segment=segment))
            self._segment_index += 1
        return events


def segment_consistency(consistency: np.ndarray, params: SegmentParams) -> tuple[list[Segment], list[int]]:
    """Batch form of :class:`StreamingSegmenter`: ``(segments, keyframes)`` of a whole curve.

    Shape: consistency ``(N,)``.
    """
    segmenter = StreamingSegmenter(params)
    for value in np.asarray(consistency, dtype=np.float64).ravel():
        segmenter.push(value)
    segmenter.finish()
    return segmenter.segments, segmenter.keyframes


def appearance_similarity_matrix(key_histograms: np.ndarray, histograms: np.ndarray,
                                 chunk: int = 4096, max_elements: int = 2**24) -> np.ndarray:
    """Mean over grid cells of the histogram intersection between every key-frame and every frame.

    Args:
        key_histograms: the key-frames' grid histograms (each cell normalised to sum 1).
        histograms: every frame's grid histograms, same grid and bins.
        chunk: frames compared at once, at most.
        max_elements: bound of the temporary (key-frames x frames x cells x bins float32, 64 MB by default): with
            many key-frames fewer frames, or fewer key-frames, are compared at once. The values do not depend
            on it.

    Shape:
        key_histograms ``(K, rows, columns, bins)``, histograms ``(N, rows, columns, bins)`` -> ``(K, N)``
        float32 in [0, 1].
    """
    key_histograms = np.asarray(key_histograms, dtype=np.float32)
    histograms = np.asarray(histograms)
    if key_histograms.ndim != 4 or histograms.ndim != 4 or key_histograms.shape[1:] != histograms.shape[1:]:
        raise ShapeError(f"appearance_similarity_matrix: expected (K, rows, columns, bins) and (N, rows, columns, "
                         f"bins) with the same grid, got {key_histograms.shape} and {histograms.shape}")
    cells, bins = histograms.shape[1] * histograms.shape[2], histograms.shape[3]
    keys = key_histograms.reshape(len(key_histograms), 1, cells, bins)
    out = np.empty((len(key_histograms), len(histograms)), np.float32)
    key_block = max(1, min(len(keys), max_elements // (cells * bins)))
    frame_block = max(1, min(chunk, max_elements // (key_block * cells * bins)))
    for lo in range(0, len(histograms), frame_block):
        block = histograms[lo:lo + frame_block].astype(np.float32).reshape(1, -1, cells, bins)
        for k in range(0, len(keys), key_block):
            out[k:k + key_block, lo:lo + block.shape[1]] = np.minimum(keys[k:k + key_block], block).sum(-1).mean(-1)
    return out
