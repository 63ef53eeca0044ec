"""Back ends of the key-frame odometry: the closed-form chain, and a gtsam sliding-window bundle adjustment.

Both take key-frames one by one (:meth:`add_keyframe`) with a pose guess ``T_world_body`` (the previous
key-frame's pose times the closed-form key-frame to key-frame motion) and return the key-frame poses they
changed.

* :class:`ClosedFormBackEnd` keeps the guesses: the key-frame poses are the chain of rigid motions.
* :class:`LocalBundleAdjustment` re-optimises the last ``window_keyframes`` key-frames after each insertion
  (batch Levenberg-Marquardt over the window). Variables: body poses ``X(k) = T_world_body`` and landmarks
  ``L(id)`` (world points) seen with stereo in at least ``min_landmark_keyframes`` window key-frames (at most
  ``max_landmarks``, shared out so that consecutive key-frames stay connected); factors:
  ``GenericStereoFactor3D`` on ``(u_left, u_right, v)`` with ``body_P_sensor = T_body_rect`` and a Huber kernel.
  The oldest window key-frame is held by a tight prior at its current estimate (key-frames that left the
  window are frozen, not marginalised), which fixes the gauge.
* Stereo-inertial (``imu`` given): velocities ``V(k)`` and biases ``B(k)`` join the window, consecutive
  key-frames are tied by a ``CombinedImuFactor`` (preintegrated IMU with bias random walk; ``body_P_sensor``
  of the preintegration is ``T_body_imu``), in a world frame whose z axis is up (gravity ``-z``, set by
  :func:`gravity_aligned_rotation` at the first frame). While the first key-frame is still in the window,
  its tilt (roll, pitch) has a loose prior (``tilt_sigma_rad``), so the gravity direction is estimated with
  the biases; yaw and position are the gauge. Later windows hold the oldest key-frame's whole pose, and its
  velocity and biases by priors at their current estimates.
* IMU gaps: two consecutive key-frames whose samples do not bridge them (:func:`imu_covers`: none at all, or
  a stretch of more than ``imu_max_gap_s`` (0.5 s) without one) get no IMU factor (the later one's velocity and
  biases are held by loose priors instead: vision only across the gap), and
  :meth:`LocalBundleAdjustment.predict` declines to propagate over such samples, so the odometry predicts by
  constant velocity until the samples return.

Landmark estimates are kept between optimisations (initialised by triangulating their first window
observation) and dropped when no window key-frame sees them.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, L, V, X

from ..errors import InputError
from ..types import Camera, ImuSamples
from .config import OdometryConfig


def gravity_aligned_rotation(accel_m_s2: np.ndarray, R_body_imu: np.ndarray = np.eye(3)) -> np.ndarray:
    """``R_world_body`` whose world z axis is the measured "up": the mean specific force of a (nearly) still
    IMU points up, so the smallest rotation taking its body-frame direction onto ``+z`` (yaw left at 0).

    Shape: accel_m_s2 ``(N, 3)`` in the IMU frame, N >= 1 -> ``(3, 3)``.
    """
    accel = np.asarray(accel_m_s2, float).reshape(-1, 3)
    if len(accel) == 0:
        raise InputError("gravity initialisation: no accelerometer sample")
    up_body = R_body_imu @ accel.mean(axis=0)
    norm = np.linalg.norm(up_body)
    if not norm > 1e-6:
        raise InputError("gravity initialisation: the mean specific force is zero (free fall?)")
    a, z = up_body / norm, np.array([0.0, 0.0, 1.0])
    axis, c = np.cross(a, z), float(a @ z)
    s = np.linalg.norm(axis)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K


@dataclass(frozen=True)
class ImuModel:
    """What the inertial back end needs of the sensor: ``T_body_imu`` ``(4, 4)`` and the four continuous-time
    noise densities (EuRoC names: ``gyroscope_noise_density`` ...), plus gravity's magnitude."""

    T_body_imu: np.ndarray
    noise: dict
    gravity_m_s2: float = 9.81

    def params(self, scale: float = 1.0) -> gtsam.PreintegrationCombinedParams:
        p = gtsam.PreintegrationCombinedParams.MakeSharedU(self.gravity_m_s2)
        n = {k: float(v) * scale for k, v in self.noise.items()}
        p.setGyroscopeCovariance(np.eye(3) * n["gyroscope_noise_density"] ** 2)
        p.setAccelerometerCovariance(np.eye(3) * n["accelerometer_noise_density"] ** 2)
        p.setBiasOmegaCovariance(np.eye(3) * n["gyroscope_random_walk"] ** 2)
        p.setBiasAccCovariance(np.eye(3) * n["accelerometer_random_walk"] ** 2)
        p.setIntegrationCovariance(np.eye(3) * 1e-8)
        p.setBodyPSensor(gtsam.Pose3(self.T_body_imu))
        return p


