"""Sparse stereo on a rectified pair: left points matched along their row in the right image, then depth.

The two cameras expose differently (on EuRoC the right image is about 15 gray levels darker), which biases
Lucas-Kanade, so both images are first contrast-normalised: each pixel becomes its difference from the local
mean divided by the local standard deviation (box windows of ``2 * contrast_radius_px + 1``), mapped back to
uint8. Matching is pyramidal Lucas-Kanade from the left image to the right one, started at a guessed disparity
(the point's disparity in the previous frame when the caller has one, else ``initial_disparity_px``), and
checked by tracking back to the left image. On a rectified pair the match must lie on the same row, so a
match is kept only when it is within ``max_row_error_px`` of the row, the backward track returns within
``lk.max_forward_backward_px``, and the disparity ``u_left - u_right`` is in
``[min_disparity_px, max_disparity_px]``. Points with a guess only need a small correction and are matched
on ``guessed_levels`` pyramid levels (the cost of LK grows with the number of levels); the others, and the
guessed points that fail, search from ``initial_disparity_px`` on ``search_levels``.

Triangulation in the rectified left camera (ideal pinhole ``fx, fy, cx, cy``, baseline ``b``):
``z = fx * b / disparity``, ``x = (u - cx) z / fx``, ``y = (v - cy) z / fy``.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from ..errors import InputError, ShapeError
from ..types import Camera
from .corners import LKConfig, inside, track_lk


@dataclass(frozen=True)
class StereoConfig:
    """Left-right matching settings (pixels of the rectified images)."""

    min_disparity_px: float = 1.0
    max_disparity_px: float = 150.0
    max_row_error_px: float = 1.0
    initial_disparity_px: float = 0.0
    contrast_radius_px: int = 8
    search_levels: int = 4  # pyramid levels of a search from initial_disparity_px
    guessed_levels: int = 0  # pyramid levels for points with a guess (small corrections)
    lk: LKConfig = LKConfig()  # window, iterations, forward-backward check; its pyramid_levels is not used

    def __post_init__(self):
        if not 0 < self.min_disparity_px < self.max_disparity_px:
            raise InputError(f"StereoConfig: expected 0 < min_disparity_px < max_disparity_px, got {self}")


def normalize_contrast(gray: np.ndarray, radius_px: int) -> np.ndarray:
    """Local zero-mean, unit-variance image as uint8 (``128 + 40 * z``, clipped); ``radius_px`` 0 returns
    ``gray`` unchanged. Shape: ``(H, W)`` uint8 -> same."""
    if radius_px <= 0:
        return gray
    size = (2 * radius_px + 1, 2 * radius_px + 1)
    mean = cv2.boxFilter(gray, cv2.CV_32F, size)
    variance = cv2.subtract(cv2.sqrBoxFilter(gray, cv2.CV_32F, size), cv2.multiply(mean, mean))
    std = cv2.sqrt(np.maximum(variance, 4.0, out=variance))  # floor: a std of 2 gray levels keeps flat areas flat
    z = cv2.divide(cv2.subtract(gray, mean, dtype=cv2.CV_32F), std, scale=40.0)
    return cv2.add(z, 128.0, dtype=cv2.CV_8U)


def match_stereo(left, right, uv: np.ndarray, config: StereoConfig = StereoConfig(),
                 guess_disparity: np.ndarray | None = None) -> np.ndarray:
    """Disparity of each left point in the right image, NaN where no reliable match exists.

    Args:
        left, right: rectified gray images of the same size.
        uv: left pixel positions.
        guess_disparity: a starting disparity per point (NaN: use ``config.initial_disparity_px``).

    Shape: uv ``(N, 2)``, guess_disparity ``(N,)`` -> ``(N,)`` float64.
    """
    uv = np.asarray(uv, np.float32).reshape(-1, 2)
    if guess_disparity is None:
        guess_disparity = np.full(len(uv), np.nan)
    guess_disparity = np.asarray(guess_disparity, float)
    if guess_disparity.shape != (len(uv),):
        raise ShapeError(f"match_stereo guess_disparity: expected shape ({len(uv)},), got {guess_disparity.shape}")
    disparity = np.full(len(uv), np.nan)
    if len(uv) == 0:
        return disparity
    left, right = (normalize_contrast(image, config.contrast_radius_px) for image in (left, right))
    refine = replace(config.lk, pyramid_levels=config.guessed_levels)
    search = replace(config.lk, pyramid_levels=config.search_levels)
    rows = np.flatnonzero(np.isfinite(guess_disparity))
    disparity[rows] = _match_rows(left, right, uv[rows], guess_disparity[rows], refine, config)
    rows = np.flatnonzero(np.isnan(disparity))
    disparity[rows] = _match_rows(left, right, uv[rows], np.full(len(rows), config.initial_disparity_px),
                                  search, config)
    return disparity


def _match_rows(left: np.ndarray, right: np.ndarray, uv: np.ndarray, guess: np.ndarray, lk: LKConfig,
                config: StereoConfig) -> np.ndarray:
    """One LK search from the guessed disparities; NaN where the checks fail. Shape: ``(N, 2)``, ``(N,)`` ->
    ``(N,)``."""
    start = uv - np.column_stack([guess, np.zeros(len(uv))]).astype(np.float32)
    uv_right, ok = track_lk(left, right, uv, lk, guess_uv=start)
    if len(uv) == 0:
        return np.zeros(0)
    disparity = (uv[:, 0] - uv_right[:, 0]).astype(float)
    ok &= np.abs(uv_right[:, 1] - uv[:, 1]) < config.max_row_error_px
    ok &= (disparity >= config.min_disparity_px) & (disparity <= config.max_disparity_px)
    ok &= inside(uv_right, (right.shape[1], right.shape[0]), 0.0)
    return np.where(ok, disparity, np.nan)


def depth_from_disparity(disparity: np.ndarray, fx: float, baseline_m: float) -> np.ndarray:
    """``z = fx * b / d``; NaN stays NaN. Shape: ``(N,)`` -> ``(N,)``."""
    disparity = np.asarray(disparity, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(disparity > 0, fx * baseline_m / disparity, np.nan)


def backproject(uv: np.ndarray, depth_m: np.ndarray, camera: Camera) -> np.ndarray:
    """3D points in the camera frame from pixels and z-depths (NaN rows where the depth is NaN).

    Shape: uv ``(N, 2)``, depth_m ``(N,)`` -> ``(N, 3)``.
    """
    uv = np.asarray(uv, float).reshape(-1, 2)
    z = np.asarray(depth_m, float)
    return np.column_stack([(uv[:, 0] - camera.cx) * z / camera.fx, (uv[:, 1] - camera.cy) * z / camera.fy, z])
