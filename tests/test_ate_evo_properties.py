"""ATE against evo itself on generated timestamp sets and on real data: association, every statistic, alignments.

Both sides read the same files: ours with ``read_trajectory(order="file")`` (what ``keyshot ate`` does), evo's
with its ``file_interface`` readers, then ``evo.core.sync.associate_trajectories`` and ``evo.core.metrics.APE``
(translation part) after ``PoseTrajectory3D.align``. evo has no position+yaw alignment; its equivalent here is
its own Umeyama in two dimensions on x-y (yaw and x-y translation) with the mean z difference as z translation.
"""
from __future__ import annotations

import copy
import tempfile
from decimal import Decimal
from pathlib import Path

import numpy as np
import pytest

from keyshot_torch.commands.ate import ate_command
from keyshot_torch.errors import InputError
from keyshot_torch.evaluation.ate import associate, ate
from keyshot_torch.sources.trajectory_io import read_trajectory, write_euroc_csv, write_tum
from keyshot_torch.types import Trajectory

evo_sync = pytest.importorskip("evo.core.sync", reason="evo (dev dependency, the reference) is not installed")
hypothesis = pytest.importorskip("hypothesis", reason="hypothesis (dev dependency) is not installed")
from evo.core import geometry as evo_geometry, lie_algebra, metrics  # noqa: E402
from evo.tools import file_interface  # noqa: E402
from hypothesis import given, settings, strategies as st  # noqa: E402

from conftest import shared_path  # noqa: E402

STATS = ("rmse", "mean", "median", "std", "min", "max", "sse")
EVO_READERS = {"tum": file_interface.read_tum_trajectory_file, "euroc": file_interface.read_euroc_csv_trajectory}
PROPERTY = settings(max_examples=80, deadline=None, database=None, derandomize=True)


# ---------------------------------------------------------------------------------------------------- evo

def evo_ape(evo_ref, evo_est, align: str) -> tuple[dict, float] | None:
    """evo's APE statistics (translation part) after its alignment and the scale it applied; None when evo
    refuses the alignment (a covariance singular value below machine epsilon)."""
    est = copy.deepcopy(evo_est)
    scale = 1.0
    try:
        if align in ("se3", "sim3"):
            scale = est.align(evo_ref, correct_scale=align == "sim3")[2]
        elif align == "posyaw":
            R2, t2, _ = evo_geometry.umeyama_alignment(est.positions_xyz[:, :2].T, evo_ref.positions_xyz[:, :2].T)
            R, t = np.eye(3), np.zeros(3)
            R[:2, :2], t[:2] = R2, t2
            t[2] = evo_ref.positions_xyz[:, 2].mean() - est.positions_xyz[:, 2].mean()
            est.transform(lie_algebra.se3(R, t))
    except evo_geometry.GeometryException:
        return None
    metric = metrics.APE(metrics.PoseRelation.translation_part)
    metric.process_data((evo_ref, est))
    return metric.get_all_statistics(), scale


def undetermined(evo_ref, evo_est, align: str) -> bool:
    """Whether the associated positions leave the alignment undetermined: too few of them, or coincident
    or collinear ones (x-y ones for posyaw). Two estimate poses at one time matched to one reference pose
    make such sets. evo fits them anyway unless a singular value is below machine epsilon in absolute
    terms, so its figures there are rounding noise; ours raise InputError (see ``align_umeyama``)."""
    rank, dims = {"se3": (2, 3), "sim3": (2, 3), "posyaw": (1, 2), "none": (0, 3)}[align]
    if evo_ref.num_poses < {"se3": 3, "sim3": 3, "posyaw": 2, "none": 1}[align]:
        return True
    for positions in (evo_ref.positions_xyz[:, :dims], evo_est.positions_xyz[:, :dims]):
        spread = np.linalg.svd(positions - positions.mean(axis=0), compute_uv=False)
        if rank and spread[rank - 1] <= 1e-9 * max(spread[0], 1.0):
            return True
    return False


def assert_matches_evo(ours, expected: dict, scale: float, count: int) -> None:
    assert ours.count == count
    for key in STATS:
        assert getattr(ours, key) == pytest.approx(float(expected[key]), rel=1e-9, abs=1e-12), key
    assert ours.scale == pytest.approx(scale, rel=1e-9)


