"""ATE / RPE on synthetic trajectories with known answers: association rules, alignments, metrics, errors."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

from keyshot_torch.errors import InputError, ShapeError
from keyshot_torch.evaluation.ate import (
    ErrorStats,
    align_estimate,
    align_position_yaw,
    align_umeyama,
    associate,
    ate,
    ate_by_index,
    rpe,
    transform_trajectory,
)
from keyshot_torch.evaluation.plots import plot_trajectories
from keyshot_torch.geometry import quat_wxyz_from_matrix, so3_exp
from keyshot_torch.sources.trajectory_io import read_trajectory, write_kitti
from keyshot_torch.types import Trajectory

T0_NS = 1_311_868_164_000_000_000


def curve(n: int = 40, seed: int = 0) -> Trajectory:
    """A 3D loop with random orientations, 20 Hz."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 2 * np.pi, n)
    positions = np.stack([2.0 * np.cos(s), 1.5 * np.sin(s), 0.3 * np.sin(2 * s)], axis=1)
    positions += rng.normal(scale=0.05, size=positions.shape)
    rotations = np.array([so3_exp(rng.normal(size=3)) for _ in range(n)])
    return Trajectory(T0_NS + np.arange(n, dtype=np.int64) * 50_000_000, positions, quat_wxyz_from_matrix(rotations))


def times(ms: list[float], t0_ns: int = T0_NS) -> Trajectory:
    n = len(ms)
    return Trajectory(np.array([t0_ns + round(m * 1e6) for m in ms], np.int64), np.zeros((n, 3)),
                      np.tile([1.0, 0, 0, 0], (n, 1)))


def rotation_z(angle: float) -> np.ndarray:
    return so3_exp(np.array([0.0, 0.0, angle]))


# ------------------------------------------------------------------------------------------ association

def test_associate_nearest_from_the_shorter_trajectory_ties_to_earlier_not_one_to_one():
    # Times from 0, so that the 5 ms differences are exact in float seconds (evo's arithmetic, see associate).
    ref = times([0, 10, 20, 30, 40], t0_ns=0)
    est = times([5, 16, 17, 100], t0_ns=0)  # fewer poses: each finds its nearest reference pose
    ref_index, est_index = associate(ref, est, max_diff_s=0.01)
    # 5 ms is 5 ms from both 0 and 10: the earlier wins; 16 and 17 share 20; 100 is 60 ms from 40: dropped.
    np.testing.assert_array_equal(ref_index, [0, 2, 2])
    np.testing.assert_array_equal(est_index, [0, 1, 2])
    assert ref_index.dtype == est_index.dtype == np.int64


def test_associate_from_the_reference_when_the_estimate_is_longer():
    ref = times([0, 48])
    est = times(list(range(0, 61, 10)))
    ref_index, est_index = associate(ref, est, max_diff_s=0.005)
    np.testing.assert_array_equal(ref_index, [0, 1])
    np.testing.assert_array_equal(est_index, [0, 5])
    ref_index, est_index = associate(ref, est, max_diff_s=0.001)  # 48 is 2 ms from 50
    np.testing.assert_array_equal(ref_index, [0])


def test_associate_offset_is_added_to_the_estimate_times():
    ref = curve(20)
    shifted = Trajectory(ref.t_ns + 200_000_000, ref.positions_xyz, ref.orientations_quat_wxyz)
    ref_index, est_index = associate(ref, shifted, max_diff_s=0.01, offset_s=-0.2)
    np.testing.assert_array_equal(ref_index, np.arange(20))
    np.testing.assert_array_equal(est_index, np.arange(20))
    ref_index, est_index = associate(ref, shifted, max_diff_s=0.01)  # 4 frames apart: 16 pairs, shifted
    np.testing.assert_array_equal(ref_index, np.arange(4, 20))
    np.testing.assert_array_equal(est_index, np.arange(0, 16))


def test_associate_no_overlap_names_both_spans():
    ref = times([0, 1000])
    est = times([5000, 6000])
    with pytest.raises(InputError, match=r"do not overlap.*ref spans \[1311868164\.000000, 1311868165\.000000\].*"
                                         r"est spans \[1311868169\.000000, 1311868170\.000000\]"):
        associate(ref, est)
    with pytest.raises(InputError, match="no pair of timestamps"):
        associate(times([0, 100, 200]), times([50, 150]), max_diff_s=0.01)


