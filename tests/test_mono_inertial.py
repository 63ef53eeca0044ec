"""Mono-inertial odometry: the two-view and visual-inertial initialisations and a short run, on a known world.

The world (tests/mono_world.py) is a smooth flight inside a box of points, its IMU derived from the trajectory
with EuRoC's white noise and constant biases (accelerometer 0.04-0.06 m/s^2, gyroscope 2-3 mrad/s), and a front
end projecting the points with 0.5 px noise. Tolerances are set from what was measured (stated per test), with
a margin of several times over it; they are far above floating-point differences.
"""
from __future__ import annotations

import numpy as np
import pytest

from keyshot_torch.errors import InputError
from keyshot_torch.evaluation.ate import ate
from keyshot_torch.geometry import so3_exp, so3_log, umeyama
from keyshot_torch.odometry.config import OdometryConfig
from keyshot_torch.odometry.mono_init import triangulate_views, two_view_initialisation
from keyshot_torch.odometry.mono_vo import MonoInertialOdometry
from keyshot_torch.odometry.vi_init import initialise_inertial
from keyshot_torch.selectors import make_selector, sensor_params
from keyshot_torch.stream import drive
from keyshot_torch.types import Trajectory
from mono_world import CAMERA, GYRO_BIAS, T_BODY_CAM, mono_world

CONFIG = OdometryConfig(mode="mono-inertial")


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1.0, 1.0))))


def _odometry(world, selector="orbslam3", config=CONFIG):
    selector = make_selector(selector, sensor_params(selector, None, stereo=False, imu=True))
    return MonoInertialOdometry(CAMERA, selector, config, imu=world.imu_model, front_end=world.front_end)


@pytest.mark.parametrize("seed", [0, 1])
def test_inertial_initialisation_recovers_scale_gravity_and_gyro_bias(seed):
    """Key-frames every 0.25 s over 3 s of the flight, poses exact up to a scale of 0.3 in the first camera's
    frame, the accelerometer bias estimated. Measured (seeds 0, 1): scale 0.3 % and 1.3 % off, gravity 0.4 deg,
    gyroscope bias within 0.4 mrad/s, velocities within 1.5 cm/s."""
    world = mono_world(seconds=4.0, seed=seed)
    t_ns = world.t_ns[5:65:5]
    T_world_cam = world.true_body_poses(t_ns) @ T_BODY_CAM
    T_visual_cam = np.linalg.inv(T_world_cam[0]) @ T_world_cam
    T_visual_cam[:, :3, 3] *= 0.3
    blocks = [world.imu.between(int(a), int(b)) for a, b in zip(t_ns[:-1], t_ns[1:])]
    result = initialise_inertial(t_ns, T_visual_cam, blocks, world.imu_model, T_BODY_CAM, CONFIG)
    assert not isinstance(result, str), result
    assert abs(result.scale * 0.3 - 1.0) < 0.03
    gravity_visual_true = T_world_cam[0][:3, :3].T @ np.array([0.0, 0.0, -1.0])
    gravity_visual = result.R_world_visual.T @ np.array([0.0, 0.0, -1.0])
    assert _angle_deg(gravity_visual, gravity_visual_true) < 1.5
    assert np.abs(result.bias[3:] - GYRO_BIAS).max() < 1.5e-3
    velocities_true = world.trajectory.velocity(t_ns) @ np.eye(3)
    R_world = result.R_world_visual @ T_world_cam[0][:3, :3].T  # estimated world <- true world (a yaw)
    assert np.abs(velocities_true @ R_world.T - result.velocities).max() < 0.05


def test_inertial_initialisation_needs_three_keyframes_and_a_positive_scale():
    world = mono_world(seconds=1.0)
    t_ns = world.t_ns[[2, 10]]
    poses = np.tile(np.eye(4), (2, 1, 1))
    assert "need 3" in initialise_inertial(t_ns, poses, [world.imu.between(*t_ns)], world.imu_model, T_BODY_CAM,
                                           CONFIG)
    t_ns = world.t_ns[[2, 8, 14]]
    still = np.tile(np.eye(4), (3, 1, 1))  # no motion at all: no scale to find
    blocks = [world.imu.between(int(a), int(b)) for a, b in zip(t_ns[:-1], t_ns[1:])]
    reason = initialise_inertial(t_ns, still, blocks, world.imu_model, T_BODY_CAM, CONFIG)
    assert isinstance(reason, str) and "scale" in reason