def compare_with_evo(ref_path: Path, ref_format: str, est_path: Path, est_format: str, max_diff_s: float,
                     offset_s: float = 0.0, aligns=("se3", "sim3", "none", "posyaw")) -> int:
    """Association and ATE of ours against evo's on the same two files; returns the number of pairs."""
    ref, est = read_trajectory(ref_path, order="file"), read_trajectory(est_path, order="file")
    evo_ref_all, evo_est_all = EVO_READERS[ref_format](ref_path), EVO_READERS[est_format](est_path)
    assert (len(ref), len(est)) == (evo_ref_all.num_poses, evo_est_all.num_poses)
    try:
        evo_ref, evo_est = evo_sync.associate_trajectories(evo_ref_all, evo_est_all, max_diff=max_diff_s,
                                                           offset_2=offset_s)
    except evo_sync.SyncException:
        with pytest.raises(InputError, match="associate"):
            associate(ref, est, max_diff_s, offset_s)
        return 0
    ref_index, est_index = associate(ref, est, max_diff_s, offset_s)
    np.testing.assert_array_equal(ref.t_s[ref_index], evo_ref.timestamps)
    np.testing.assert_array_equal(est.t_s[est_index], evo_est.timestamps)
    np.testing.assert_array_equal(ref.positions_xyz[ref_index], evo_ref.positions_xyz)
    np.testing.assert_array_equal(est.positions_xyz[est_index], evo_est.positions_xyz)
    for align in aligns:
        if undetermined(evo_ref, evo_est, align):
            with pytest.raises(InputError, match="needs at least|collinear|no x-y extent"):
                ate(ref, est, align=align, max_diff_s=max_diff_s, offset_s=offset_s)
            continue
        expected = evo_ape(evo_ref, evo_est, align)
        assert expected is not None, f"evo refuses the {align} alignment of well-spread positions"
        assert_matches_evo(ate(ref, est, align=align, max_diff_s=max_diff_s, offset_s=offset_s), *expected,
                           count=len(ref_index))
    return len(ref_index)


# ------------------------------------------------------------------------------------- generated files

def stamps(draw, rng: np.random.Generator, t0: float, n: int) -> np.ndarray:
    """``n`` times from ``t0`` at a drawn rate (any real number of Hz, so two rates are rarely multiples)."""
    rate = draw(st.floats(5.0, 250.0))
    jitter = draw(st.sampled_from([0.0, 0.1, 0.45]))
    return t0 + (np.arange(n) + jitter * rng.uniform(-0.5, 0.5, n)) / rate


def shuffled_and_repeated(draw, rng: np.random.Generator, t: np.ndarray, repeats: int, swaps: int) -> np.ndarray:
    """Rows with ``repeats`` times written twice (a second pose at the same time) and ``swaps`` neighbouring
    rows exchanged (unsorted times)."""
    t = list(t)
    for _ in range(draw(st.integers(0, repeats))):
        k = int(rng.integers(len(t)))
        t.insert(k + 1, t[k])
    for _ in range(draw(st.integers(0, swaps))):
        k = int(rng.integers(len(t) - 1))
        t[k], t[k + 1] = t[k + 1], t[k]
    return np.array(t)


