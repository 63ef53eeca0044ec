"""Configuration of the key-shot method's appearance front end (key-shot method, steps 1-2).

Defaults are the method's published values where it has them (working size, grid, bins, 4-DOF motion);
the feature-tracking details are ours. Defaults live here and nowhere else.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from ..config import require


@dataclass(frozen=True)
class AppearanceConfig:
    """Frame-to-frame motion and per-cell appearance similarity.

    Attributes:
        working_size: ``(width, height)`` every frame is resized to before anything else.
        grid: ``(columns, rows)`` of the histogram grid.
        bins: gray-value bins per cell histogram.
        kernel_width: soft-binning width in bins; 1.0 is linear interpolation between bin centres (the
            triangular kernel), 0.0 is hard binning.
        motion_model: ``"similarity"`` (4-DOF, the method's choice), ``"affine"`` (6-DOF) or ``"none"``.
        robust_method: ``"ransac"`` or ``"lmeds"`` for the motion fit.
        lowres_factor: features are found on a copy resized by this factor.
        max_features, feature_quality, feature_min_distance_px, feature_block_size: Shi-Tomasi corner
            detection on the low-resolution copy (distances in low-resolution pixels).
        lk_window_px, lk_levels: pyramidal Lucas-Kanade window (low-resolution pixels) and pyramid levels.
        fb_threshold_px: a track is kept when tracking it back lands within this many low-resolution
            pixels of where it started.
        ransac_threshold_px: inlier reprojection threshold in working-resolution pixels.
        ransac_max_iters, ransac_confidence: RANSAC settings.
        min_features: fewer detected corners (or surviving tracks) than this flags ``too_few_features``.
        min_inliers: fewer inliers than this flags ``degenerate``.
        blank_std: a low-resolution copy whose gray-value standard deviation is below this is ``blank``.
        confidence_inliers: inlier count at which the confidence reaches 63 % of the inlier ratio
            (``confidence = ratio * (1 - exp(-inliers / confidence_inliers))``).
        max_scale_change: a fitted scale outside ``[1 / max_scale_change, max_scale_change]`` is
            ``degenerate``.
    """

    working_size: tuple[int, int] = (512, 384)
    grid: tuple[int, int] = (32, 24)
    bins: int = 16
    kernel_width: float = 1.0
    motion_model: Literal["similarity", "affine", "none"] = "similarity"
    robust_method: Literal["ransac", "lmeds"] = "ransac"
    lowres_factor: float = 0.5
    max_features: int = 200
    feature_quality: float = 0.01
    feature_min_distance_px: float = 5.0
    feature_block_size: int = 5
    lk_window_px: int = 15
    lk_levels: int = 3
    fb_threshold_px: float = 1.0
    ransac_threshold_px: float = 2.0
    ransac_max_iters: int = 2000
    ransac_confidence: float = 0.995
    min_features: int = 8
    min_inliers: int = 6
    blank_std: float = 2.0
    confidence_inliers: float = 30.0
    max_scale_change: float = 1.5

    def __post_init__(self):
        require(self, len(self.working_size) == 2 and min(self.working_size) > 0, "working_size",
                "(width, height) > 0")
        require(self, len(self.grid) == 2 and min(self.grid) > 0, "grid", "(columns, rows) > 0")
        require(self, self.grid[0] <= self.working_size[0] and self.grid[1] <= self.working_size[1], "grid",
                f"at most one cell per pixel of working_size {self.working_size}")
        require(self, self.bins >= 2, "bins", "an integer >= 2")
        require(self, 0.0 <= self.kernel_width <= 1.0, "kernel_width", "a value in [0, 1]")
        require(self, self.motion_model in ("similarity", "affine", "none"), "motion_model",
                "'similarity', 'affine' or 'none'")
        require(self, self.robust_method in ("ransac", "lmeds"), "robust_method", "'ransac' or 'lmeds'")
        require(self, 0.0 < self.lowres_factor <= 1.0, "lowres_factor", "a value in (0, 1]")
        require(self, self.max_features >= self.min_features, "max_features", "at least min_features")
        require(self, self.min_inliers >= 2, "min_inliers", "an integer >= 2")
        require(self, self.ransac_threshold_px > 0, "ransac_threshold_px", "a positive number")
        require(self, self.confidence_inliers > 0, "confidence_inliers", "a positive number")
        require(self, self.max_scale_change > 1.0, "max_scale_change", "a number > 1")
