"""Settings of ``keyshot frames`` and ``keyshot sfm``; these dataclass defaults are the only place a default lives."""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Literal

from ..config import require


@dataclass(frozen=True)
class SelectionConfig:
    """The selection for reconstruction (:mod:`keyshot_torch.frames.selection`).

    Overlaps are estimated image overlaps in 0..1: the smaller of the matched-feature overlap
    (:mod:`keyshot_torch.frames.features`: ORB, at most ``max_features`` a frame found with FAST threshold
    ``fast_threshold``; fundamental-matrix RANSAC inliers within ``ransac_px``, at least ``min_inliers``, over the
    smaller feature count) and the chained 2D motion of the key-shot method; frames with fewer than
    ``min_features`` features use the motion alone. ``feature_overlap`` False: the motion alone everywhere.
    ``auto_overlap``: ``--auto`` keeps a new frame once the overlap with the previous kept frame would fall
    below it; ``--budget N`` searches the threshold that keeps N frames instead. ``sharpness_margin``: the
    frame kept is the sharpest of those whose overlap lies between the threshold and the threshold plus this
    margin. ``max_auto_fraction``: ``--auto`` keeps at most this share of the analysed frames; ``min_auto_fraction``
    at least this share, and never fewer than ``min_frames`` (an SfM start needs a few views of each part of the
    path, so the floor grows with the clip). ``unmeasured_similarity_floor``: a step whose motion could not be
    measured multiplies the overlap by its cell similarity, at most this value (so it always counts as a change).
    """

    auto_overlap: float = 0.7
    sharpness_margin: float = 0.15
    max_auto_fraction: float = 0.25
    min_auto_fraction: float = 0.1
    min_frames: int = 3
    unmeasured_similarity_floor: float = 0.7
    feature_overlap: bool = True
    max_features: int = 500
    fast_threshold: int = 12
    min_features: int = 40
    min_inliers: int = 15
    ransac_px: float = 2.0

    def __post_init__(self):
        require(self, 0 < self.auto_overlap < 1, "auto_overlap", "a number in (0, 1)")
        require(self, 0 <= self.sharpness_margin < 1, "sharpness_margin", "a number in [0, 1)")
        require(self, 0 < self.max_auto_fraction <= 1, "max_auto_fraction", "a number in (0, 1]")
        require(self, 0 <= self.min_auto_fraction <= self.max_auto_fraction, "min_auto_fraction",
                "a number in [0, max_auto_fraction]")
        require(self, self.min_frames >= 2, "min_frames", "at least 2")
        require(self, self.max_features >= 8, "max_features", "at least 8")
        require(self, 1 <= self.fast_threshold <= 255, "fast_threshold", "an integer in 1..255")
        require(self, self.min_features >= 8, "min_features", "at least 8")
        require(self, self.min_inliers >= 8, "min_inliers", "at least 8 (the fundamental matrix needs 8)")
        require(self, self.ransac_px > 0, "ransac_px", "a positive pixel distance")
        require(self, 0 < self.unmeasured_similarity_floor <= 1, "unmeasured_similarity_floor", "a number in (0, 1]")


def machine_threads() -> int:
    """The CPU cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class SfmConfig:
    """The judge (:mod:`keyshot_torch.frames.sfm`): pycolmap SIFT on the CPU, matching, incremental mapping.

    ``max_image_size``: SIFT runs on images shrunk to at most this many pixels on the long side (the model's
    cameras are still those of the full images). ``exhaustive_up_to``: up to this many images every pair is
    matched, beyond it only the ``sequential_overlap`` nearest in order (the names' order is the time order).
    ``threads``: 0 means every core of the machine. ``seed``: COLMAP's random seed (a fixed one makes repeated
    runs close; multithreaded mapping is still not bit-for-bit repeatable).
    """

    max_image_size: int = 640
    max_features: int = 8192
    exhaustive_up_to: int = 60
    sequential_overlap: int = 10
    threads: int = 0
    seed: int = 0
    camera_model: Literal["SIMPLE_RADIAL", "PINHOLE", "OPENCV", "SIMPLE_PINHOLE", "RADIAL"] = "SIMPLE_RADIAL"

    def __post_init__(self):
        require(self, self.max_image_size >= 64, "max_image_size", "at least 64")
        require(self, self.max_features >= 64, "max_features", "at least 64")
        require(self, self.exhaustive_up_to >= 2, "exhaustive_up_to", "at least 2")
        require(self, self.sequential_overlap >= 1, "sequential_overlap", "at least 1")
        require(self, self.threads >= 0, "threads", "0 (every core) or a positive count")

    @property
    def thread_count(self) -> int:
        return self.threads or machine_threads()


@dataclass(frozen=True)
class FramesConfig:
    """``keyshot frames``: the selection, the image files and the judge."""

    selection: SelectionConfig = field(default_factory=SelectionConfig)
    sfm: SfmConfig = field(default_factory=SfmConfig)
    image_format: Literal["jpg", "png"] = "jpg"
    jpeg_quality: int = 95

    def __post_init__(self):
        require(self, 1 <= self.jpeg_quality <= 100, "jpeg_quality", "an integer in 1..100")
