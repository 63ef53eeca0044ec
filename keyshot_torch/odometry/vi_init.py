"""Visual-inertial initialisation of a monocular map: scale, gravity direction, velocities and IMU biases.

Input: the first key-frames' camera poses from monocular tracking (a world frame "visual", the first camera's,
known up to scale) and the IMU samples between them. Output: the similarity that takes the visual map into a
metric, gravity-aligned world (``x_world = scale * R_world_visual @ x_visual``, world z up, yaw left as the
visual frame's), each key-frame's velocity in that world and one accelerometer and gyroscope bias.

1. **Linear alignment** (VINS-Mono's ``LinearAlignment``, biases zero): with ``c_i`` the up-to-scale camera
   centres, ``a_i = R_visual_cam_i t_cam_body`` the metric lever arm and the preintegrated ``dp, dv`` of each
   key-frame pair (gtsam, :func:`~.backend.preintegrate`), the unknowns ``s, g, v_i`` solve, by linear least
   squares, ``s (c_j - c_i) - v_i dt - g dt^2 / 2 = R_i dp + a_i - a_j`` and ``v_j - v_i - g dt = R_i dv``.
2. **Inertial-only optimisation** (ORB-SLAM3's ``InertialOptimization``): starting from the alignment (gravity
   rotated onto ``-z`` of the world), scipy's least_squares refines the gravity direction (two angles), the log
   scale, the velocities and the two biases on the whitened residuals of gtsam's ``CombinedImuFactor``
   (rotation, velocity and position, the poses fixed up to the similarity), each pair's covariance the
   preintegration's plus the key-frame poses' own errors (``vi_init_rotation_sigma_rad`` on the rotation,
   ``vi_init_position_sigma_m`` on the position, ``sqrt(2)`` of it over the pair's time on the velocity; the
   monocular map's poses are a few millimetres and a tenth of a degree off, tens of times the IMU's own noise
   over half a second, which otherwise drives the scale), with the biases held near zero by
   priors of ``accel_bias_sigma`` and ``gyro_bias_sigma``. The caller holds the accelerometer bias at zero
   (a tiny sigma) at the first initialisation, as ORB-SLAM3 does: over two or three seconds it is barely
   observable and absorbs the monocular map's errors instead (measured on a synthetic MH_01 world, seed 1:
   0.15-0.38 m/s^2 estimated for a true 0, and a 3 % scale error), and estimates it at the later refinements.

The run fails (a sentence, the caller retries later) with fewer than 3 key-frames, a non-positive scale, or an
optimisation that does not converge.
"""
from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from scipy.optimize import least_squares

from ..geometry import so3_exp
from ..types import ImuSamples
from .backend import ImuModel, gravity_aligned_rotation, preintegrate
from .config import OdometryConfig


@dataclass(frozen=True)
class ViInitialisation:
    """The result (module docstring). ``R_world_visual`` ``(3, 3)``; ``velocities`` ``(N, 3)`` world frame;
    ``bias`` ``(6,)`` accelerometer then gyroscope (gtsam's order); ``cost``: final sum of squared residuals."""

    scale: float
    R_world_visual: np.ndarray
    velocities: np.ndarray
    bias: np.ndarray
    cost: float
    linear_scale: float


def _pose(R: np.ndarray, p: np.ndarray) -> gtsam.Pose3:
    return gtsam.Pose3(gtsam.Rot3(R), p)


def gyro_rotation(samples: ImuSamples, start_ns: int, R_body_imu: np.ndarray) -> np.ndarray:
    """``R_start_end`` of the body from the gyroscope samples (each held since the previous one, the first since
    ``start_ns``; bias 0). Shape: R_body_imu ``(3, 3)`` -> ``(3, 3)``."""
    R, previous = np.eye(3), start_ns
    for t, gyro in zip(samples.t_ns.tolist(), samples.gyro_rad_s):
        R = R @ so3_exp(R_body_imu @ gyro * (t - previous) * 1e-9)
        previous = t
    return R


