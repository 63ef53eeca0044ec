"""Local bundle adjustment over the covisibility graph (ORB-SLAM3's ``Optimizer::LocalBundleAdjustment``).

On a new key-frame K (local-map tracking, ``local_ba="covisibility"``; stereo mode here, stereo-inertial in
:mod:`.inertial_covisibility_ba`):

* **Local key-frames**: K and its ``covisibility_ba_keyframes`` best covisible key-frames
  (:meth:`~.map.KeyframeMap.best_covisible`); their poses are optimised, except the map's first key-frame,
  (the lowest index; culling never removes it), which is held fixed as ORB-SLAM3 does (``mnId == 0``).
* **Local map points**: every map point of the local key-frames with a stereo observation in one of them.
* **Fixed key-frames**: the other key-frames observing those points; they are in the graph with their stereo
  observations but held by a tight prior (``anchor_sigma_rad``, ``anchor_sigma_m``) at their current pose.
  When no key-frame is fixed (the first key-frames of a map), the oldest local one is, to fix the gauge.

Factors are the window bundle adjustment's (:class:`~.backend.StereoFactors`: ``GenericStereoFactor3D`` with a
Huber kernel); only stereo observations (finite disparity) are used. Landmarks start at the map's positions.
Levenberg-Marquardt runs ``ba_iterations`` iterations. **Outlier pass** (``ba_outlier_pass``, as ORB-SLAM3):
after the first optimisation every observation whose chi-square (squared stereo reprojection error over
``pixel_sigma^2``, 3 dof) exceeds ``ba_outlier_chi2`` (7.815, 95 %) or whose point lies behind the camera is
left out and the graph is optimised again from the first result; then the observations still above the
threshold are erased from the map (:meth:`~.map.KeyframeMap.erase_observation`). ORB-SLAM3 drops the robust
kernel in its second pass; the Huber kernel stays here (the outliers are gone, so it costs little, and it
keeps a wrong observation that was still below the threshold from pulling hard). The optimised key-frame
poses and point positions go back into the map, and the points' viewing directions and distance ranges are
recomputed.

Poses: the map keeps ``T_world_rect``; the graph's variables are ``T_world_body = T_world_rect T_rect_body``.
"""
from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, X

from .backend import KeyframeData, StereoFactors
from .config import OdometryConfig
from .map import KeyframeMap


def stereo_chi2(T_world_body: np.ndarray, points_world: np.ndarray, observed: np.ndarray, T_body_rect: np.ndarray,
                fx: float, fy: float, cx: float, cy: float, baseline_m: float, sigma_px: float) -> np.ndarray:
    """Chi-square of stereo observations: ``|((u, u_right, v) - projection) / sigma|^2``, inf behind the camera.

    Shape: T_world_body ``(N, 4, 4)`` (each observation's key-frame), points_world ``(N, 3)``, observed
    ``(N, 3)`` as ``(u, u_right, v)`` -> ``(N,)``.
    """
    T_world_rect = T_world_body @ T_body_rect
    R, t = T_world_rect[:, :3, :3], T_world_rect[:, :3, 3]
    p = np.einsum("nji,nj->ni", R, points_world - t)  # R^T (X - t)
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        predicted = np.column_stack([fx * p[:, 0] / z + cx, fx * (p[:, 0] - baseline_m) / z + cx,
                                     fy * p[:, 1] / z + cy])
        chi2 = (((observed - predicted) / sigma_px) ** 2).sum(axis=1)
    return np.where(z > 0, chi2, np.inf)


