"""What the key-shot method produces: the contract between the pipeline, the report and the scoring.

:class:`KeyShotPipeline` emits :class:`KeyShotEvent` s while it streams and returns a :class:`KeyShotResult`
at the end; ``keyshot video`` writes the result, ``keyshot score`` reads it back (``keyshots.json`` +
``frames.csv``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np


SEGMENT_KINDS = ("view", "blank")
"""A ``view`` segment is a consistent view with a key-shot; a ``blank`` one is a stretch of near-uniform frames (black,
a covered lens) with the fades into and out of it: it has no key-shot and no key-frame."""


@dataclass(frozen=True)
class Segment:
    """Frames ``start..end`` (inclusive) of one segment and its key-shot frame.

    Attributes:
        kind: ``"view"`` or ``"blank"`` (:data:`SEGMENT_KINDS`); a blank segment's ``keyshot`` is None.
        cut: the segment starts at a cut (a collapse of frame-to-frame similarity between two steady views).
    """

    start: int
    end: int
    keyshot: int | None
    kind: str = "view"
    cut: bool = False


@dataclass(frozen=True)
class LoopClosure:
    """Frame ``frame`` looks like the earlier frame ``matched_frame`` (a revisit); scene-model similarity."""

    frame: int
    matched_frame: int
    similarity: float


@dataclass(frozen=True)
class KeyShotEvent:
    """One streaming event, emitted ``latency`` frames (at most) after the frame it is about.

    kind: ``"segment"`` (a segment closed: ``segment`` set, ``index`` its last frame), ``"keyframe"`` (``index``),
    ``"revisit"`` (``loop_closure`` set, ``index`` its frame).
    """

    kind: Literal["segment", "keyframe", "revisit"]
    index: int
    segment: Segment | None = None
    loop_closure: LoopClosure | None = None


@dataclass(frozen=True)
class KeyShotResult:
    """The key-shot method's output for a whole sequence.

    Every frame has a row; a frame the pipeline did not analyse (between analysed ones, see
    ``KeyShotConfig.analysis_rate_hz``) has the identity motion, the flag ``"skipped"``, confidence 0, and its
    similarities and consistency interpolated from the analysed frames around it.

    Shape:
        t_ns: ``(N,)`` int64; motion: ``(N, 4)`` per-frame ``(a, b, tx, ty)`` of the previous analysed ->
        current similarity (identity for frame 0); motion_confidence: ``(N,)``; mean_similarity: ``(N,)`` mean over the
        grid of the frame-to-frame cell similarity; consistency: ``(N,)``; similarity_matrix: ``(K, N)``
        key-frames x frames appearance similarity; scene_similarity: ``(N, M)`` scene-model similarity of each
        frame to the M key models (NaN before a key model exists); key_model_frames: ``(M,)`` the frame each
        key model was stored at; sharpness: ``(N,)`` the relative sharpness of every analysed frame (its variance
        of the Laplacian over the video's median, :func:`~keyshot_torch.appearance.sharpness.relative_sharpness`),
        interpolated between analysed frames; None when not measured.
    """

    fps: float
    t_ns: np.ndarray
    motion: np.ndarray
    motion_confidence: np.ndarray
    motion_flags: tuple[str | None, ...]
    mean_similarity: np.ndarray
    consistency: np.ndarray
    segments: tuple[Segment, ...]
    keyframes: tuple[int, ...]
    loop_closures: tuple[LoopClosure, ...]
    similarity_matrix: np.ndarray
    scene_similarity: np.ndarray
    key_model_frames: np.ndarray
    parameters: dict = field(default_factory=dict)
    sharpness: np.ndarray | None = None

    @property
    def frames(self) -> int:
        return len(self.t_ns)

    @property
    def keyshots(self) -> tuple[int, ...]:
        """The key-shot of every view segment (blank segments have none)."""
        return tuple(s.keyshot for s in self.segments if s.keyshot is not None)

    @property
    def cuts(self) -> tuple[int, ...]:
        """The first frame of every segment that starts at a cut."""
        return tuple(s.start for s in self.segments if s.cut)

    @property
    def blank_stretches(self) -> tuple[tuple[int, int], ...]:
        """``(start, end)`` (inclusive) of every blank segment."""
        return tuple((s.start, s.end) for s in self.segments if s.kind == "blank")

    def segment_of(self) -> np.ndarray:
        """``(N,)`` segment index of every frame."""
        out = np.zeros(self.frames, np.int64)
        for i, s in enumerate(self.segments):
            out[s.start:s.end + 1] = i
        return out
