"""The IMU stream's gaps as the odometry meets them: stretches without a sample longer than ``imu_max_gap_s``.

:class:`ImuGaps` watches each frame's samples (:meth:`ImuGaps.observe`) and counts the frames the odometry had to
predict by constant velocity after the IMU was in use (:meth:`ImuGaps.predicted`); :meth:`ImuGaps.summary` is
``OdometryResult.imu``. The back ends decide on their own which key-frame pairs the samples bridge
(:func:`~.backend.imu_covers`).
"""
from __future__ import annotations

from ..types import ImuSamples


class ImuGaps:
    """Gaps of more than ``max_gap_s`` between consecutive IMU samples (module docstring)."""

    def __init__(self, max_gap_s: float):
        self.max_gap_ns = max_gap_s * 1e9
        self.last_ns: int | None = None  # the newest sample seen
        self.gaps: list[dict] = []
        self.used = False
        self.frames_without_imu = 0

    def observe(self, samples: ImuSamples) -> None:
        """A frame's samples; a gap is recorded when the samples return after one."""
        if len(samples) == 0:
            return
        first = int(samples.t_ns[0])
        if self.last_ns is not None and first - self.last_ns > self.max_gap_ns:
            self.gaps.append({"start_ns": self.last_ns, "end_ns": first, "seconds": (first - self.last_ns) * 1e-9})
        self.last_ns = int(samples.t_ns[-1])

    def predicted(self, by_imu: bool) -> None:
        """A frame's prediction was (``by_imu``) or was not made by the IMU."""
        if by_imu:
            self.used = True
        elif self.used:
            self.frames_without_imu += 1

    def summary(self, last_frame_ns: int | None, pairs_without_imu: int) -> dict:
        """``gaps`` (one still open at ``last_frame_ns`` with ``end_ns`` None), ``frames_without_imu``,
        ``keyframe_pairs_without_imu_factor``."""
        gaps = list(self.gaps)
        if last_frame_ns is not None and self.last_ns is not None and last_frame_ns - self.last_ns > self.max_gap_ns:
            gaps.append({"start_ns": self.last_ns, "end_ns": None, "seconds": (last_frame_ns - self.last_ns) * 1e-9})
        return {"gaps": gaps, "frames_without_imu": self.frames_without_imu,
                "keyframe_pairs_without_imu_factor": pairs_without_imu}
