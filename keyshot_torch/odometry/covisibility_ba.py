"""Local bundle adjustment over the covisibility graph (ORB-SLAM3's ``Optimizer::LocalBundleAdjustment``).

On a new key-frame K (stereo mode, local-map tracking, ``local_ba="covisibility"``):

* **Local key-frames**: K and its ``covisibility_ba_keyframes`` best covisible key-frames
  (:meth:`~.map.KeyframeMap.best_covisible`); their poses are optimised, except the map's first key-frame,
  (the lowest index; culling never removes it), which is held fixed as ORB-SLAM3 does (``mnId == 0``).
* **Local map points**: every map point of the local key-frames with a stereo observation in one of them.
* **Fixed key-frames**: the other key-frames observing those points; they are in the graph with their stereo
  observations but held by a tight prior (``anchor_sigma_rad``, ``anchor_sigma_m``) at their current pose.
  When no key-frame is fixed (the first key-frames of a map), the oldest local one is, to fix the gauge.

Factors are the window bundle adjustment's (:class:`~.backend.StereoFactors`: ``GenericStereoFactor3D`` with a
Huber kernel); only stereo observations (finite disparity) are used. Landmarks start at the map's positions.
Levenberg-Marquardt runs ``ba_iterations`` iterations; the optimised key-frame poses and point positions go
back into the map, and the points' viewing directions and distance ranges are recomputed. Not done (yet):
ORB-SLAM3's second pass without the outlier observations (chi-square > 7.815), which it also erases.

Poses: the map keeps ``T_world_rect``; the graph's variables are ``T_world_body = T_world_rect T_rect_body``.
"""
from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, X

from .backend import KeyframeData, StereoFactors
from .config import OdometryConfig
from .map import KeyframeMap


class CovisibilityBundleAdjustment:
    """The back end of the module docstring, with the interface of :class:`~.backend.LocalBundleAdjustment`.

    Args:
        world_map: the odometry's map (already holding each key-frame when :meth:`add_keyframe` is called).
        T_body_rect: ``(4, 4)`` rectified left camera -> body.
    """

    def __init__(self, world_map: KeyframeMap, T_body_rect: np.ndarray, config: OdometryConfig):
        self.map, self.config = world_map, config
        self.factors = StereoFactors(world_map.camera, world_map.baseline_m, T_body_rect, config)
        self.T_body_rect = np.asarray(T_body_rect, float)
        self.T_rect_body = np.linalg.inv(self.T_body_rect)
        self.landmarks: dict[int, np.ndarray] = {}  # the last optimisation's point positions
        self.optimisations = 0
        self.last_local: list[int] = []
        self.last_fixed: list[int] = []

    def add_keyframe(self, keyframe: KeyframeData) -> dict[int, np.ndarray]:
        """Optimise around ``keyframe`` (in the map already); returns ``{index: T_world_body}`` it changed."""
        return self.optimise(keyframe.index)

    def remove_keyframe(self, index: int) -> None:
        """A culled key-frame: the map has dropped it already, nothing is kept here."""

    def _body_pose(self, index: int) -> np.ndarray:
        return self.map.keyframes[index].T_world_rect @ self.T_rect_body

    def optimise(self, index: int) -> dict[int, np.ndarray]:
        """One local bundle adjustment around key-frame ``index`` (module docstring)."""
        world_map, cfg = self.map, self.config
        local = [index] + world_map.best_covisible(index, cfg.covisibility_ba_keyframes)
        if len(local) < 2:
            self.landmarks = {}
            return {}
        local_set = set(local)
        observations: dict[int, list] = {}  # point id -> [(key-frame, u, u_right, v), ...] stereo only
        for pid in set().union(*(world_map.keyframes[k].point_ids for k in local)):
            point = world_map.points[pid]
            stereo = [(k, u, u - d, v) for k, (u, v, d) in point.observations.items() if np.isfinite(d) and d > 0]
            if any(k in local_set for k, *_ in stereo):
                observations[pid] = stereo
        fixed = sorted({k for obs in observations.values() for k, *_ in obs} - local_set)
        first = min(world_map.keyframes)  # the map's first key-frame is never culled
        if first in local_set and first != index:
            local.remove(first)
            fixed.append(first)
        if not fixed:
            oldest = min(local)
            local.remove(oldest)
            fixed.append(oldest)
        self.last_local, self.last_fixed = list(local), list(fixed)

        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        hold = gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, cfg.anchor_sigma_rad), np.full(3, cfg.anchor_sigma_m)])
        for k in local + fixed:
            values.insert(X(k), gtsam.Pose3(self._body_pose(k)))
        for k in fixed:
            graph.add(gtsam.PriorFactorPose3(X(k), gtsam.Pose3(self._body_pose(k)), hold))
        positions = world_map.positions(np.fromiter(observations, np.int64, len(observations)))
        for (pid, obs), xyz in zip(observations.items(), positions):
            values.insert(L(pid), np.asarray(xyz, float))
            for k, u, u_right, v in obs:
                graph.add(self.factors.factor(X(k), L(pid), u, u_right, v))
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(cfg.ba_iterations)
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
        self.optimisations += 1

        updated = {}
        for k in local:
            T_world_body = np.asarray(result.atPose3(X(k)).matrix(), float)
            world_map.set_pose(k, T_world_body @ self.T_body_rect)
            updated[k] = T_world_body
        self.landmarks = {pid: np.asarray(result.atPoint3(L(pid)), float) for pid in observations}
        world_map.set_positions(self.landmarks)
        world_map.update_geometry(observations)
        return updated
