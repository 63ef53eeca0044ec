"""Local bundle adjustment of the monocular(-inertial) map: projection factors and preintegrated IMU factors.

:class:`MonoLocalBundleAdjustment` is the window bundle adjustment of :mod:`.backend` (its key-frame window,
IMU preintegration, velocity and bias variables, culled key-frames' IMU merged, IMU prediction), with the
stereo factors replaced by monocular ones on the map (:mod:`.map`):

* Landmarks: the map points observed by at least two window key-frames (at most ``mono_max_landmarks``, the most
  observed first), at their map positions; factors ``GenericProjectionFactorCal3_S2`` on the undistorted
  pixel with ``body_P_sensor = T_body_cam`` and a Huber kernel at ``huber_k`` sigmas of ``pixel_sigma``.
  Key-frames outside the window that observe them join as fixed poses (tight priors), as in ORB-SLAM3's
  ``LocalBundleAdjustment``.
* Gauge: before the visual-inertial initialisation (``inertial`` False) the scale is free, so the oldest window
  key-frame is held and the second one has a loose prior (``prior_sigma_rad``, ``prior_sigma_m`` in map units,
  whose median initial depth is 1) that sets the scale without forcing the initial pair's motion; after it the oldest one is held (pose, and its velocity and biases by the
  priors of :mod:`.backend`), consecutive key-frames are tied by ``CombinedImuFactor`` and the scale is
  estimated with the rest.
* After the optimisation, a landmark whose reprojection chi-square exceeds 5.991 (2 dof, 95 %) in more than
  half of its observations, or that lies behind a camera, is reported in ``outliers`` for the caller to erase.
"""
from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, X

from ..types import Camera
from .backend import ImuModel, KeyframeData, LocalBundleAdjustment
from .config import OdometryConfig
from .local_tracking import CHI2_MONO
from .map import KeyframeMap


