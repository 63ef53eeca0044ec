"""Plain-numpy synthetic worlds for the selector tests: points on planes with normals, a scripted pinhole camera.

A world is a set of map points (ids, positions, unit normals). A path is a function ``t_s -> T_world_cam``.
:func:`make_sequence` projects the points into a pinhole camera at each frame time (visible = in front, inside
the image, and facing the camera; no occlusion test, so use convex scenes seen from outside), adds optional pixel
noise, and optionally IMU samples computed from the path (the IMU frame is the camera frame) with EuRoC-like
noise and bias.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from keyshot_torch.geometry import look_at, so3_exp, so3_log
from keyshot_torch.types import FrameObservation, ImuSamples

GRAVITY = 9.81
Path = Callable[[float], np.ndarray]


@dataclass(frozen=True)
class Pinhole:
    """An EuRoC-sized ideal pinhole."""

    width: int = 752
    height: int = 480
    focal: float = 460.0

    @property
    def centre(self) -> tuple[float, float]:
        return self.width / 2, self.height / 2


@dataclass(frozen=True)
class PointWorld:
    """Shape: ids ``(N,)`` int64, positions_xyz ``(N, 3)``, normals_xyz ``(N, 3)`` unit."""

    ids: np.ndarray
    positions_xyz: np.ndarray
    normals_xyz: np.ndarray


def plane_points(centre, normal, u_axis, size_u: float, size_v: float, count: int,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``count`` uniform points on a rectangle and their (shared) normal. Shape: ``(count, 3)`` twice."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    u = np.asarray(u_axis, float) - np.dot(u_axis, n) * n
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    a = rng.uniform(-size_u / 2, size_u / 2, count)
    b = rng.uniform(-size_v / 2, size_v / 2, count)
    positions = np.asarray(centre, float) + a[:, None] * u + b[:, None] * v
    return positions, np.tile(n, (count, 1))


def prism_world(sides: int = 12, radius: float = 0.6, height: float = 1.2, points_per_side: int = 120,
                floor_points: int = 0, seed: int = 0) -> PointWorld:
    """A vertical regular prism (textured pillar) around the z axis, centred at the origin, optionally standing on
    a textured floor square (side 6 m, at the prism's foot; floor points under the prism are dropped)."""
    rng = np.random.default_rng(seed)
    width = 2 * radius * np.tan(np.pi / sides)
    positions, normals = [], []
    for k in range(sides):
        phi = 2 * np.pi * k / sides
        n = np.array([np.cos(phi), np.sin(phi), 0.0])
        p, nn = plane_points(radius * n, n, [-n[1], n[0], 0.0], width, height, points_per_side, rng)
        positions.append(p)
        normals.append(nn)
    if floor_points:
        p, nn = plane_points([0.0, 0.0, -height / 2], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], 6.0, 6.0, floor_points, rng)
        outside = np.linalg.norm(p[:, :2], axis=1) > radius
        positions.append(p[outside])
        normals.append(nn[outside])
    positions, normals = np.concatenate(positions), np.concatenate(normals)
    return PointWorld(np.arange(len(positions), dtype=np.int64), positions, normals)


def wall_world(distance: float = 3.0, width: float = 12.0, height: float = 4.0, count: int = 1500,
               seed: int = 0) -> PointWorld:
    """A wall in the plane y = distance facing -y (towards a camera at the origin looking along +y)."""
    rng = np.random.default_rng(seed)
    positions, normals = plane_points([0.0, distance, 0.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0], width, height,
                                      count, rng)
    return PointWorld(np.arange(count, dtype=np.int64), positions, normals)


def orbit_path(deg_per_s: float, radius: float = 3.0, height: float = 0.0, start_deg: float = 0.0) -> Path:
    """Circle around the z axis at constant angular speed, looking at the axis at the same height."""
    def pose(t: float) -> np.ndarray:
        phi = np.radians(start_deg + deg_per_s * t)
        eye = np.array([radius * np.cos(phi), radius * np.sin(phi), height])
        return look_at(eye, [0.0, 0.0, height])
    return pose


