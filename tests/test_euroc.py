"""EuRoC ASL reader and writer: the real V1_01 micro folder, a written round trip, and broken copies."""
from __future__ import annotations

import csv
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from keyshot_torch.errors import FormatError, InputError, ShapeError
from keyshot_torch.geometry import quat_wxyz_from_matrix, so3_exp
from keyshot_torch.sources.euroc import EurocSequence
from keyshot_torch.sources.euroc_writer import EurocWriter
from keyshot_torch.types import Camera, ImuSamples, Trajectory

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
MICRO = DATA / "euroc_micro_V1_01"
needs_micro = pytest.mark.skipif(not (MICRO / "mav0").is_dir(), reason=f"real EuRoC data absent: {MICRO}")

MISSING_CAM1 = [1403715278012143104, 1403715278062142976, 1403715278112143104, 1403715278162142976]


def plain_csv(path: Path) -> list[list[str]]:
    """Independent parse: the csv module, header rows (starting with '#') dropped."""
    with open(path, newline="") as f:
        return [[c.strip() for c in row] for row in csv.reader(f) if row and not row[0].startswith("#")]


def plain_yaml(path: Path) -> dict:
    return yaml.safe_load(path.read_text().split("\n", 1)[1])


@pytest.fixture(scope="module")
def micro() -> EurocSequence:
    if not (MICRO / "mav0").is_dir():
        pytest.skip(f"real EuRoC data absent: {MICRO}")
    return EurocSequence(MICRO)


# ------------------------------------------------------------------------------------------- real data

@needs_micro
def test_real_folder_counts_and_missing_images(micro):
    assert len(micro) == 95 and len(micro.cam0_t_ns) == 95
    assert len(micro.cam1_t_ns) == 95  # cam1/data.csv has 99 rows, 4 without a file
    assert [(c, t) for c, t, _ in micro.missing_images] == [("cam1", t) for t in MISSING_CAM1]
    assert all(not p.exists() for _, _, p in micro.missing_images)
    assert len(micro.imu) == 29120
    assert micro.imu.t_ns.dtype == np.int64
    assert micro.fps == pytest.approx(20.0, abs=0.01)
    # The mav0 folder itself is accepted too.
    assert len(EurocSequence(MICRO / "mav0")) == 95


@needs_micro
def test_real_calibration_equals_yaml(micro):
    cam0 = micro.cam0
    assert (cam0.fx, cam0.fy, cam0.cx, cam0.cy) == (458.654, 457.296, 367.215, 248.375)
    assert cam0.distortion == (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05)
    assert (cam0.width, cam0.height, cam0.rate_hz) == (752, 480, 20.0)
    for name, cam in (("cam0", micro.cam0), ("cam1", micro.cam1)):
        raw = plain_yaml(MICRO / "mav0" / name / "sensor.yaml")
        assert [cam.fx, cam.fy, cam.cx, cam.cy] == raw["intrinsics"]
        assert list(cam.distortion) == raw["distortion_coefficients"]
        np.testing.assert_array_equal(cam.T_body_cam, np.array(raw["T_BS"]["data"]).reshape(4, 4))
    assert micro.rig.baseline_m == pytest.approx(0.110, abs=0.001)
    assert micro.imu_noise == {"gyroscope_noise_density": 1.6968e-04, "gyroscope_random_walk": 1.9393e-05,
                               "accelerometer_noise_density": 2.0e-3, "accelerometer_random_walk": 3.0e-3,
                               "rate_hz": 200.0}
    np.testing.assert_array_equal(micro.T_body_imu, np.eye(4))


