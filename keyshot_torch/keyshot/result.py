"""What the key-shot method produces: the contract between the pipeline, the report and the scoring.

:class:`KeyShotPipeline` emits :class:`KeyShotEvent` s while it streams and returns a :class:`KeyShotResult`
at the end; ``keyshot video`` writes the result, ``keyshot score`` reads it back (``keyshots.json`` +
``frames.csv``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np


@dataclass(frozen=True)
class Segment:
    """Frames ``start..end`` (inclusive) of one consistent segment and its key-shot frame."""

    start: int
    end: int
    keyshot: int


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
        key model was stored at.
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

    @property
    def frames(self) -> int:
        return len(self.t_ns)

    @property
    def keyshots(self) -> tuple[int, ...]:
        return tuple(s.keyshot for s in self.segments)

    def segment_of(self) -> np.ndarray:
        """``(N,)`` segment index of every frame."""
        out = np.zeros(self.frames, np.int64)
        for i, s in enumerate(self.segments):
            out[s.start:s.end + 1] = i
        return out
