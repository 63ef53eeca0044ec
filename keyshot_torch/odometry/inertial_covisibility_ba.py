"""Stereo-inertial local bundle adjustment on the map (ORB-SLAM3's ``Optimizer::LocalInertialBA``).

On a new key-frame K (stereo-inertial mode, local-map tracking, ``local_ba="covisibility"``):

* **Temporal window**: the last ``window_keyframes`` key-frames alive in the map (8; ORB-SLAM3 takes 10, or
  25 in large maps), K the newest, with their poses, velocities and biases optimised and consecutive ones tied
  by a ``CombinedImuFactor`` (the window back end's inertial part, :class:`~.backend.LocalBundleAdjustment`:
  same preintegration, same priors). The oldest window key-frame plays ORB-SLAM3's fixed key-frame before the
  window: its pose, velocity and biases are held by priors at their current estimates (while it is the map's
  first key-frame, its tilt stays loose, so gravity is estimated). ORB-SLAM3 optimises no covisible key-frame
  outside the window in this mode (``maxCovKF = 0``); neither does this.
* **Local map points**: every map point of the window's key-frames with a stereo observation in one of them.
* **Fixed key-frames**: the other key-frames observing those points, with their stereo observations, held by
  the tight prior of :mod:`.covisibility_ba` (ORB-SLAM3 caps them at 200; they are all kept here).

The stereo factors, the outlier pass and the erasing of outlier observations are
:class:`~.covisibility_ba.CovisibilityBundleAdjustment`'s. A culled key-frame leaves the window with its IMU
samples merged into the next one's (:meth:`~.backend.LocalBundleAdjustment.remove_keyframe`), so the IMU chain
always links consecutive alive key-frames. Pose prediction (:meth:`predict`) propagates the newest window
key-frame's state with the IMU samples after it.
"""
from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from ..types import ImuSamples
from .backend import ImuModel, KeyframeData, LocalBundleAdjustment
from .config import OdometryConfig
from .covisibility_ba import CovisibilityBundleAdjustment
from .map import KeyframeMap


class InertialCovisibilityBundleAdjustment(CovisibilityBundleAdjustment):
    """The back end of the module docstring.

    Args:
        world_map: the odometry's map; T_body_rect: ``(4, 4)`` rectified left camera -> body; imu: the IMU.

    Attributes:
        window: the inertial state (:class:`~.backend.LocalBundleAdjustment` holding the window's
            :class:`~.backend.KeyframeData` with velocities, biases and IMU samples).
    """

    def __init__(self, world_map: KeyframeMap, T_body_rect: np.ndarray, config: OdometryConfig, imu: ImuModel):
        super().__init__(world_map, T_body_rect, config)
        self.window = LocalBundleAdjustment(world_map.camera, world_map.baseline_m, T_body_rect, config, imu)

    def add_keyframe(self, keyframe: KeyframeData) -> dict[int, np.ndarray]:
        window = self.window
        if window.first_index is None:
            window.first_index = keyframe.index
        if window.keyframes:
            window._initial_velocity(keyframe)
        window.keyframes = (window.keyframes + [keyframe])[-self.config.window_keyframes:]
        if len(window.keyframes) < 2:
            return {}
        updated = self.optimise(keyframe.index)
        window.optimisations += 1
        return updated

    def remove_keyframe(self, index: int) -> None:
        """A culled key-frame leaves the window, its IMU samples merged into the next key-frame's."""
        self.window.remove_keyframe(index)

    def predict(self, samples: ImuSamples, t_ns: int) -> np.ndarray | None:
        """``T_world_body`` at ``t_ns`` by the IMU from the newest key-frame (None before the first optimisation)."""
        return self.window.predict(samples, t_ns)

    @property
    def keyframes(self) -> list[KeyframeData]:
        return self.window.keyframes

    @property
    def pairs_without_imu(self) -> set:
        """Key-frame pairs that got no IMU factor (an IMU gap between them)."""
        return self.window.pairs_without_imu

    def _local_keyframes(self, index: int) -> list[int]:
        return [kf.index for kf in reversed(self.window.keyframes)]

    def _fix_gauge(self, index: int, local: list[int], fixed: list[int]) -> None:
        """The oldest window key-frame's priors (:meth:`_add_motion`) fix the gauge."""

    def _add_motion(self, graph, values, local: list[int]) -> None:
        window = self.window
        anchor = window.keyframes[0]
        graph.add(gtsam.PriorFactorPose3(X(anchor.index), gtsam.Pose3(anchor.T_world_body),
                                         window._anchor_pose_noise(anchor)))
        window._add_inertial(graph, values)

    def _read_motion(self, result, local: list[int]) -> None:
        for kf in self.window.keyframes:
            kf.T_world_body = np.asarray(result.atPose3(X(kf.index)).matrix(), float)
            kf.velocity = np.asarray(result.atVector(V(kf.index)), float)
            kf.bias = np.asarray(result.atConstantBias(B(kf.index)).vector(), float)
