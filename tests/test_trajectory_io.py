"""Trajectory file I/O: TUM, EuRoC csv and KITTI round trips, the real shared files, strict errors."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from keyshot_torch.errors import FormatError, InputError
from keyshot_torch.geometry import quat_wxyz_from_matrix, so3_exp
from keyshot_torch.sources.trajectory_io import (
    guess_format,
    read_euroc_csv,
    read_kitti,
    read_trajectory,
    read_tum,
    write_euroc_csv,
    write_kitti,
    write_tum,
)
from keyshot_torch.types import Trajectory

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
needs = {name: pytest.mark.skipif(not (DATA / name).exists(), reason=f"shared data absent: {DATA / name}")
         for name in ("tum_fr2_desk", "euroc_gt", "euroc_micro_V1_01")}


def random_trajectory(n: int = 20, seed: int = 0) -> Trajectory:
    rng = np.random.default_rng(seed)
    t_ns = 1_403_715_273_262_142_976 + np.cumsum(rng.integers(1, 60_000_000, size=n)).astype(np.int64)
    rotations = np.array([so3_exp(rng.normal(size=3)) for _ in range(n)])
    return Trajectory(t_ns, rng.normal(size=(n, 3)) * 10, quat_wxyz_from_matrix(rotations))


def assert_same(a: Trajectory, b: Trajectory) -> None:
    np.testing.assert_array_equal(a.t_ns, b.t_ns)
    np.testing.assert_array_equal(a.positions_xyz, b.positions_xyz)
    np.testing.assert_allclose(a.orientations_quat_wxyz, b.orientations_quat_wxyz, rtol=0, atol=1e-15)


def test_tum_round_trip_keeps_nanoseconds(tmp_path):
    traj = random_trajectory()
    write_tum(tmp_path / "a.tum", traj)
    assert_same(read_tum(tmp_path / "a.tum"), traj)
    first = (tmp_path / "a.tum").read_text().splitlines()[1].split()
    assert first[0] == f"{traj.t_ns[0] // 10**9}.{traj.t_ns[0] % 10**9:09d}"  # 9 decimals
    q = traj.orientations_quat_wxyz[0]
    assert [float(v) for v in first[4:]] == [q[1], q[2], q[3], q[0]]  # qx qy qz qw
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.tum"]  # no temporary left


def test_euroc_csv_round_trip_8_and_17_columns(tmp_path):
    traj = random_trajectory(seed=1)
    write_euroc_csv(tmp_path / "a.csv", traj)
    assert_same(read_euroc_csv(tmp_path / "a.csv"), traj)
    rows = (tmp_path / "a.csv").read_text().splitlines()
    assert rows[0] == "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z []"
    assert rows[1].split(",")[0] == str(traj.t_ns[0]) and len(rows[1].split(",")) == 8
    velocities = np.random.default_rng(2).normal(size=(len(traj), 3))
    write_euroc_csv(tmp_path / "b.csv", traj, velocities_xyz=velocities)
    assert all(len(r.split(",")) == 17 for r in (tmp_path / "b.csv").read_text().splitlines()[1:])
    assert_same(read_trajectory(tmp_path / "b.csv"), traj)


def test_kitti_round_trip_and_index_times(tmp_path):
    poses = random_trajectory(seed=3).poses
    write_kitti(tmp_path / "a.txt", poses)
    assert all(len(r.split()) == 12 for r in (tmp_path / "a.txt").read_text().splitlines())
    np.testing.assert_array_equal(read_kitti(tmp_path / "a.txt"), poses)
    traj = read_trajectory(tmp_path / "a.txt")
    np.testing.assert_array_equal(traj.t_ns, np.arange(len(poses)))
    np.testing.assert_allclose(traj.poses, poses, atol=1e-12)


def test_format_guess(tmp_path):
    traj = random_trajectory(5)
    write_tum(tmp_path / "t.txt", traj)
    write_euroc_csv(tmp_path / "e.txt", traj)
    write_kitti(tmp_path / "k.txt", traj.poses)
    assert [guess_format(tmp_path / f) for f in ("t.txt", "e.txt", "k.txt")] == ["tum", "euroc", "kitti"]
    assert_same(read_trajectory(tmp_path / "e.txt"), read_trajectory(tmp_path / "t.txt"))


@needs["tum_fr2_desk"]
def test_real_tum_fr2_desk():
    gt = read_tum(DATA / "tum_fr2_desk" / "fr2_desk_groundtruth.txt")
    # 20957 data rows; one pair shares the time 1311868229.5760 and only its first row is kept.
    assert len(gt) == 20956
    assert np.all(np.diff(gt.t_ns) > 0)
    assert gt.t_ns[0] == 1_311_868_163_869_700_000
    np.testing.assert_array_equal(gt.positions_xyz[0], [-0.1357, -1.4217, 1.4764])
    q = np.array([-0.4101, 0.6453, -0.5498, 0.3363])
    np.testing.assert_allclose(gt.orientations_quat_wxyz[0], q / np.linalg.norm(q), atol=1e-15)
    dup = int(np.searchsorted(gt.t_ns, 1_311_868_229_576_000_000))
    np.testing.assert_array_equal(gt.positions_xyz[dup], [1.4054, 0.9615, 1.3677])  # the first of the pair
    est = read_trajectory(DATA / "tum_fr2_desk" / "fr2_desk_ORB.txt")
    assert len(est) == 2893 and est.t_ns[0] == 1_311_868_164_363_181_000
    np.testing.assert_array_equal(est.orientations_quat_wxyz[0], [1.0, 0.0, 0.0, 0.0])


@needs["euroc_gt"]
@pytest.mark.parametrize("name, rows, first_t_ns", [
    ("MH_01_easy", 36382, 1_403_636_580_838_560_000), ("MH_02_easy", 29993, 1_403_636_859_536_670_000),
    ("V1_01_easy_original", 28712, 1_403_715_274_302_140_000), ("V2_01_easy", 22401, 1_413_393_213_480_760_000),
])
def test_real_euroc_groundtruth_tum(name, rows, first_t_ns):
    traj = read_trajectory(DATA / "euroc_gt" / f"{name}.txt")
    assert len(traj) == rows and traj.t_ns[0] == first_t_ns
    assert 1e9 / np.median(np.diff(traj.t_ns)) == pytest.approx(200.0, rel=1e-3)
    np.testing.assert_allclose(np.linalg.norm(traj.orientations_quat_wxyz, axis=1), 1.0, atol=1e-12)


@needs["euroc_gt"]
@needs["euroc_micro_V1_01"]
def test_real_crop_is_a_slice_of_the_official_groundtruth():
    official = read_tum(DATA / "euroc_gt" / "V1_01_easy_original.txt")
    crop = read_tum(DATA / "euroc_micro_V1_01" / "derived" / "groundtruth_original_euroc_crop.tum.txt")
    start = int(np.searchsorted(official.t_ns, crop.t_ns[0]))
    np.testing.assert_array_equal(official.t_ns[start:start + len(crop)], crop.t_ns)
    np.testing.assert_array_equal(official.positions_xyz[start:start + len(crop)], crop.positions_xyz)


@needs["euroc_micro_V1_01"]
def test_real_euroc_csv_and_folder():
    folder = DATA / "euroc_micro_V1_01"
    traj = read_euroc_csv(folder / "mav0" / "state_groundtruth_estimate0" / "data.csv")
    assert len(traj) == 97 and traj.t_ns[0] == 1_403_715_273_262_142_976
    np.testing.assert_array_equal(traj.positions_xyz[0], [0.878895, 2.1834, 0.948427])
    assert_same(read_trajectory(folder), traj)


@pytest.mark.parametrize("text, line, match", [
    ("# c\n1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 1\n", 3, "expected 8 fields, got 7"),
    ("1.0 0 0 0 0 0 0 1\n2.0 0 x 0 0 0 0 1\n", 2, "ty: expected a number"),
    ("1.0 0 0 0 0 0 0 1\n\n0.5 0 0 0 0 0 0 1\n", 3, "earlier than the previous"),
    ("1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 0 2\n", 2, "unit quaternion"),
    ("1.0 0 0 0 0 0 0 1\nabc 0 0 0 0 0 0 1\n", 2, "expected a time in seconds"),
    # Times beyond int64 nanoseconds: once an OverflowError (or decimal.Overflow) instead of a FormatError.
    ("1.0 0 0 0 0 0 0 1\n1403715273262142976 0 0 0 0 0 0 1\n", 2, "look like nanoseconds.*1403715273.262142976"),
    ("1403715273262142 0 0 0 0 0 0 1\n", 1, "look like microseconds.*1403715273.262142"),
    ("9223372036.854775808 0 0 0 0 0 0 1\n", 1, "beyond the year 2262; expected a time in seconds"),
    ("-1e400 0 0 0 0 0 0 1\n", 1, "beyond the year 2262"),
    ("1e999999999 0 0 0 0 0 0 1\n", 1, "beyond the year 2262"),
])
def test_tum_errors_name_file_and_line(tmp_path, text, line, match):
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(FormatError, match=match) as info:
        read_tum(path)
    assert info.value.path == path and info.value.line == line


def test_tum_duplicate_time_keeps_first(tmp_path):
    path = tmp_path / "dup.txt"
    path.write_text("1.0 1 0 0 0 0 0 1\n1.0 2 0 0 0 0 0 1\n2.0 3 0 0 0 0 0 1\n")
    traj = read_tum(path)
    assert traj.t_ns.tolist() == [1_000_000_000, 2_000_000_000]
    assert traj.positions_xyz[:, 0].tolist() == [1.0, 3.0]


def test_a_byte_order_mark_is_skipped_as_evo_does(tmp_path):
    path = tmp_path / "bom.txt"
    path.write_bytes(b"\xef\xbb\xbf1.0 1 2 3 0 0 0 1\n2.0 4 5 6 0 0 0 1\n")
    assert read_trajectory(path).positions_xyz.tolist() == [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]


def test_file_order_keeps_every_row_as_evo_reads_them(tmp_path):
    tum = tmp_path / "rows.txt"
    tum.write_text("2.0 1 0 0 0 0 0 1\n1.0 2 0 0 0 0 0 1\n1.0 3 0 0 0 0 0 1\n1.0000000004 4 0 0 0 0 0 1\n")
    traj = read_trajectory(tum, order="file")
    assert traj.positions_xyz[:, 0].tolist() == [1.0, 2.0, 3.0, 4.0]  # repeated and decreasing times kept
    assert traj.t_ns.tolist() == [2_000_000_000, 1_000_000_000, 1_000_000_000, 1_000_000_000]
    assert traj.t_s.tolist() == [2.0, 1.0, 1.0, 1.0000000004]  # the text's float, as evo's reader
    with pytest.raises(FormatError, match="earlier than the previous") as info:
        read_trajectory(tum)
    assert info.value.line == 2
    csv = tmp_path / "rows.csv"
    csv.write_text("1403715273262142976,0,0,0,1,0,0,0\n1403715273262142976,1,0,0,1,0,0,0\n"
                   "1403715273257142784,2,0,0,1,0,0,0\n")
    traj = read_trajectory(csv, order="file")
    assert traj.positions_xyz[:, 0].tolist() == [0.0, 1.0, 2.0]
    assert traj.t_s.tolist() == [float(t) / 1e9 for t in traj.t_ns.tolist()]  # evo: float(ns) / 1e9
    with pytest.raises(FormatError, match="earlier than the previous"):
        read_trajectory(csv)
    with pytest.raises(InputError, match="order='sorted'"):
        read_trajectory(csv, order="sorted")


def test_other_format_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_trajectory(tmp_path / "none.txt")
    bad = tmp_path / "bad.txt"
    bad.write_text("1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(FormatError, match="expected 12 fields, got 11") as info:
        read_kitti(bad)
    assert info.value.line == 1
    bad.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n2 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(FormatError, match="not a rotation matrix") as info:
        read_kitti(bad)
    assert info.value.line == 2  # line 1 is the identity
    bad.write_text("1 2 3\n")
    with pytest.raises(FormatError, match="expected 8 \\(TUM\\) or 12"):
        read_trajectory(bad)
    bad.write_text("100,0,0,0,1,0,0,0\n200,0,0,0,1,0,0\n")
    with pytest.raises(FormatError, match="expected at least 8 fields, got 7") as info:
        read_euroc_csv(bad)
    assert info.value.line == 2
    bad.write_text("100,0,0,0,1,0,0,0\n200,0,0,0,1,0,0,0,5\n")
    with pytest.raises(FormatError, match="expected 8 fields as on line 1") as info:
        read_euroc_csv(bad)
    assert info.value.line == 2