def test_two_view_initialisation_finds_the_motion_up_to_scale_or_says_why():
    """Frames 5 and 25 (1 s apart). Measured on seeds 0-2 over four frame pairs: translation direction within
    0.15-1.0 deg, rotation within 0.03-0.13 deg, one pair of seed 0 off by 4.4 deg in rotation (a small
    baseline trading rotation for translation), which the gyroscope check refuses."""
    world = mono_world(seconds=3.0, seed=2)
    ids0, uv0 = world.front_end.track(world.frames[5])
    ids1, uv1 = world.front_end.track(world.frames[25])
    T_world_cam = world.true_body_poses(world.t_ns[[5, 25]]) @ T_BODY_CAM
    T_true = np.linalg.inv(T_world_cam[1]) @ T_world_cam[0]
    found = two_view_initialisation(ids0, uv0, ids1, uv1, CAMERA.K, CONFIG, T_true[:3, :3])
    assert not isinstance(found, str), found
    assert _angle_deg(found.T_cur_ref[:3, 3], T_true[:3, 3]) < 3.0
    assert np.degrees(np.linalg.norm(so3_log(found.T_cur_ref[:3, :3] @ T_true[:3, :3].T))) < 0.5
    assert abs(np.median(found.points_ref[:, 2]) - 1.0) < 1e-9
    wrong_gyro = so3_exp(np.array([0.0, 0.1, 0.0])) @ T_true[:3, :3]  # 5.7 deg off
    refused = two_view_initialisation(ids0, uv0, ids1, uv1, CAMERA.K, CONFIG, wrong_gyro)
    assert isinstance(refused, str) and "gyroscope" in refused
    same = two_view_initialisation(ids0, uv0, ids0, uv0 + 0.1, CAMERA.K, CONFIG)
    assert isinstance(same, str) and "image motion" in same
    few = two_view_initialisation(ids0[:30], uv0[:30], ids1, uv1, CAMERA.K, CONFIG)
    assert isinstance(few, str) and "need 100" in few


def test_triangulation_rejects_views_without_parallax():
    X = np.array([0.3, -0.2, 4.0])
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[1, 0, 3], poses[2, 0, 3] = -0.2, -0.4  # the camera moves along +x: T_cam_world translations
    uv = np.array([CAMERA.K @ (X + p[:3, 3]) for p in poses])
    uv = uv[:, :2] / uv[:, 2:]
    assert np.allclose(triangulate_views(poses, uv, CAMERA.K, 1.0, 1.0), X, atol=1e-6)
    assert np.isnan(triangulate_views(poses[:1].repeat(2, axis=0), uv[[0, 0]], CAMERA.K, 1.0, 1.0)).all()
    far = triangulate_views(poses, np.stack([uv, uv + [[0.0, 0.0], [0.0, 0.0], [0.0, 30.0]]]), CAMERA.K, 1.0, 1.0)
    assert np.allclose(far[0], X, atol=1e-6) and np.isnan(far[1]).all()  # 30 px off in one view: refused


def _scale_error(result, world) -> float:
    _, _, scale, _ = umeyama(result.T_world_body[:, :3, 3], world.true_body_poses(result.t_ns)[:, :3, 3],
                             with_scale=True)
    return abs(scale - 1.0)