def still_path(eye=(0.0, -3.0, 0.0), target=(0.0, 0.0, 0.0)) -> Path:
    T = look_at(np.asarray(eye, float), np.asarray(target, float))
    return lambda t: T


def translate_path(start=(0.0, 0.0, 0.0), velocity=(1.0, 0.0, 0.0), look=(0.0, 1.0, 0.0)) -> Path:
    """Straight line at constant velocity with a fixed viewing direction."""
    start, velocity, look = (np.asarray(x, float) for x in (start, velocity, look))

    def pose(t: float) -> np.ndarray:
        eye = start + velocity * t
        return look_at(eye, eye + look)
    return pose


def with_offset(path: Path, offset: Callable[[float], np.ndarray]) -> Path:
    """Add a world-frame position offset ``offset(t)`` to a path."""
    def pose(t: float) -> np.ndarray:
        T = path(t).copy()
        T[:3, 3] += offset(t)
        return T
    return pose


def jolt_offset(start_s: float, duration_s: float, accel_xyz) -> Callable[[float], np.ndarray]:
    """Displacement of a jolt: acceleration ``accel_xyz`` for ``duration_s``, then the opposite for as long
    (the body ends at rest, displaced by ``accel * duration**2``)."""
    a = np.asarray(accel_xyz, float)

    def offset(t: float) -> np.ndarray:
        s = t - start_s
        if s <= 0:
            return np.zeros(3)
        if s <= duration_s:
            return 0.5 * a * s * s
        if s <= 2 * duration_s:
            r = s - duration_s
            return a * (0.5 * duration_s**2 + duration_s * r - 0.5 * r * r)
        return a * duration_s**2
    return offset


def sway_offset(amplitude_m: float = 0.005, frequency_hz: float = 0.3) -> Callable[[float], np.ndarray]:
    """A slow hover sway along x and z."""
    w = 2 * np.pi * frequency_hz
    return lambda t: amplitude_m * np.array([np.sin(w * t), 0.0, 0.5 * np.sin(0.7 * w * t + 1.0)])


@dataclass(frozen=True)
class ImuModel:
    """IMU rate and EuRoC's noise densities; biases are constant plus a random walk."""

    rate_hz: float = 200.0
    accel_noise: float = 2.0e-3
    gyro_noise: float = 1.6968e-4
    accel_walk: float = 3.0e-3
    gyro_walk: float = 1.9393e-5
    accel_bias: tuple[float, float, float] = (-0.02, 0.12, 0.08)
    gyro_bias: tuple[float, float, float] = (-0.002, 0.02, 0.076)


def imu_samples(path: Path, t0_ns: int, t1_ns: int, model: ImuModel, rng: np.random.Generator) -> ImuSamples:
    """Samples at ``model.rate_hz`` on ``[t0_ns, t1_ns]``: specific force and angular rate in the camera frame
    from central differences of the path, plus white noise and bias random walk."""
    period_ns = int(round(1e9 / model.rate_hz))
    t_ns = np.arange(t0_ns, t1_ns + 1, period_ns, dtype=np.int64)
    h = 1e-3
    accel, gyro = np.empty((len(t_ns), 3)), np.empty((len(t_ns), 3))
    for i, t in enumerate(t_ns * 1e-9):
        before, now, after = path(t - h), path(t), path(t + h)
        a_world = (after[:3, 3] - 2 * now[:3, 3] + before[:3, 3]) / h**2
        R = now[:3, :3]
        accel[i] = R.T @ (a_world + np.array([0.0, 0.0, GRAVITY]))
        gyro[i] = so3_log(before[:3, :3].T @ after[:3, :3]) / (2 * h)
    dt = 1.0 / model.rate_hz
    n = len(t_ns)
    accel_bias = np.asarray(model.accel_bias) + np.cumsum(rng.normal(0, model.accel_walk * np.sqrt(dt), (n, 3)), 0)
    gyro_bias = np.asarray(model.gyro_bias) + np.cumsum(rng.normal(0, model.gyro_walk * np.sqrt(dt), (n, 3)), 0)
    accel += accel_bias + rng.normal(0, model.accel_noise / np.sqrt(dt), (n, 3))
    gyro += gyro_bias + rng.normal(0, model.gyro_noise / np.sqrt(dt), (n, 3))
    return ImuSamples(t_ns, gyro, accel)


