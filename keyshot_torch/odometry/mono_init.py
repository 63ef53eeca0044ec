"""Monocular two-view initialisation and multi-view triangulation of monocular map points.

:func:`two_view_initialisation` (ORB-SLAM3's ``MonocularInitialization``, with OpenCV's models): between a
reference frame and the current one, the ids both track give normalised correspondences. Two models are
fitted by RANSAC, the essential matrix (cv2.findEssentialMat, a general scene) and the homography
(cv2.findHomography, a plane or a pure rotation). Every candidate motion of each (the essential matrix's four,
the homography's up to four, cv2.decomposeHomographyMat) is scored on the inliers of either model by
triangulating them: a point counts when it is in front of both cameras, reprojects within
``init_reprojection_px`` in both and sees a parallax of at least ``init_min_parallax_deg``. Scoring the
homography's solutions on the off-plane points too resolves its two-fold ambiguity when a wall dominates the
view (ORB-SLAM3 scores them on the homography's inliers only and gives up when tied). A model's best candidate
must have ``init_min_points`` such points, clearly more than its second best (``0.7`` of it at most, ORB-SLAM3's
ambiguity test), and a median parallax of at least ``init_min_parallax_deg``; of the two models' accepted
motions the one with most points in front wins. Otherwise the attempt fails with the reason (a static start
has no parallax; the caller retries on later frames). The winner is refined on the Sampson distances of its
points (:func:`refine_essential`) and its points triangulated again; when the gyroscope's rotation between the two frames is given, a motion that
rotates differently (a small baseline can trade rotation for translation) is refused. The scale is fixed by a median point depth of 1 in the reference camera.

:func:`triangulate_views` places points from two or more views by linear least squares (DLT, batched over the
points seen by the same views) and checks them (positive depths, reprojection, parallax between the widest pair
of rays).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares

from ..geometry import skew, so3_exp, so3_log
from .config import OdometryConfig


@dataclass(frozen=True)
class TwoView:
    """A successful initialisation. ``T_cur_ref`` ``(4, 4)`` maps reference-camera points into the current
    camera (unit median depth); ``ids`` ``(P,)`` and ``points_ref`` ``(P, 3)`` the triangulated points in the
    reference camera; ``model`` "essential" or "homography"; ``median_parallax_deg``."""

    T_cur_ref: np.ndarray
    ids: np.ndarray
    points_ref: np.ndarray
    model: str
    median_parallax_deg: float


def _normalise(uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    return np.column_stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1]])


def _triangulate_pair(xa: np.ndarray, xb: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Points in camera a from normalised ``xa``, ``xb`` with ``p_b = R p_a + t``. ``(N, 2)`` -> ``(N, 3)``."""
    P_a = np.hstack([np.eye(3), np.zeros((3, 1))])
    P_b = np.hstack([R, t.reshape(3, 1)])
    X = cv2.triangulatePoints(P_a, P_b, xa.T.astype(np.float64), xb.T.astype(np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        return (X[:3] / X[3]).T


def _score(xa, xb, R, t, fx, config: OdometryConfig):
    """The points of one candidate motion: ``(good mask, points in a, parallax in degrees)``."""
    p_a = _triangulate_pair(xa, xb, R, t)
    p_b = p_a @ R.T + t
    ok = np.isfinite(p_a).all(axis=1) & (p_a[:, 2] > 0) & (p_b[:, 2] > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        err_a = np.linalg.norm(p_a[:, :2] / p_a[:, 2:] - xa, axis=1) * fx
        err_b = np.linalg.norm(p_b[:, :2] / p_b[:, 2:] - xb, axis=1) * fx
        centre_b = -R.T @ t
        ray_a = p_a / np.linalg.norm(p_a, axis=1, keepdims=True)
        ray_b = (p_a - centre_b) / np.linalg.norm(p_a - centre_b, axis=1, keepdims=True)
        parallax = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", ray_a, ray_b), -1.0, 1.0)))
    ok &= (err_a <= config.init_reprojection_px) & (err_b <= config.init_reprojection_px)
    good = ok & (parallax >= config.init_min_parallax_deg)
    return good, ok, p_a, parallax


def _homography_motions(H: np.ndarray) -> list:
    _, rotations, translations, _ = cv2.decomposeHomographyMat(H, np.eye(3))
    return [(R, t.ravel()) for R, t in zip(rotations, translations)]


def _essential_motions(E: np.ndarray) -> list:
    R1, R2, t = cv2.decomposeEssentialMat(E[:3])  # several solutions stacked: the first is RANSAC's best
    return [(R1, t.ravel()), (R1, -t.ravel()), (R2, t.ravel()), (R2, -t.ravel())]


def _sampson(xa: np.ndarray, xb: np.ndarray, E: np.ndarray) -> np.ndarray:
    """Sampson distances of normalised correspondences to ``x_b^T E x_a = 0``. ``(N, 2)`` -> ``(N,)``."""
    ha, hb = np.column_stack([xa, np.ones(len(xa))]), np.column_stack([xb, np.ones(len(xb))])
    Ea, Eb = ha @ E.T, hb @ E
    return np.einsum("ij,ij->i", hb, Ea) / np.sqrt(Ea[:, 0] ** 2 + Ea[:, 1] ** 2 + Eb[:, 0] ** 2 + Eb[:, 1] ** 2)


def refine_essential(xa: np.ndarray, xb: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` (``|t| = 1``) refined on the Sampson distances of the correspondences (scipy least_squares with
    a soft-L1 loss; OpenCV's RANSAC returns a minimal-sample model). Shape: xa, xb ``(N, 2)``."""
    t = t / np.linalg.norm(t)
    basis = np.linalg.svd(t.reshape(1, 3))[2][1:]  # two directions orthogonal to t

    def motion(p):
        direction = t + basis.T @ p[3:]
        return so3_exp(p[:3]) @ R, direction / np.linalg.norm(direction)

    def residuals(p):
        R_, t_ = motion(p)
        return _sampson(xa, xb, skew(t_) @ R_)

    fit = least_squares(residuals, np.zeros(5), loss="soft_l1", f_scale=1e-3)
    return motion(fit.x)


def _best_motion(xa: np.ndarray, xb: np.ndarray, candidates: list, fx: float, config: OdometryConfig):
    """The candidate motion with most points in front of both cameras, with its points, or why none is
    good enough (too few points with parallax, ambiguous, too little median parallax)."""
    scored = []
    for R, t in candidates:
        t = t / max(np.linalg.norm(t), 1e-12)
        good, ok, p_a, parallax = _score(xa, xb, R, t, fx, config)
        scored.append((int(ok.sum()), int(good.sum()), R, t, good, p_a, parallax))
    if not scored:
        return "no candidate"
    scored.sort(key=lambda item: -item[0])
    ok_count, good_count, R, t, good, p_a, parallax = scored[0]
    if good_count < config.init_min_points:
        return (f"{good_count} points with parallax >= {config.init_min_parallax_deg} deg "
                f"(need {config.init_min_points})")
    if len(scored) > 1 and scored[1][0] > 0.7 * ok_count:
        return f"ambiguous, {scored[1][0]} vs {ok_count} points in front of both cameras"
    median_parallax = float(np.median(parallax[good]))
    if median_parallax < config.init_min_parallax_deg:
        return f"median parallax {median_parallax:.2f} deg (need {config.init_min_parallax_deg})"
    return R, t, good, p_a, median_parallax, ok_count


def two_view_initialisation(ids_ref: np.ndarray, uv_ref: np.ndarray, ids_cur: np.ndarray, uv_cur: np.ndarray,
                            K: np.ndarray, config: OdometryConfig,
                            R_cur_ref_gyro: np.ndarray | None = None) -> TwoView | str:
    """The initial motion and points between two frames (module docstring), or why not (a sentence).

    ``R_cur_ref_gyro``: the cameras' relative rotation integrated from the gyroscope, if known; a motion whose
    rotation differs from it by more than ``init_max_gyro_error_deg`` is refused.

    Shape: ids ``(N,)`` / ``(M,)`` int64 persistent track ids, uv ``(N, 2)`` / ``(M, 2)`` undistorted pixels, K
    ``(3, 3)``, R_cur_ref_gyro ``(3, 3)``.
    """
    _, rows_ref, rows_cur = np.intersect1d(ids_ref, ids_cur, assume_unique=True, return_indices=True)
    if len(rows_ref) < config.init_min_matches:
        return f"{len(rows_ref)} points tracked from the reference frame (need {config.init_min_matches})"
    ids = np.asarray(ids_ref)[rows_ref]
    xa, xb = _normalise(uv_ref[rows_ref], K), _normalise(uv_cur[rows_cur], K)
    fx = float(K[0, 0])
    threshold = config.init_reprojection_px / fx
    flow_px = np.median(np.linalg.norm(uv_cur[rows_cur] - uv_ref[rows_ref], axis=1))
    if flow_px < config.init_min_flow_px:
        return f"median image motion {flow_px:.1f} px since the reference frame (need {config.init_min_flow_px})"
    E, mask_e = cv2.findEssentialMat(xa, xb, np.eye(3), method=cv2.USAC_ACCURATE, prob=config.ransac_confidence,
                                     threshold=threshold)
    H, mask_h = cv2.findHomography(xa, xb, cv2.RANSAC, threshold)
    inliers_e = mask_e.ravel().astype(bool) if mask_e is not None and E is not None else np.zeros(len(xa), bool)
    inliers_h = mask_h.ravel().astype(bool) if mask_h is not None and H is not None else np.zeros(len(xa), bool)
    s_e, s_h = int(inliers_e.sum()), int(inliers_h.sum())
    if max(s_e, s_h) < config.init_min_points:
        return f"essential {s_e} and homography {s_h} inliers (need {config.init_min_points})"
    inliers = inliers_e | inliers_h
    results = {}
    for model, candidates in (("homography", _homography_motions(H) if s_h else []),
                              ("essential", _essential_motions(E) if s_e else [])):
        results[model] = _best_motion(xa[inliers], xb[inliers], candidates, fx, config)
    accepted = [(found[5], model) for model, found in results.items() if not isinstance(found, str)]
    if not accepted:
        return "; ".join(f"{model} motion: {found}" for model, found in results.items())
    _, model = max(accepted)
    R, t, good, p_a, median_parallax, _ = results[model]
    R, t = refine_essential(xa[inliers][good], xb[inliers][good], R, t)
    good, _, p_a, parallax = _score(xa[inliers], xb[inliers], R, t, fx, config)
    if good.sum() < config.init_min_points:
        return f"{model} motion: {int(good.sum())} good points after refinement (need {config.init_min_points})"
    median_parallax = float(np.median(parallax[good]))
    if R_cur_ref_gyro is not None:
        error = np.degrees(np.linalg.norm(so3_log(R @ np.asarray(R_cur_ref_gyro).T)))
        if error > config.init_max_gyro_error_deg:
            return (f"{model} motion rotates {error:.1f} deg away from the gyroscope's rotation "
                    f"(at most {config.init_max_gyro_error_deg})")
    points = p_a[good]
    scale = 1.0 / float(np.median(points[:, 2]))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t * scale
    return TwoView(T, ids[inliers][good], points * scale, model, median_parallax)


def triangulate_views(T_cam_world: np.ndarray, uv: np.ndarray, K: np.ndarray, max_reprojection_px: float,
                      min_parallax_deg: float) -> np.ndarray:
    """World points seen in the same ``V >= 2`` views, each by linear least squares (DLT), NaN rows where a
    point fails the checks (module docstring).

    Shape: T_cam_world ``(V, 4, 4)``, uv ``(P, V, 2)`` undistorted pixels (or ``(V, 2)`` for one point) ->
    ``(P, 3)`` (or ``(3,)``).
    """
    uv = np.asarray(uv, float)
    single = uv.ndim == 2
    uv = uv[None] if single else uv
    n_points, n_views = uv.shape[:2]
    x = _normalise(uv.reshape(-1, 2), K).reshape(n_points, n_views, 2)
    P = np.asarray(T_cam_world, float)[:, :3, :]
    A = np.concatenate([x[:, :, :1] * P[None, :, 2] - P[None, :, 0], x[:, :, 1:] * P[None, :, 2] - P[None, :, 1]],
                       axis=1)  # (P, 2V, 4)
    h = np.linalg.svd(A)[2][:, -1]  # (P, 4)
    with np.errstate(divide="ignore", invalid="ignore"):
        X = h[:, :3] / h[:, 3:]
        p = np.einsum("vij,nj->nvi", P[:, :, :3], X) + P[None, :, :, 3]
        error = np.linalg.norm(p[:, :, :2] / p[:, :, 2:] - x, axis=2).max(axis=1) * K[0, 0]
        centres = np.einsum("vji,vj->vi", P[:, :, :3], -P[:, :, 3])
        rays = X[:, None, :] - centres[None]
        rays /= np.linalg.norm(rays, axis=2, keepdims=True)
        cos = np.einsum("nai,nbi->nab", rays, rays).reshape(n_points, -1).min(axis=1)
    ok = ((np.abs(h[:, 3]) > 1e-12) & (p[:, :, 2] > 0).all(axis=1) & (error <= max_reprojection_px)
          & (np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))) >= min_parallax_deg))
    X = np.where(ok[:, None], X, np.nan)
    return X[0] if single else X