@needs_micro
def test_real_csv_matches_an_independent_parse(micro):
    mav0 = MICRO / "mav0"
    cam0 = plain_csv(mav0 / "cam0" / "data.csv")
    np.testing.assert_array_equal(micro.cam0_t_ns, [int(r[0]) for r in cam0])
    cam1 = [int(r[0]) for r in plain_csv(mav0 / "cam1" / "data.csv")]
    assert len(cam1) == 99 and sorted(set(cam1) - set(micro.cam1_t_ns.tolist())) == MISSING_CAM1
    imu = plain_csv(mav0 / "imu0" / "data.csv")
    np.testing.assert_array_equal(micro.imu.t_ns, [int(r[0]) for r in imu])
    values = np.array([[float(v) for v in r[1:]] for r in imu])
    np.testing.assert_array_equal(micro.imu.gyro_rad_s, values[:, :3])
    np.testing.assert_array_equal(micro.imu.accel_m_s2, values[:, 3:])
    gt = plain_csv(mav0 / "state_groundtruth_estimate0" / "data.csv")
    gt_values = np.array([[float(v) for v in r[1:]] for r in gt])
    np.testing.assert_array_equal(micro.groundtruth.t_ns, [int(r[0]) for r in gt])
    np.testing.assert_array_equal(micro.groundtruth.positions_xyz, gt_values[:, :3])
    q = gt_values[:, 3:7]
    np.testing.assert_allclose(micro.groundtruth.orientations_quat_wxyz, q / np.linalg.norm(q, axis=1)[:, None],
                               atol=1e-15)
    np.testing.assert_array_equal(micro.groundtruth_velocities, gt_values[:, 7:10])
    np.testing.assert_array_equal(micro.groundtruth_gyro_bias, gt_values[:, 10:13])
    np.testing.assert_array_equal(micro.groundtruth_accel_bias, gt_values[:, 13:16])


@needs_micro
def test_real_stereo_pairs_and_imu_blocks(micro):
    pairs = list(micro.stereo_frames(0, 4))
    assert [p.index for p in pairs] == [0, 1, 2, 3]
    assert all(p.right is not None and p.left.shape == p.right.shape == (480, 752) for p in pairs)
    assert all(p.left.dtype == np.uint8 for p in pairs)
    assert micro.summary()["stereo_pairs"] == 95
    t = micro.cam0_t_ns
    # First frame: every sample up to and including its time; later: t_prev < t <= t_frame.
    assert np.array_equal(pairs[0].imu.t_ns, micro.imu.t_ns[micro.imu.t_ns <= t[0]])
    for k in (1, 2, 3):
        expected = micro.imu.t_ns[(micro.imu.t_ns > t[k - 1]) & (micro.imu.t_ns <= t[k])]
        assert np.array_equal(pairs[k].imu.t_ns, expected) and len(expected) == 10
    # Starting later attaches the same block as a full pass.
    later = next(micro.cam0_frames(start=3, stop=4))
    assert later.index == 3 and np.array_equal(later.imu.t_ns, pairs[3].imu.t_ns)
    rgb = micro.image("cam0", 0, gray=False)
    assert rgb.shape == (480, 752, 3) and np.array_equal(rgb[..., 0], pairs[0].left)


@needs_micro
def test_real_summary(micro):
    s = micro.summary()
    assert s["frames"] == 95 and s["resolution"] == [752, 480] and s["missing_images"] == 4
    assert s["rate_hz"] == pytest.approx(20.0, abs=0.01)
    assert s["duration_s"] == pytest.approx(94 / 20, abs=1e-3)
    assert s["imu_samples"] == 29120 and s["imu_rate_hz"] == pytest.approx(200.0, abs=0.1)
    assert s["groundtruth_poses"] == 97 and s["groundtruth_span_s"] == pytest.approx(4.8, abs=1e-3)


# ------------------------------------------------------------------------------------------- writer

def synthetic_content(seed: int = 0):
    rng = np.random.default_rng(seed)
    T0 = np.eye(4)
    T0[:3, :3] = so3_exp(rng.normal(size=3) * 0.3)
    T0[:3, 3] = rng.normal(size=3)
    T1 = T0.copy()
    T1[:3, 3] += T0[:3, :3] @ np.array([0.11, 0.0, 0.0])
    cam0 = Camera(64, 48, 50.123456789, 51.2, 31.7, 23.9, (-0.28, 0.07, 1e-05, -3.3e-07), T0, 20.0)
    cam1 = Camera(64, 48, 49.9, 50.8, 32.1, 24.4, (-0.27, 0.071, -2e-4, 4e-6), T1, 20.0)
    frame_t = 1_403_715_273_262_142_976 + np.arange(5, dtype=np.int64) * 50_000_000
    left = rng.integers(0, 256, size=(5, 48, 64), dtype=np.uint8)
    right = rng.integers(0, 256, size=(5, 48, 64, 3), dtype=np.uint8)
    imu_t = frame_t[0] + np.arange(41, dtype=np.int64) * 5_000_000
    imu = ImuSamples(imu_t, rng.normal(size=(41, 3)) * 0.1, rng.normal(size=(41, 3)) + [0, 0, 9.81])
    rotations = np.array([so3_exp(rng.normal(size=3)) for _ in range(7)])
    gt_t = frame_t[0] + np.arange(7, dtype=np.int64) * 33_333_333
    traj = Trajectory(gt_t, rng.normal(size=(7, 3)) * 3, quat_wxyz_from_matrix(rotations))
    extras = [rng.normal(size=(7, 3)) * s for s in (0.5, 1e-3, 1e-2)]
    noise = {"gyroscope_noise_density": 1.6968e-04, "gyroscope_random_walk": 1.9393e-05,
             "accelerometer_noise_density": 2.0e-3, "accelerometer_random_walk": 3.0e-3, "rate_hz": 200.0}
    return cam0, cam1, frame_t, left, right, imu, noise, traj, extras


