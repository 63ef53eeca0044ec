"""Cuts, blank stretches and fades: what each analysed frame is, before any segment is drawn (key-shot method).

The space-time stack integrates similarity over seconds, so on its own it smears a cut over a second or two and
counts a black stretch (identical, empty histograms) as a perfectly consistent view. This stage looks at two
per-frame measures instead, with a short, fixed look-ahead, and labels every analysed frame:

* ``"blank"``: a near-uniform frame, its gray-level standard deviation (on the working image, 0..1) below
  ``blank_contrast``: black, a covered lens, the dark end of a fade. Real footage, even a dim room at night,
  stays far above (0.16 and more on every clip in ``../shared/data/video``).
* ``"fade"``: a frame within ``fade`` frames of a blank one whose contrast is below ``fade_fraction`` of the
  highest contrast in the ``fade`` frames on its other side: a fade to or from black scales the contrast
  down with the picture, while the view itself does not change.
* ``"cut"``: a frame after a non-blank one whose frame-to-frame similarity (the mean cell similarity to the
  previous frame warped onto it) collapses: at most ``cut_similarity`` and at most ``cut_ratio`` times the
  median similarity of the ``context`` frames before it and of the ``context`` frames after it (both sides
  steady, this one frame not: an edit or a camera stopped and restarted, not a shaky stretch, whose
  neighbours are as dissimilar as it is), and whose coarse appearance jumps too: the similarity of its
  unwarped 6 x 6 scene histograms to the previous frame's is at most ``cut_scene``. That last test keeps
  out a single blurred or badly registered frame inside a steady view (in the room walk: 0.65-0.7, against
  0.18-0.38 between the last and first frames of any two real clips); a whip turn from one place to the next
  passes it (0.34-0.46 in the room walk) and is cut, where the view changes anyway. A collapse within
  ``context`` frames after a cut belongs to that cut (an edit over two frames), not to a cut of its own.
* ``"view"``: every other frame.

Blank and fade frames are never key-shots or key-frames and form their own (blank) segment; a cut starts a new
segment (:class:`~keyshot_torch.keyshot.segment.StreamingSegmenter`).

Latency: a frame's label is final once ``max(fade, context)`` frames after it have been pushed
(:attr:`TransitionLabeller.latency`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError, ShapeError

FRAME_KINDS = ("view", "cut", "blank", "fade")
VIEW_KINDS = ("view", "cut")


def is_view(kind: str) -> bool:
    """Whether a frame of this kind can belong to a view segment (``view`` and ``cut`` frames)."""
    return kind in VIEW_KINDS


@dataclass(frozen=True)
class TransitionParams:
    """The labeller's settings in analysed frames (see the module docstring); None switches a rule off."""

    blank_contrast: float | None = None
    fade: int = 0
    fade_fraction: float = 0.7
    cut_similarity: float | None = None
    cut_ratio: float = 0.6
    cut_scene: float = 0.5
    context: int = 3

    def __post_init__(self):
        if self.blank_contrast is not None and not 0 < self.blank_contrast < 1:
            raise InputError(f"TransitionParams.blank_contrast: expected None or a value in (0, 1), got "
                             f"{self.blank_contrast}")
        if self.fade < 0 or self.context < 1:
            raise InputError(f"TransitionParams: fade must be >= 0 and context >= 1 frames, got {self.fade} and "
                             f"{self.context}")
        if not 0 < self.fade_fraction < 1 or not 0 < self.cut_ratio < 1 or not 0 < self.cut_scene <= 1:
            raise InputError("TransitionParams: fade_fraction and cut_ratio must lie in (0, 1), cut_scene in (0, 1]")
        if self.cut_similarity is not None and not 0 < self.cut_similarity < 1:
            raise InputError(f"TransitionParams.cut_similarity: expected None or a value in (0, 1), got "
                             f"{self.cut_similarity}")

    @property
    def latency(self) -> int:
        return max(self.fade if self.blank_contrast is not None else 0,
                   self.context if self.cut_similarity is not None else 0)


class TransitionLabeller:
    """Streaming labels of analysed frames: :meth:`push` each frame's measures, get the labels that became final.

    Memory: the measures of the last ``2 * latency + 1`` frames.
    """

    def __init__(self, params: TransitionParams):
        self.params = params
        self.latency = params.latency
        self._contrast: list[float] = []
        self._similarity: list[float] = []
        self._scene_step: list[float] = []
        self._start = 0  # absolute index of the first value kept
        self._labels: list[str] = []  # every final label (one short string per frame)
        self._finished = False

    @property
    def labels(self) -> list[str]:
        return self._labels

    def push(self, contrast: float, similarity: float, scene_step: float = 0.0) -> list[str]:
        """Take a frame's gray-level standard deviation (0..1), its mean cell similarity to the previous frame
        warped onto it and the similarity of its scene histograms to the previous frame's (1 and 1 for the
        first); return the labels that became final, in frame order."""
        if self._finished:
            raise InputError("TransitionLabeller.push: the labeller was finished; create a new one")
        contrast, similarity, scene_step = float(contrast), float(similarity), float(scene_step)
        if not (np.isfinite(contrast) and np.isfinite(similarity) and np.isfinite(scene_step)):
            raise ShapeError(f"TransitionLabeller.push: frame {self._start + len(self._contrast)}: contrast "
                             f"{contrast}, similarity {similarity} and scene step {scene_step} must be finite")
        self._contrast.append(contrast)
        self._similarity.append(similarity)
        self._scene_step.append(scene_step)
        return self._advance()

    def finish(self) -> list[str]:
        if self._finished:
            return []
        self._finished = True
        return self._advance()

    def _advance(self) -> list[str]:
        out = []
        count = self._start + len(self._contrast)
        while len(self._labels) < count and (self._finished or len(self._labels) + self.latency < count):
            label = self._label(len(self._labels), count)
            self._labels.append(label)
            out.append(label)
        keep = len(self._labels) - self.latency - 1
        if keep - self._start > 256:
            drop = keep - self._start
            del self._contrast[:drop], self._similarity[:drop], self._scene_step[:drop]
            self._start += drop
        return out

    def _blank(self, t: int) -> bool:
        threshold = self.params.blank_contrast
        return threshold is not None and self._contrast[t - self._start] < threshold

    def _label(self, t: int, count: int) -> str:
        params = self.params
        if self._blank(t):
            return "blank"
        contrast = self._contrast[t - self._start]
        lo, hi = max(self._start, t - params.fade), min(count, t + params.fade + 1)
        if params.blank_contrast is not None and params.fade > 0:
            for blank_side, other in ((range(t + 1, hi), range(lo, t)), (range(lo, t), range(t + 1, hi))):
                if any(self._blank(u) for u in blank_side):
                    steady = [self._contrast[u - self._start] for u in other if not self._blank(u)]
                    if steady and contrast < params.fade_fraction * max(steady):
                        return "fade"
        recent = self._labels[max(0, t - params.context):t]
        if params.cut_similarity is not None and t > 0 and is_view(recent[-1]) and "cut" not in recent:
            similarity = self._similarity[t - self._start]
            before = self._similarity[max(self._start, t - params.context) - self._start:t - self._start]
            after = self._similarity[t + 1 - self._start:min(count, t + params.context + 1) - self._start]
            if (before and after and similarity <= params.cut_similarity
                    and self._scene_step[t - self._start] <= params.cut_scene
                    and similarity <= params.cut_ratio * min(np.median(before), np.median(after))):
                return "cut"
        return "view"
