"""Dense stereo on a rectified pair: SGBM disparity, a left-right check, 3D points with colours and normals.

Disparity is OpenCV's semi-global block matching. The right image's own disparity map comes from the same
matcher run on the mirrored pair (the mirrored right image as left, the mirrored left as right), so no
contrib module is needed. The left-right check keeps a left pixel ``(u, v)`` of disparity ``d`` only when
the right pixel it matches, ``(round(u - d), v)``, has a disparity within ``lr_tolerance_px`` of ``d``:
occluded pixels and most mismatches fail it.

Points in the rectified left camera (ideal pinhole ``fx, fy, cx, cy``, baseline ``b``):
``z = fx * b / d``, ``x = (u - cx) z / fx``, ``y = (v - cy) z / fy``. The normal of a pixel comes from the
point map itself: the map is smoothed by a normalised box filter (valid pixels only) of radius
``normal_radius_px``, the tangents are the differences of the smoothed map at ``+-radius`` along the row
and along the column, and the normal is their cross product, turned towards the camera. A pixel is dropped
(no reliable normal) when a tangent end is invalid or its depth differs from the local mean by more than
``max_depth_jump`` relative (a depth edge).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import ShapeError
from ..types import Camera, _check_array
from .config import DenseConfig

SGBM_MODES = {"sgbm": cv2.STEREO_SGBM_MODE_SGBM, "hh": cv2.STEREO_SGBM_MODE_HH,
              "3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY}


@dataclass(frozen=True, eq=False)
class PointCloud:
    """Coloured points with unit normals, in one stated frame (camera or world).

    Shape:
        positions_xyz: ``(N, 3)`` float64 metres; normals_xyz: ``(N, 3)`` float32 unit;
        colors_rgb: ``(N, 3)`` uint8.
    """

    positions_xyz: np.ndarray
    normals_xyz: np.ndarray
    colors_rgb: np.ndarray

    def __post_init__(self):
        n = len(self.positions_xyz)
        _check_array("PointCloud.positions_xyz", self.positions_xyz, (n, 3))
        _check_array("PointCloud.normals_xyz", self.normals_xyz, (n, 3))
        _check_array("PointCloud.colors_rgb", self.colors_rgb, (n, 3), np.uint8)

    def __len__(self) -> int:
        return len(self.positions_xyz)

    def transformed(self, T_b_a: np.ndarray) -> "PointCloud":
        """The cloud moved from frame a into frame b by the ``(4, 4)`` rigid ``T_b_a``."""
        R, t = T_b_a[:3, :3], T_b_a[:3, 3]
        return PointCloud(self.positions_xyz @ R.T + t, (self.normals_xyz @ R.T).astype(np.float32),
                          self.colors_rgb)

    def subset(self, index: np.ndarray) -> "PointCloud":
        return PointCloud(self.positions_xyz[index], self.normals_xyz[index], self.colors_rgb[index])

    @staticmethod
    def empty() -> "PointCloud":
        return PointCloud(np.zeros((0, 3)), np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8))

    @staticmethod
    def concatenate(clouds: list["PointCloud"]) -> "PointCloud":
        if not clouds:
            return PointCloud.empty()
        return PointCloud(np.concatenate([c.positions_xyz for c in clouds]),
                          np.concatenate([c.normals_xyz for c in clouds]),
                          np.concatenate([c.colors_rgb for c in clouds]))


def _gray(image: np.ndarray, name: str) -> np.ndarray:
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise ShapeError(f"{name}: expected a (H, W) or (H, W, 3) uint8 image, got "
                         f"{getattr(image, 'shape', None)} {getattr(image, 'dtype', type(image).__name__)}")
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image


def sgbm_matcher(config: DenseConfig, channels: int = 1) -> cv2.StereoSGBM:
    """The OpenCV matcher of ``config`` (the left-right check is done by :func:`compute_disparity`)."""
    area = channels * config.block_size ** 2
    return cv2.StereoSGBM_create(
        minDisparity=config.min_disparity_px, numDisparities=config.num_disparities,
        blockSize=config.block_size, P1=config.p1 * area, P2=config.p2 * area, disp12MaxDiff=-1,
        uniquenessRatio=config.uniqueness_ratio, speckleWindowSize=config.speckle_window_px,
        speckleRange=config.speckle_range_px, mode=SGBM_MODES[config.mode])


def _sgbm(matcher: cv2.StereoSGBM, left: np.ndarray, right: np.ndarray, config: DenseConfig) -> np.ndarray:
    """SGBM disparity in pixels, NaN where OpenCV found none. Shape: ``(H, W)`` float32.

    SGBM leaves the first ``min_disparity + num_disparities`` columns empty; both images are padded on the
    left by as many replicated columns, so that a pixel there still gets a disparity when its match lies
    inside the right image (matches into the padding are dropped).
    """
    pad = config.min_disparity_px + config.num_disparities
    left, right = (cv2.copyMakeBorder(im, 0, 0, pad, 0, cv2.BORDER_REPLICATE) for im in (left, right))
    raw = matcher.compute(left, right)[:, pad:]
    disparity = raw.astype(np.float32) / 16.0  # OpenCV's fixed point: 4 fractional bits
    u = np.arange(disparity.shape[1], dtype=np.float32)
    disparity[(raw < 16 * config.min_disparity_px) | (disparity > u)] = np.nan
    return disparity


def left_right_check(disparity_left: np.ndarray, disparity_right: np.ndarray, tolerance_px: float) -> np.ndarray:
    """Pixels of the left map whose match in the right map has a disparity within ``tolerance_px``.

    ``disparity_right`` holds, per right pixel, the disparity of its match in the left image.
    Shape: ``(H, W)`` each -> ``(H, W)`` bool.
    """
    if disparity_left.shape != disparity_right.shape:
        raise ShapeError(f"left_right_check: maps differ in shape, {disparity_left.shape} and "
                         f"{disparity_right.shape}")
    height, width = disparity_left.shape
    valid = np.isfinite(disparity_left)
    u = np.broadcast_to(np.arange(width), (height, width))
    u_right = np.round(u - np.where(valid, disparity_left, 0.0)).astype(np.int64)
    valid &= (u_right >= 0) & (u_right < width)
    rows = np.broadcast_to(np.arange(height)[:, None], (height, width))
    partner = disparity_right[rows, np.clip(u_right, 0, width - 1)]
    with np.errstate(invalid="ignore"):
        return valid & (np.abs(partner - disparity_left) <= tolerance_px)


def compute_disparity(left: np.ndarray, right: np.ndarray, config: DenseConfig = DenseConfig()) -> np.ndarray:
    """Left-image disparity of a rectified pair, NaN where SGBM or the left-right check rejects it.

    Shape: ``left``, ``right`` ``(H, W)`` or ``(H, W, 3)`` uint8 -> ``(H, W)`` float32 pixels.
    """
    left, right = _gray(left, "left"), _gray(right, "right")
    if left.shape != right.shape:
        raise ShapeError(f"compute_disparity: left is {left.shape}, right is {right.shape}; expected equal")
    matcher = sgbm_matcher(config)
    disparity = _sgbm(matcher, left, right, config)
    if config.lr_check:
        mirrored = _sgbm(matcher, np.ascontiguousarray(right[:, ::-1]), np.ascontiguousarray(left[:, ::-1]),
                         config)
        disparity[~left_right_check(disparity, mirrored[:, ::-1], config.lr_tolerance_px)] = np.nan
    return disparity


def _box_mean(values: np.ndarray, weights: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean of ``values`` over valid pixels in (2r+1)^2 windows, and the valid share of each window."""
    size = (2 * radius + 1, 2 * radius + 1)
    share = cv2.boxFilter(weights, -1, size, normalize=True, borderType=cv2.BORDER_CONSTANT)
    total = cv2.boxFilter(values * weights[..., None], -1, size, normalize=True, borderType=cv2.BORDER_CONSTANT)
    with np.errstate(invalid="ignore", divide="ignore"):
        return total / share[..., None], share