def preintegrate(params, samples: ImuSamples, start_ns: int, end_ns: int,
                 bias: gtsam.imuBias.ConstantBias) -> gtsam.PreintegratedCombinedMeasurements:
    """Preintegrate the samples with ``start_ns < t <= end_ns``; sample i holds over ``(t_{i-1}, t_i]`` (the
    first from ``start_ns``), and the last one is extended to ``end_ns``."""
    pim = gtsam.PreintegratedCombinedMeasurements(params, bias)
    block = samples.between(start_ns, end_ns)
    previous = start_ns
    for k, (t, gyro, accel) in enumerate(zip(block.t_ns, block.gyro_rad_s, block.accel_m_s2)):
        stop = end_ns if k == len(block) - 1 else int(t)
        dt = (stop - previous) * 1e-9
        if dt > 0:
            pim.integrateMeasurement(accel, gyro, dt)
        previous = stop
    return pim


def largest_gap(samples: ImuSamples, start_ns: int, end_ns: int) -> tuple[int, int]:
    """The longest stretch without an IMU sample in ``(start_ns, end_ns]``, counting both ends: ``(where it
    begins, its length)`` in ns."""
    t = np.r_[np.int64(start_ns), samples.between(start_ns, end_ns).t_ns, np.int64(end_ns)]
    steps = np.diff(t)
    k = int(np.argmax(steps))
    return int(t[k]), int(steps[k])


def largest_gap_ns(samples: ImuSamples, start_ns: int, end_ns: int) -> int:
    """The length of :func:`largest_gap`."""
    return largest_gap(samples, start_ns, end_ns)[1]


def imu_covers(samples: ImuSamples, start_ns: int, end_ns: int, max_gap_ns: int) -> bool:
    """Whether the samples in ``(start_ns, end_ns]`` can bridge it: at least one, and no stretch without one
    longer than ``max_gap_ns`` (the preintegration holds the last sample to the end)."""
    return len(samples.between(start_ns, end_ns)) > 0 and largest_gap_ns(samples, start_ns, end_ns) <= max_gap_ns


@dataclass
class KeyframeData:
    """One key-frame as the back ends keep it.

    Shape: ids ``(M,)`` int64, uv ``(M, 2)`` rectified left pixels, disparity ``(M,)`` (NaN: no stereo).
    """

    index: int
    t_ns: int
    T_world_body: np.ndarray
    ids: np.ndarray
    uv: np.ndarray
    disparity: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    bias: np.ndarray = field(default_factory=lambda: np.zeros(6))  # accel (3), gyro (3), as gtsam orders them
    imu: ImuSamples = field(default_factory=ImuSamples.empty)  # samples since the previous key-frame


def concatenate_imu(a: ImuSamples, b: ImuSamples) -> ImuSamples:
    """The samples of ``a`` then those of ``b`` (``b`` later)."""
    if len(b) == 0:
        return a
    if len(a) == 0:
        return b
    return ImuSamples(np.concatenate([a.t_ns, b.t_ns]), np.concatenate([a.gyro_rad_s, b.gyro_rad_s]),
                      np.concatenate([a.accel_m_s2, b.accel_m_s2]))


