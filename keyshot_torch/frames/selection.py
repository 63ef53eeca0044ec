"""Which frames to keep for structure-from-motion, from the key-shot method's signals.

The rule (``keyshot`` selector), over the analysed frames:

* **Overlap**: walking forward from the last kept frame, its estimated overlap with each later frame falls as
  the view moves on: the smaller of the matched-feature overlap (:mod:`keyshot_torch.frames.features`, which
  sees a viewpoint turning around an item and a whip turn as SfM does) and the chained 2D motion
  (:mod:`keyshot_torch.frames.overlap`); where either frame has too few features, the motion alone, times the
  cell similarity of steps whose motion was not measured. Once it would fall below the threshold, a frame is kept: the
  sharpest of those whose overlap still lies within ``sharpness_margin`` above the threshold, so a blurred frame
  never wins over a sharp one close to it, and consecutive kept frames overlap by at least the threshold.
  While the camera stands still the overlap stays near 1 and nothing is kept.
* **Segments**: a key-shot segment without a kept frame (the camera rested on an item) gets its sharpest frame
  near the key-shot.
* **Revisits**: a segment that revisits an earlier one (a loop closure of the key-shot method) gets no such extra
  frame: its kept frames (for the overlap) are reported as the revisit, not recorded as a new item.
* ``--budget N`` searches the threshold whose selection keeps N frames (then drops, or adds, the last few
  where they change least); ``--auto`` uses :attr:`SelectionConfig.auto_overlap`, at most
  :attr:`SelectionConfig.max_auto_fraction` of the analysed frames.

The baselines at the same budget: :func:`uniform` (what ``ns-process-data video`` does), :func:`sharpest_per_window`
(the sharpness tools' rule) and every analysed frame (:func:`dense`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError, ShapeError
from ..appearance.sharpness import relative_sharpness
from .config import SelectionConfig
from .features import NEIGHBOURS, FeatureOverlap, FrameFeatures
from .overlap import covered_fraction


@dataclass(frozen=True)
class FrameSignals:
    """The key-shot method's signals on the analysed frames (``A`` of them, positions ``0..A-1``).

    Shape:
        frames: ``(A,)`` the source's frame index of each; t_ns: ``(A,)``; steps: ``(A, 3, 3)`` the motion from
        the previous analysed frame (identity for the first); measured: ``(A,)`` bool, the step's motion was
        measured; similarity: ``(A,)`` the step's mean cell similarity; sharpness: ``(A,)`` the variance of the
        Laplacian at the working size; segments: ``(S, 3)`` each key-shot segment's ``(first, last, key-shot)``
        positions; revisits: ``(R, 3)`` ``(position, matched position, similarity * 1000)`` int64.
    Attributes:
        size: ``(width, height)`` of the working frames the motion is in; features: the ORB features of the
            analysed frames (None: the overlap is the motion's alone).
    """

    frames: np.ndarray
    t_ns: np.ndarray
    steps: np.ndarray
    measured: np.ndarray
    similarity: np.ndarray
    sharpness: np.ndarray
    segments: np.ndarray
    revisits: np.ndarray
    size: tuple[int, int]
    features: FrameFeatures | None = None

    def __post_init__(self):
        count = len(self.frames)
        if self.features is not None and len(self.features) != count:
            raise ShapeError(f"FrameSignals.features: {len(self.features)} frames of features for {count} frames")
        for name in ("t_ns", "measured", "similarity", "sharpness"):
            if np.shape(getattr(self, name)) != (count,):
                raise ShapeError(f"FrameSignals.{name}: expected shape ({count},), got {np.shape(getattr(self, name))}")
        if np.shape(self.steps) != (count, 3, 3):
            raise ShapeError(f"FrameSignals.steps: expected shape ({count}, 3, 3), got {np.shape(self.steps)}")
        if np.ndim(self.segments) != 2 or np.shape(self.segments)[1] != 3:
            raise ShapeError(f"FrameSignals.segments: expected shape (S, 3), got {np.shape(self.segments)}")
        if np.ndim(self.revisits) != 2 or np.shape(self.revisits)[1] != 3:
            raise ShapeError(f"FrameSignals.revisits: expected shape (R, 3), got {np.shape(self.revisits)}")

    def __len__(self) -> int:
        return len(self.frames)


@dataclass(frozen=True)
class KeptFrame:
    """One kept frame: its analysed ``position``, why it was kept, and its estimated overlap with the previous
    kept frame (NaN for the first)."""

    position: int
    reason: str
    overlap: float


class OverlapChain:
    """Estimated overlaps between analysed frames (see the module docstring)."""

    def __init__(self, signals: FrameSignals, config: SelectionConfig):
        self.signals = signals
        factor = np.minimum(np.asarray(signals.similarity, np.float64), config.unmeasured_similarity_floor)
        self.appearance = np.where(signals.measured, 1.0, np.clip(factor, 0.0, 1.0))
        self.appearance[0] = 1.0
        self.features = None
        if config.feature_overlap and signals.features is not None:
            self.features = FeatureOverlap(signals.features, config.min_features, config.min_inliers,
                                           config.ransac_px)

    def forward(self, start: int):
        """``(position, overlap with start)`` for every position after ``start``, in order."""
        T = np.eye(3)
        appearance = 1.0
        features = self.features
        proxy = self._proxy(start)
        for position in range(start + 1, len(self.signals)):
            T = self.signals.steps[position] @ T
            appearance *= self.appearance[position]
            motion = covered_fraction(T, self.signals.size)
            if proxy is not None and features.measured(position):
                yield position, min(motion, features(proxy, position))
            else:
                yield position, motion * appearance

    def _proxy(self, start: int) -> int | None:
        """The frame whose features stand for ``start``'s: itself, else the nearest measured frame within
        :data:`~keyshot_torch.frames.features.NEIGHBOURS` (a blurred frame's neighbours see what it sees); None
        without features."""
        if self.features is None:
            return None
        for offset in range(NEIGHBOURS + 1):
            for p in (start - offset, start + offset):
                if 0 <= p < len(self.signals) and self.features.measured(p):
                    return p
        return None

    def between(self, earlier: int, later: int) -> float:
        if later <= earlier:
            return 1.0
        for position, overlap in self.forward(earlier):
            if position == later:
                return overlap
        raise InputError(f"overlap: position {later} beyond the {len(self.signals)} analysed frames")


def _sharpest(candidates: list[int], sharpness: np.ndarray) -> int:
    """The sharpest candidate; the earliest of equal ones."""
    return int(candidates[int(np.argmax(sharpness[candidates]))])


def _segment_of(signals: FrameSignals) -> np.ndarray:
    out = np.full(len(signals), -1, np.int64)
    for i, (first, last, _) in enumerate(signals.segments):
        out[first:last + 1] = i
    return out


def _revisit_of(signals: FrameSignals) -> dict[int, int]:
    """Position -> the matched position, for the frames from each revisit to the end of its segment."""
    segment_of = _segment_of(signals)
    out: dict[int, int] = {}
    for position, matched, _ in signals.revisits:
        segment = segment_of[position]
        last = signals.segments[segment][1] if segment >= 0 else position
        for p in range(int(position), int(last) + 1):
            out.setdefault(p, int(matched))
    return out


def _by_overlap(chain: OverlapChain, threshold: float, margin: float, sharpness: np.ndarray
                ) -> list[tuple[int, str]]:
    count = len(chain.signals)
    start = [0] + [p for p, overlap in chain.forward(0) if overlap >= 1.0 - margin]
    kept = [(_sharpest(sorted(set(start)), sharpness), "first")]
    while True:
        last = kept[-1][0]
        candidates, fell = [], None
        for position, overlap in chain.forward(last):
            if overlap < threshold:
                fell = position
                break
            if overlap < threshold + margin:
                candidates.append(position)
        if fell is None:
            if candidates:  # the view moved on at the end without reaching the threshold
                kept.append((_sharpest(candidates, sharpness), "end"))
            return kept
        if not candidates:  # the view jumped: the sharpest frame next to where it did, never a blurred one
            candidates = list(range(max(last + 1, fell - 1), min(count, fell + 2)))
        kept.append((_sharpest(candidates, sharpness), "overlap"))
        if kept[-1][0] >= count - 1:
            return kept


def _with_segments(signals: FrameSignals, kept: list[tuple[int, str]], sharpness: np.ndarray
                   ) -> list[tuple[int, str]]:
    positions = {p for p, _ in kept}
    revisit_segments = set(_segment_of(signals)[signals.revisits[:, 0]].tolist()) if len(signals.revisits) else set()
    added = []
    for i, (first, last, keyshot) in enumerate(signals.segments):
        if i in revisit_segments or any(first <= p <= last for p in positions):
            continue
        near = list(range(max(int(first), int(keyshot) - 2), min(int(last), int(keyshot) + 2) + 1))
        added.append((_sharpest(near, sharpness), "segment"))
    return sorted(kept + added)


def _selection(signals: FrameSignals, chain: OverlapChain, threshold: float, config: SelectionConfig,
               sharpness: np.ndarray) -> list[tuple[int, str]]:
    return _with_segments(signals, _by_overlap(chain, threshold, config.sharpness_margin, sharpness), sharpness)


def _fit_count(chain: OverlapChain, kept: list[tuple[int, str]], budget: int, sharpness: np.ndarray
               ) -> list[tuple[int, str]]:
    """Drop kept frames, or add frames, until there are ``budget``.

    The frame dropped is the one whose neighbours overlap most; among those within 0.02 of that (a fast turn
    where no two frames overlap: all 0), the one whose neighbours are closest in time, so that the frames left
    spread over the sequence instead of the first ones going. The frame added is the sharpest of the middle half of
    the gap where a frame in its middle gains most overlap with both neighbours over what they have between
    them (none where the camera stood still: there the neighbours already overlap), the longest of equal ones.
    """
    kept = sorted(kept)
    while len(kept) > budget:
        positions = [p for p, _ in kept]
        if len(kept) <= 2:
            kept.pop()
            continue
        gains = np.array([chain.between(positions[i - 1], positions[i + 1]) for i in range(1, len(kept) - 1)])
        spans = np.array([positions[i + 1] - positions[i - 1] for i in range(1, len(kept) - 1)])
        close = np.flatnonzero(gains >= gains.max() - 0.02)
        kept.pop(1 + int(close[np.argmin(spans[close])]))
    count = len(sharpness)
    while len(kept) < budget:
        positions = [-1] + [p for p, _ in kept] + [count]
        best, best_key = None, None
        for i in range(len(positions) - 1):
            inside = list(range(positions[i] + 1, positions[i + 1]))
            if not inside:
                continue
            middle = inside[len(inside) // 4: len(inside) - len(inside) // 4] or inside
            mid = middle[len(middle) // 2]
            before = 0.0 if positions[i] < 0 else chain.between(positions[i], mid)
            after = 0.0 if positions[i + 1] >= count else chain.between(mid, positions[i + 1])
            across = 0.0 if positions[i] < 0 or positions[i + 1] >= count else chain.between(positions[i],
                                                                                               positions[i + 1])
            key = (round(min(before, after) - across, 2), len(inside))  # the gain in overlap, then the longest
            if best_key is None or key > best_key:
                best, best_key = middle, key
        kept = sorted(kept + [(_sharpest(best, sharpness), "budget")])
    return kept


def select_keyshot(signals: FrameSignals, budget: int | None = None, config: SelectionConfig | None = None
                   ) -> list[KeptFrame]:
    """The ``keyshot`` selection: ``budget`` frames (None: ``--auto``). See the module docstring."""
    config = config or SelectionConfig()
    count = len(signals)
    if count == 0:
        raise InputError("frames: no analysed frames to select from")
    budget = _check_budget(budget, count)
    sharpness = relative_sharpness(signals.sharpness)
    chain = OverlapChain(signals, config)
    if budget is None:
        floor, cap = auto_bounds(count, config)
        kept = _selection(signals, chain, config.auto_overlap, config, sharpness)
        if len(kept) > cap:
            kept = _fit_count(chain, _search(signals, chain, cap, config, sharpness), cap, sharpness)
        elif len(kept) < floor:
            kept = _fit_count(chain, _search(signals, chain, floor, config, sharpness), floor, sharpness)
    else:
        kept = _fit_count(chain, _search(signals, chain, budget, config, sharpness), budget, sharpness)
    return _described(signals, chain, kept)


def auto_bounds(count: int, config: SelectionConfig) -> tuple[int, int]:
    """The fewest and the most frames ``--auto`` keeps of ``count`` analysed frames: at least
    ``min_auto_fraction`` of them and ``min_frames``, at most ``max_auto_fraction`` (never more than ``count``)."""
    floor = min(count, max(config.min_frames, int(np.ceil(config.min_auto_fraction * count))))
    return floor, max(floor, int(config.max_auto_fraction * count))


def _search(signals, chain, budget, config, sharpness) -> list[tuple[int, str]]:
    """The selection at the threshold whose count is closest to ``budget`` (bisection: the count grows with it)."""
    low, high = 0.0, 1.0 - config.sharpness_margin * 0.5
    best = _selection(signals, chain, high, config, sharpness)
    if len(best) <= budget:
        return best
    for _ in range(18):
        middle = 0.5 * (low + high)
        kept = _selection(signals, chain, middle, config, sharpness)
        if abs(len(kept) - budget) < abs(len(best) - budget) or (
                abs(len(kept) - budget) == abs(len(best) - budget) and len(kept) >= budget):
            best = kept
        if len(kept) == budget:
            return kept
        if len(kept) > budget:
            high = middle
        else:
            low = middle
    return best


def _described(signals: FrameSignals, chain: OverlapChain, kept: list[tuple[int, str]]) -> list[KeptFrame]:
    revisit_of = _revisit_of(signals)
    out, previous = [], None
    for position, reason in sorted(kept):
        if position in revisit_of:
            reason = f"{reason}; revisit of frame {int(signals.frames[revisit_of[position]])}"
        overlap = float("nan") if previous is None else chain.between(previous, position)
        out.append(KeptFrame(int(position), reason, overlap))
        previous = position
    return out


def _check_budget(budget: int | None, count: int) -> int | None:
    if budget is None:
        return None
    if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or budget < 2:
        raise InputError(f"frames --budget: expected a count of at least 2, got {budget!r}")
    if budget > count:
        raise InputError(f"frames --budget: {budget} frames asked for, the source has {count} analysed frames")
    return int(budget)


def uniform(signals: FrameSignals, budget: int) -> list[KeptFrame]:
    """``budget`` analysed frames evenly spaced in time order (the first and the last included)."""
    budget = _check_budget(budget, len(signals))
    positions = np.unique(np.round(np.linspace(0, len(signals) - 1, budget)).astype(int))
    return _plain(signals, positions, "uniform")


def sharpest_per_window(signals: FrameSignals, budget: int) -> list[KeptFrame]:
    """The sharpest analysed frame of each of ``budget`` equal windows in time order."""
    budget = _check_budget(budget, len(signals))
    windows = np.array_split(np.arange(len(signals)), budget)
    positions = [int(w[np.argmax(signals.sharpness[w])]) for w in windows]
    return _plain(signals, np.array(positions), "sharpest in window")


def dense(signals: FrameSignals) -> list[KeptFrame]:
    """Every analysed frame (the dense reference)."""
    return _plain(signals, np.arange(len(signals)), "every analysed frame")


def _plain(signals: FrameSignals, positions: np.ndarray, reason: str) -> list[KeptFrame]:
    chain = OverlapChain(signals, SelectionConfig())
    return _described(signals, chain, [(int(p), reason) for p in positions])


SELECTORS = ("keyshot", "uniform", "sharpest", "all")
"""The ``keyshot frames --selector`` choices."""


def select(signals: FrameSignals, selector: str = "keyshot", budget: int | None = None,
           config: SelectionConfig | None = None) -> list[KeptFrame]:
    """The frames of ``selector`` (one of :data:`SELECTORS`); the baselines need a ``budget``."""
    if selector == "keyshot":
        return select_keyshot(signals, budget, config)
    if selector == "all":
        return dense(signals)
    if selector not in SELECTORS:
        raise InputError(f"frames --selector: expected one of {', '.join(SELECTORS)}, got {selector!r}")
    if budget is None:
        raise InputError(f"frames --selector {selector}: needs --budget N (--auto is the keyshot selector's)")
    return uniform(signals, budget) if selector == "uniform" else sharpest_per_window(signals, budget)