def point_map(disparity: np.ndarray, camera: Camera, baseline_m: float) -> np.ndarray:
    """3D point of every pixel in the rectified left camera, NaN where the disparity is not positive.

    Shape: ``(H, W)`` -> ``(H, W, 3)`` float32.
    """
    _check_array("disparity", disparity, (camera.height, camera.width))
    height, width = disparity.shape
    with np.errstate(invalid="ignore", divide="ignore"):
        z = np.where(disparity > 0, camera.fx * baseline_m / disparity, np.nan).astype(np.float32)
    u = np.arange(width, dtype=np.float32)[None, :]
    v = np.arange(height, dtype=np.float32)[:, None]
    return np.dstack([(u - camera.cx) * z / camera.fx, (v - camera.cy) * z / camera.fy, z])


def normals_from_points(points: np.ndarray, config: DenseConfig = DenseConfig()) -> np.ndarray:
    """Unit normals of a point map, towards the camera; NaN where the neighbourhood is unreliable.

    Shape: ``(H, W, 3)`` -> ``(H, W, 3)`` float32.
    """
    r = config.normal_radius_px
    valid = np.isfinite(points[..., 2])
    smooth, share = _box_mean(np.nan_to_num(points), valid.astype(np.float32), r)
    reliable = valid & (share >= 0.5)
    with np.errstate(invalid="ignore"):
        reliable &= np.abs(points[..., 2] - smooth[..., 2]) <= config.max_depth_jump * points[..., 2]
    smooth[~reliable] = np.nan
    tangent_u = np.full(points.shape, np.nan, np.float32)
    tangent_v = np.full(points.shape, np.nan, np.float32)
    tangent_u[:, r:-r] = smooth[:, 2 * r:] - smooth[:, :-2 * r]
    tangent_v[r:-r] = smooth[2 * r:] - smooth[:-2 * r]
    normals = np.cross(tangent_v, tangent_u)  # (0, 0, -1) for a plane facing the camera
    with np.errstate(invalid="ignore", divide="ignore"):
        normals /= np.linalg.norm(normals, axis=2, keepdims=True)
        normals *= np.where(np.sum(normals * points, axis=2, keepdims=True) > 0, -1.0, 1.0).astype(np.float32)
    normals[~reliable] = np.nan
    return normals