def write_synthetic(out: Path, content) -> None:
    cam0, cam1, frame_t, left, right, imu, noise, traj, extras = content
    with EurocWriter(out) as writer:
        writer.write_camera("cam0", cam0)
        writer.write_camera("cam1", cam1)
        for t, a, b in zip(frame_t, left, right):
            writer.add_image("cam0", t, a)
            writer.add_image("cam1", t, b)
        writer.write_imu(imu, noise)
        writer.write_groundtruth(traj, *extras)


def test_writer_round_trip_is_identical(tmp_path):
    content = synthetic_content()
    cam0, cam1, frame_t, left, right, imu, noise, traj, extras = content
    write_synthetic(tmp_path / "seq", content)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seq"]  # staging folder renamed away
    seq = EurocSequence(tmp_path / "seq")
    for got, want in ((seq.cam0, cam0), (seq.cam1, cam1)):
        assert (got.width, got.height, got.fx, got.fy, got.cx, got.cy, got.distortion, got.rate_hz) == (
            want.width, want.height, want.fx, want.fy, want.cx, want.cy, want.distortion, want.rate_hz)
        np.testing.assert_array_equal(got.T_body_cam, want.T_body_cam)
    np.testing.assert_array_equal(seq.cam0_t_ns, frame_t)
    np.testing.assert_array_equal(seq.cam1_t_ns, frame_t)
    assert seq.missing_images == []
    pairs = list(seq.stereo_frames(gray=False))
    assert len(pairs) == 5
    for pair, a, b in zip(pairs, left, right):
        np.testing.assert_array_equal(pair.left, np.repeat(a[..., None], 3, axis=2))
        np.testing.assert_array_equal(pair.right, b)
    np.testing.assert_array_equal(next(iter(seq)).image, left[0])
    np.testing.assert_array_equal(seq.imu.t_ns, imu.t_ns)
    np.testing.assert_array_equal(seq.imu.gyro_rad_s, imu.gyro_rad_s)
    np.testing.assert_array_equal(seq.imu.accel_m_s2, imu.accel_m_s2)
    assert seq.imu_noise == noise
    np.testing.assert_array_equal(seq.groundtruth.t_ns, traj.t_ns)
    np.testing.assert_array_equal(seq.groundtruth.positions_xyz, traj.positions_xyz)
    np.testing.assert_allclose(seq.groundtruth.orientations_quat_wxyz, traj.orientations_quat_wxyz, atol=1e-15)
    for got, want in zip((seq.groundtruth_velocities, seq.groundtruth_gyro_bias, seq.groundtruth_accel_bias),
                         extras):
        np.testing.assert_array_equal(got, want)


