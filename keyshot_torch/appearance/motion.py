"""Frame-to-frame image motion for the key-shot method (key-shot method, step 1).

Corners are found on a low-resolution copy of the previous frame (Shi-Tomasi), tracked into the current
frame by pyramidal Lucas-Kanade, kept when tracking back returns them to where they started, and a robust
fit (RANSAC or LMedS) gives the 4-DOF similarity ``[[a, -b, tx], [b, a, ty]]`` (``a = r cos(theta)``,
``b = r sin(theta)``), a 6-DOF affine, or nothing (identity). The fit is mapped back to working-resolution
pixel coordinates (pixel centres at integers, as in OpenCV and kornia).

Frames where no motion can be measured (blank, blurred to nothing, textureless, a failed fit) give the
identity with zero confidence and a flag; they never raise.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import ShapeError
from .config import AppearanceConfig

#: Why a motion was not measured. ``first``: no previous frame yet (streaming). ``blank``: the low-resolution
#: copy of either frame has a gray-value standard deviation below ``blank_std`` (blank, or blurred to
#: nothing). ``too_few_features``: fewer than ``min_features`` corners or surviving tracks (textureless
#: frame, heavy blur, motion beyond the tracker's reach). ``degenerate``: the robust fit failed, kept fewer
#: than ``min_inliers`` inliers, or gave a scale change beyond ``max_scale_change``.
FLAGS = ("first", "blank", "too_few_features", "degenerate")


@dataclass(frozen=True)
class MotionEstimate:
    """The motion from the previous frame to the current one.

    Attributes:
        matrix: ``(2, 3)`` float64 (read-only); maps previous-frame pixel coordinates to current-frame
            pixel coordinates at working resolution.
        scale: ``r``, the similarity's scale (for an affine fit, that of its nearest similarity).
        angle_rad: ``theta``; with the image's y axis pointing down, a positive angle turns +x towards +y
            (clockwise on screen).
        tx, ty: the translation column of ``matrix``, in working-resolution pixels.
        confidence: in [0, 1]; inlier ratio (inliers over detected corners) times
            ``1 - exp(-inliers / confidence_inliers)``; 0 whenever ``ok`` is False.
        inliers: correspondences consistent with the fit.
        ok: whether the motion was measured (True for the ``"none"`` model, which assumes no motion).
        flag: why it was not: one of :data:`FLAGS`, or None.
    """

    matrix: np.ndarray
    scale: float
    angle_rad: float
    tx: float
    ty: float
    confidence: float
    inliers: int
    ok: bool
    flag: str | None = None

    def __post_init__(self):
        matrix = np.array(self.matrix, dtype=np.float64)
        if matrix.shape != (2, 3):
            raise ShapeError(f"MotionEstimate.matrix: expected shape (2, 3), got {matrix.shape}")
        matrix.setflags(write=False)
        object.__setattr__(self, "matrix", matrix)
        if self.flag is not None and self.flag not in FLAGS:
            raise ShapeError(f"MotionEstimate.flag: expected one of {FLAGS} or None, got {self.flag!r}")

    @staticmethod
    def from_matrix(matrix: np.ndarray, confidence: float, inliers: int) -> "MotionEstimate":
        """A measured motion; scale and angle are those of the nearest similarity."""
        a = 0.5 * (matrix[0, 0] + matrix[1, 1])
        b = 0.5 * (matrix[1, 0] - matrix[0, 1])
        return MotionEstimate(matrix, math.hypot(a, b), math.atan2(b, a), float(matrix[0, 2]),
                              float(matrix[1, 2]), confidence, inliers, True)

    @staticmethod
    def identity(flag: str | None = None, ok: bool = False) -> "MotionEstimate":
        """No motion: zero confidence and ``flag`` unless ``ok``."""
        return MotionEstimate(np.eye(2, 3), 1.0, 0.0, 0.0, 0.0, 1.0 if ok else 0.0, 0, ok, flag)


class _LowRes:
    """A frame's low-resolution copy, with its corners found on first use."""

    def __init__(self, gray: np.ndarray, config: AppearanceConfig, name: str):
        if not isinstance(gray, np.ndarray) or gray.ndim != 2 or gray.dtype != np.uint8:
            raise ShapeError(f"{name}: expected a uint8 (H, W) gray image, got "
                             f"{getattr(gray, 'dtype', type(gray).__name__)} {getattr(gray, 'shape', '')}")
        self.shape = gray.shape
        height, width = gray.shape
        size = (max(1, round(width * config.lowres_factor)), max(1, round(height * config.lowres_factor)))
        self.image = gray if size == (width, height) else cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
        self.blank = float(cv2.meanStdDev(self.image)[1][0, 0]) < config.blank_std
        self._corners: np.ndarray | None = None

    def corners(self, config: AppearanceConfig) -> np.ndarray:
        """Shape: ``(N, 1, 2)`` float32 low-resolution pixel coordinates."""
        if self._corners is None:
            found = cv2.goodFeaturesToTrack(self.image, config.max_features, config.feature_quality,
                                            config.feature_min_distance_px, blockSize=config.feature_block_size)
            self._corners = np.zeros((0, 1, 2), np.float32) if found is None else found.astype(np.float32)
        return self._corners