def file_text(t: np.ndarray, rng: np.random.Generator, format: str, decimals: int) -> str:
    """TUM (times with ``decimals`` decimals) or EuRoC csv (integer ns) rows at times ``t``, random poses."""
    positions = rng.normal(scale=3.0, size=(len(t), 3))
    quats = rng.normal(size=(len(t), 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    lines = []
    for time, p, q in zip(t.tolist(), positions.tolist(), quats.tolist()):
        text = f"{time:.{decimals}f}"
        if format == "tum":
            lines.append(" ".join([text, *map(repr, p), *map(repr, q[1:]), repr(q[0])]))
        else:
            lines.append(",".join([str(int(Decimal(text) * 10**9)), *map(repr, p), *map(repr, q)]))
    header = "# timestamp tx ty tz qx qy qz qw" if format == "tum" else "#timestamp [ns],x,y,z,qw,qx,qy,qz"
    return "\n".join([header, *lines]) + "\n"


@st.composite
def file_pairs(draw):
    """Reference and estimate files: jitter, unrelated rates, repeated and unsorted stamps, estimate stamps
    placed at (or a hair from) a reference stamp +- max_diff, halfway between two, or on one."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    max_diff_s = draw(st.sampled_from([0.01, 0.02, 0.005, 0.0333]))
    t0 = draw(st.sampled_from([0.0, 17.25, 1305031102.175304, 1403715273.262142976]))
    ref_t = stamps(draw, rng, t0, draw(st.integers(3, 60)))
    est_t = stamps(draw, rng, t0 + draw(st.floats(-0.3, 0.3)), draw(st.integers(3, 60)))
    for _ in range(draw(st.integers(0, 6))):
        k = int(rng.integers(len(ref_t) - 1))
        place = draw(st.sampled_from(["plus", "minus", "halfway", "on"]))
        hair = draw(st.sampled_from([0.0, 1e-9, -1e-9, 1e-12]))
        at = {"plus": ref_t[k] + max_diff_s, "minus": ref_t[k] - max_diff_s, "on": ref_t[k],
              "halfway": 0.5 * (ref_t[k] + ref_t[k + 1])}[place]
        est_t[int(rng.integers(len(est_t)))] = at + hair
    est_t = np.sort(est_t)
    ref_t = shuffled_and_repeated(draw, rng, ref_t, repeats=2, swaps=2)
    est_t = shuffled_and_repeated(draw, rng, est_t, repeats=4, swaps=3)
    formats = draw(st.sampled_from(["tum", "euroc"])), draw(st.sampled_from(["tum", "euroc"]))
    decimals = draw(st.sampled_from([3, 6, 9, 12]))
    offset_s = draw(st.sampled_from([0.0, 0.0, 0.003, -0.0123]))
    texts = file_text(ref_t, rng, formats[0], decimals), file_text(est_t, rng, formats[1], decimals)
    return texts, formats, max_diff_s, offset_s


@PROPERTY
@given(file_pairs())
def test_association_statistics_and_alignments_match_evo_on_generated_stamps(pair):
    (ref_text, est_text), (ref_format, est_format), max_diff_s, offset_s = pair
    with tempfile.TemporaryDirectory() as folder:
        ref_path, est_path = Path(folder) / f"ref.{ref_format}", Path(folder) / f"est.{est_format}"
        ref_path.write_text(ref_text)
        est_path.write_text(est_text)
        compare_with_evo(ref_path, ref_format, est_path, est_format, max_diff_s, offset_s)


# ---------------------------------------------------------------------------------------------- real data

@pytest.fixture(scope="module")
def v101_with_repeats(tmp_path_factory) -> tuple[Path, Path]:
    """The real V1_01 ground truth (200 Hz) and a 20 Hz estimate from it (1.3 ms later, 5 cm noise) in which
    four stamps are written twice with a second pose, as a SLAM system that re-localises writes them."""
    gt = shared_path("euroc_gt", "V1_01_easy_original.txt")
    rows = [line.split() for line in gt.read_text().splitlines() if line and not line.startswith("#")]
    rng = np.random.default_rng(0)
    est = []
    for row in rows[::10]:
        position = np.array([float(v) for v in row[1:4]]) + rng.normal(0.0, 0.05, 3)
        est.append([f"{float(row[0]) + 0.0013:.6f}", *(f"{v:.6f}" for v in position), *row[4:]])
    for k in (100, 700, 1500, 2600):
        est.insert(k + 1, [est[k][0], f"{float(est[k][1]) + 0.2:.6f}", *est[k][2:]])
    path = tmp_path_factory.mktemp("v101") / "estimate.tum"
    path.write_text("".join(" ".join(row) + "\n" for row in est))
    return gt, path


def test_real_euroc_estimate_with_repeated_stamps_matches_evo(v101_with_repeats):
    gt, est = v101_with_repeats
    assert compare_with_evo(gt, "tum", est, "tum", 0.01) == 2876  # every estimate row, the repeated ones too
    # Reading the estimate with the first of each repeated time kept (the readers' default, and what
    # `keyshot ate` did) loses exactly the four second rows, so the figures are no longer evo's.
    first_only = ate(read_trajectory(gt), read_trajectory(est))
    assert first_only.count == 2872
    assert abs(first_only.rmse / ate_command(gt, est)["rmse"] - 1) > 1e-3


def test_ate_command_on_the_repeated_stamps_gives_evos_figures(v101_with_repeats):
    gt, est = v101_with_repeats
    evo_ref, evo_est = evo_sync.associate_trajectories(file_interface.read_tum_trajectory_file(gt),
                                                       file_interface.read_tum_trajectory_file(est), max_diff=0.01)
    for align in ("se3", "sim3", "none"):
        expected, scale = evo_ape(evo_ref, evo_est, align)
        result = ate_command(gt, est, align=align)
        assert result["count"] == 2876
        for key in STATS:
            assert result[key] == pytest.approx(float(expected[key]), rel=1e-9, abs=1e-12), (align, key)
        assert result["scale"] == pytest.approx(scale, rel=1e-9)


def test_euroc_csv_times_are_compared_as_evos_seconds(tmp_path):
    """evo reads a EuRoC csv's times as float(ns) / 1e9, which rounds twice: a quarter of V1_01's stamps are
    one ulp off the correctly rounded seconds, and that decides ties. An estimate halfway between ground-truth
    stamps then matches evo only when compared in evo's seconds (287 of 2872 pairs differ otherwise)."""
    gt = read_trajectory(shared_path("euroc_gt", "V1_01_easy_original.txt"))
    write_euroc_csv(tmp_path / "gt.csv", gt)
    halfway = (gt.t_ns[:-1:10] + gt.t_ns[1::10]) // 2
    write_tum(tmp_path / "est.tum", Trajectory(halfway, gt.positions_xyz[:-1:10] + 0.01,
                                               gt.orientations_quat_wxyz[:-1:10]))
    assert compare_with_evo(tmp_path / "gt.csv", "euroc", tmp_path / "est.tum", "tum", 0.01) == 2872
    ref = read_trajectory(tmp_path / "gt.csv", order="file")
    correctly_rounded = Trajectory(ref.t_ns, ref.positions_xyz, ref.orientations_quat_wxyz)
    est = read_trajectory(tmp_path / "est.tum", order="file")
    assert (associate(correctly_rounded, est)[0] != associate(ref, est)[0]).sum() > 100


def test_fr2_desk_through_the_ate_command_is_evos_published_figure():
    folder = shared_path("tum_fr2_desk")
    gt, est = folder / "fr2_desk_groundtruth.txt", folder / "fr2_desk_ORB.txt"
    assert compare_with_evo(gt, "tum", est, "tum", 0.01) == 2174
    result = ate_command(gt, est)
    assert result["count"] == 2174
    assert result["rmse"] == pytest.approx(0.008119, abs=5e-7)  # evo's doc/performance.md