def test_writer_output_parses_independently(tmp_path):
    content = synthetic_content(1)
    _, _, frame_t, _, _, imu, _, traj, extras = content
    write_synthetic(tmp_path / "seq", content)
    mav0 = tmp_path / "seq" / "mav0"
    first_lines = {name: (mav0 / name / "data.csv").read_text().split("\n", 1)[0]
                   for name in ("cam0", "cam1", "imu0", "state_groundtruth_estimate0")}
    assert first_lines["cam0"] == first_lines["cam1"] == "#timestamp [ns],filename"
    assert first_lines["imu0"] == ("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
                                   "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]")
    assert first_lines["state_groundtruth_estimate0"].startswith("#timestamp, p_RS_R_x [m], p_RS_R_y [m]")
    if (MICRO / "mav0").is_dir():  # the very headers of the real dataset
        for name, line in first_lines.items():
            assert line == (MICRO / "mav0" / name / "data.csv").read_text().split("\n", 1)[0]
    assert plain_csv(mav0 / "cam0" / "data.csv") == [[str(t), f"{t}.png"] for t in frame_t]
    assert sorted(p.name for p in (mav0 / "cam0" / "data").iterdir()) == [f"{t}.png" for t in frame_t]
    imu_rows = plain_csv(mav0 / "imu0" / "data.csv")
    assert [int(r[0]) for r in imu_rows] == imu.t_ns.tolist()
    np.testing.assert_array_equal([[float(v) for v in r[1:]] for r in imu_rows],
                                  np.hstack([imu.gyro_rad_s, imu.accel_m_s2]))
    gt_rows = plain_csv(mav0 / "state_groundtruth_estimate0" / "data.csv")
    assert all(len(r) == 17 for r in gt_rows)
    np.testing.assert_array_equal([[float(v) for v in r[1:]] for r in gt_rows],
                                  np.hstack([traj.positions_xyz, traj.orientations_quat_wxyz, *extras]))
    for name in ("cam0", "cam1", "imu0", "state_groundtruth_estimate0"):
        text = (mav0 / name / "sensor.yaml").read_text()
        assert text.startswith("%YAML:1.0\n")
        assert plain_yaml(mav0 / name / "sensor.yaml")["T_BS"]["rows"] == 4
    cam_yaml = plain_yaml(mav0 / "cam0" / "sensor.yaml")
    assert cam_yaml["distortion_coefficients"][2] == 1e-05  # a float to PyYAML, not the string "1e-05"
    assert (mav0 / "body.yaml").read_text().startswith("%YAML:1.0\n")


def test_writer_removes_everything_on_error(tmp_path):
    cam0 = synthetic_content()[0]
    with pytest.raises(RuntimeError):
        with EurocWriter(tmp_path / "seq") as writer:
            writer.write_camera("cam0", cam0)
            writer.add_image("cam0", 1, np.zeros((48, 64), np.uint8))
            assert writer.staging_dir.is_dir() and not (tmp_path / "seq").exists()
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_writer_rejects_bad_calls(tmp_path):
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "x").write_text("x")
    with pytest.raises(InputError, match="not empty"):
        EurocWriter(tmp_path / "taken")
    cam0 = synthetic_content()[0]
    writer = EurocWriter(tmp_path / "seq")
    with pytest.raises(InputError, match="before write_camera"):
        writer.add_image("cam0", 1, np.zeros((48, 64), np.uint8))
    writer.write_camera("cam0", cam0)
    with pytest.raises(ShapeError, match="expected uint8"):
        writer.add_image("cam0", 1, np.zeros((40, 64), np.uint8))
    with pytest.raises(ShapeError):
        writer.add_image("cam0", 1, np.zeros((48, 64), np.float32))
    writer.add_image("cam0", 5, np.zeros((48, 64), np.uint8))
    with pytest.raises(InputError, match="increase"):
        writer.add_image("cam0", 5, np.zeros((48, 64), np.uint8))
    with pytest.raises(InputError, match="missing"):
        writer.write_imu(ImuSamples.empty(), {"rate_hz": 200.0})
    writer.abort()
    assert not (tmp_path / "seq").exists() and not writer.staging_dir.exists()


def test_writer_overwrite_replaces_old_folder(tmp_path):
    write_synthetic(tmp_path / "seq", synthetic_content())
    cam0 = synthetic_content()[0]
    with EurocWriter(tmp_path / "seq", overwrite=True) as writer:
        writer.write_camera("cam0", cam0)
        writer.add_image("cam0", 7, np.full((48, 64), 9, np.uint8))
    seq = EurocSequence(tmp_path / "seq")
    assert seq.cam0_t_ns.tolist() == [7] and seq.cam1 is None and len(seq.imu) == 0 and seq.groundtruth is None
    assert seq.imu_noise == {} and seq.T_body_imu is None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seq"]
    (tmp_path / "empty").mkdir()  # an existing empty folder is filled without overwrite
    with EurocWriter(tmp_path / "empty") as writer:
        writer.write_camera("cam0", cam0)
        writer.add_image("cam0", 8, np.full((48, 64), 9, np.uint8))
    assert EurocSequence(tmp_path / "empty").cam0_t_ns.tolist() == [8]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "seq"]