def _track(previous: _LowRes, current: _LowRes, corners: np.ndarray, config: AppearanceConfig):
    """Forward-backward Lucas-Kanade; returns the surviving ``(N, 2)`` point pairs."""
    lk = dict(winSize=(config.lk_window_px, config.lk_window_px), maxLevel=config.lk_levels,
              criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    forward, status, _ = cv2.calcOpticalFlowPyrLK(previous.image, current.image, corners, None, **lk)
    back, status_back, _ = cv2.calcOpticalFlowPyrLK(current.image, previous.image, forward, None, **lk)
    error = np.linalg.norm((back - corners).reshape(-1, 2), axis=1)
    keep = (status.ravel() == 1) & (status_back.ravel() == 1) & (error < config.fb_threshold_px)
    return corners.reshape(-1, 2)[keep], forward.reshape(-1, 2)[keep]


def _lowres_from_working(working_shape: tuple[int, int], lowres_shape: tuple[int, int]) -> np.ndarray:
    """``(3, 3)`` map of working-resolution pixel coordinates to low-resolution ones (pixel centres kept)."""
    sy, sx = lowres_shape[0] / working_shape[0], lowres_shape[1] / working_shape[1]
    return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])


def _fit(points_prev: np.ndarray, points_curr: np.ndarray, config: AppearanceConfig, lowres_per_px: float):
    method = cv2.RANSAC if config.robust_method == "ransac" else cv2.LMEDS
    fit = cv2.estimateAffinePartial2D if config.motion_model == "similarity" else cv2.estimateAffine2D
    matrix, inliers = fit(points_prev, points_curr, method=method,
                          ransacReprojThreshold=config.ransac_threshold_px * lowres_per_px,
                          maxIters=config.ransac_max_iters, confidence=config.ransac_confidence, refineIters=10)
    if matrix is None or inliers is None or not np.isfinite(matrix).all():
        return None, 0
    return matrix, int(inliers.sum())


def _estimate(previous: _LowRes, current: _LowRes, config: AppearanceConfig) -> MotionEstimate:
    if previous.shape != current.shape:
        raise ShapeError(f"current frame: expected the previous frame's shape {previous.shape}, "
                         f"got {current.shape}")
    if previous.blank or current.blank:
        return MotionEstimate.identity("blank")
    if config.motion_model == "none":
        return MotionEstimate.identity(ok=True)
    corners = previous.corners(config)
    if len(corners) < config.min_features:
        return MotionEstimate.identity("too_few_features")
    points_prev, points_curr = _track(previous, current, corners, config)
    if len(points_prev) < config.min_features:
        return MotionEstimate.identity("too_few_features")

    S = _lowres_from_working(previous.shape, previous.image.shape)
    matrix_lowres, inliers = _fit(points_prev, points_curr, config, lowres_per_px=float(S[0, 0]))
    if matrix_lowres is None or inliers < config.min_inliers:
        return MotionEstimate.identity("degenerate")
    matrix = (np.linalg.inv(S) @ np.vstack([matrix_lowres, [0.0, 0.0, 1.0]]) @ S)[:2]
    if config.motion_model == "similarity":  # undo the tiny anisotropy of rounded low-resolution sizes
        a, b = 0.5 * (matrix[0, 0] + matrix[1, 1]), 0.5 * (matrix[1, 0] - matrix[0, 1])
        matrix[:, :2] = [[a, -b], [b, a]]
    scale = math.hypot(matrix[0, 0] + matrix[1, 1], matrix[1, 0] - matrix[0, 1]) / 2
    if not 1.0 / config.max_scale_change <= scale <= config.max_scale_change:
        return MotionEstimate.identity("degenerate")
    confidence = inliers / len(corners) * (1.0 - math.exp(-inliers / config.confidence_inliers))
    return MotionEstimate.from_matrix(matrix, min(1.0, confidence), inliers)


def estimate_motion(previous: np.ndarray, current: np.ndarray,
                    config: AppearanceConfig = AppearanceConfig()) -> MotionEstimate:
    """The motion mapping ``previous`` pixel coordinates to ``current`` ones.

    Args:
        previous, current: gray frames at working resolution.
        config: motion model, robust method and feature settings.

    Shape:
        previous, current: ``(H, W)`` uint8.
    """
    return _estimate(_LowRes(previous, config, "previous"), _LowRes(current, config, "current"), config)


class MotionEstimator:
    """Streaming frame-to-frame motion: ``update`` with each frame in turn.

    The first frame after construction (or :meth:`reset`) gives the identity flagged ``"first"``. Each frame's
    low-resolution copy is kept until the next one, and its corners are detected once, when it becomes the
    previous frame.
    """

    def __init__(self, config: AppearanceConfig = AppearanceConfig()):
        self.config = config
        self._previous: _LowRes | None = None

    def reset(self) -> None:
        self._previous = None

    def update(self, gray: np.ndarray) -> MotionEstimate:
        """Shape: gray ``(H, W)`` uint8 at working resolution, the same size for every frame."""
        current = _LowRes(gray, self.config, "frame")
        if self._previous is None:
            estimate = MotionEstimate.identity("first")
        else:
            estimate = _estimate(self._previous, current, self.config)
        self._previous = current
        return estimate