def initialise_inertial(t_ns: np.ndarray, T_visual_cam: np.ndarray, imu: list[ImuSamples], model: ImuModel,
                        T_body_cam: np.ndarray, config: OdometryConfig,
                        accel_bias_sigma: float | None = None) -> ViInitialisation | str:
    """Scale, gravity, velocities and biases (module docstring), or why it failed.

    Shape: t_ns ``(N,)`` key-frame times, T_visual_cam ``(N, 4, 4)`` camera poses, imu ``N - 1`` sample blocks
    (block k covers ``(t_k, t_{k+1}]``), T_body_cam ``(4, 4)``. ``accel_bias_sigma`` overrides the config's
    prior (a tiny value holds the bias at zero).
    """
    accel_bias_sigma = config.accel_bias_sigma if accel_bias_sigma is None else accel_bias_sigma
    n = len(t_ns)
    if n < 3:
        return f"{n} key-frames (need 3)"
    params = model.params(config.imu_noise_scale)
    zero = gtsam.imuBias.ConstantBias()
    pims = [preintegrate(params, block, int(t_ns[k]), int(t_ns[k + 1]), zero) for k, block in enumerate(imu)]
    T_cam_body = np.linalg.inv(T_body_cam)
    R_cam = T_visual_cam[:, :3, :3]
    centres = T_visual_cam[:, :3, 3]
    R_body = R_cam @ T_cam_body[:3, :3]
    lever = R_cam @ T_cam_body[:3, 3]
    dt = np.diff(np.asarray(t_ns, np.int64)) * 1e-9

    # 1. linear alignment: x = [s, g (3), v_0 .. v_{N-1}]
    A = np.zeros((6 * (n - 1), 4 + 3 * n))
    b = np.zeros(6 * (n - 1))
    for k, pim in enumerate(pims):
        rows, i, j = slice(6 * k, 6 * k + 3), 4 + 3 * k, 4 + 3 * (k + 1)
        A[rows, 0] = centres[k + 1] - centres[k]
        A[rows, 1:4] = -0.5 * dt[k] ** 2 * np.eye(3)
        A[rows, i:i + 3] = -dt[k] * np.eye(3)
        b[rows] = R_body[k] @ np.asarray(pim.deltaPij()) + lever[k] - lever[k + 1]
        rows = slice(6 * k + 3, 6 * k + 6)
        A[rows, 1:4] = -dt[k] * np.eye(3)
        A[rows, i:i + 3] = -np.eye(3)
        A[rows, j:j + 3] = np.eye(3)
        b[rows] = R_body[k] @ np.asarray(pim.deltaVij())
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    s0, g_visual = float(x[0]), x[1:4]
    if not (s0 > 0 and np.linalg.norm(g_visual) > 1e-3):
        return f"linear alignment gave scale {s0:.3g} and |g| {np.linalg.norm(g_visual):.3g} m/s^2"
    R0 = gravity_aligned_rotation(-g_visual[None])  # takes the measured gravity onto -z
    v0 = x[4:].reshape(n, 3) @ R0.T

    # 2. inertial-only refinement
    # gtsam's residual order: rotation, position, velocity; the key-frame poses' own errors added to the IMU's.
    whiten = []
    for k, pim in enumerate(pims):
        visual = np.r_[np.full(3, config.vi_init_rotation_sigma_rad ** 2), np.full(3, config.vi_init_position_sigma_m ** 2),
                       np.full(3, 2 * (config.vi_init_position_sigma_m / dt[k]) ** 2)]
        whiten.append(np.linalg.cholesky(np.linalg.inv(pim.preintMeasCov()[:9, :9] + np.diag(visual))).T)
    factors = [gtsam.CombinedImuFactor(0, 1, 2, 3, 4, 5, pim) for pim in pims]

    def unpack(theta):
        R = so3_exp(np.r_[theta[0], theta[1], 0.0]) @ R0
        return R, float(np.exp(theta[2])), theta[3:3 + 3 * n].reshape(n, 3), theta[3 + 3 * n:]

    def residuals(theta):
        R, s, v, bias = unpack(theta)
        bias_gtsam = gtsam.imuBias.ConstantBias(bias[:3], bias[3:])
        poses = [_pose(R @ R_body[k], R @ (s * centres[k] + lever[k])) for k in range(n)]
        out = [bias[:3] / accel_bias_sigma, bias[3:] / config.gyro_bias_sigma]
        for k, factor in enumerate(factors):
            error = factor.evaluateError(poses[k], v[k], poses[k + 1], v[k + 1], bias_gtsam, bias_gtsam)
            out.append(whiten[k] @ np.asarray(error)[:9])
        return np.concatenate(out)

    theta0 = np.r_[0.0, 0.0, np.log(s0), v0.ravel(), np.zeros(6)]
    # Which parameters each residual reads: the bias priors their biases; pair k gravity, scale, v_k, v_k+1, biases.
    sparsity = np.zeros((6 + 9 * (n - 1), len(theta0)), bool)
    sparsity[:6, 3 + 3 * n:] = np.eye(6, dtype=bool)
    for k in range(n - 1):
        rows = slice(6 + 9 * k, 15 + 9 * k)
        sparsity[rows, :3] = True
        sparsity[rows, 3 + 3 * k:9 + 3 * k] = True
        sparsity[rows, 3 + 3 * n:] = True
    fit = least_squares(residuals, theta0, method="trf", x_scale="jac", jac_sparsity=sparsity, tr_solver="lsmr",
                        max_nfev=config.vi_init_iterations)
    if fit.status <= 0:
        return f"inertial-only optimisation did not converge ({fit.message})"
    R, s, v, bias = unpack(fit.x)
    return ViInitialisation(s, R, v.copy(), np.asarray(bias, float).copy(), float(2 * fit.cost), s0)