# ------------------------------------------------------------------------------------------- bad input

@pytest.fixture
def broken(tmp_path) -> Path:
    """A small copy of the real folder: yaml, truncated csv files and 3 stereo pairs."""
    if not (MICRO / "mav0").is_dir():
        pytest.skip(f"real EuRoC data absent: {MICRO}")
    src, dst = MICRO / "mav0", tmp_path / "copy" / "mav0"
    for name, rows in (("cam0", 3), ("cam1", 3), ("imu0", 200), ("state_groundtruth_estimate0", 5)):
        (dst / name).mkdir(parents=True)
        shutil.copy(src / name / "sensor.yaml", dst / name / "sensor.yaml")
        lines = (src / name / "data.csv").read_text().splitlines(keepends=True)
        (dst / name / "data.csv").write_text("".join(lines[: rows + 1]))
        if name.startswith("cam"):
            (dst / name / "data").mkdir()
            for line in lines[1: rows + 1]:
                image = line.strip().split(",")[1]
                shutil.copy(src / name / "data" / image, dst / name / "data" / image)
    return tmp_path / "copy"


def edit_line(path: Path, number: int, text: str) -> None:
    lines = path.read_text().splitlines()
    lines[number - 1] = text
    path.write_text("\n".join(lines) + "\n")


def test_broken_copy_reads_when_intact(broken):
    seq = EurocSequence(broken)
    assert len(seq) == 3 and len(seq.imu) == 200 and len(seq.groundtruth) == 5


def test_missing_mav0_and_missing_cam0_csv(broken, tmp_path):
    with pytest.raises(InputError, match="mav0"):
        EurocSequence(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="not a EuRoC"):
        EurocSequence(tmp_path / "empty")
    (broken / "mav0" / "cam0" / "data.csv").unlink()
    with pytest.raises(FormatError) as info:
        EurocSequence(broken)
    assert info.value.path == broken / "mav0" / "cam0" / "data.csv" and "data.csv" in str(info.value)


@pytest.mark.parametrize("name, line, text, match", [
    ("cam0", 3, "1403715273312143104,a.png,extra", "expected 2 fields, got 3"),
    ("cam0", 2, "1.4e18,1403715273262142976.png", "expected an integer"),
    ("imu0", 57, "{t},0.1,0.2,zero,0.4,0.5,0.6", "w_RS_S_z: expected a number"),
    ("imu0", 58, "{t},0.1,0.2,0.3,inf,0.5,0.6", "a_RS_S_x: expected a finite number"),
    ("imu0", 9, "{t},0.1,0.2,0.3,0.4,0.5", "expected 7 fields, got 6"),
    ("state_groundtruth_estimate0", 4, "{t},1,2,3,1,0,0,0", "expected 17 fields"),
])
def test_malformed_row_names_file_and_line(broken, name, line, text, match):
    path = broken / "mav0" / name / "data.csv"
    edit_line(path, line, text.format(t=path.read_text().splitlines()[line - 1].split(",")[0]))
    with pytest.raises(FormatError, match=match) as info:
        EurocSequence(broken)
    assert info.value.path == path and info.value.line == line
    assert f"{path}:{line}:" in str(info.value)


def test_non_monotonic_timestamps_name_the_line(broken):
    path = broken / "mav0" / "cam0" / "data.csv"
    lines = path.read_text().splitlines()
    lines[2], lines[3] = lines[3], lines[2]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match="strictly increasing") as info:
        EurocSequence(broken)
    assert info.value.line == 4 and info.value.path == path
    imu = broken / "mav0" / "imu0" / "data.csv"
    path.write_text("\n".join([lines[0]] + sorted(lines[1:])) + "\n")
    edit_line(imu, 20, imu.read_text().splitlines()[18])  # repeats line 19's time
    with pytest.raises(FormatError, match="not greater") as info:
        EurocSequence(broken)
    assert info.value.line == 20 and info.value.path == imu