class MonoLocalBundleAdjustment(LocalBundleAdjustment):
    """Window bundle adjustment with projection factors (module docstring).

    Args:
        world_map: the monocular map (observations and positions); camera: the undistorted pinhole;
        T_body_cam: ``(4, 4)``; imu: the IMU model, used once :meth:`start_inertial` is called.
    """

    def __init__(self, world_map: KeyframeMap, camera: Camera, T_body_cam: np.ndarray, config: OdometryConfig,
                 imu: ImuModel):
        super().__init__(camera, 0.0, T_body_cam, config, None)
        self.map = world_map
        self.calibration = gtsam.Cal3_S2(camera.fx, camera.fy, 0.0, camera.cx, camera.cy)
        self.body_P_cam = gtsam.Pose3(np.asarray(T_body_cam, float))
        self.noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(config.huber_k),
                                                    gtsam.noiseModel.Isotropic.Sigma(2, config.pixel_sigma))
        self.fixed = gtsam.noiseModel.Isotropic.Sigma(6, config.anchor_sigma_m)
        self.scale_gauge = gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, config.prior_sigma_rad),
                                                                  np.full(3, config.prior_sigma_m)])
        self.pending_imu = imu
        self.outliers: list[int] = []

    @property
    def inertial(self) -> bool:
        return self.imu is not None

    def start_inertial(self, velocities: dict, bias: np.ndarray) -> None:
        """Switch to visual-inertial optimisation: the window's velocities ``{index: (3,)}`` and the bias
        ``(6,)`` come from the initialisation; every later window holds its oldest key-frame entirely."""
        self.imu = self.pending_imu
        self.imu_params = self.imu.params(self.config.imu_noise_scale)
        self.first_index = -1
        self.optimisations = max(self.optimisations, 1)
        for kf in self.keyframes:
            kf.velocity = np.asarray(velocities[kf.index], float).copy()
            kf.bias = np.asarray(bias, float).copy()

    def optimise_all(self, keyframes: list[KeyframeData]) -> dict[int, np.ndarray]:
        """One bundle adjustment over ``keyframes`` (all of the map's, oldest first) instead of the window, as
        ORB-SLAM3's global bundle adjustment before the inertial initialisation; the window then holds the
        same key-frames as before with their new poses."""
        window = self.keyframes
        self.keyframes = list(keyframes)
        try:
            updated = self._optimise()
        finally:
            self.keyframes = window
        for kf in window:
            kf.T_world_body = updated.get(kf.index, kf.T_world_body)
        return updated

    def _optimise(self) -> dict[int, np.ndarray]:
        cfg = self.config
        window = {kf.index for kf in self.keyframes}
        ranked = []
        for pid in set().union(*(self.map.keyframes[k].point_ids for k in window if k in self.map.keyframes)):
            seen = sum(k in window for k in self.map.points[pid].observations)
            if seen >= 2:
                ranked.append((-seen, pid))
        chosen = [pid for _, pid in sorted(ranked)[:cfg.mono_max_landmarks]]
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        for kf in self.keyframes:
            values.insert(X(kf.index), gtsam.Pose3(kf.T_world_body))
        anchor = self.keyframes[0]
        graph.add(gtsam.PriorFactorPose3(X(anchor.index), gtsam.Pose3(anchor.T_world_body),
                                         self._anchor_pose_noise(anchor)))
        if not self.inertial:  # the scale: a loose prior on the second key-frame
            second = self.keyframes[1]
            graph.add(gtsam.PriorFactorPose3(X(second.index), gtsam.Pose3(second.T_world_body), self.scale_gauge))
        T_cam_body = np.linalg.inv(self.body_P_cam.matrix())
        positions = self.map.positions(np.array(chosen, np.int64))
        for pid, position in zip(chosen, positions):
            values.insert(L(pid), position)
            for index, (u, v, _) in self.map.points[pid].observations.items():
                if index not in window and not values.exists(X(index)):
                    T_world_body = self.map.keyframes[index].T_world_rect @ T_cam_body
                    values.insert(X(index), gtsam.Pose3(T_world_body))
                    graph.add(gtsam.PriorFactorPose3(X(index), gtsam.Pose3(T_world_body), self.fixed))
                graph.add(gtsam.GenericProjectionFactorCal3_S2(gtsam.Point2(u, v), self.noise, X(index), L(pid),
                                                               self.calibration, self.body_P_cam))
        result, updated = self._solve(graph, values, inertial=self.inertial)
        self.landmarks = {pid: np.asarray(result.atPoint3(L(pid)), float) for pid in chosen}
        self.outliers = self._outliers(result, chosen, window, updated)
        return updated

    def _outliers(self, result, chosen: list, window: set, updated: dict) -> list[int]:
        """The landmarks of the module docstring's outlier rule, all observations at once."""
        T_cam_body = np.linalg.inv(self.body_P_cam.matrix())
        rows, keyframes, uv = [], [], []
        for row, pid in enumerate(chosen):
            for index, (u, v, _) in self.map.points[pid].observations.items():
                rows.append(row)
                keyframes.append(index)
                uv.append((u, v))
        if not rows:
            return []
        rows, keyframes, uv = np.array(rows), np.array(keyframes), np.array(uv)
        order = sorted(set(keyframes.tolist()))
        T = np.array([np.linalg.inv((updated[k] if k in updated else self.map.keyframes[k].T_world_rect @ T_cam_body)
                                    @ self.body_P_cam.matrix()) for k in order])
        which = np.searchsorted(order, keyframes)
        positions = np.array([self.landmarks[pid] for pid in chosen])[rows]
        p = np.einsum("nij,nj->ni", T[which, :3, :3], positions) + T[which, :3, 3]
        K = self.calibration.K()
        with np.errstate(divide="ignore", invalid="ignore"):
            projected = p[:, :2] / p[:, 2:] * K[[0, 1], [0, 1]] + K[:2, 2]
        chi2 = ((projected - uv) ** 2).sum(axis=1) / self.config.pixel_sigma ** 2
        behind = np.bincount(rows, p[:, 2] <= 0, len(chosen)) > 0
        share = np.bincount(rows, ~(chi2 <= CHI2_MONO), len(chosen)) / np.bincount(rows, minlength=len(chosen))
        return [pid for pid, b, f in zip(chosen, behind, share) if b or f > 0.5]
