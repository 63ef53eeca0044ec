"""Tracking a frame against the local map (ORB-SLAM3's ``TrackLocalMap``) and the motion-only refinement.

:func:`track_local_map`, per frame with a predicted pose:

1. The frame's tracked ids that are map points are its matches (the front end's persistent ids are the data
   association). The **local key-frames** are the key-frames observing them, most shared first, plus the best
   covisible neighbours of each (:meth:`~.map.KeyframeMap.local_keyframes`); the **reference key-frame** is the
   one sharing most points. The local key-frames' map points in view at the predicted pose
   (:meth:`~.map.KeyframeMap.in_view`) and the matched ones count as *visible* (``IncreaseVisible``).
2. A first pose: cv2.solvePnPRansac on the matches' world positions (:func:`~.motion.pnp_pose`, which ends
   with a Levenberg-Marquardt refinement on its inliers), else the prediction.
3. **Re-finding by projection** (``refind_by_projection``, ORB-SLAM3's ``SearchLocalPoints``): the local map
   points in view that no tracked id matched (the tracker lost them, and the front end detected the corner
   again under a new id) are projected with that pose and matched to the frame's points that are no map point
   (:func:`search_by_projection`, ``refind_radius_px``); then :func:`refine_pose` runs once on all matches
   with the prediction as a prior (ORB-SLAM3 optimises twice, before and after the search; the PnP pose
   stands in for the first optimisation here).
   The front end keeps no descriptor, so a match is accepted on geometry alone: the only candidate within the
   radius, the same stereo depth within ``refind_depth_ratio``, claimed by one point only; the chi-square
   rounds of the refinement then reject the wrong ones. A re-found inlier's track id becomes an alias of the
   map point (:meth:`~.map.KeyframeMap.alias`). When fewer than ``min_track_matches`` ids match (every track
   lost at once), the previous frame's local key-frames are searched at the predicted pose, with twice the
   radius, before the pose is computed (ORB-SLAM3's ``TrackWithMotionModel`` projecting the last frame's
   points, with its wider window on few matches); without descriptors a wrong prediction can still find a
   few chance matches, so that search counts only when it re-finds at least ``refind_lost_min_share`` of the
   points in view (a right prediction re-finds most of them).
4. The refinement's inliers are *found* (``IncreaseFound``) and are the frame's tracked map points.

:func:`refine_pose` is ORB-SLAM3's ``PoseOptimization`` in numpy: Gauss-Newton over the camera pose only
(map points fixed), stereo residuals ``(u_left, v, u_right)`` for matches with a disparity and ``(u, v)`` for
the others, ``refine_rounds`` rounds of ``refine_iterations`` iterations; after each round a match is an
outlier when its chi-square exceeds 7.815 (stereo, 3 dof) or 5.991 (mono, 2 dof) at 95 %, and outliers are
left out of the next round (they may come back; the rounds stop early once the set is stable without the
kernel); a Huber kernel at the square root of those thresholds in the
first two rounds. The prior is ``e = log(T T_pred^-1)`` with standard deviations ``prior_sigma_rad`` and
``prior_sigma_m``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..geometry import so3_exp, so3_log
from ..types import Camera
from .config import OdometryConfig
from .map import KeyframeMap
from .motion import pnp_pose

CHI2_STEREO = 7.815
CHI2_MONO = 5.991


@dataclass(frozen=True)
class LocalMapTrack:
    """The result of :func:`track_local_map` for a frame of K tracked points.

    Attributes:
        T_world_rect: ``(4, 4)`` the frame's rectified-camera pose.
        tracked: ``(K,)`` bool, the rows that are map points and pose inliers.
        matches: how many rows are map points.
        reference: the reference key-frame; local_keyframes: the local key-frames, most shared first.
        visible: local map points counted visible in this frame.
        refound: map points re-found by projection under a new track id (now aliases of the map points).
    """

    T_world_rect: np.ndarray
    tracked: np.ndarray
    matches: int
    reference: int
    local_keyframes: list
    visible: int
    refound: int = 0


def _inverse(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def _jacobian(p: np.ndarray, z: np.ndarray, fx: float, fy: float, baseline_m: float) -> np.ndarray:
    """``d(u, v, u_right) / d(omega, v)`` for ``p' = exp(omega) p + v``. Shape: p ``(N, 3)`` -> ``(N, 3, 6)``."""
    x, y = p[:, 0], p[:, 1]
    xr = x - baseline_m
    J = np.empty((len(p), 3, 6))
    for row, (a, f) in enumerate(((x, fx), (None, fy), (xr, fx))):
        if a is not None:  # u = f a / z + c, with a = x (left) or x - b (right)
            J[:, row] = np.column_stack([-f * a * y / z ** 2, f + f * a * x / z ** 2, -f * y / z,
                                         f / z, np.zeros(len(p)), -f * a / z ** 2])
        else:  # v = f y / z + c
            J[:, row] = np.column_stack([-f - f * y ** 2 / z ** 2, f * x * y / z ** 2, f * x / z,
                                         np.zeros(len(p)), f / z, -f * y / z ** 2])
    return J