def test_missing_images_are_reported_and_skipped(broken):
    cam0, cam1 = broken / "mav0" / "cam0", broken / "mav0" / "cam1"
    t = [int(r[0]) for r in plain_csv(cam0 / "data.csv")]
    (cam0 / "data" / f"{t[1]}.png").unlink()
    (cam1 / "data" / f"{t[2]}.png").unlink()
    with pytest.raises(FormatError, match="does not exist") as info:
        EurocSequence(broken)
    assert info.value.line == 3 and info.value.path == cam0 / "data.csv"
    seq = EurocSequence(broken, allow_missing_cam0=True)
    assert [(c, tt) for c, tt, _ in seq.missing_images] == [("cam0", t[1]), ("cam1", t[2])]
    assert seq.cam0_t_ns.tolist() == [t[0], t[2]] and len(seq) == 2
    frames = list(seq.frames())
    assert [f.t_ns for f in frames] == [t[0], t[2]]
    # The frame after the gap carries the IMU of both intervals.
    assert np.array_equal(frames[1].imu.t_ns, seq.imu.t_ns[(seq.imu.t_ns > t[0]) & (seq.imu.t_ns <= t[2])])
    assert len(frames[1].imu) == 20
    pairs = list(seq.stereo_frames())
    assert pairs[0].right is not None and pairs[1].right is None  # kept, with its right image missing
    for p in (cam0 / "data").iterdir():
        p.unlink()
    with pytest.raises(InputError, match="no cam0 image"):
        EurocSequence(broken)


def test_malformed_yaml_names_the_key(broken):
    yaml_path = broken / "mav0" / "cam0" / "sensor.yaml"
    original = yaml_path.read_text()
    yaml_path.write_text(original.replace("intrinsics:", "intrinsic:"))
    with pytest.raises(FormatError, match="missing key 'intrinsics'") as info:
        EurocSequence(broken)
    assert info.value.path == yaml_path
    yaml_path.write_text(original.replace("rows: 4", "rows: 3"))
    with pytest.raises(FormatError, match="'T_BS': expected rows: 4"):
        EurocSequence(broken)
    yaml_path.write_text(original.replace("0.0, 0.0, 0.0, 1.0]", "0.0, 0.0, 1.0]"))
    with pytest.raises(FormatError, match=r"'T_BS.data': expected a list of 16"):
        EurocSequence(broken)
    yaml_path.write_text(original.replace("resolution: [752, 480]", "resolution: [752]"))
    with pytest.raises(FormatError, match="'resolution'"):
        EurocSequence(broken)
    yaml_path.write_text(original.replace("rate_hz: 20", "rate_hz: [20"))
    with pytest.raises(FormatError, match="invalid YAML") as info:
        EurocSequence(broken)
    assert info.value.line is not None
    imu_yaml = broken / "mav0" / "imu0" / "sensor.yaml"
    yaml_path.write_text(original)
    imu_yaml.write_text(imu_yaml.read_text().replace("gyroscope_random_walk", "gyro_walk"))
    with pytest.raises(FormatError, match="missing key 'gyroscope_random_walk'"):
        EurocSequence(broken)


def test_atomic_writes_and_staged_directories(tmp_path):
    from keyshot_torch.files import staged_directory, staged_files, write_atomic

    def half_then_fail(tmp):
        tmp.write_text("half")
        raise RuntimeError("boom")

    target = tmp_path / "a.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        write_atomic(target, half_then_fail)
    assert target.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]
    assert write_atomic(target, lambda tmp: tmp.write_text("new")) == target and target.read_text() == "new"
    with pytest.raises(InputError, match="parent folder"):
        write_atomic(tmp_path / "missing" / "b.txt", lambda tmp: tmp.write_text("x"))

    out = tmp_path / "run"
    out.mkdir()
    (out / "old.txt").write_text("old")
    with pytest.raises(RuntimeError):
        with staged_directory(out, inputs=()) as staging:
            (staging / "new.txt").write_text("new")
            raise RuntimeError("boom")
    assert sorted(p.name for p in out.iterdir()) == ["old.txt"] and len(list(tmp_path.iterdir())) == 2
    with staged_directory(out, inputs=()) as staging:
        (staging / "new.txt").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == ["new.txt"] and len(list(tmp_path.iterdir())) == 2

    # staged_files merges into a folder: other files stay, nothing appears when the block fails
    with pytest.raises(RuntimeError):
        with staged_files(out, inputs=()) as staging:
            (staging / "extra.txt").write_text("extra")
            raise RuntimeError("boom")
    assert sorted(p.name for p in out.iterdir()) == ["new.txt"] and len(list(tmp_path.iterdir())) == 2
    with staged_files(out, inputs=()) as staging:
        (staging / "extra.txt").write_text("extra")
    assert sorted(p.name for p in out.iterdir()) == ["extra.txt", "new.txt"] and len(list(tmp_path.iterdir())) == 2
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="not a folder"):
        with staged_files(tmp_path / "file", inputs=()):
            pass


