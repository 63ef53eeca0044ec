"""Robust motion estimates between two views: rigid 3D-3D motion, essential-matrix inliers, PnP.

* :func:`rigid_transform`: the closed-form least-squares rigid motion ``X' = R X + t`` (Kabsch / Umeyama
  without scale, optionally weighted) from 3D-3D correspondences.
* :func:`rigid_motion_ransac`: that fit inside RANSAC (3-point samples drawn from a numpy Generator), with a
  tolerance per point, refitted on the inliers.
* :func:`essential_inliers`: cv2.findEssentialMat (RANSAC) on normalised image coordinates, for its inlier
  mask only.
* :func:`pnp_pose`: cv2.solvePnPRansac then a Levenberg-Marquardt refinement on the inliers.

OpenCV's RANSAC draws from its own generator, re-seeded on every call, so both OpenCV estimates are
deterministic for the same input.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import ShapeError
from ..geometry import umeyama
from .config import OdometryConfig


@dataclass(frozen=True)
class RigidMotion:
    """``X' = R X + t`` and the inlier mask of the points it was fitted to.

    Shape: R ``(3, 3)``, t ``(3,)``, inliers ``(N,)`` bool.
    """

    R: np.ndarray
    t: np.ndarray
    inliers: np.ndarray

    @property
    def matrix(self) -> np.ndarray:
        """``(4, 4)`` homogeneous form."""
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R, self.t
        return T

    @property
    def num_inliers(self) -> int:
        return int(self.inliers.sum())


def _check_pairs(name: str, a: np.ndarray, b: np.ndarray, dim: int) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.ndim != 2 or a.shape[1] != dim or b.shape != a.shape:
        raise ShapeError(f"{name}: expected two (N, {dim}) arrays of the same shape, got {a.shape} and {b.shape}")
    return a, b


def rigid_transform(source_xyz: np.ndarray, target_xyz: np.ndarray,
                    weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The rotation and translation minimising ``sum_i w_i |target_i - (R source_i + t)|^2``
    (:func:`~keyshot_torch.geometry.umeyama` without scale).

    Shape: source_xyz, target_xyz ``(N, 3)`` with N >= 3, weights ``(N,)`` >= 0 -> R ``(3, 3)``, t ``(3,)``.
    Raises ShapeError for other shapes, fewer than 3 pairs, or negative or all-zero weights.
    """
    R, t, _, _ = umeyama(source_xyz, target_xyz, weights)
    return R, t


def rigid_motion_ransac(source_xyz: np.ndarray, target_xyz: np.ndarray, tolerance_m: float | np.ndarray,
                        rng: np.random.Generator, iterations: int = OdometryConfig.rigid_iterations,
                        confidence: float = OdometryConfig.ransac_confidence, min_inliers: int = 3
                        ) -> RigidMotion | None:
    """Robust :func:`rigid_transform`: pair i is an inlier when ``|target_i - (R source_i + t)| <= tol_i``.

    Each iteration fits 3 random pairs (skipping nearly collinear samples); the hypothesis with the most
    inliers wins (ties: the smaller sum of inlier residuals). The number of iterations shrinks as the inlier
    share found so far allows (the standard ``log(1 - confidence) / log(1 - w^3)``). The winner is refitted
    on its inliers with weights ``1 / tol_i^2`` and the inliers are recounted once.

    Args:
        tolerance_m: scalar or ``(N,)`` per-pair tolerance in metres.
        rng: the generator of the random samples.

    Returns:
        The motion, or None when fewer than ``max(3, min_inliers)`` pairs agree.

    Shape: source_xyz, target_xyz ``(N, 3)``.
    """
    source_xyz, target_xyz = _check_pairs("rigid_motion_ransac", source_xyz, target_xyz, 3)
    n = len(source_xyz)
    tol = np.broadcast_to(np.asarray(tolerance_m, float), (n,))
    need = max(3, int(min_inliers))
    if n < need:
        return None
    best_count, best_cost, best = 0, np.inf, None
    budget, done = int(iterations), 0
    while done < budget:
        done += 1
        sample = rng.choice(n, 3, replace=False)
        a, b, c = source_xyz[sample]
        if np.linalg.norm(np.cross(b - a, c - a)) < 1e-9:
            continue
        R, t = rigid_transform(source_xyz[sample], target_xyz[sample])
        residual = np.linalg.norm(target_xyz - (source_xyz @ R.T + t), axis=1)
        inliers = residual <= tol
        count, cost = int(inliers.sum()), float(residual[inliers].sum())
        if count > best_count or (count == best_count and cost < best_cost):
            best_count, best_cost, best = count, cost, inliers
            share = count / n
            if share >= 1.0:
                break
            all_good = share**3  # chance that one sample holds inliers only
            if all_good > 1e-9:
                budget = min(budget, int(np.ceil(np.log(1 - confidence) / np.log1p(-all_good))))
    if best is None or best_count < need:
        return None
    weights = 1.0 / tol**2
    R, t = rigid_transform(source_xyz[best], target_xyz[best], weights[best])
    inliers = np.linalg.norm(target_xyz - (source_xyz @ R.T + t), axis=1) <= tol
    if inliers.sum() < need:
        return None
    R, t = rigid_transform(source_xyz[inliers], target_xyz[inliers], weights[inliers])
    return RigidMotion(R, t, inliers)


