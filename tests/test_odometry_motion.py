"""Known answers of the odometry's motion estimates: rigid 3D-3D motion, essential-matrix inliers, PnP, gravity."""
from __future__ import annotations

import numpy as np
import pytest

from keyshot_torch.errors import InputError, ShapeError
from keyshot_torch.geometry import so3_exp, so3_log
from keyshot_torch.odometry.backend import gravity_aligned_rotation
from keyshot_torch.odometry.motion import essential_inliers, pnp_pose, rigid_motion_ransac, rigid_transform

K = np.array([[458.0, 0.0, 376.0], [0.0, 457.0, 240.0], [0.0, 0.0, 1.0]])
R_TRUE = so3_exp(np.array([0.05, -0.2, 0.1]))
T_TRUE = np.array([0.3, -0.1, 0.25])


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """The angle of ``Ra^T Rb``: the norm of its log, exact to ~1e-15 rad at any angle.

    Not ``arccos((trace - 1) / 2)``: near 0 that turns a rounding of 1e-16 in the trace into 1e-8 rad.
    """
    return float(np.degrees(np.linalg.norm(so3_log(Ra.T @ Rb))))


def _vector_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """The angle between two vectors from ``atan2(|a x b|, a . b)``, exact near 0 (arccos of the dot is not)."""
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), np.dot(a, b))))


def _scene(rng: np.random.Generator, n: int) -> np.ndarray:
    """Points 2-8 m in front of a camera, spread over its view."""
    z = rng.uniform(2.0, 8.0, n)
    return np.column_stack([rng.uniform(-0.6, 0.6, n) * z, rng.uniform(-0.4, 0.4, n) * z, z])


def _project(points: np.ndarray) -> np.ndarray:
    uvw = points @ K.T
    return uvw[:, :2] / uvw[:, 2:]


def test_rigid_transform_is_exact_without_noise_and_always_a_rotation():
    rng = np.random.default_rng(1)
    source = _scene(rng, 20)
    R, t = rigid_transform(source, source @ R_TRUE.T + T_TRUE)
    assert _angle_deg(R, R_TRUE) < 1e-9 and np.allclose(t, T_TRUE, atol=1e-9)
    # A mirrored target is not reachable by a rotation: the fit stays a proper rotation.
    R, _ = rigid_transform(source, source * np.array([-1.0, 1.0, 1.0]))
    assert np.isclose(np.linalg.det(R), 1.0)
    with pytest.raises(ShapeError):
        rigid_transform(source[:2], source[:2])


def test_rigid_motion_ransac_recovers_motion_from_noisy_pairs_with_outliers():
    rng = np.random.default_rng(2)
    n = 300
    source = _scene(rng, n)
    target = source @ R_TRUE.T + T_TRUE + rng.normal(0, 0.005, (n, 3))
    outliers = rng.random(n) < 0.3
    target[outliers] += rng.uniform(-1.0, 1.0, (int(outliers.sum()), 3))
    motion = rigid_motion_ransac(source, target, 0.02, np.random.default_rng(0), iterations=300)
    assert motion is not None
    assert _angle_deg(motion.R, R_TRUE) < 0.1
    assert np.linalg.norm(motion.t - T_TRUE) < 0.005
    gross = np.linalg.norm(target - (source @ R_TRUE.T + T_TRUE), axis=1) > 0.05
    assert not (motion.inliers & gross).any()
    assert motion.inliers[~outliers].mean() > 0.97
    # The same seed gives the same answer.
    again = rigid_motion_ransac(source, target, 0.02, np.random.default_rng(0), iterations=300)
    assert np.array_equal(again.R, motion.R) and np.array_equal(again.inliers, motion.inliers)


def test_rigid_motion_ransac_gives_none_when_too_few_agree():
    rng = np.random.default_rng(3)
    source = _scene(rng, 30)
    target = rng.uniform(-5, 5, (30, 3))  # no common motion
    assert rigid_motion_ransac(source, target, 0.01, rng, min_inliers=10) is None
    assert rigid_motion_ransac(source[:2], target[:2], 0.01, rng) is None


def test_essential_inliers_reject_points_off_the_epipolar_lines():
    rng = np.random.default_rng(4)
    n = 200
    points_a = _scene(rng, n)
    points_b = points_a @ R_TRUE.T + T_TRUE
    a = points_a[:, :2] / points_a[:, 2:]
    b = points_b[:, :2] / points_b[:, 2:] + rng.normal(0, 0.3 / K[0, 0], (n, 2))
    outliers = rng.random(n) < 0.25
    b[outliers] += rng.uniform(0.03, 0.08, (int(outliers.sum()), 2)) * rng.choice([-1, 1], (int(outliers.sum()), 2))
    inliers = essential_inliers(a, b, threshold=1.0 / K[0, 0])
    assert inliers[~outliers].mean() > 0.95
    assert inliers[outliers].mean() < 0.1
    assert not essential_inliers(a[:4], b[:4], 1e-3).any()


def test_pnp_recovers_the_camera_pose_from_noisy_projections_with_outliers():
    rng = np.random.default_rng(5)
    n = 150
    points_ref = _scene(rng, n)
    uv = _project(points_ref @ R_TRUE.T + T_TRUE) + rng.normal(0, 0.5, (n, 2))
    outliers = rng.random(n) < 0.2
    uv[outliers] += rng.uniform(20, 60, (int(outliers.sum()), 2))
    result = pnp_pose(points_ref, uv, K, reprojection_px=2.0)
    assert result is not None
    assert _angle_deg(result.T_cam_ref[:3, :3], R_TRUE) < 0.2
    assert np.linalg.norm(result.T_cam_ref[:3, 3] - T_TRUE) < 0.02
    assert not (result.inliers & outliers).any() and result.inliers[~outliers].mean() > 0.9
    assert pnp_pose(points_ref[:5], uv[:5], K, 2.0) is None
    with pytest.raises(ShapeError):
        pnp_pose(points_ref, uv[:10], K, 2.0)


def test_gravity_alignment_puts_the_measured_up_on_world_z():
    R_world_body = so3_exp(np.array([0.2, -0.15, 0.7]))
    up_body = R_world_body.T @ np.array([0.0, 0.0, 9.81])  # specific force of a still IMU
    R_body_imu = so3_exp(np.array([0.0, 0.0, np.pi / 2]))
    accel_imu = np.tile(R_body_imu.T @ up_body, (20, 1)) + np.random.default_rng(6).normal(0, 0.01, (20, 3))
    R = gravity_aligned_rotation(accel_imu, R_body_imu)
    assert np.isclose(np.linalg.det(R), 1.0)
    assert _vector_angle_deg(R @ up_body, np.array([0.0, 0.0, 1.0])) < 0.2
    # Roll and pitch match the true rotation's (yaw is free): the true and estimated z axes agree.
    assert _vector_angle_deg(R[2], R_world_body[2]) < 0.2
    with pytest.raises(InputError):
        gravity_aligned_rotation(np.zeros((0, 3)))