def test_run_with_a_static_start_initialises_late_then_tracks():
    """1 s hovering, then 6 s of flight (the ORB-SLAM3 imu_monocular rules). Measured: initialised at 1.3 s
    after 25 failed attempts, the inertial initialisation at 3.75 s, Sim(3) ATE 9 mm, scale error 3.3 % (the
    first inertial initialisation holds the accelerometer bias, here 0.04-0.06 m/s^2, at zero; the refinement
    5 s later is past the end), no tracking failure."""
    world = mono_world(seconds=7.0, seed=0, static_s=1.0)
    result = _odometry(world).run(world.frames)
    start = result.initialisation
    assert start["seconds"] >= 1.0 and start["failed_attempts"] >= 15
    assert start["frames"] == start["frame_index"] + 1
    assert start["inertial"] is not None and start["inertial"]["refinements"] == []
    assert result.failures == []
    assert result.map_stats["keyframes_alive"] >= 3
    ref = Trajectory.from_poses(world.t_ns, world.true_body_poses(world.t_ns))
    assert ate(ref, result.trajectory, "sim3").rmse < 0.03
    assert _scale_error(result, world) < 0.08
    up = result.T_world_body[-1, :3, :3].T @ np.array([0.0, 0.0, 1.0])  # gravity-aligned world: z is up
    up_true = world.true_body_poses(result.t_ns[-1:])[0, :3, :3].T @ np.array([0.0, 0.0, 1.0])
    assert _angle_deg(up, up_true) < 2.0


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_the_inertial_refinement_brings_the_scale_within_two_percent(seed):
    """11 s (1 s hovering): the refinement 5 s after the inertial initialisation estimates the accelerometer
    bias. Measured (with ORB-SLAM3's inertial culling conditions): scale error 0.47 % (seed 0) and 0.37 % (seed 1)."""
    world = mono_world(seconds=11.0, seed=seed, static_s=1.0)
    result = _odometry(world).run(world.frames)
    assert len(result.initialisation["inertial"]["refinements"]) == 1
    assert result.failures == []
    assert _scale_error(result, world) < 0.02
    ref = Trajectory.from_poses(world.t_ns, world.true_body_poses(world.t_ns))
    assert ate(ref, result.trajectory, "se3").rmse < 0.04


def test_geometric_selector_runs_on_the_monocular_map_normals():
    """The geometric method reads map-point positions and normals from the odometry's monocular map."""
    world = mono_world(seconds=4.0, seed=1)
    odometry = _odometry(world, "geometric")
    seen = []
    drive(world.frames, odometry, each=lambda item, outputs: seen.extend(outputs))
    result = odometry.result()
    posed = [obs for obs in seen if obs.T_world_cam is not None]
    assert len(posed) >= 0.5 * len(seen) and result.frames >= len(posed)
    with_normals = [np.isfinite(obs.normals_xyz).all(axis=1).mean() for obs in posed[10:]]
    assert np.median(with_normals) > 0.3  # the box's walls: most tracked map points have a plane fit
    last = posed[-1]
    ok = np.isfinite(last.normals_xyz).all(axis=1)
    # The box's normals are the world axes: the fitted ones must be close to one of them.
    assert np.median(np.abs(last.normals_xyz[ok]).max(axis=1)) > 0.95
    counts = last.map_counts
    assert counts.tracked.sum() > 0 and counts.keyframes_in_map >= 2  # counted before the last key-frames


def test_a_camera_that_never_moves_never_initialises_and_says_so():
    world = mono_world(seconds=2.0, still=True)
    odometry = _odometry(world)
    with pytest.raises(InputError, match="never initialised: .* 40 frames .*image motion"):
        odometry.run(world.frames)


def test_mono_inertial_needs_an_imu_and_refuses_frames_out_of_order():
    world = mono_world(seconds=1.0)
    selector = make_selector("interval", {"every_frames": 5})
    with pytest.raises(InputError, match="needs the IMU"):
        MonoInertialOdometry(CAMERA, selector, CONFIG, imu=None)
    odometry = _odometry(world)
    odometry.process(world.frames[3])
    with pytest.raises(InputError, match="does not follow"):
        odometry.process(world.frames[2])


def test_config_refuses_mono_inertial_without_the_bundle_adjustment():
    with pytest.raises(InputError, match="mono-inertial"):
        OdometryConfig(mode="mono-inertial", back_end="closed-form")
    with pytest.raises(InputError, match="init_min_points"):
        OdometryConfig(mode="mono-inertial", init_min_points=500)

