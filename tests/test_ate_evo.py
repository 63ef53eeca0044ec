"""ATE / RPE against evo itself (the reference implementation) and evo's published fr2/desk figures."""
from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from keyshot_torch.evaluation.ate import associate, ate, rpe, transform_trajectory
from keyshot_torch.geometry import quat_wxyz_from_matrix, so3_exp
from keyshot_torch.sources.trajectory_io import read_tum
from keyshot_torch.types import Trajectory

evo_sync = pytest.importorskip("evo.core.sync", reason="evo (dev dependency, the reference) is not installed")
from evo.core import metrics  # noqa: E402
from evo.core.trajectory import PoseTrajectory3D  # noqa: E402
from evo.tools import file_interface  # noqa: E402

FR2 = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "tum_fr2_desk"
needs_fr2 = pytest.mark.skipif(not FR2.exists(), reason=f"shared data absent: {FR2} (see SOURCES.md)")
STATS = ("rmse", "mean", "median", "std", "min", "max", "sse")


@pytest.fixture(scope="module")
def fr2():
    """Ours (read by our reader) and evo's (read and associated by evo), as in `evo_ape tum GT EST`."""
    gt, orb = FR2 / "fr2_desk_groundtruth.txt", FR2 / "fr2_desk_ORB.txt"
    evo_ref, evo_est = evo_sync.associate_trajectories(file_interface.read_tum_trajectory_file(gt),
                                                       file_interface.read_tum_trajectory_file(orb), max_diff=0.01)
    return read_tum(gt), read_tum(orb), evo_ref, evo_est


def evo_ape(evo_ref, evo_est, align: bool, correct_scale: bool):
    est = copy.deepcopy(evo_est)
    scale = est.align(evo_ref, correct_scale=correct_scale)[2] if align else 1.0
    metric = metrics.APE(metrics.PoseRelation.translation_part)
    metric.process_data((evo_ref, est))
    return metric, scale


def evo_rpe(evo_ref, evo_est, delta, unit, pairs_from_reference):
    metric = metrics.RPE(metrics.PoseRelation.translation_part, delta, unit, 0.1, False, pairs_from_reference)
    metric.process_data((evo_ref, evo_est))
    return metric


def assert_same_stats(ours, metric, scale=1.0):
    expected = metric.get_all_statistics()
    assert ours.count == len(metric.error)
    for key in STATS:
        assert getattr(ours, key) == pytest.approx(float(expected[key]), abs=1e-9), key
    np.testing.assert_allclose(ours.errors, metric.error, rtol=0, atol=1e-9)
    assert ours.scale == pytest.approx(scale, abs=1e-9)


@needs_fr2
def test_fr2_desk_ate_se3_matches_the_published_evo_figures(fr2):
    ref, est, _, _ = fr2
    result = ate(ref, est, align="se3", max_diff_s=0.01)
    assert result.rmse == pytest.approx(0.008119, abs=1e-6)
    assert result.mean == pytest.approx(0.007492, abs=1e-6)
    assert result.median == pytest.approx(0.007415, abs=1e-6)


