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
from collections import deque
from dataclasses import dataclass

import numpy as np

from ..errors import InputError, ShapeError
from .result import KeyShotEvent, Segment
from .transitions import FRAME_KINDS, is_view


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
    adaptive: bool = False
    prominence: float = 0.4
    prominence_both: float = 0.1
    view_slope: float = 1.6
    view_knee: float = 0.3
    noise_factor: float = 3.0
    min_depth: float = 0.05
    min_range: float = 0.3
    range_window: int = 600
    sharp_window: int = 0
    keyshot_sharpness: float = 0.0

    @property
    def boundary_lookahead(self) -> int:
        return self.boundary_window * (1 if self.boundary_floor is None else 2)

    def passes(self, deeper: float, shallower: float, scale: float, noise: float, views_similarity) -> bool:
        """Whether a minimum whose sides lie ``deeper`` and ``shallower`` above it is a boundary.

        Fixed rule (not ``adaptive``): ``deeper >= boundary_depth`` and ``shallower >= boundary_depth_both``.
        Adaptive: every depth is a fraction of the curve's range ``scale`` (taken as at least ``min_range``: in
        its first seconds a video has not shown its range yet) and at least ``noise_factor`` times its
        ``noise`` and ``min_depth``: ``deeper >= prominence`` and ``shallower >= prominence_both +
        view_slope * max(0, s - view_knee)``, with ``s = views_similarity()`` the scene-histogram similarity
        of the views at the two sides' highest points. A turn out of one view into another changes what is
        seen, and its shallow side (towards a short walk) may be small; a dip inside an orbit of one item comes
        back to much the same picture, and must be much deeper on both sides to count."""
        if not self.adaptive:
            both = self.boundary_depth if self.boundary_depth_both is None else self.boundary_depth_both
            return deeper >= self.boundary_depth and shallower >= both
        least = max(self.noise_factor * noise, self.min_depth)
        scale = max(scale, self.min_range)
        if deeper < max(self.prominence * scale, least) or shallower < max(self.prominence_both * scale, least):
            return False
        needed = self.prominence_both + self.view_slope * max(0.0, views_similarity() - self.view_knee)
        return shallower >= needed * scale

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
        if not (self.prominence > 0 and self.prominence_both > 0 and self.view_slope >= 0 and self.noise_factor >= 0
                and 0 <= self.min_depth < 1 and 0 <= self.min_range <= 1 and self.range_window >= 1 and 0 <= self.view_knee <= 1):
            raise InputError("SegmentParams: expected prominence, prominence_both > 0, view_slope >= 0, "
                             "noise_factor >= 0, 0 <= min_depth < 1, range_window >= 1, view_knee in [0, 1]")
        if not 0 <= self.sharp_window <= self.peak_window or not 0 <= self.keyshot_sharpness <= 1:
            raise InputError(f"SegmentParams: expected 0 <= sharp_window <= peak_window ({self.peak_window}) and "
                             f"keyshot_sharpness in [0, 1], got {self.sharp_window} and {self.keyshot_sharpness}")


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
        self.latency = params.peak_window + params.sharp_window + max(
            _radius(params.peak_sigma), params.boundary_lookahead + _radius(params.boundary_sigma))
        self.keep_history = keep_history
        self.consistency: list[float] | History = [] if keep_history else History()
        self.kinds: list[str] | History = [] if keep_history else History()
        self.sharpness: list[float] | History = [] if keep_history else History()
        self.histograms: list | History = [] if keep_history else History()  # scene histograms (or None)
        self._segment_view_hist = None
        self._range = deque(maxlen=params.range_window)  # recent smoothed consistency of view frames
        self._range_next = 0  # the next frame whose smoothed value enters self._range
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
        self._segment_keyframes: list[tuple[int, float, float]] = []  # (frame, consistency, sharpness)
        self._due: int | None = None
        self._segment_view, self._segment_cut = True, False

    @property
    def decided(self) -> int:
        """Frames ``0..decided-1`` have their final key-frame decision."""
        return self._next_d

    def push(self, value: float, kind: str = "view", sharpness: float = 1.0,
             histograms: np.ndarray | None = None) -> list[KeyShotEvent]:
        """Take the next frame's consistency, its kind (:data:`~keyshot_torch.keyshot.transitions.FRAME_KINDS`:
        a ``cut`` starts a segment, ``blank`` and ``fade`` frames form blank segments), its sharpness (any
        scale, compared within a segment only) and its scene histograms ``(rows, columns, bins)``, each cell
        summing to 1 (the adaptive rule compares the views at a dip's two sides; None: never compared)."""
        if self._finished:
            raise InputError("StreamingSegmenter.push: the segmenter was finished; create a new one")
        value, sharpness = float(value), float(sharpness)
        if not (math.isfinite(value) and math.isfinite(sharpness)):
            raise ShapeError(f"StreamingSegmenter.push: frame {len(self.consistency)}: consistency {value} and "
                             f"sharpness {sharpness} must be finite")
        if kind not in FRAME_KINDS:
            raise InputError(f"StreamingSegmenter.push: kind: expected one of {', '.join(FRAME_KINDS)}, got {kind!r}")
        self.consistency.append(value)
        self.kinds.append(kind)
        self.sharpness.append(sharpness)
        self.histograms.append(histograms)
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
        return sum(len(h) - getattr(h, "start", 0) for h in (self.consistency, self.kinds, self.sharpness,
                                                             self.histograms, self._y.out, self._z.out)) + len(
            self._range)

    def _drop_history(self) -> None:
        """Drop the values before the earliest one a later decision or smoothing step reads."""
        params = self.params
        keep = min(self._next_m - params.boundary_window, self._next_d - params.peak_window,
                   len(self._y.out) - self._y.radius, len(self._z.out) - self._z.radius)
        keep -= self.params.sharp_window + 1
        if keep - self.consistency.start >= self.DROP_EVERY:
            for history in (self.consistency, self.kinds, self.sharpness, self.histograms, self._y.out, self._z.out):
                history.drop_before(keep)

    def _forced(self, m: int) -> bool:
        """Frame m starts a segment whatever the consistency says: a cut, or the edge of a blank stretch."""
        kinds = self.kinds
        return kinds[m] == "cut" or is_view(kinds[m]) != is_view(kinds[m - 1])

    def _feed_range(self, upto: int) -> None:
        y, kinds = self._y.out, self.kinds
        while self._range_next <= min(upto, len(y) - 1):
            if is_view(kinds[self._range_next]):
                self._range.append(y[self._range_next])
            self._range_next += 1

    def _scale_noise(self) -> tuple[float, float]:
        """The robust range (5th to 95th percentile) and noise (scaled median absolute step) of the smoothed
        consistency of the view frames among the last ``range_window`` up to the boundary look-ahead."""
        if len(self._range) < 3:
            return 0.0, 0.0
        values = np.fromiter(self._range, np.float64, len(self._range))
        low, high = np.percentile(values, (5.0, 95.0))
        return float(high - low), float(1.4826 / math.sqrt(2.0) * np.median(np.abs(np.diff(values))))

    @staticmethod
    def _views_similarity(a, b) -> float:
        """Mean cell histogram intersection of two frames' scene histograms (0 when either is unknown: a
        segmenter fed no histograms takes every dip for a change of view)."""
        if a is None or b is None:
            return 0.0
        return float(np.minimum(a, b).sum(-1).mean())

    def _decide_boundaries(self) -> None:
        y = self._y.out
        window = self.params.boundary_window
        floor, lookahead = self.params.boundary_floor, self.params.boundary_lookahead
        while self._next_m + window < len(y) and (self._finished or self._next_m + lookahead < len(y)):
            m = self._next_m
            self._next_m += 1
            self._feed_range(m + lookahead)
            if self._forced(m):
                self.boundaries.append(m)
                self._segment_max = -math.inf
                continue
            if not is_view(self.kinds[m]):
                continue
            if y[m - 1] > self._segment_max:  # the segment's highest point before m, and its view
                self._segment_max, self._segment_view_hist = y[m - 1], self.histograms[m - 1]
            limit = min(len(y), m + lookahead + 1)  # the next forced boundary bounds what m looks at
            for u in range(m + 1, limit):
                if self._forced(u):
                    limit = u
                    break
            if limit <= m + window or m - self.boundaries[-1] <= window:
                continue  # too close to a boundary: the segment between would be too short
            if y[m] >= min(y[max(0, m - window):m]) or y[m] > min(y[m + 1:m + window + 1]):
                continue  # not the lowest within +-window
            floor_end = m
            while (floor is not None and floor_end - m < window and floor_end + 1 < limit
                   and y[floor_end + 1] <= y[m] + floor):
                floor_end += 1
            if floor_end - m < window // 2:  # a dip, not a floor
                floor_end = m
            rise = y[m + 1:min(limit, floor_end + window + 1)]
            peak_after = m + 1 + int(np.argmax(rise))
            sides = sorted((self._segment_max - y[m], y[peak_after] - y[m]))
            if self.params.passes(sides[1], sides[0], *self._scale_noise(),
                                  lambda: self._views_similarity(self._segment_view_hist,
                                                                 self.histograms[peak_after])):
                self.boundaries.append(m)
                self._segment_max = -math.inf
        if self._finished:  # a minimum without its full look-ahead would leave too short a segment
            while self._next_m < len(y):
                m = self._next_m
                self._next_m += 1
                if self._forced(m):
                    self.boundaries.append(m)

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

    def _sharpest_near(self, d: int, start: int, end: int) -> int:
        """The sharpest frame within ``sharp_window`` of ``d`` in its segment, after the last key-frame (``d`` on
        ties)."""
        window = self.params.sharp_window
        lo = max(start, d - window, self.keyframes[-1] + 1 if self.keyframes else 0)
        hi = min(end, d + window + 1)
        best = d
        for u in range(lo, hi):
            if self.sharpness[u] > self.sharpness[best]:
                best = u
        return best

    def _keyshot(self) -> int:
        """The segment's key-shot: its key-frame of highest consistency among those at least ``keyshot_sharpness``
        times as sharp as the segment's sharpest key-frame (the first on ties)."""
        sharpest = max(sharp for _, _, sharp in self._segment_keyframes)
        candidates = [(f, c) for f, c, sharp in self._segment_keyframes
                      if sharp >= self.params.keyshot_sharpness * sharpest]
        return max(candidates, key=lambda fc: (fc[1], -fc[0]))[0]

    def _decide_keyframe(self, d: int) -> list[KeyShotEvent]:
        z, window = self._z.out, self.params.peak_window
        start, end = self.boundaries[self._segment_index], self._segment_end()
        if d == start:  # a segment is all view frames or all blank ones
            self._segment_view, self._segment_cut = is_view(self.kinds[d]), d > 0 and self.kinds[d] == "cut"
            self._segment_keyframes = []
            gap = self._draw_gap()
            self._due = None if gap is None else start + gap
        events, view = [], self._segment_view
        if view:
            before = z[max(start, d - window):d]
            after = z[d + 1:min(end, d + window + 1)]
            peak = (not before or z[d] > max(before)) and (not after or z[d] >= max(after))
            rising = bool(after) and max(after) > z[d]  # a peak is coming: an intermediate key-frame waits
            if peak or (self._due is not None and d >= self._due and not rising):
                frame = self._sharpest_near(d, start, end) if self.params.sharp_window else d
                self.keyframes.append(frame)
                self._segment_keyframes.append((frame, self.consistency[frame], self.sharpness[frame]))
                gap = self._draw_gap()
                self._due = None if gap is None else frame + gap
                events.append(KeyShotEvent("keyframe", frame))
        if d + 1 == end and (end < len(self.consistency) or self._finished):
            if view:
                segment = Segment(start, d, self._keyshot(), cut=self._segment_cut)
            else:
                segment = Segment(start, d, None, kind="blank")
            self.segments.append(segment)
            events.append(KeyShotEvent("segment", d, segment=segment))
            self._segment_index += 1
        return events


def segment_consistency(consistency: np.ndarray, params: SegmentParams, kinds=None,
                        sharpness=None) -> tuple[list[Segment], list[int]]:
    """Batch form of :class:`StreamingSegmenter`: ``(segments, keyframes)`` of a whole curve, with optional
    per-frame kinds and sharpness (default: every frame a ``view``, all equally sharp).

    Shape: consistency, kinds, sharpness ``(N,)``.
    """
    segmenter = StreamingSegmenter(params)
    consistency = np.asarray(consistency, dtype=np.float64).ravel()
    kinds = ["view"] * len(consistency) if kinds is None else list(kinds)
    sharpness = np.ones(len(consistency)) if sharpness is None else np.asarray(sharpness, dtype=np.float64).ravel()
    if len(kinds) != len(consistency) or len(sharpness) != len(consistency):
        raise ShapeError(f"segment_consistency: expected kinds and sharpness of the consistency's length "
                         f"{len(consistency)}, got {len(kinds)} and {len(sharpness)}")
    for value, kind, sharp in zip(consistency, kinds, sharpness):
        segmenter.push(value, kind, sharp)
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
