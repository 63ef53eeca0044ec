"""Corner detection spread over a grid, and frame-to-frame tracking with persistent ids (OpenCV).

Detection: Shi-Tomasi corners (``cv2.goodFeaturesToTrack``) over the whole image, away from the points
already tracked, then bucketed: each cell of a ``grid_cols x grid_rows`` grid keeps its strongest corners up
to an equal share of ``max_features``, counting the tracked points already in it. So a strongly textured
region cannot take every slot, and cells emptied by motion are refilled. The tracker detects on every frame
where fewer than ``detect_below_fraction * max_features`` points are tracked (detection is a fifth of the
cost of a frame; a still camera that keeps its points skips it).

Tracking: pyramidal Lucas-Kanade from the previous image to the current one, then back again; a point is
kept when the backward track returns within ``LKConfig.max_forward_backward_px`` of where it started and it
stays ``border_px`` inside the image. Kept points keep their id; ids are int64, handed out in increasing order and
never reused, and the tracker keeps its points ordered by id.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import InputError, ShapeError


@dataclass(frozen=True)
class LKConfig:
    """Pyramidal Lucas-Kanade settings; a track is rejected when the backward track misses its start by
    ``max_forward_backward_px`` or more."""

    window_px: int = 15
    pyramid_levels: int = 3
    iterations: int = 20
    epsilon: float = 0.03
    max_forward_backward_px: float = 0.5

    def __post_init__(self):
        if self.window_px < 3 or self.window_px % 2 == 0:
            raise InputError(f"LKConfig.window_px: expected an odd size >= 3, got {self.window_px}")
        if self.pyramid_levels < 0 or self.iterations < 1:
            raise InputError(f"LKConfig: pyramid_levels >= 0 and iterations >= 1 expected, got {self}")

    @property
    def cv2_params(self) -> dict:
        """Keyword arguments of ``cv2.calcOpticalFlowPyrLK``."""
        return dict(winSize=(self.window_px, self.window_px), maxLevel=self.pyramid_levels,
                    criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, self.iterations, self.epsilon))


@dataclass(frozen=True)
class FeatureConfig:
    """Detection and tracking settings (pixels of the image the tracker is fed)."""

    max_features: int = 800
    grid_cols: int = 8
    grid_rows: int = 6
    quality_level: float = 0.001  # of the image's strongest corner (Shi-Tomasi)
    min_distance_px: float = 8.0
    block_size: int = 3
    border_px: float = 4.0
    detect_below_fraction: float = 0.95  # detect only while fewer than this share of max_features is tracked
    lk: LKConfig = LKConfig()

    def __post_init__(self):
        if self.max_features < 1 or self.grid_cols < 1 or self.grid_rows < 1:
            raise InputError(f"FeatureConfig: max_features, grid_cols and grid_rows must be >= 1, got {self}")


def check_gray(image: np.ndarray, name: str) -> np.ndarray:
    """``image`` as a contiguous ``(H, W)`` uint8 array (RGB is converted to luminance)."""
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise ShapeError(f"{name}: expected a uint8 (H, W) or (H, W, 3) image, got "
                         f"{getattr(image, 'dtype', type(image).__name__)} {getattr(image, 'shape', '')}")
    if image.ndim == 3:
        if image.shape[2] != 3:
            raise ShapeError(f"{name}: expected 3 channels (RGB), got shape {image.shape}")
        image = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(image)


def cell_of(uv: np.ndarray, image_size: tuple[int, int], grid: tuple[int, int]) -> np.ndarray:
    """Row-major grid cell index of each point. Shape: uv ``(N, 2)`` -> ``(N,)`` int64."""
    (width, height), (cols, rows) = image_size, grid
    col = np.clip((uv[:, 0] * cols / width).astype(np.int64), 0, cols - 1)
    row = np.clip((uv[:, 1] * rows / height).astype(np.int64), 0, rows - 1)
    return row * cols + col


def detect_features(gray: np.ndarray, config: FeatureConfig, existing_uv: np.ndarray | None = None) -> np.ndarray:
    """New corners that fill the grid cells up to their share of ``config.max_features``.

    Candidates closer than ``min_distance_px`` to an existing point are skipped. The result is ordered by
    decreasing corner strength (OpenCV's order), so it is deterministic.
    Shape: gray ``(H, W)`` uint8, existing_uv ``(M, 2)`` -> ``(N, 2)`` float32.
    """
    height, width = gray.shape
    existing_uv = np.zeros((0, 2), np.float32) if existing_uv is None else existing_uv
    room = config.max_features - len(existing_uv)
    if room <= 0:
        return np.zeros((0, 2), np.float32)
    mask = np.full((height, width), 255, np.uint8)
    radius = max(int(round(config.min_distance_px)), 1)
    for u, v in np.round(existing_uv).astype(int):
        cv2.circle(mask, (int(u), int(v)), radius, 0, -1)
    margin = int(np.ceil(config.border_px))
    mask[:margin], mask[height - margin:], mask[:, :margin], mask[:, width - margin:] = 0, 0, 0, 0
    corners = cv2.goodFeaturesToTrack(gray, maxCorners=4 * config.max_features, qualityLevel=config.quality_level,
                                      minDistance=config.min_distance_px, mask=mask, blockSize=config.block_size)
    if corners is None:
        return np.zeros((0, 2), np.float32)
    corners = corners.reshape(-1, 2).astype(np.float32)
    grid = (config.grid_cols, config.grid_rows)
    n_cells = grid[0] * grid[1]
    share = int(np.ceil(config.max_features / n_cells))
    quota = share - np.bincount(cell_of(existing_uv, (width, height), grid), minlength=n_cells)
    cells = cell_of(corners, (width, height), grid)
    order = np.argsort(cells, kind="stable")
    first = np.searchsorted(cells[order], np.arange(n_cells))
    rank = np.empty(len(cells), np.int64)
    rank[order] = np.arange(len(cells)) - first[cells[order]]
    keep = np.flatnonzero(rank < quota[cells])[:room]
    return corners[keep]


def track_lk(prev, current, uv: np.ndarray, config: LKConfig,
             guess_uv: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Forward-backward pyramidal LK from ``prev`` to ``current``.

    ``prev`` and ``current`` are gray images; ``guess_uv`` (optional) is the starting position of each point
    in ``current``.
    Shape: uv ``(N, 2)`` -> ``(N, 2)`` float32 new positions, ``(N,)`` bool ok (converged, consistent).
    """
    if len(uv) == 0:
        return np.zeros((0, 2), np.float32), np.zeros(0, bool)
    params = config.cv2_params
    p0 = np.ascontiguousarray(uv, np.float32).reshape(-1, 1, 2)
    if guess_uv is None:
        p1, flags = None, 0
    else:
        p1, flags = np.array(guess_uv, np.float32).reshape(-1, 1, 2), cv2.OPTFLOW_USE_INITIAL_FLOW
    p1, status, _ = cv2.calcOpticalFlowPyrLK(prev, current, p0, p1, flags=flags, **params)
    p1 = p1.reshape(-1, 2)
    ok = (status.ravel() == 1) & np.isfinite(p1).all(axis=1)
    forward = np.flatnonzero(ok)
    if len(forward):
        back, status_back, _ = cv2.calcOpticalFlowPyrLK(current, prev, p1[forward].reshape(-1, 1, 2),
                                                        p0[forward].copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
                                                        **params)
        error = np.linalg.norm(back.reshape(-1, 2) - uv[forward], axis=1)
        ok[forward] = (status_back.ravel() == 1) & (error < config.max_forward_backward_px)
    return p1, ok


def inside(uv: np.ndarray, image_size: tuple[int, int], border_px: float) -> np.ndarray:
    """Shape: ``(N, 2)`` -> ``(N,)`` bool, True where the point is ``border_px`` inside the image."""
    width, height = image_size
    return ((uv[:, 0] >= border_px) & (uv[:, 0] <= width - 1 - border_px)
            & (uv[:, 1] >= border_px) & (uv[:, 1] <= height - 1 - border_px))


class FeatureTracker:
    """Tracks corners through a stream of gray images of one size, topping them up (module docstring).

    Attributes:
        ids: ``(N,)`` int64 ids of the current points, increasing; uv: ``(N, 2)`` float32 their positions;
        image: the last image tracked into (None before the first).
    """

    def __init__(self, config: FeatureConfig = FeatureConfig()):
        self.config = config
        self._next_id = 0
        self.reset()

    def reset(self) -> None:
        """Forget every point (ids keep increasing: an id is never reused)."""
        self.ids = np.zeros(0, np.int64)
        self.uv = np.zeros((0, 2), np.float32)
        self.image = None

    def track(self, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Track the points into ``gray``, drop the lost ones, detect new ones in the grid cells below their
        share (only while fewer than ``detect_below_fraction * max_features`` points are tracked).

        Shape: gray ``(H, W)`` uint8 -> ids ``(N,)`` int64, uv ``(N, 2)`` float32.
        """
        gray = check_gray(gray, "FeatureTracker.track image")
        size = (gray.shape[1], gray.shape[0])
        if self.image is not None and gray.shape != self.image.shape:
            raise ShapeError(f"FeatureTracker.track: image is {size[0]}x{size[1]}, earlier frames were "
                             f"{self.image.shape[1]}x{self.image.shape[0]}")
        if self.image is not None and len(self.ids):
            uv, ok = track_lk(self.image, gray, self.uv, self.config.lk)
            ok &= inside(uv, size, self.config.border_px)
            self.ids, self.uv = self.ids[ok], uv[ok]
        new_uv = np.zeros((0, 2), np.float32)
        if len(self.ids) < self.config.detect_below_fraction * self.config.max_features:
            new_uv = detect_features(gray, self.config, self.uv)
        new_ids = np.arange(self._next_id, self._next_id + len(new_uv), dtype=np.int64)
        self._next_id += len(new_uv)
        self.ids = np.concatenate([self.ids, new_ids])
        self.uv = np.concatenate([self.uv, new_uv]).astype(np.float32)
        self.image = gray
        return self.ids, self.uv
