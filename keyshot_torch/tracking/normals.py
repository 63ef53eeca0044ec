"""Surface normals of sparse stereo points from their image neighbours (local plane fit).

Method, per point ``p`` with a valid 3D position (camera frame):

1. Neighbours: up to ``max_neighbours`` other points with a valid 3D position within ``radius_px`` in the
   image (a k-d tree on the pixel positions), kept only when they are also close in space,
   ``|q - p| <= max_distance_rel * z_p``, so a neighbourhood does not bridge a depth discontinuity.
2. Plane fit: the eigenvector of the smallest eigenvalue of the neighbourhood's covariance (the point
   itself included) is the normal; one refit drops the points farther from the first plane than
   ``outlier_sigmas`` times the rms residual (a corner or a second surface at the edge of the neighbourhood).
3. Degenerate neighbourhoods give NaN: fewer than ``min_neighbours`` points, points (nearly) on a line
   (``lambda_mid < min_spread_ratio * lambda_max``) or not flat (``lambda_min > max_flatness * lambda_mid``).
4. Orientation: towards the camera (``n . p < 0``, the camera centre being the origin).

The estimate is per frame; the front end fuses the world-frame normals of a point over frames (:mod:`.mappoints`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..errors import InputError, ShapeError


@dataclass(frozen=True)
class NormalConfig:
    """Neighbourhood and degeneracy settings of :func:`estimate_normals`."""

    radius_px: float = 40.0
    max_neighbours: int = 16
    min_neighbours: int = 6
    max_distance_rel: float = 0.25
    outlier_sigmas: float = 2.5
    min_spread_ratio: float = 0.02
    max_flatness: float = 0.15

    def __post_init__(self):
        if self.min_neighbours < 3 or self.max_neighbours < self.min_neighbours:
            raise InputError(f"NormalConfig: expected 3 <= min_neighbours <= max_neighbours, got {self}")


def _plane_fit(points: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted PCA of point sets. Shape: ``(N, K, 3)``, ``(N, K)`` -> centroids ``(N, 3)``,
    eigenvalues ``(N, 3)`` ascending, eigenvectors ``(N, 3, 3)`` (columns)."""
    total = np.maximum(weights.sum(axis=1, keepdims=True), 1e-12)
    centroid = (weights[..., None] * points).sum(axis=1) / total
    centred = (points - centroid[:, None]) * np.sqrt(weights)[..., None]
    covariance = centred.transpose(0, 2, 1) @ centred / total[..., None]
    values, vectors = np.linalg.eigh(covariance)
    return centroid, values, vectors


def estimate_normals(uv: np.ndarray, points_xyz: np.ndarray, config: NormalConfig = NormalConfig()) -> np.ndarray:
    """Unit normals in the frame of ``points_xyz`` (a camera frame with its centre at the origin).

    Rows of ``points_xyz`` with any NaN have no 3D position; they and degenerate neighbourhoods get NaN.
    Shape: uv ``(N, 2)``, points_xyz ``(N, 3)`` -> ``(N, 3)``.
    """
    uv = np.asarray(uv, float).reshape(-1, 2)
    points_xyz = np.asarray(points_xyz, float)
    if points_xyz.shape != (len(uv), 3):
        raise ShapeError(f"estimate_normals points_xyz: expected shape ({len(uv)}, 3), got {points_xyz.shape}")
    normals = np.full((len(uv), 3), np.nan)
    valid = np.flatnonzero(np.isfinite(points_xyz).all(axis=1) & (points_xyz[:, 2] > 0))
    if len(valid) < config.min_neighbours:
        return normals
    pts = points_xyz[valid]
    k = min(config.max_neighbours + 1, len(valid))
    _, index = cKDTree(uv[valid]).query(uv[valid], k=k, distance_upper_bound=config.radius_px)
    index = index.reshape(len(valid), k)
    present = index < len(valid)
    neighbours = np.concatenate([pts, np.full((1, 3), np.nan)])[index]
    gap = np.linalg.norm(neighbours - pts[:, None], axis=2)
    with np.errstate(invalid="ignore"):
        weights = (present & (gap <= config.max_distance_rel * pts[:, 2:3])).astype(float)
    neighbours = np.nan_to_num(neighbours)

    centroid, values, vectors = _plane_fit(neighbours, weights)
    residual = np.abs(((neighbours - centroid[:, None]) * vectors[:, None, :, 0]).sum(axis=2))
    rms = np.sqrt((weights * residual**2).sum(axis=1) / np.maximum(weights.sum(axis=1), 1))
    inlier = residual <= config.outlier_sigmas * rms[:, None] + 1e-12
    refit = np.flatnonzero(((weights > 0) & ~inlier).any(axis=1))
    weights[refit] *= inlier[refit]
    _, values[refit], vectors[refit] = _plane_fit(neighbours[refit], weights[refit])

    lam_min, lam_mid, lam_max = values.T
    good = (weights.sum(axis=1) >= config.min_neighbours)
    good &= lam_mid >= config.min_spread_ratio * lam_max
    good &= lam_min <= config.max_flatness * lam_mid
    normal = vectors[:, :, 0]
    normal *= np.where((normal * pts).sum(axis=1) > 0, -1.0, 1.0)[:, None]
    normals[valid[good]] = normal[good]
    return normals