class CovisibilityBundleAdjustment:
    """The back end of the module docstring, with the interface of :class:`~.backend.LocalBundleAdjustment`.

    Args:
        world_map: the odometry's map (already holding each key-frame when :meth:`add_keyframe` is called).
        T_body_rect: ``(4, 4)`` rectified left camera -> body.

    Attributes:
        last_local, last_fixed: the key-frames optimised and held in the last optimisation;
        outliers_erased: observations erased from the map over the run.
    """

    def __init__(self, world_map: KeyframeMap, T_body_rect: np.ndarray, config: OdometryConfig):
        self.map, self.config = world_map, config
        self.factors = StereoFactors(world_map.camera, world_map.baseline_m, T_body_rect, config)
        self.T_body_rect = np.asarray(T_body_rect, float)
        self.T_rect_body = np.linalg.inv(self.T_body_rect)
        self.landmarks: dict[int, np.ndarray] = {}  # the last optimisation's point positions
        self.optimisations = 0
        self.outliers_erased = 0
        self.last_local: list[int] = []
        self.last_fixed: list[int] = []

    def add_keyframe(self, keyframe: KeyframeData) -> dict[int, np.ndarray]:
        """Optimise around ``keyframe`` (in the map already); returns ``{index: T_world_body}`` it changed."""
        return self.optimise(keyframe.index)

    def remove_keyframe(self, index: int) -> None:
        """A culled key-frame: the map has dropped it already, nothing is kept here."""

    def _body_pose(self, index: int) -> np.ndarray:
        return self.map.keyframes[index].T_world_rect @ self.T_rect_body

    # ------------------------------------------------------------------------------------------ hooks

    def _local_keyframes(self, index: int) -> list[int]:
        """The key-frames whose poses are optimised around ``index`` (``index`` first)."""
        return [index] + self.map.best_covisible(index, self.config.covisibility_ba_keyframes)

    def _fix_gauge(self, index: int, local: list[int], fixed: list[int]) -> None:
        """Hold the map's first key-frame, or the oldest local one when nothing is held (in place)."""
        first = min(self.map.keyframes)  # the map's first key-frame is never culled
        if first in local and first != index:
            local.remove(first)
            fixed.append(first)
        if not fixed:
            oldest = min(local)
            local.remove(oldest)
            fixed.append(oldest)

    def _add_motion(self, graph, values, local: list[int]) -> None:
        """Factors beyond the stereo observations, their variables inserted into ``values`` (none in stereo
        mode)."""

    def _read_motion(self, result, local: list[int]) -> None:
        """Read what :meth:`_add_motion` added back from the result (nothing in stereo mode)."""

    # ------------------------------------------------------------------------------------------ optimisation

    def optimise(self, index: int) -> dict[int, np.ndarray]:
        """One local bundle adjustment around key-frame ``index`` (module docstring)."""
        world_map, cfg = self.map, self.config
        local = self._local_keyframes(index)
        if len(local) < 2:
            self.landmarks = {}
            return {}
        local_set = set(local)
        rows: list[tuple] = []  # (key-frame, point id, u, u_right, v): stereo observations of the local points
        for pid in set().union(*(world_map.keyframes[k].point_ids for k in local)):
            point = world_map.points[pid]
            stereo = [(k, pid, u, u - d, v) for k, (u, v, d) in point.observations.items() if np.isfinite(d) and d > 0]
            if any(k in local_set for k, *_ in stereo):
                rows.extend(stereo)
        if not rows:
            self.landmarks = {}
            return {}
        keyframe_of = np.array([r[0] for r in rows], np.int64)
        point_of = np.array([r[1] for r in rows], np.int64)
        observed = np.array([r[2:] for r in rows], float)
        fixed = sorted(set(keyframe_of.tolist()) - local_set)
        self._fix_gauge(index, local, fixed)
        self.last_local, self.last_fixed = list(local), list(fixed)
        point_ids = np.unique(point_of)

        values = gtsam.Values()
        for k in local + fixed:
            values.insert(X(k), gtsam.Pose3(self._body_pose(k)))
        for pid, xyz in zip(point_ids.tolist(), world_map.positions(point_ids)):
            values.insert(L(pid), np.asarray(xyz, float))
        graph, first_row = self._graph(local, fixed, keyframe_of, point_of, observed, values)
        result = self._solve(graph, values)
        if cfg.ba_outlier_pass:
            outliers = np.flatnonzero(self._chi2(result, keyframe_of, point_of, observed) > cfg.ba_outlier_chi2)
            if len(outliers):
                for row in outliers.tolist():
                    graph.remove(first_row + row)
                result = self._solve(graph, result)
        self.optimisations += 1

        updated = {}
        for k in local:
            T_world_body = np.asarray(result.atPose3(X(k)).matrix(), float)
            world_map.set_pose(k, T_world_body @ self.T_body_rect)
            updated[k] = T_world_body
        self._read_motion(result, local)
        self.landmarks = {pid: np.asarray(result.atPoint3(L(pid)), float) for pid in point_ids.tolist()}
        world_map.set_positions(self.landmarks)
        if cfg.ba_outlier_pass:
            bad = np.flatnonzero(self._chi2(result, keyframe_of, point_of, observed) > cfg.ba_outlier_chi2)
            for row in bad.tolist():
                world_map.erase_observation(int(point_of[row]), int(keyframe_of[row]))
            self.outliers_erased += len(bad)
            self.landmarks = {pid: xyz for pid, xyz in self.landmarks.items() if pid in world_map.points}
        world_map.update_geometry(self.landmarks)
        return updated

    def _graph(self, local, fixed, keyframe_of, point_of, observed, values) -> tuple[gtsam.NonlinearFactorGraph, int]:
        """The factors, and the index of the first observation factor (observation i is factor ``first + i``, so
        the outlier pass can remove it); :meth:`_add_motion` inserts its variables into ``values``."""
        cfg = self.config
        graph = gtsam.NonlinearFactorGraph()
        hold = gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, cfg.anchor_sigma_rad), np.full(3, cfg.anchor_sigma_m)])
        for k in fixed:
            graph.add(gtsam.PriorFactorPose3(X(k), gtsam.Pose3(self._body_pose(k)), hold))
        first = graph.size()
        for k, pid, (u, u_right, v) in zip(keyframe_of.tolist(), point_of.tolist(), observed.tolist()):
            graph.add(self.factors.factor(X(k), L(pid), u, u_right, v))
        self._add_motion(graph, values, local)
        return graph, first

    def _solve(self, graph, values) -> gtsam.Values:
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(self.config.ba_iterations)
        return gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()

    def _chi2(self, result, keyframe_of, point_of, observed) -> np.ndarray:
        poses = {k: np.asarray(result.atPose3(X(k)).matrix(), float) for k in np.unique(keyframe_of).tolist()}
        T = np.array([poses[k] for k in keyframe_of.tolist()])
        pids, rows = np.unique(point_of, return_inverse=True)
        xyz = np.array([result.atPoint3(L(pid)) for pid in pids.tolist()], float).reshape(-1, 3)[rows]
        f = self.factors
        return stereo_chi2(T, xyz, observed, self.T_body_rect, f.fx, f.fy, f.cx, f.cy, f.baseline_m,
                           self.config.pixel_sigma)