def project(world: PointWorld, T_world_cam: np.ndarray, camera: Pinhole, min_cos: float = 0.05
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Visible points: ``(mask (N,), uv (V, 2), depth (V,))``. Visible = in front (z > 0.1 m), inside the image
    and facing the camera (cosine between normal and viewing vector above ``min_cos``)."""
    R, c = T_world_cam[:3, :3], T_world_cam[:3, 3]
    cam = (world.positions_xyz - c) @ R
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = camera.focal * cam[:, :2] / z[:, None] + np.asarray(camera.centre)
    view = c - world.positions_xyz
    facing = np.sum(view * world.normals_xyz, axis=1) / np.linalg.norm(view, axis=1) > min_cos
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height)
    mask = (z > 0.1) & facing & inside
    return mask, uv[mask], z[mask]


def make_sequence(world: PointWorld, path: Path, frames: int, *, fps: float = 20.0, camera: Pinhole = Pinhole(),
                  pixel_noise_px: float = 0.0, imu: ImuModel | None = None, seed: int = 0,
                  baseline_m: float = 0.11, normals: bool = True, t0_ns: int = 0) -> list[FrameObservation]:
    """FrameObservations of ``world`` seen along ``path`` at ``fps`` (ground-truth poses, positions and depths)."""
    rng = np.random.default_rng(seed)
    times = t0_ns + np.round(np.arange(frames) * 1e9 / fps).astype(np.int64)
    samples = imu_samples(path, int(times[0]) - 200_000_000, int(times[-1]), imu, rng) if imu else None
    observations = []
    for i, t_ns in enumerate(times):
        T = path(t_ns * 1e-9)
        mask, uv, depth = project(world, T, camera)
        if pixel_noise_px > 0:
            uv = uv + rng.normal(0, pixel_noise_px, uv.shape)
        frame_imu = (samples.between(int(times[i - 1]) if i else int(times[0]) - 200_000_000, int(t_ns))
                     if samples is not None else ImuSamples.empty())
        observations.append(FrameObservation(
            index=i, t_ns=int(t_ns), image_size=(camera.width, camera.height), point_ids=world.ids[mask],
            uv=uv, positions_xyz=world.positions_xyz[mask], normals_xyz=world.normals_xyz[mask] if normals else None,
            depth_m=depth, T_world_cam=T, imu=frame_imu, baseline_m=baseline_m))
    return observations


def id_frame(index: int, ids, *, fps: float = 20.0, depth=None, baseline_m: float = 0.11,
             image_size=(752, 480)) -> FrameObservation:
    """A frame that only lists tracked point ids (pixels on a grid, optional depths): for the id-count rules."""
    ids = np.asarray(ids, dtype=np.int64)
    k = np.arange(len(ids))
    uv = np.column_stack([(k * 37) % image_size[0], (k * 23) % image_size[1]]).astype(float)
    return FrameObservation(index=index, t_ns=int(round(index * 1e9 / fps)), image_size=image_size,
                            point_ids=ids, uv=uv, depth_m=None if depth is None else np.asarray(depth, float),
                            baseline_m=baseline_m)


def rotate_about(axis, degrees: float) -> np.ndarray:
    """``(3, 3)`` rotation by ``degrees`` about ``axis``."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return so3_exp(np.radians(degrees) * axis)