def refine_pose(T_rect_world: np.ndarray, points_world: np.ndarray, uv: np.ndarray, u_right: np.ndarray,
                camera: Camera, baseline_m: float, config: OdometryConfig,
                T_rect_world_prior: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Motion-only refinement of ``T_rect_world`` (module docstring).

    Shape: points_world ``(N, 3)``, uv ``(N, 2)``, u_right ``(N,)`` (NaN: monocular match) -> the refined
    ``(4, 4)`` and the ``(N,)`` bool inlier mask.
    """
    c, sigma = camera, config.pixel_sigma
    R, t = T_rect_world[:3, :3].copy(), T_rect_world[:3, 3].copy()
    stereo = np.isfinite(u_right)
    observed = np.column_stack([uv, np.where(stereo, u_right, 0.0)])
    row_weight = np.column_stack([np.ones(len(uv)), np.ones(len(uv)), stereo.astype(float)])
    threshold = np.where(stereo, CHI2_STEREO, CHI2_MONO)
    inliers = np.ones(len(uv), bool)
    prior_information = None
    if T_rect_world_prior is not None:
        prior_information = np.r_[np.full(3, config.prior_sigma_rad ** -2), np.full(3, config.prior_sigma_m ** -2)]
    for round_ in range(config.refine_rounds):
        for _ in range(config.refine_iterations):
            p = points_world @ R.T + t
            z = np.where(np.abs(p[:, 2]) > 1e-9, p[:, 2], 1e-9)
            predicted = np.column_stack([c.fx * p[:, 0] / z + c.cx, c.fy * p[:, 1] / z + c.cy,
                                         c.fx * (p[:, 0] - baseline_m) / z + c.cx])
            residual = (observed - predicted) * row_weight / sigma
            chi2 = (residual ** 2).sum(axis=1)
            weight = inliers.astype(float)
            if round_ < 2:
                root = np.sqrt(threshold)
                norm = np.sqrt(chi2)
                weight = weight * np.where(norm > root, root / np.maximum(norm, 1e-12), 1.0)
            J = _jacobian(p, z, c.fx, c.fy, baseline_m) * (row_weight / sigma)[:, :, None]
            Jw = (J * weight[:, None, None]).reshape(-1, 6)
            H = Jw.T @ J.reshape(-1, 6)
            g = Jw.T @ residual.reshape(-1)
            if prior_information is not None:
                R_delta = R @ T_rect_world_prior[:3, :3].T
                error = np.r_[so3_log(R_delta), t - R_delta @ T_rect_world_prior[:3, 3]]
                H = H + np.diag(prior_information)
                g = g - prior_information * error
            try:
                step = np.linalg.solve(H, g)
            except np.linalg.LinAlgError:
                break
            if not np.isfinite(step).all():
                break
            R_step = so3_exp(step[:3])
            R, t = R_step @ R, R_step @ t + step[3:]
            if np.linalg.norm(step) < 1e-6:
                break
        p = points_world @ R.T + t
        z = np.where(np.abs(p[:, 2]) > 1e-9, p[:, 2], 1e-9)
        predicted = np.column_stack([c.fx * p[:, 0] / z + c.cx, c.fy * p[:, 1] / z + c.cy,
                                     c.fx * (p[:, 0] - baseline_m) / z + c.cx])
        chi2 = (((observed - predicted) * row_weight / sigma) ** 2).sum(axis=1)
        previous, inliers = inliers, (chi2 <= threshold) & (p[:, 2] > 0)
        if inliers.sum() < 4 or (round_ >= 2 and np.array_equal(previous, inliers)):
            break
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T, inliers


def search_by_projection(world_map: KeyframeMap, point_ids: np.ndarray, T_world_rect: np.ndarray,
                         uv: np.ndarray, depth_m: np.ndarray, candidates: np.ndarray, radius_px: float,
                         depth_ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """Re-find map points among a frame's unassociated points (``SearchByProjection`` without descriptors).

    Each map point is projected with ``T_world_rect``; it takes the candidate row nearest to its projection
    when that row is within ``radius_px``, is the only candidate within it, agrees in stereo depth (when the row
    has one: ``|z - z_projected| <= depth_ratio z_projected``) and is claimed by no other point.

    Shape: point_ids ``(M,)``, uv ``(K, 2)``, depth_m ``(K,)``, candidates ``(C,)`` row indices into uv ->
    ``(R,)`` rows and ``(R,)`` the map point ids they re-find.
    """
    empty = np.zeros(0, np.int64)
    if len(point_ids) == 0 or len(candidates) == 0:
        return empty, empty
    c = world_map.camera
    T_rect_world = _inverse(T_world_rect)
    p = world_map.positions(point_ids) @ T_rect_world[:3, :3].T + T_rect_world[:3, 3]
    front = p[:, 2] > 1e-6
    point_ids, p = point_ids[front], p[front]
    projected = np.column_stack([c.fx * p[:, 0] / p[:, 2] + c.cx, c.fy * p[:, 1] / p[:, 2] + c.cy])
    distance, nearest = cKDTree(uv[candidates]).query(projected, k=2, distance_upper_bound=radius_px)
    ok = np.isfinite(distance[:, 0]) & ~np.isfinite(distance[:, 1])
    rows = candidates[np.minimum(nearest[:, 0], len(candidates) - 1)]
    z = depth_m[rows]
    ok &= ~np.isfinite(z) | (np.abs(z - p[:, 2]) <= depth_ratio * p[:, 2])
    rows, point_ids = rows[ok], point_ids[ok]
    claimed, counts = np.unique(rows, return_counts=True)
    unique = np.isin(rows, claimed[counts == 1])
    return rows[unique], point_ids[unique]


def _stereo_right(uv: np.ndarray, depth_m: np.ndarray, camera: Camera, baseline_m: float,
                  config: OdometryConfig) -> np.ndarray:
    """The right-image u of each row with a stereo depth in range, NaN elsewhere. Shape: ``(K,)``."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ok = np.isfinite(depth_m) & (depth_m >= config.min_depth_m) & (depth_m <= config.max_depth_m)
        return np.where(ok, uv[:, 0] - camera.fx * baseline_m / depth_m, np.nan)


def track_local_map(world_map: KeyframeMap, ids: np.ndarray, uv: np.ndarray, depth_m: np.ndarray,
                    T_world_rect_predicted: np.ndarray, config: OdometryConfig,
                    previous_local: list | None = None) -> LocalMapTrack | str:
    """A frame's pose from the local map (module docstring), or why it failed (a sentence).

    ``previous_local``: the previous frame's local key-frames, used when too few of this frame's ids are map
    points (every track lost at once): their points are then searched by projection at the predicted pose.

    Shape: ids ``(K,)`` int64, uv ``(K, 2)`` rectified pixels, depth_m ``(K,)`` (NaN: no stereo).
    """
    c = world_map.camera
    map_ids = world_map.resolve(ids)
    is_map = world_map.is_map_point(map_ids)
    matched_ids = map_ids[is_map]
    local = world_map.local_keyframes(matched_ids, config.local_neighbours, config.max_local_keyframes)
    if len(matched_ids) < config.min_track_matches and previous_local and config.refind_by_projection:
        local = list(dict.fromkeys(local + [k for k in previous_local if k in world_map.keyframes]))
    if not local:
        return f"none of the frame's {len(ids)} tracked points is a map point"
    reference = local[0]
    local_ids = set()
    for k in local:
        local_ids |= world_map.keyframes[k].point_ids
    unmatched = np.array(sorted(local_ids - set(matched_ids.tolist())), np.int64)
    seen = unmatched[world_map.in_view(unmatched, T_world_rect_predicted, config.min_view_cos)]
    for pid in np.concatenate([matched_ids, seen]).tolist():
        world_map.points[pid].visible += 1
    rows = np.flatnonzero(is_map)
    pids = matched_ids
    if len(rows) < config.min_track_matches and config.refind_by_projection:  # tracks lost: project the map
        found_rows, found_ids = search_by_projection(world_map, seen, T_world_rect_predicted, uv, depth_m,
                                                     np.flatnonzero(~is_map), 2 * config.refind_radius_px,
                                                     config.refind_depth_ratio)
        if len(found_rows) >= config.refind_lost_min_share * len(seen):  # else the prediction is off
            rows, pids = np.r_[rows, found_rows], np.r_[pids, found_ids]
    if len(rows) < config.min_track_matches:
        return (f"{len(rows)} map points tracked (need {config.min_track_matches}); reference key-frame "
                f"{reference}")
    T_rect_world_predicted = _inverse(T_world_rect_predicted)
    u_right = _stereo_right(uv, depth_m, c, world_map.baseline_m, config)
    xyz = world_map.positions(pids)
    pnp = pnp_pose(xyz, uv[rows], c.K, config.pnp_reprojection_px, config.pnp_iterations,
                   config.ransac_confidence, config.min_track_inliers)
    start = pnp.T_cam_ref if pnp is not None else T_rect_world_predicted
    if config.refind_by_projection:  # the local points still missing, at the PnP pose (else the prediction)
        taken = np.zeros(len(ids), bool)
        taken[rows] = True
        missing = seen[~np.isin(seen, pids)]
        found_rows, found_ids = search_by_projection(world_map, missing, _inverse(start), uv, depth_m,
                                                     np.flatnonzero(~taken & ~is_map), config.refind_radius_px,
                                                     config.refind_depth_ratio)
        if len(found_rows):
            rows, pids = np.r_[rows, found_rows], np.r_[pids, found_ids]
            xyz = np.vstack([xyz, world_map.positions(found_ids)])
    T_rect_world, inliers = refine_pose(start, xyz, uv[rows], u_right[rows], c, world_map.baseline_m, config,
                                        T_rect_world_predicted)
    if inliers.sum() < config.min_track_inliers:
        return (f"pose on the local map ({len(local)} key-frames, reference {reference}) has "
                f"{int(inliers.sum())} inliers among {len(rows)} matches (need {config.min_track_inliers})")
    for pid in pids[inliers].tolist():
        world_map.points[pid].found += 1
    refound = inliers & ~is_map[rows]
    for row, pid in zip(rows[refound].tolist(), pids[refound].tolist()):
        world_map.alias(int(ids[row]), pid)
    tracked = np.zeros(len(ids), bool)
    tracked[rows[inliers]] = True
    return LocalMapTrack(_inverse(T_rect_world), tracked, len(rows), reference, local,
                         len(matched_ids) + len(seen), int(refound.sum()))
