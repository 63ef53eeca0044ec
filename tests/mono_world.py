"""A known world for the mono-inertial tests, without rendering: a smooth flight inside a box of points, exact
IMU samples from the trajectory (plus constant biases and EuRoC's white noise when asked), and a front end that
projects the visible points with their index as persistent id (pixel noise optional)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from keyshot_torch.geometry import so3_exp
from keyshot_torch.odometry.backend import ImuModel
from keyshot_torch.synth.config import ImuSynthConfig
from keyshot_torch.synth.imu import synthesize_imu
from keyshot_torch.synth.trajectory import ContinuousTrajectory
from keyshot_torch.types import Camera, Frame, ImuSamples

# EuRoC's cam0 mounting (camera looks along the body's x axis, image right along -y).
T_BODY_CAM = np.array([[0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975],
                       [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768],
                       [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949],
                       [0.0, 0.0, 0.0, 1.0]])
# The body's x axis up and its z axis (the camera's) towards the +x wall, as a EuRoC body flying level.
BODY_LEVEL = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])
CAMERA = Camera(752, 480, 458.0, 457.0, 367.0, 248.0, T_body_cam=T_BODY_CAM)
FPS = 20.0
T0_NS = 1_000_000_000
ACCEL_BIAS = np.array([0.04, -0.03, 0.06])
GYRO_BIAS = np.array([0.003, -0.002, 0.002])


def flight_poses(t_s: np.ndarray, static_s: float = 0.0) -> np.ndarray:
    """``T_world_body`` ``(N, 4, 4)``: hover for ``static_s`` seconds, then a smooth figure with yaw, roll and
    pitch swings, 1.5 m above the floor of a 10 m box centred at the origin."""
    s = np.maximum(np.asarray(t_s, float) - static_s, 0.0)
    ramp = 1.0 - np.exp(-(s / 0.3) ** 2)  # starts at rest with zero velocity and acceleration
    T = np.tile(np.eye(4), (len(s), 1, 1))
    T[:, 0, 3] = ramp * 1.2 * np.sin(0.7 * s)
    T[:, 1, 3] = ramp * 0.8 * (1 - np.cos(0.6 * s))
    T[:, 2, 3] = 1.5 + ramp * 0.3 * np.sin(1.1 * s)
    for k in range(len(s)):
        T[k, :3, :3] = so3_exp(ramp[k] * np.array([0.15 * np.sin(0.7 * s[k]), 0.12 * np.sin(0.5 * s[k]),
                                                   0.35 * np.sin(0.3 * s[k])])) @ BODY_LEVEL
    return T


def box_points(n: int, seed: int) -> np.ndarray:
    """``(n, 3)`` points on the walls, floor and ceiling of the box ``[-5, 5]^2 x [0, 4]``."""
    rng = np.random.default_rng(seed)
    face = rng.integers(0, 6, n)
    p = np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(0, 4, n)])
    p[face == 0, 0], p[face == 1, 0] = -5.0, 5.0
    p[face == 2, 1], p[face == 3, 1] = -5.0, 5.0
    p[face == 4, 2], p[face == 5, 2] = 0.0, 4.0
    return p


@dataclass
class MonoWorld:
    """Frames (blank images, the IMU attached), the front end, the IMU model and the truth."""

    frames: list
    front_end: object
    imu_model: ImuModel
    imu: ImuSamples
    trajectory: ContinuousTrajectory
    t_ns: np.ndarray

    def true_body_poses(self, t_ns) -> np.ndarray:
        return self.trajectory.pose(np.asarray(t_ns, np.int64))


class ProjectingFrontEnd:
    """``track(frame) -> (ids, uv)``: the points in view at the true pose, pixel noise ``sigma_px``; with
    ``frozen_until`` the camera's true pose is held at frame 0's for the frames before it."""

    def __init__(self, world_points: np.ndarray, trajectory: ContinuousTrajectory, sigma_px: float, seed: int):
        self.points, self.trajectory, self.sigma_px = world_points, trajectory, sigma_px
        self.rng = np.random.default_rng(seed)

    def track(self, frame: Frame):
        T_world_cam = self.trajectory.pose(np.array([frame.t_ns]))[0] @ T_BODY_CAM
        T_cam_world = np.linalg.inv(T_world_cam)
        p = self.points @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
        c = CAMERA
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.column_stack([c.fx * p[:, 0] / p[:, 2] + c.cx, c.fy * p[:, 1] / p[:, 2] + c.cy])
        seen = np.flatnonzero((p[:, 2] > 0.3) & (uv[:, 0] > 5) & (uv[:, 0] < c.width - 5) & (uv[:, 1] > 5)
                              & (uv[:, 1] < c.height - 5))
        noisy = uv[seen] + self.rng.normal(0.0, self.sigma_px, (len(seen), 2)) if self.sigma_px > 0 else uv[seen]
        return seen.astype(np.int64), noisy


def mono_world(seconds: float = 8.0, seed: int = 0, static_s: float = 0.0, sigma_px: float = 0.5,
               imu_noise: bool = True, n_points: int = 4000, still: bool = False) -> MonoWorld:
    """The world of the module docstring; ``still`` keeps the camera at its start pose throughout."""
    n = int(seconds * FPS)
    t_ns = T0_NS + np.round(np.arange(n) * 1e9 / FPS).astype(np.int64)
    dense_s = np.arange(-0.5, seconds + 0.5, 0.02)
    poses = flight_poses(np.zeros_like(dense_s) if still else np.maximum(dense_s, 0.0), static_s)
    trajectory = ContinuousTrajectory.from_samples(T0_NS + np.round(dense_s * 1e9).astype(np.int64), poses,
                                                   knot_spacing_s=0.1)
    noise = ImuSynthConfig()
    rng = np.random.default_rng(seed + 1000)
    samples, _ = synthesize_imu(trajectory, np.eye(4), 200.0, noise if imu_noise else None, rng,
                                start_ns=int(t_ns[0]) - 50_000_000, end_ns=int(t_ns[-1]))
    samples = ImuSamples(samples.t_ns, samples.gyro_rad_s + GYRO_BIAS, samples.accel_m_s2 + ACCEL_BIAS)
    densities = {"gyroscope_noise_density": noise.gyroscope_noise_density,
                 "gyroscope_random_walk": noise.gyroscope_random_walk,
                 "accelerometer_noise_density": noise.accelerometer_noise_density,
                 "accelerometer_random_walk": noise.accelerometer_random_walk}
    blank = np.zeros((2, 2), np.uint8)
    frames = [Frame(i, int(t), blank, samples.between(int(t_ns[i - 1]) if i else int(t) - 50_000_000, int(t)))
              for i, t in enumerate(t_ns)]
    front_end = ProjectingFrontEnd(box_points(n_points, seed), trajectory, sigma_px, seed)
    return MonoWorld(frames, front_end, ImuModel(np.eye(4), densities), samples, trajectory, t_ns)