def points_from_disparity(disparity: np.ndarray, camera: Camera, baseline_m: float, image: np.ndarray,
                          config: DenseConfig = DenseConfig()) -> PointCloud:
    """The pixels with a disparity, a depth in ``[min_depth_m, max_depth_m]`` and a normal, as points.

    Every ``pixel_stride``-th pixel of every ``pixel_stride``-th row is used, ``border_px`` away from the
    image edge. Colours come from ``image`` (gray is repeated into RGB).

    Args:
        disparity: ``(H, W)`` float pixels of the rectified left image (NaN: none).
        camera: the rectified left camera (ideal pinhole).
        baseline_m: the rectified baseline.
        image: ``(H, W)`` or ``(H, W, 3)`` uint8, the rectified left image.

    Returns:
        points in the rectified left camera frame.
    """
    if image.shape[:2] != disparity.shape:
        raise ShapeError(f"points_from_disparity: image is {image.shape[:2]}, disparity {disparity.shape}")
    points = point_map(disparity, camera, baseline_m)
    normals = normals_from_points(points, config)
    s, b = config.pixel_stride, config.border_px
    height, width = disparity.shape
    sample = np.zeros((height, width), bool)
    sample[b:height - b:s, b:width - b:s] = True
    z = points[..., 2]
    with np.errstate(invalid="ignore"):
        keep = sample & np.isfinite(normals[..., 0]) & (z >= config.min_depth_m) & (z <= config.max_depth_m)
    rgb = image if image.ndim == 3 else np.repeat(image[..., None], 3, axis=2)
    return PointCloud(points[keep].astype(np.float64), normals[keep], np.ascontiguousarray(rgb[keep]))