@needs_fr2
def test_fr2_desk_association_is_evos(fr2):
    ref, est, evo_ref, evo_est = fr2
    ref_index, est_index = associate(ref, est, max_diff_s=0.01)
    assert len(ref_index) == evo_ref.num_poses == 2174
    np.testing.assert_allclose(ref.t_ns[ref_index] / 1e9, evo_ref.timestamps, rtol=0, atol=1e-6)
    np.testing.assert_allclose(est.t_ns[est_index] / 1e9, evo_est.timestamps, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(ref.positions_xyz[ref_index], evo_ref.positions_xyz)


@needs_fr2
@pytest.mark.parametrize("align", ["se3", "sim3", "none"])
def test_fr2_desk_ate_matches_evo(fr2, align):
    ref, est, evo_ref, evo_est = fr2
    metric, scale = evo_ape(evo_ref, evo_est, align=align != "none", correct_scale=align == "sim3")
    result = ate(ref, est, align=align)
    assert_same_stats(result, metric, scale)
    np.testing.assert_allclose(result.t_ns / 1e9, evo_est.timestamps, rtol=0, atol=1e-6)
    if align == "sim3":
        assert result.scale == pytest.approx(0.99697, abs=1e-5)


@needs_fr2
@pytest.mark.parametrize("delta, unit, pairs_from", [(1, "frames", "ref"), (10, "frames", "ref"),
                                                     (1.0, "m", "ref"), (1.0, "m", "est"), (0.25, "m", "ref")])
def test_fr2_desk_rpe_matches_evo(fr2, delta, unit, pairs_from):
    ref, est, evo_ref, evo_est = fr2
    evo_unit = metrics.Unit.frames if unit == "frames" else metrics.Unit.meters
    metric = evo_rpe(evo_ref, evo_est, delta, evo_unit, pairs_from_reference=pairs_from == "ref")
    result = rpe(ref, est, delta=delta, unit=unit, pairs_from=pairs_from)
    assert_same_stats(result, metric)
    np.testing.assert_allclose(result.t_ns / 1e9, evo_est.timestamps[metric.delta_ids], rtol=0, atol=1e-6)


@needs_fr2
def test_fr2_desk_rpe_after_sim3_alignment_matches_evo(fr2):
    ref, est, evo_ref, evo_est = fr2
    aligned = copy.deepcopy(evo_est)
    scale = aligned.align(evo_ref, correct_scale=True)[2]
    metric = evo_rpe(evo_ref, aligned, 1.0, metrics.Unit.meters, pairs_from_reference=True)
    assert_same_stats(rpe(ref, est, delta=1.0, unit="m", align="sim3"), metric, scale)


def to_evo(traj: Trajectory) -> PoseTrajectory3D:
    return PoseTrajectory3D(traj.positions_xyz.copy(), traj.orientations_quat_wxyz.copy(), traj.t_ns / 1e9)


def random_walk(n: int, seed: int) -> Trajectory:
    rng = np.random.default_rng(seed)
    positions = np.cumsum(rng.normal(scale=0.1, size=(n, 3)), axis=0)
    rotations = np.array([so3_exp(rng.normal(scale=0.5, size=3)) for _ in range(n)])
    t_ns = 1_403_636_580_000_000_000 + np.cumsum(rng.integers(20_000_000, 60_000_000, size=n))
    return Trajectory(t_ns.astype(np.int64), positions, quat_wxyz_from_matrix(rotations))


def seconds(t_ns: np.ndarray) -> np.ndarray:
    """The float seconds evo reads from a TUM file with these times (correctly rounded)."""
    return np.array([t / 1_000_000_000 for t in t_ns.tolist()])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_association_with_offset_and_ties_matches_evo(seed):
    rng = np.random.default_rng(seed)
    ref = random_walk(60, seed)
    # Estimate times next to the reference's, some exactly halfway between two of them, and an offset.
    near = rng.choice(ref.t_ns, size=40, replace=False) + rng.choice([-5, 0, 3, 5, 12], size=40) * 1_000_000
    est_t = np.unique(np.concatenate([near, (ref.t_ns[10:20] + ref.t_ns[11:21]) // 2]))
    est = Trajectory(est_t, np.zeros((len(est_t), 3)), np.tile([1.0, 0, 0, 0], (len(est_t), 1)))
    assert len(est) < len(ref)
    for offset in (0.0, 0.003):
        ours = associate(ref, est, max_diff_s=0.02, offset_s=offset)
        theirs = evo_sync.matching_time_indices(seconds(est.t_ns), seconds(ref.t_ns), 0.02, -offset)
        assert len(ours[0]) > 20
        np.testing.assert_array_equal(ours[1], theirs[0])
        np.testing.assert_array_equal(ours[0], theirs[1])


def test_scaled_copy_sim3_scale_has_evos_direction():
    ref = random_walk(50, 7)
    est = transform_trajectory(ref, so3_exp(np.array([0.1, 0.2, 0.3])), np.array([1.0, 0.0, 2.0]), s=3.0)
    evo_est = to_evo(est)
    scale = evo_est.align(to_evo(ref), correct_scale=True)[2]
    result = ate(ref, est, align="sim3")
    assert result.scale == pytest.approx(scale, abs=1e-12) and result.scale == pytest.approx(1 / 3.0)
    assert result.rmse < 1e-12
