import warnings

import numpy as np
import pytest

from keyshot_torch.errors import ShapeError
from keyshot_torch.geometry import (
    balance_distance,
    cell_counts,
    grid_cells,
    interpolate_pose,
    look_at,
    quat_wxyz_from_matrix,
    quat_wxyz_to_matrix,
    slerp,
    so3_exp,
    so3_exp_batch,
    so3_log,
    umeyama,
)
from keyshot_torch.types import ImuSamples, Trajectory


def random_rotations(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.stack([so3_exp(v) for v in rng.normal(size=(n, 3)) * 1.5])


def test_quaternion_round_trip_including_near_pi():
    R = np.concatenate([random_rotations(50), so3_exp(np.array([np.pi - 1e-7, 0, 0]))[None],
                        np.diag([1.0, -1.0, -1.0])[None]])
    q = quat_wxyz_from_matrix(R)
    assert np.allclose(np.linalg.norm(q, axis=1), 1)
    assert np.allclose(quat_wxyz_to_matrix(q), R, atol=1e-9)


def test_known_quaternion():
    # 90 degrees about z: w = cos 45, z = sin 45.
    q = np.array([np.sqrt(0.5), 0, 0, np.sqrt(0.5)])
    assert np.allclose(quat_wxyz_to_matrix(q), [[0, -1, 0], [1, 0, 0], [0, 0, 1]])


def test_so3_log_inverts_exp():
    for R in random_rotations(30, seed=1):
        assert np.allclose(so3_exp(so3_log(R)), R, atol=1e-9)
    v = np.array([0.0, np.pi - 1e-4, 0.0])
    assert np.allclose(so3_exp(so3_log(so3_exp(v))), so3_exp(v), atol=1e-6)


def test_so3_log_measures_angles_to_rounding_from_0_to_pi():
    """Rotation errors in tests are measured with ``|so3_log|`` (atan2 of the antisymmetric and the trace part):
    exact to ~1e-15 rad at every angle; ``arccos((trace - 1) / 2)`` turns one rounding of the trace near 0 into
    1e-8 rad."""
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    angles = np.array([1e-12, 1e-9, 1e-6, 1e-3, 0.5, 2.0, 3.0, np.pi - 1e-4, np.pi - 1e-7, np.pi - 1e-9])
    measured = np.array([np.linalg.norm(so3_log(so3_exp(a * axis))) for a in angles])
    np.testing.assert_allclose(measured, angles, rtol=0, atol=1e-13)
    off_by_one_rounding = so3_exp(np.array([4e-16, 0.0, 0.0]))
    assert np.linalg.norm(so3_log(off_by_one_rounding)) < 1e-14


AXIS = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-9, 3e-8, 1e-6, 1e-3, 1.0, 2.5, np.pi - 1e-3, np.pi - 1e-5,
                                   np.pi - 1e-7, np.pi - 1e-9])
def test_so3_log_is_accurate_at_zero_tiny_angles_and_near_pi(angle):
    # arccos of the trace (the former single-matrix log) was off by 7e-6 rad at pi - 1e-5
    R = so3_exp(angle * AXIS)
    np.testing.assert_allclose(so3_log(R), angle * AXIS, rtol=0, atol=1e-14)


def test_so3_log_at_pi_gives_the_axis_either_way():
    for axis in (AXIS, np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, -1.0])):
        w = so3_log(so3_exp(np.pi * axis))
        assert np.linalg.norm(w) == pytest.approx(np.pi, abs=1e-14)
        assert min(np.linalg.norm(w - np.pi * axis), np.linalg.norm(w + np.pi * axis)) < 1e-14
    assert np.allclose(so3_log(np.diag([1.0, -1.0, -1.0])), [np.pi, 0, 0])
    assert np.array_equal(so3_log(np.eye(3)), np.zeros(3))


def test_so3_log_takes_batches_of_any_shape():
    rotvecs = np.random.default_rng(3).normal(size=(2, 5, 3))
    rotvecs *= np.minimum(1.0, 3.0 / np.linalg.norm(rotvecs, axis=-1, keepdims=True))
    logs = so3_log(so3_exp_batch(rotvecs))
    assert logs.shape == (2, 5, 3)
    np.testing.assert_allclose(logs, rotvecs, atol=1e-12)
    assert np.array_equal(logs[1, 2], so3_log(so3_exp_batch(rotvecs[1, 2])))


def test_slerp_follows_the_geodesic_and_broadcasts():
    R0 = so3_exp(np.array([0.2, -0.4, 1.0]))
    R1 = R0 @ so3_exp(2.0 * AXIS)
    assert np.allclose(slerp(R0, R1, 0.0), R0, atol=1e-15) and np.allclose(slerp(R0, R1, 1.0), R1, atol=1e-12)
    np.testing.assert_allclose(slerp(R0, R1, 0.25), R0 @ so3_exp(0.5 * AXIS), atol=1e-12)
    fractions = np.linspace(0, 1, 5)
    path = slerp(R0, R1, fractions)
    assert path.shape == (5, 3, 3)
    np.testing.assert_allclose(path[3], slerp(R0, R1, fractions[3]), atol=1e-15)
    # the short way round, also between rotations 170 degrees apart
    R_far = R0 @ so3_exp(np.radians(170.0) * AXIS)
    np.testing.assert_allclose(slerp(R0, R_far, 0.5), R0 @ so3_exp(np.radians(85.0) * AXIS), atol=1e-12)


