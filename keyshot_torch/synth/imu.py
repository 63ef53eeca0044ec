"""IMU samples derived from a continuous trajectory, and a strapdown integrator to check them.

The IMU measures, in its own frame, the angular rate and the specific force ``R_world_imu^T (a_world - g)``
(EuRoC convention: standing still reads ``+9.81`` up). Noise follows the usual continuous-time model of
EuRoC's sensor.yaml: white noise of density ``sigma`` gives a discrete std ``sigma * sqrt(rate)``, a bias
random walk of density ``sigma_b`` gives steps of std ``sigma_b / sqrt(rate)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError, ShapeError
from ..geometry import so3_exp_batch
from ..types import ImuSamples, Trajectory
from .config import ImuSynthConfig
from .trajectory import ContinuousTrajectory

GRAVITY_WORLD = (0.0, 0.0, -9.81)


@dataclass(frozen=True)
class ImuBiases:
    """The true biases inside synthesised IMU samples (what EuRoC's ground truth calls ``b_w``, ``b_a``).

    Shape:
        t_ns: ``(N,)`` int64; gyro_rad_s: ``(N, 3)``; accel_m_s2: ``(N, 3)``.
    """

    t_ns: np.ndarray
    gyro_rad_s: np.ndarray
    accel_m_s2: np.ndarray

    @property
    def gyro(self) -> np.ndarray:
        """Short name of :attr:`gyro_rad_s`."""
        return self.gyro_rad_s

    @property
    def accel(self) -> np.ndarray:
        """Short name of :attr:`accel_m_s2`."""
        return self.accel_m_s2


def imu_times(start_ns: int, end_ns: int, rate_hz: float) -> np.ndarray:
    """The regular grid ``start_ns + round(k * 1e9 / rate_hz)`` up to ``end_ns``. Shape: ``(N,)`` int64."""
    if not rate_hz > 0:
        raise InputError(f"imu.rate_hz: expected > 0, got {rate_hz}")
    n = int(np.floor((end_ns - start_ns) * rate_hz / 1e9 + 1e-9)) + 1
    return start_ns + np.round(np.arange(n) * (1e9 / rate_hz)).astype(np.int64)


def synthesize_imu(traj: ContinuousTrajectory, T_body_imu: np.ndarray, rate_hz: float,
                   noise: ImuSynthConfig | None, rng: np.random.Generator, start_ns: int | None = None,
                   end_ns: int | None = None, gravity_world=GRAVITY_WORLD) -> tuple[ImuSamples, ImuBiases]:
    """IMU samples at ``rate_hz`` of a sensor mounted at ``T_body_imu`` on the moving body.

    Args:
        traj: ``T_world_body(t)``.
        T_body_imu: ``(4, 4)`` IMU -> body; a translation adds the lever-arm terms
            ``R_world_body (alpha x r + omega x (omega x r))``.
        rate_hz: sample rate.
        noise: densities and random walks; ``None`` gives exact samples (zero biases).
        rng: draws, in this order, gyro white noise, accel white noise, gyro bias steps, accel bias steps.
        start_ns, end_ns: the span to sample (default the whole trajectory).
        gravity_world: ``(3,)`` gravity in the world frame.

    Returns:
        The samples and the true biases they contain (biases start at zero).
    """
    T_body_imu = np.asarray(T_body_imu, float)
    if T_body_imu.shape != (4, 4):
        raise ShapeError(f"T_body_imu: expected (4, 4), got {T_body_imu.shape}")
    start = traj.start_ns if start_ns is None else int(start_ns)
    end = traj.end_ns if end_ns is None else int(end_ns)
    if not traj.start_ns <= start < end <= traj.end_ns:
        raise InputError(f"IMU span [{start}, {end}] ns: expected inside the trajectory "
                         f"[{traj.start_ns}, {traj.end_ns}] with start < end")
    t = imu_times(start, end, rate_hz)
    R_body_imu, r_body = T_body_imu[:3, :3], T_body_imu[:3, 3]

    R_world_body = traj.rotation(t)
    omega = traj.angular_velocity_body(t)
    alpha = traj.angular_acceleration_body(t)
    lever = np.cross(alpha, r_body) + np.cross(omega, np.cross(omega, r_body))
    a_world_imu = traj.acceleration(t) + np.einsum("nij,nj->ni", R_world_body, lever)
    force_body = np.einsum("nji,nj->ni", R_world_body, a_world_imu - np.asarray(gravity_world, float))
    gyro = omega @ R_body_imu
    accel = force_body @ R_body_imu

    n = len(t)
    gyro_bias = np.zeros((n, 3))
    accel_bias = np.zeros((n, 3))
    if noise is not None:
        root_rate = np.sqrt(rate_hz)
        gyro = gyro + rng.standard_normal((n, 3)) * noise.gyroscope_noise_density * root_rate
        accel = accel + rng.standard_normal((n, 3)) * noise.accelerometer_noise_density * root_rate
        gyro_bias = _random_walk(rng, n, noise.gyroscope_random_walk / root_rate)
        accel_bias = _random_walk(rng, n, noise.accelerometer_random_walk / root_rate)
    samples = ImuSamples(t, gyro + gyro_bias, accel + accel_bias)
    return samples, ImuBiases(t, gyro_bias, accel_bias)


def _random_walk(rng: np.random.Generator, n: int, step_std: float) -> np.ndarray:
    steps = rng.standard_normal((n, 3)) * step_std
    steps[0] = 0.0
    return np.cumsum(steps, axis=0)


def _midpoints(x: np.ndarray) -> np.ndarray:
    """Values half-way between regular samples by cubic interpolation (quadratic at both ends).

    Shape: ``(N, 3)`` -> ``(N - 1, 3)``.
    """
    if len(x) < 4:
        return 0.5 * (x[1:] + x[:-1])
    mid = np.empty((len(x) - 1, 3))
    mid[1:-1] = (-x[:-3] + 9 * x[1:-2] + 9 * x[2:-1] - x[3:]) / 16
    mid[0] = (3 * x[0] + 6 * x[1] - x[2]) / 8
    mid[-1] = (3 * x[-1] + 6 * x[-2] - x[-3]) / 8
    return mid


def _bias_rows(bias, n: int, name: str) -> np.ndarray:
    if bias is None:
        return np.zeros((n, 3))
    b = np.asarray(bias, float)
    if b.shape not in ((3,), (n, 3)):
        raise ShapeError(f"{name}: expected (3,) or ({n}, 3), got {b.shape}")
    return np.broadcast_to(b, (n, 3))


def integrate_imu(imu: ImuSamples, T_world_imu0: np.ndarray, v_world0: np.ndarray, gravity_world=GRAVITY_WORLD,
                  gyro_bias=None, accel_bias=None) -> Trajectory:
    """Strapdown integration of (nearly) regularly spaced IMU samples into ``T_world_imu`` at each sample.

    Between samples the rate and force are interpolated by cubics through the neighbouring samples. The
    rotation step is the fourth-order Magnus increment ``int(omega) + dt^2/12 omega_0 x omega_1`` (Simpson
    for the integral); velocity and position take the RK4 / Simpson steps of ``v' = R a + g``, ``p' = v``.

    Args:
        imu: the samples (IMU frame).
        T_world_imu0: ``(4, 4)`` pose at the first sample; v_world0: ``(3,)`` velocity there.
        gravity_world: ``(3,)``.
        gyro_bias, accel_bias: ``(3,)`` or ``(N, 3)`` biases to subtract.
    """
    n = len(imu)
    if n < 2:
        raise InputError(f"imu: expected at least 2 samples to integrate, got {n}")
    T0 = np.asarray(T_world_imu0, float)
    if T0.shape != (4, 4):
        raise ShapeError(f"T_world_imu0: expected (4, 4), got {T0.shape}")
    g = np.asarray(gravity_world, float)
    omega = imu.gyro_rad_s - _bias_rows(gyro_bias, n, "gyro_bias")
    accel = imu.accel_m_s2 - _bias_rows(accel_bias, n, "accel_bias")
    dt = (np.diff(imu.t_ns) * 1e-9)[:, None]
    omega_mid, accel_mid = _midpoints(omega), _midpoints(accel)
    w0, w1 = omega[:-1], omega[1:]

    step = dt / 6 * (w0 + 4 * omega_mid + w1) + dt**2 / 12 * np.cross(w0, w1)
    half = dt / 24 * (5 * w0 + 8 * omega_mid - w1) + dt**2 / 48 * np.cross(w0, omega_mid)
    increments = so3_exp_batch(step)
    R = np.empty((n, 3, 3))
    R[0] = T0[:3, :3]
    for k in range(n - 1):
        R[k + 1] = R[k] @ increments[k]
    R_mid = R[:-1] @ so3_exp_batch(half)

    f0 = np.einsum("nij,nj->ni", R[:-1], accel[:-1]) + g
    f_mid = np.einsum("nij,nj->ni", R_mid, accel_mid) + g
    f1 = np.einsum("nij,nj->ni", R[1:], accel[1:]) + g
    v = np.asarray(v_world0, float) + np.vstack([np.zeros(3), np.cumsum(dt / 6 * (f0 + 4 * f_mid + f1), 0)])
    p = T0[:3, 3] + np.vstack([np.zeros(3), np.cumsum(dt * v[:-1] + dt**2 / 6 * (f0 + 2 * f_mid), 0)])
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, p
    return Trajectory.from_poses(imu.t_ns, T)
