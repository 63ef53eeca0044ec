"""The events of a capture session (:mod:`keyshot_torch.capture.session`): frozen dataclasses with a ``type``;
``to_dict()`` is the JSON line ``keyshot capture`` prints."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import ClassVar

END_REASONS = ("end_of_stream", "max_frames", "truncated", "source_error", "processing_error", "interrupted")


@dataclass(frozen=True)
class CaptureEvent:
    """An event about frame ``frame`` (source index) at ``t_ns``."""

    type: ClassVar[str] = "event"
    frame: int
    t_ns: int

    def to_dict(self) -> dict:
        return {"type": self.type, **dataclasses.asdict(self)}


@dataclass(frozen=True)
class SessionStart(CaptureEvent):
    """The first frame arrived: what runs (``front_end`` "mono" or "stereo"), and whether the IMU is there."""

    type: ClassVar[str] = "session_start"
    front_end: str
    analytic: str
    policy: str
    imu: bool
    note: str


@dataclass(frozen=True)
class KeyframeEvent(CaptureEvent):
    """``selector`` took the frame as a key-frame for ``reason``; ``probability`` is the policy's (learned only)."""

    type: ClassVar[str] = "keyframe"
    selector: str
    reason: str
    probability: float | None


@dataclass(frozen=True)
class KeyShotClosed(CaptureEvent):
    """A consistent segment ``start_frame..end_frame`` (inclusive) closed; ``frame`` is its key-shot."""

    type: ClassVar[str] = "keyshot"
    start_frame: int
    end_frame: int


@dataclass(frozen=True)
class Revisit(CaptureEvent):
    """This view was recorded before, at ``matched_frame`` (scene-model ``similarity``)."""

    type: ClassVar[str] = "revisit"
    matched_frame: int
    matched_t_ns: int
    similarity: float


@dataclass(frozen=True)
class TrackingLost(CaptureEvent):
    """Only ``tracked`` of the ``previous_points`` of the previous frame were tracked into this one."""

    type: ClassVar[str] = "tracking_lost"
    tracked: int
    previous_points: int


@dataclass(frozen=True)
class TrackingRegained(CaptureEvent):
    """``tracked`` points were tracked from the previous frame again, at least ``min_tracked``."""

    type: ClassVar[str] = "tracking_regained"
    tracked: int


@dataclass(frozen=True)
class Disagreement(CaptureEvent):
    """Only ``fired`` (``"learned"`` or the analytic selector's name) took the frame, for ``reason``;
    ``probability`` is the policy's for the frame."""

    type: ClassVar[str] = "disagreement"
    fired: str
    reason: str
    probability: float


@dataclass(frozen=True)
class SessionEnd(CaptureEvent):
    """The session ended after ``frames`` frames, for ``reason`` (one of :data:`END_REASONS`); ``detail`` says
    more (the error of a failing source)."""

    type: ClassVar[str] = "session_end"
    reason: str
    detail: str
    frames: int