# ------------------------------------------------------------------------------------------- alignment

def test_umeyama_recovers_a_known_similarity_and_always_a_proper_rotation():
    rng = np.random.default_rng(1)
    source = rng.normal(size=(30, 3))
    R = so3_exp(np.array([0.3, -1.1, 0.7]))
    t = np.array([1.0, -2.0, 0.5])
    target = 0.4 * source @ R.T + t
    R_fit, t_fit, s_fit = align_umeyama(source, target, with_scale=True)
    np.testing.assert_allclose(R_fit, R, atol=1e-12)
    np.testing.assert_allclose(t_fit, t, atol=1e-12)
    assert s_fit == pytest.approx(0.4, abs=1e-12)
    assert align_umeyama(source, target, with_scale=False)[2] == 1.0
    mirrored = source * np.array([1.0, 1.0, -1.0])
    R_fit, _, _ = align_umeyama(source, mirrored, with_scale=False)
    assert np.linalg.det(R_fit) == pytest.approx(1.0)


def test_position_yaw_recovers_yaw_and_translation_exactly_but_not_roll():
    ref = curve()
    R = rotation_z(0.8)
    t = np.array([0.5, -1.0, 0.3])
    est = transform_trajectory(ref, R.T, -R.T @ t)  # so that ref = R est + t
    R_fit, t_fit, s_fit = align_position_yaw(est.positions_xyz, ref.positions_xyz)
    np.testing.assert_allclose(R_fit, R, atol=1e-12)
    np.testing.assert_allclose(t_fit, t, atol=1e-12)
    assert s_fit == 1.0
    assert ate(ref, est, align="posyaw").rmse < 1e-12

    rolled = transform_trajectory(ref, so3_exp(np.array([0.2, 0.0, 0.0])), np.zeros(3))
    assert ate(ref, rolled, align="posyaw").rmse > 0.01
    assert ate(ref, rolled, align="se3").rmse < 1e-12


# ----------------------------------------------------------------------------------------------- ATE

def test_ate_of_a_rigidly_moved_copy_is_zero_after_se3_and_the_offset_without_alignment():
    ref = curve()
    R = so3_exp(np.array([0.4, 0.2, -0.9]))
    moved = transform_trajectory(ref, R, np.array([3.0, -1.0, 2.0]))
    result = ate(ref, moved, align="se3")
    assert result.rmse < 1e-12 and result.max < 1e-12
    assert result.count == len(ref) and result.scale == 1.0 and result.alignment == "se3"
    np.testing.assert_array_equal(result.t_ns, ref.t_ns)

    offset = np.array([0.3, 0.0, -0.4])
    shifted = transform_trajectory(ref, np.eye(3), offset)
    plain = ate(ref, shifted, align="none")
    np.testing.assert_allclose(plain.errors, 0.5, atol=1e-12)
    assert plain.rmse == pytest.approx(0.5) and plain.std == pytest.approx(0.0, abs=1e-12)
    assert ate(ref, shifted, align="se3").rmse < 1e-12


def test_ate_of_a_scaled_copy_is_zero_only_with_sim3_whose_scale_undoes_the_factor():
    ref = curve()
    scaled = transform_trajectory(ref, np.eye(3), np.zeros(3), s=2.5)
    assert ate(ref, scaled, align="se3").rmse > 0.5
    result = ate(ref, scaled, align="sim3")
    assert result.rmse < 1e-12
    assert result.scale == pytest.approx(1 / 2.5, abs=1e-12)  # the factor applied to the estimate, as evo
    assert result.to_dict()["scale"] == result.scale


def test_error_stats_are_evo_statistics_and_to_dict_has_exactly_the_scalar_keys():
    stats = ErrorStats.from_errors(np.array([1.0, 2.0, 3.0, 6.0]), np.arange(4), 1.0, "none")
    assert (stats.rmse, stats.mean, stats.median, stats.min, stats.max, stats.count) == \
        (pytest.approx(np.sqrt(12.5)), 3.0, 2.5, 1.0, 6.0, 4)
    assert stats.std == pytest.approx(np.sqrt(3.5))  # population std: mean of squared deviations 14/4
    assert stats.sse == 50.0
    assert list(stats.to_dict()) == ["rmse", "mean", "median", "std", "min", "max", "sse", "count", "scale",
                                     "alignment"]