def test_unstaged_writer_writes_in_place_for_a_caller_that_stages(tmp_path):
    cam0 = synthetic_content()[0]
    out = tmp_path / "seq"
    out.mkdir()
    with EurocWriter(out, staged=False) as writer:
        writer.write_camera("cam0", cam0)
        writer.add_image("cam0", 7, np.zeros((48, 64), np.uint8))
        assert writer.staging_dir == out and (out / "mav0" / "cam0" / "data" / "7.png").is_file()
    assert [p.name for p in tmp_path.iterdir()] == ["seq"]  # no sibling staging folder
    assert EurocSequence(out).cam0_t_ns.tolist() == [7]
    with pytest.raises(InputError, match="not empty"):
        EurocWriter(out, staged=False, overwrite=True)
    with pytest.raises(RuntimeError):
        with EurocWriter(tmp_path / "other", staged=False) as writer:
            raise RuntimeError("boom")
    assert (tmp_path / "other" / "mav0").is_dir()  # the caller's staging cleans up, not the writer


@pytest.mark.parametrize("old, new, message", [
    ("rate_hz: 20", "rate_hz: 0", "'rate_hz': expected a rate > 0"),
    ("rate_hz: 20", "rate_hz: .nan", "'rate_hz': expected a finite number"),
    ("resolution: [752, 480]", "resolution: [752, 4800000]", "'resolution': expected \\[width, height\\]"),
    ("intrinsics: [", "intrinsics: [-", "'intrinsics': expected focal lengths fx, fy > 0"),
])
def test_camera_yaml_values_that_make_no_sense(broken, old, new, message):
    path = broken / "mav0" / "cam0" / "sensor.yaml"
    assert old in path.read_text()
    path.write_text(path.read_text().replace(old, new, 1))
    with pytest.raises(FormatError, match=message) as info:
        EurocSequence(broken)
    assert info.value.path == path


def test_imu_yaml_reads_exponents_and_refuses_negative_noise(broken):
    from keyshot_torch.sources.euroc import read_imu_yaml

    path = broken / "mav0" / "imu0" / "sensor.yaml"
    text = path.read_text()
    key = next(line.split(":")[0] for line in text.splitlines() if line.startswith("gyroscope_noise_density"))
    lines = [f"{key}: 2e-4" if line.startswith(key) else line for line in text.splitlines()]
    path.write_text("\n".join(lines) + "\n")
    assert read_imu_yaml(path)[1]["gyroscope_noise_density"] == 2e-4
    path.write_text("\n".join(f"{key}: -2e-4" if line.startswith(key) else line for line in lines) + "\n")
    with pytest.raises(FormatError, match="'gyroscope_noise_density': expected a noise density >= 0"):
        read_imu_yaml(path)


@pytest.mark.parametrize("stamp", ["1_403_715_273_262_142_976", "\u0661\u0664\u0660\u0663", "0x10", "9" * 50])
def test_timestamps_are_ascii_integers(tmp_path, stamp):
    from keyshot_torch.sources.euroc import read_image_index, read_imu_csv

    path = tmp_path / "data.csv"
    path.write_text(f"#timestamp [ns],filename\n{stamp},a.png\n", encoding="utf-8")
    with pytest.raises(FormatError, match="timestamp") as info:
        read_image_index(path)
    assert info.value.line == 2
    path.write_text("1,0,0,0,0,0,0\n2,0,0,0,1_0,0,0\n")
    with pytest.raises(FormatError, match="a_RS_S_x: expected a number, got '1_0'"):
        read_imu_csv(path)