class StereoFactors:
    """The stereo reprojection factors of the bundle adjustments (window and covisibility).

    ``GenericStereoFactor3D`` on ``(u_left, u_right, v)`` between a body pose ``X`` and a world landmark
    ``L``, with ``body_P_sensor = T_body_rect`` and a Huber kernel at ``huber_k`` sigmas of ``pixel_sigma``.
    """

    def __init__(self, camera: Camera, baseline_m: float, T_body_rect: np.ndarray, config: OdometryConfig):
        self.calibration = gtsam.Cal3_S2Stereo(camera.fx, camera.fy, 0.0, camera.cx, camera.cy, baseline_m)
        self.fx, self.fy, self.cx, self.cy, self.baseline_m = camera.fx, camera.fy, camera.cx, camera.cy, baseline_m
        self.T_body_rect = np.asarray(T_body_rect, float)
        self.body_P_rect = gtsam.Pose3(self.T_body_rect)
        base = gtsam.noiseModel.Isotropic.Sigma(3, config.pixel_sigma)
        self.noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(config.huber_k), base)

    def factor(self, pose_key: int, landmark_key: int, u: float, u_right: float, v: float):
        return gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(u, u_right, v), self.noise, pose_key, landmark_key,
                                           self.calibration, self.body_P_rect)

    def triangulate(self, T_world_body: np.ndarray, u: float, u_right: float, v: float) -> np.ndarray:
        """The world point of a stereo observation from a body pose. Shape: ``(4, 4)`` -> ``(3,)``."""
        z = self.fx * self.baseline_m / (u - u_right)
        p_rect = np.array([(u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z])
        T = T_world_body @ self.T_body_rect
        return T[:3, :3] @ p_rect + T[:3, 3]


class ClosedFormBackEnd:
    """Keeps the chained closed-form poses as they are."""

    def add_keyframe(self, keyframe: KeyframeData) -> dict[int, np.ndarray]:
        return {}

    def remove_keyframe(self, index: int) -> None:
        """A culled key-frame: nothing to do for the chain."""


class LocalBundleAdjustment:
    """Sliding-window stereo (and optionally inertial) bundle adjustment (module docstring).

    Args:
        camera: the rectified left pinhole; baseline_m: the stereo baseline.
        T_body_rect: ``(4, 4)`` rectified left camera -> body.
        imu: the IMU model for stereo-inertial mode, or None.
    """

    def __init__(self, camera: Camera, baseline_m: float, T_body_rect: np.ndarray, config: OdometryConfig,
                 imu: ImuModel | None = None):
        self.config = config
        self.factors = StereoFactors(camera, baseline_m, T_body_rect, config)
        self.fx, self.baseline_m = camera.fx, baseline_m
        self.imu = imu
        self.imu_params = imu.params(config.imu_noise_scale) if imu is not None else None
        self.keyframes: list[KeyframeData] = []
        self.landmarks: dict[int, np.ndarray] = {}
        self.first_index: int | None = None
        self.optimisations = 0
        self.max_gap_ns = int(config.imu_max_gap_s * 1e9)
        self.pairs_without_imu: set[tuple[int, int]] = set()  # key-frame pairs across an IMU gap

    # ------------------------------------------------------------------------------------------ insertion

    def add_keyframe(self, keyframe: KeyframeData) -> dict[int, np.ndarray]:
        """Insert a key-frame (its pose a guess), optimise the window; returns ``{index: T_world_body}``."""
        if self.first_index is None:
            self.first_index = keyframe.index
        if self.imu is not None and self.keyframes:
            self._initial_velocity(keyframe)
        self.keyframes = (self.keyframes + [keyframe])[-self.config.window_keyframes:]
        if len(self.keyframes) < 2:
            return {}
        return self._optimise()

    def remove_keyframe(self, index: int) -> None:
        """Drop a culled key-frame from the window. Its IMU samples are merged into the next window key-frame's,
        whose ``CombinedImuFactor`` then spans from the key-frame before (ORB-SLAM3 merges the
        preintegration, ``KeyFrameCulling``); a key-frame no longer in the window needs nothing."""
        rows = [row for row, kf in enumerate(self.keyframes) if kf.index == index]
        if not rows:
            return
        row = rows[0]
        if row + 1 < len(self.keyframes):
            after = self.keyframes[row + 1]
            after.imu = concatenate_imu(self.keyframes[row].imu, after.imu)
        del self.keyframes[row]

    def _initial_velocity(self, keyframe: KeyframeData) -> None:
        previous = self.keyframes[-1]
        dt = (keyframe.t_ns - previous.t_ns) * 1e-9
        keyframe.bias = previous.bias.copy()
        gap = not imu_covers(keyframe.imu, previous.t_ns, keyframe.t_ns, self.max_gap_ns)
        if self.optimisations and dt > 0 and not gap:
            pim = preintegrate(self.imu_params, keyframe.imu, previous.t_ns, keyframe.t_ns, self._bias(previous))
            state = pim.predict(gtsam.NavState(gtsam.Pose3(previous.T_world_body), previous.velocity),
                                self._bias(previous))
            keyframe.velocity = np.asarray(state.velocity(), float)
        elif dt > 0:
            keyframe.velocity = (keyframe.T_world_body[:3, 3] - previous.T_world_body[:3, 3]) / dt

    def predict(self, samples: ImuSamples, t_ns: int) -> np.ndarray | None:
        """``T_world_body`` at ``t_ns`` from the last key-frame's state and the IMU samples after it
        (stereo-inertial only, after the first optimisation; else None)."""
        if self.imu is None or not self.optimisations or not self.keyframes:
            return None
        last = self.keyframes[-1]
        if not imu_covers(samples, last.t_ns, t_ns, self.max_gap_ns):
            return None  # an IMU gap: the caller predicts by constant velocity
        bias = self._bias(last)
        pim = preintegrate(self.imu_params, samples, last.t_ns, t_ns, bias)
        state = pim.predict(gtsam.NavState(gtsam.Pose3(last.T_world_body), last.velocity), bias)
        return np.asarray(state.pose().matrix(), float)

    @staticmethod
    def _bias(keyframe: KeyframeData) -> gtsam.imuBias.ConstantBias:
        return gtsam.imuBias.ConstantBias(keyframe.bias[:3], keyframe.bias[3:])

    # ------------------------------------------------------------------------------------------ the graph

    def _observations(self) -> dict[int, list[tuple[int, float, float, float]]]:
        """``id -> [(key-frame index, u_left, u_right, v), ...]`` of the stereo observations in the window.

        Landmarks need stereo observations in at least ``min_landmark_keyframes`` window key-frames; at most
        ``max_landmarks`` are kept. Each pair of consecutive key-frames, newest first, gets an equal share of
        that budget, filled with the landmarks both see (most observed first, then the oldest id), so that the
        chain of key-frames stays connected; what remains of the budget goes to the most observed landmarks.
        """
        cfg = self.config
        seen: dict[int, list] = {}
        for kf in self.keyframes:
            with np.errstate(divide="ignore", invalid="ignore"):
                depth = self.fx * self.baseline_m / kf.disparity
            ok = np.isfinite(depth) & (depth >= cfg.min_depth_m) & (depth <= cfg.max_depth_m)
            for pid, (u, v), d in zip(kf.ids[ok], kf.uv[ok], kf.disparity[ok]):
                seen.setdefault(int(pid), []).append((kf.index, float(u), float(u - d), float(v)))
        ranked = sorted((pid for pid, obs in seen.items() if len(obs) >= cfg.min_landmark_keyframes),
                        key=lambda pid: (-len(seen[pid]), pid))
        viewers = {pid: {index for index, *_ in seen[pid]} for pid in ranked}
        chosen: dict[int, None] = {}  # an ordered set
        indices = [kf.index for kf in self.keyframes]
        share = cfg.max_landmarks // max(1, len(indices) - 1)
        for older, newer in reversed(list(zip(indices[:-1], indices[1:]))):
            both = [pid for pid in ranked if older in viewers[pid] and newer in viewers[pid]]
            have = sum(pid in chosen for pid in both)
            for pid in both:
                if have >= share:
                    break
                if pid not in chosen:
                    chosen[pid] = None
                    have += 1
        for pid in ranked:
            if len(chosen) >= cfg.max_landmarks:
                break
            chosen.setdefault(pid, None)
        return {pid: seen[pid] for pid in chosen}

    def _triangulate(self, index: int, u: float, u_right: float, v: float) -> np.ndarray:
        kf = next(k for k in self.keyframes if k.index == index)
        return self.factors.triangulate(kf.T_world_body, u, u_right, v)

    def _anchor_pose_noise(self, kf: KeyframeData):
        cfg = self.config
        if self.imu is None or kf.index != self.first_index:
            return gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, cfg.anchor_sigma_rad),
                                                          np.full(3, cfg.anchor_sigma_m)])
        # Tilt loose, yaw tight, in the world frame; gtsam's Pose3 tangent is body-frame: Sigma_b = R^T S R.
        R = kf.T_world_body[:3, :3]
        rotation = R.T @ np.diag([cfg.tilt_sigma_rad**2, cfg.tilt_sigma_rad**2, cfg.anchor_sigma_rad**2]) @ R
        covariance = np.zeros((6, 6))
        covariance[:3, :3] = rotation
        covariance[3:, 3:] = np.eye(3) * cfg.anchor_sigma_m**2
        return gtsam.noiseModel.Gaussian.Covariance(covariance)

    def _optimise(self) -> dict[int, np.ndarray]:
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        anchor = self.keyframes[0]
        for kf in self.keyframes:
            values.insert(X(kf.index), gtsam.Pose3(kf.T_world_body))
        graph.add(gtsam.PriorFactorPose3(X(anchor.index), gtsam.Pose3(anchor.T_world_body),
                                         self._anchor_pose_noise(anchor)))
        observations = self._observations()
        for pid, obs in observations.items():
            position = self.landmarks.get(pid)
            values.insert(L(pid), position if position is not None else self._triangulate(*obs[0]))
            for index, u, u_right, v in obs:
                graph.add(self.factors.factor(X(index), L(pid), u, u_right, v))
        result, updated = self._solve(graph, values, inertial=self.imu is not None)
        self.landmarks = {pid: np.asarray(result.atPoint3(L(pid)), float) for pid in observations}
        return updated

    def _solve(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, inertial: bool):
        """Add the IMU factors (``inertial``), run Levenberg-Marquardt and write the window's poses (and
        velocities and biases) back: returns the gtsam result and ``{index: T_world_body (4, 4)}``."""
        if inertial:
            self._add_inertial(graph, values)
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(self.config.ba_iterations)
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
        self.optimisations += 1
        updated = {}
        for kf in self.keyframes:
            kf.T_world_body = np.asarray(result.atPose3(X(kf.index)).matrix(), float)
            updated[kf.index] = kf.T_world_body
            if inertial:
                kf.velocity = np.asarray(result.atVector(V(kf.index)), float)
                kf.bias = np.asarray(result.atConstantBias(B(kf.index)).vector(), float)
        return result, updated

    def _add_inertial(self, graph, values) -> None:
        cfg = self.config
        anchor = self.keyframes[0]
        for kf in self.keyframes:
            values.insert(V(kf.index), kf.velocity)
            values.insert(B(kf.index), self._bias(kf))
        first = anchor.index == self.first_index
        graph.add(gtsam.PriorFactorVector(V(anchor.index), anchor.velocity,
                                          gtsam.noiseModel.Isotropic.Sigma(3, cfg.velocity_sigma_m_s)))
        bias_prior = np.zeros(6) if first else anchor.bias
        graph.add(gtsam.PriorFactorConstantBias(
            B(anchor.index), gtsam.imuBias.ConstantBias(bias_prior[:3], bias_prior[3:]),
            gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, cfg.accel_bias_sigma), np.full(3, cfg.gyro_bias_sigma)])))
        bias_noise = gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, cfg.accel_bias_sigma),
                                                            np.full(3, cfg.gyro_bias_sigma)])
        for previous, kf in zip(self.keyframes[:-1], self.keyframes[1:]):
            if not imu_covers(kf.imu, previous.t_ns, kf.t_ns, self.max_gap_ns):
                # No IMU factor across a gap: kf's velocity and biases are held loosely (vision only).
                self.pairs_without_imu.add((previous.index, kf.index))
                graph.add(gtsam.PriorFactorVector(V(kf.index), kf.velocity,
                                                  gtsam.noiseModel.Isotropic.Sigma(3, cfg.velocity_sigma_m_s)))
                graph.add(gtsam.PriorFactorConstantBias(B(kf.index), self._bias(previous), bias_noise))
                continue
            pim = preintegrate(self.imu_params, kf.imu, previous.t_ns, kf.t_ns, self._bias(previous))
            graph.add(gtsam.CombinedImuFactor(X(previous.index), V(previous.index), X(kf.index), V(kf.index),
                                              B(previous.index), B(kf.index), pim))