def test_ate_by_index_and_kitti_files_match_by_index(tmp_path):
    ref = curve(30)
    est = transform_trajectory(curve(30, seed=5), rotation_z(0.3), np.array([1.0, 2.0, 0.0]))
    by_index = ate_by_index(ref.poses, est.poses, align="se3")
    timed = ate(ref, est, align="se3")
    assert by_index.rmse == pytest.approx(timed.rmse, rel=1e-12) and by_index.count == 30
    np.testing.assert_array_equal(by_index.t_ns, np.arange(30))
    write_kitti(tmp_path / "ref.txt", ref.poses)
    write_kitti(tmp_path / "est.txt", est.poses)
    from_files = ate(read_trajectory(tmp_path / "ref.txt"), read_trajectory(tmp_path / "est.txt"))
    assert from_files.rmse == pytest.approx(by_index.rmse, rel=1e-9) and from_files.count == 30
    with pytest.raises(InputError, match="counts must be equal"):
        ate_by_index(ref.poses, est.poses[:-1])
    with pytest.raises(ShapeError, match=r"ref_poses: expected shape \(N, 4, 4\)"):
        ate_by_index(ref.poses[:, :3], est.poses)


# ----------------------------------------------------------------------------------------------- RPE

def test_rpe_of_a_rigid_copy_is_zero_and_of_a_scaled_copy_is_the_length_error():
    ref = curve()
    moved = transform_trajectory(ref, so3_exp(np.array([1.0, 0.5, 0.0])), np.array([4.0, 0.0, 1.0]))
    assert rpe(ref, moved, delta=1).max < 1e-12

    scaled = transform_trajectory(ref, np.eye(3), np.zeros(3), s=1.5)
    result = rpe(ref, scaled, delta=3)
    i = np.arange(0, len(ref), 3)
    expected = 0.5 * np.linalg.norm(ref.positions_xyz[i[1:]] - ref.positions_xyz[i[:-1]], axis=1)
    np.testing.assert_allclose(result.errors, expected, atol=1e-12)
    np.testing.assert_array_equal(result.t_ns, ref.t_ns[i[1:]])  # the time of each pair's second pose
    sim3 = rpe(ref, scaled, delta=3, align="sim3")
    assert sim3.max < 1e-12 and sim3.scale == pytest.approx(1 / 1.5)


def test_rpe_per_metre_pairs_by_travelled_distance_along_the_reference_or_the_estimate():
    n = 41
    line = Trajectory(T0_NS + np.arange(n, dtype=np.int64) * 50_000_000,
                      np.stack([0.1 * np.arange(n), np.zeros(n), np.zeros(n)], axis=1), np.tile([1.0, 0, 0, 0], (n, 1)))
    doubled = transform_trajectory(line, np.eye(3), np.zeros(3), s=2.0)
    along_ref = rpe(line, doubled, delta=0.35, unit="m")
    np.testing.assert_array_equal(along_ref.t_ns, line.t_ns[4::4])  # 0.4 m is the first sum >= 0.35 m
    np.testing.assert_allclose(along_ref.errors, 0.4, atol=1e-12)
    along_est = rpe(line, doubled, delta=0.35, unit="m", pairs_from="est")  # 0.2 m steps: every 2nd pose
    np.testing.assert_array_equal(along_est.t_ns, line.t_ns[2::2])
    np.testing.assert_allclose(along_est.errors, 0.2, atol=1e-12)


# --------------------------------------------------------------------------------------- bad input, purity

def test_inputs_are_not_modified():
    ref, est = curve(), transform_trajectory(curve(seed=3), rotation_z(0.5), np.ones(3), s=0.7)
    before = [a.copy() for traj in (ref, est) for a in (traj.t_ns, traj.positions_xyz, traj.orientations_quat_wxyz)]
    for align in ("none", "se3", "sim3", "posyaw"):
        ate(ref, est, align=align)
        rpe(ref, est, delta=2, align=align)
        rpe(ref, est, delta=0.5, unit="m", align=align)
        align_estimate(ref, est, align=align)
    associate(ref, est)
    source, target = est.positions_xyz.copy(), ref.positions_xyz.copy()
    align_umeyama(est.positions_xyz, ref.positions_xyz, with_scale=True)
    align_position_yaw(est.positions_xyz, ref.positions_xyz)
    after = [a for traj in (ref, est) for a in (traj.t_ns, traj.positions_xyz, traj.orientations_quat_wxyz)]
    for a, b in zip(before, after):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(source, est.positions_xyz)
    np.testing.assert_array_equal(target, ref.positions_xyz)