def test_interpolate_pose_is_linear_in_translation():
    T0, T1 = np.eye(4), np.eye(4)
    T0[:3, 3], T1[:3, 3] = [1.0, 2.0, 3.0], [3.0, 2.0, -1.0]
    T1[:3, :3] = so3_exp(np.array([0.0, 0.0, 1.0]))
    T = interpolate_pose(T0, T1, 0.5)
    assert np.allclose(T[:3, 3], [2.0, 2.0, 1.0]) and np.allclose(T[3], [0, 0, 0, 1])
    assert np.allclose(T[:3, :3], so3_exp(np.array([0.0, 0.0, 0.5])))
    batch = interpolate_pose(np.stack([T0, T1]), np.stack([T1, T0]), np.array([0.0, 0.0]))
    assert np.array_equal(batch, np.stack([T0, T1]))


def test_umeyama_weighted_and_scaled():
    rng = np.random.default_rng(4)
    source = rng.normal(size=(40, 3))
    R_true, t_true = so3_exp(np.array([0.4, -1.0, 2.0])), np.array([0.5, 1.0, -2.0])
    target = 2.5 * source @ R_true.T + t_true
    R, t, s, d = umeyama(source, target, with_scale=True)
    assert np.allclose(R, R_true, atol=1e-12) and np.allclose(t, t_true, atol=1e-12)
    assert s == pytest.approx(2.5, abs=1e-12) and d.shape == (3,) and d[0] >= d[1] >= d[2] >= 0
    assert umeyama(source, target)[2] == 1.0
    # an outlier with weight 0 has no say; uniform weights equal no weights
    spoiled = target.copy()
    spoiled[0] += 100.0
    weights = np.ones(40)
    weights[0] = 0.0
    R_w, t_w, s_w, _ = umeyama(source, spoiled, weights, with_scale=True)
    assert np.allclose(R_w, R_true, atol=1e-12) and s_w == pytest.approx(2.5, abs=1e-12)
    np.testing.assert_allclose(umeyama(source, target, np.full(40, 3.0))[0], umeyama(source, target)[0],
                               atol=1e-15)
    # collinear points: the second singular value vanishes (the callers' degeneracy test)
    line = np.outer(np.arange(10.0), [1.0, 2.0, 0.5])
    d = umeyama(line, line)[3]
    assert d[1] < 1e-12 * d[0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no 0 / 0 for coincident points: their scale is undefined
        _, _, s, d = umeyama(np.ones((5, 3)), source[:5], with_scale=True)
    assert np.isnan(s) and not d.any()
    with pytest.raises(ShapeError, match="at least 3"):
        umeyama(source[:2], target[:2])
    with pytest.raises(ShapeError, match="weights"):
        umeyama(source, target, -weights)
    with pytest.raises(ShapeError, match="same shape"):
        umeyama(source, target[:5])


def test_balance_grid_cells_counts_and_distance():
    uv = np.array([[10.0, 10.0], [376.0, 240.0], [751.0, 479.0], [-5.0, 500.0], [np.nan, 1.0]])
    cells = grid_cells(uv, (752, 480))
    assert cells.tolist() == [0, 4, 8, 6, -1]
    assert cell_counts(cells).tolist() == [[1, 0, 0], [0, 1, 0], [1, 0, 1]]
    weighted = cell_counts(cells, np.array([1.0, 2.0, 3.0, 4.0, 100.0]))
    assert weighted.tolist() == [[1.0, 0, 0], [0, 2.0, 0], [4.0, 0, 3.0]]
    assert np.isnan(balance_distance(np.zeros((3, 3)))), "an empty grid has no centre of gravity"
    corner = np.zeros((3, 3))
    corner[2, 2] = 5
    assert balance_distance(corner) == pytest.approx(np.sqrt(2))
    assert balance_distance(np.ones((3, 3))) == 0


def test_look_at_points_z_at_target():
    T = look_at([1, 2, 1.5], [4, 2, 1.5])
    assert np.allclose(T[:3, 2], [1, 0, 0]) and np.allclose(T[:3, 1], [0, 0, -1])
    assert np.isclose(np.linalg.det(T[:3, :3]), 1)


def test_trajectory_pose_round_trip_and_shape_checks():
    R = random_rotations(5, seed=2)
    T = np.tile(np.eye(4), (5, 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = np.arange(15).reshape(5, 3)
    traj = Trajectory.from_poses(np.arange(5) * 10, T)
    assert np.allclose(traj.poses, T)
    with pytest.raises(ShapeError, match="positions_xyz"):
        Trajectory(np.arange(3, dtype=np.int64), np.zeros((3, 2)), np.zeros((3, 4)))
    with pytest.raises(ShapeError, match="t_ns: expected dtype int64"):
        Trajectory(np.arange(3, dtype=float), np.zeros((3, 3)), np.zeros((3, 4)))


def test_imu_between_is_half_open():
    imu = ImuSamples(np.array([10, 20, 30, 40], np.int64), np.zeros((4, 3)), np.zeros((4, 3)))
    assert list(imu.between(10, 30).t_ns) == [20, 30]
    assert len(imu.between(40, 50)) == 0