def essential_inliers(normalized_a: np.ndarray, normalized_b: np.ndarray, threshold: float,
                      confidence: float = OdometryConfig.ransac_confidence) -> np.ndarray:
    """Inlier mask of an essential-matrix RANSAC between two views.

    Args:
        normalized_a, normalized_b: matched normalised image coordinates ``((u - cx) / fx, (v - cy) / fy)``.
        threshold: the Sampson-distance threshold in normalised units (pixels / focal length).

    Returns:
        ``(N,)`` bool; all False when fewer than 5 pairs or when no model is found. A camera that did not
        translate makes every point an inlier (any epipole fits), so the mask then filters nothing.

    Shape: ``(N, 2)`` each.
    """
    a, b = _check_pairs("essential_inliers", normalized_a, normalized_b, 2)
    if len(a) < 5:
        return np.zeros(len(a), bool)
    E, mask = cv2.findEssentialMat(a, b, np.eye(3), method=cv2.RANSAC, prob=confidence, threshold=threshold)
    if E is None or mask is None:
        return np.zeros(len(a), bool)
    return mask.ravel().astype(bool)


@dataclass(frozen=True)
class PnpResult:
    """``T_cam_ref`` maps reference-frame points into the camera; inliers over the given points.

    Shape: T_cam_ref ``(4, 4)``, inliers ``(N,)`` bool.
    """

    T_cam_ref: np.ndarray
    inliers: np.ndarray

    @property
    def num_inliers(self) -> int:
        return int(self.inliers.sum())


def pnp_pose(points_ref_xyz: np.ndarray, uv: np.ndarray, K: np.ndarray, reprojection_px: float,
             iterations: int = OdometryConfig.pnp_iterations, confidence: float = OdometryConfig.ransac_confidence,
             min_inliers: int = 6) -> PnpResult | None:
    """The camera pose from 3D points (reference frame) and their pixels in the camera.

    cv2.solvePnPRansac (EPnP minimal samples), then cv2.solvePnPRefineLM on the inliers and the inliers
    recounted at the refined pose. No lens distortion (rectified images).

    Returns:
        The pose, or None when RANSAC fails or fewer than ``min_inliers`` points agree.

    Shape: points_ref_xyz ``(N, 3)``, uv ``(N, 2)``, K ``(3, 3)``.
    """
    points = np.asarray(points_ref_xyz, np.float64)
    uv = np.asarray(uv, np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or uv.shape != (len(points), 2):
        raise ShapeError(f"pnp_pose: expected (N, 3) points and (N, 2) pixels, got {points.shape} and {uv.shape}")
    if len(points) < max(6, min_inliers):
        return None
    ok, rvec, tvec, index = cv2.solvePnPRansac(points, uv, K, None, iterationsCount=int(iterations),
                                               reprojectionError=float(reprojection_px), confidence=confidence,
                                               flags=cv2.SOLVEPNP_EPNP)
    if not ok or index is None or len(index) < max(6, min_inliers):
        return None
    inliers = np.zeros(len(points), bool)
    inliers[index.ravel()] = True
    rvec, tvec = cv2.solvePnPRefineLM(points[inliers], uv[inliers], K, None, rvec, tvec)
    projected, _ = cv2.projectPoints(points, rvec, tvec, K, None)
    R = cv2.Rodrigues(rvec)[0]
    in_front = (points @ R[2] + tvec[2, 0]) > 0
    inliers = in_front & (np.linalg.norm(projected.reshape(-1, 2) - uv, axis=1) <= reprojection_px)
    if inliers.sum() < min_inliers:
        return None
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, tvec.ravel()
    return PnpResult(T, inliers)