def test_nan_rows_are_named():
    ref = curve()
    positions = ref.positions_xyz.copy()
    positions[7, 1] = np.nan
    bad = Trajectory(ref.t_ns, positions, ref.orientations_quat_wxyz)
    with pytest.raises(ShapeError, match=r"est\.positions_xyz: row 7 .*not finite"):
        ate(ref, bad)
    with pytest.raises(ShapeError, match=r"ref\.positions_xyz: row 7 "):
        rpe(bad, ref)


def test_too_few_poses_and_degenerate_positions_are_input_errors():
    ref = curve()
    two = Trajectory(ref.t_ns[:2], ref.positions_xyz[:2], ref.orientations_quat_wxyz[:2])
    with pytest.raises(InputError, match="2 associated poses: alignment 'se3' needs at least 3"):
        ate(ref, two, align="se3")
    with pytest.raises(InputError, match="needs at least 3"):
        ate(ref, two, align="sim3")
    assert ate(two, two, align="posyaw").rmse < 1e-12
    with pytest.raises(InputError, match="'posyaw' needs at least 2"):
        ate(ref, Trajectory(ref.t_ns[:1], ref.positions_xyz[:1], ref.orientations_quat_wxyz[:1]), align="posyaw")

    n = 10
    line = Trajectory(ref.t_ns[:n], np.outer(np.arange(n), [1.0, 2.0, 0.5]), ref.orientations_quat_wxyz[:n])
    with pytest.raises(InputError, match="collinear"):
        ate(line, line, align="se3")
    still = Trajectory(ref.t_ns[:n], np.ones((n, 3)), ref.orientations_quat_wxyz[:n])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the degeneracy is an InputError, not a 0 / 0 warning first
        with pytest.raises(InputError, match="coincident"):
            ate(line, still, align="sim3")  # the estimate (the source) stands still
    assert ate(line, transform_trajectory(line, rotation_z(1.0), np.ones(3)), align="posyaw").rmse < 1e-12
    vertical = Trajectory(ref.t_ns[:n], np.outer(np.arange(n), [0.0, 0.0, 1.0]), ref.orientations_quat_wxyz[:n])
    with pytest.raises(InputError, match="no x-y extent"):
        ate(vertical, vertical, align="posyaw")


def test_bad_arguments_are_input_errors():
    ref = curve()
    with pytest.raises(InputError, match="align='sE3': expected one of none, se3, sim3, posyaw"):
        ate(ref, ref, align="sE3")
    with pytest.raises(InputError, match="delta=0 frames"):
        rpe(ref, ref, delta=0)
    with pytest.raises(InputError, match="delta=1.5 frames"):
        rpe(ref, ref, delta=1.5)
    with pytest.raises(InputError, match="unit='s'"):
        rpe(ref, ref, unit="s")
    with pytest.raises(InputError, match="gives no pose pair"):
        rpe(ref, ref, delta=100.0, unit="m")
    with pytest.raises(ShapeError, match="expected the same shape"):
        align_umeyama(np.zeros((5, 3)), np.zeros((4, 3)), with_scale=False)


# ----------------------------------------------------------------------------------------------- plots

def test_plot_is_written_atomically_as_png(tmp_path):
    ref = curve()
    est = transform_trajectory(curve(seed=2), rotation_z(0.4), np.ones(3))
    result = ate(ref, est, align="se3")
    path = plot_trajectories(ref, align_estimate(ref, est, "se3"), result, tmp_path / "ate.png")
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    assert (width, height) == (1200, 500)
    assert [p.name for p in tmp_path.iterdir()] == ["ate.png"]
    with pytest.raises(InputError, match="does not exist"):
        plot_trajectories(ref, est, result, tmp_path / "missing" / "ate.png")
