"""The CLI contract: one-line errors naming what is wrong, exit code 2, no half-written output."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from keyshot_torch.cli import main
from conftest import PROJECT_ROOT, shared_path

EUROC = ("euroc_micro_V1_01",)


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def assert_one_line_error(code, err, *fragments):
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def small_euroc_copy(tmp_path, n_images=5):
    """cam0 csv/yaml of the real folder with its first few images; the full IMU csv."""
    src = shared_path(*EUROC) / "mav0"
    dst = tmp_path / "seq" / "mav0"
    for name in ("cam0", "imu0"):
        (dst / name).mkdir(parents=True)
        shutil.copy(src / name / "sensor.yaml", dst / name / "sensor.yaml")
    shutil.copy(src / "imu0/data.csv", dst / "imu0/data.csv")
    lines = (src / "cam0/data.csv").read_text().splitlines()[: n_images + 1]
    (dst / "cam0/data.csv").write_text("\n".join(lines) + "\n")
    (dst / "cam0/data").mkdir()
    for line in lines[1:]:
        name = line.split(",")[1]
        shutil.copy(src / "cam0/data" / name, dst / "cam0/data" / name)
    return dst.parent


def test_info_on_real_euroc(capsys):
    code, out, err = run(capsys, "info", shared_path(*EUROC))
    assert code == 0, err
    assert "95" in out and "752 x 480" in out


def test_info_missing_data_csv(capsys, tmp_path):
    seq = small_euroc_copy(tmp_path)
    (seq / "mav0/cam0/data.csv").unlink()
    code, _, err = run(capsys, "info", seq)
    assert_one_line_error(code, err, "cam0", "data.csv")


def test_info_malformed_row_names_file_and_line(capsys, tmp_path):
    seq = small_euroc_copy(tmp_path)
    csv_path = seq / "mav0/cam0/data.csv"
    lines = csv_path.read_text().splitlines()
    lines[3] = "not-a-timestamp,x.png"
    csv_path.write_text("\n".join(lines) + "\n")
    code, _, err = run(capsys, "info", seq)
    assert_one_line_error(code, err, "data.csv:4")


def test_info_non_monotonic_timestamp(capsys, tmp_path):
    seq = small_euroc_copy(tmp_path)
    csv_path = seq / "mav0/cam0/data.csv"
    lines = csv_path.read_text().splitlines()
    lines[2], lines[3] = lines[3], lines[2]
    csv_path.write_text("\n".join(lines) + "\n")
    code, _, err = run(capsys, "info", seq)
    assert_one_line_error(code, err, "data.csv:4")


def test_missing_image_names_file_and_line_unless_allowed(capsys, tmp_path):
    seq = small_euroc_copy(tmp_path)
    second = sorted((seq / "mav0/cam0/data").iterdir())[1]
    second.unlink()
    code, _, err = run(capsys, "info", seq)
    assert_one_line_error(code, err, "data.csv:3", second.name, "does not exist")
    code, out, err = run(capsys, "info", seq, "--allow-missing")
    assert code == 0, err
    assert "missing_images      1" in out and "frames              4" in out


def test_synth_unknown_config_key(capsys, tmp_path):
    config = tmp_path / "bad.yaml"
    config.write_text("trajectory: handheld\nrig:\n  widht: 320\n")
    out_dir = tmp_path / "out"
    code, _, err = run(capsys, "synth", out_dir, "--config", config, "--quiet")
    assert_one_line_error(code, err, "bad.yaml", "widht")
    assert not out_dir.exists() and not list(tmp_path.glob("out.tmp-*"))


def test_synth_refuses_existing_output(capsys, tmp_path):
    (tmp_path / "out").mkdir()
    code, _, err = run(capsys, "synth", tmp_path / "out", "--frames", "2", "--quiet")
    assert_one_line_error(code, err, "exists", "--overwrite")


def test_synth_bad_frame_count(capsys, tmp_path):
    code, _, err = run(capsys, "synth", tmp_path / "out", "--frames", "0", "--quiet")
    assert_one_line_error(code, err, "frames")
    assert not (tmp_path / "out").exists()


def test_synth_negative_seed_is_one_line(capsys, tmp_path):
    code, _, err = run(capsys, "synth", tmp_path / "out", "--seed", "-1", "--frames", "2", "--quiet")
    assert_one_line_error(code, err, "seed", "expected a seed (integer) in 0..4294967295, got -1")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("text, fragments", [
    ("rig: {width: 0}\n", ("s.yaml.rig: width: expected an image width >= 8 pixels, got 0",)),
    ("rig: {fx: -400.0}\n", ("s.yaml.rig: fx: expected a focal length > 0",)),
    ("rig: {fps: .inf}\n", ("s.yaml.rig.fps: expected a finite number, got inf",)),
    ("scene: {texture_px: 2}\n", ("s.yaml.scene: texture_px",)),
    ("render: {noise_std: -0.1}\n", ("s.yaml.render: noise_std",)),
    ("imu: {rate_hz: 0.0}\n", ("s.yaml.imu: rate_hz",)),
    ("euroc: {duration_s: -1.0}\n", ("s.yaml.euroc: duration_s",)),
    ("frames: 0\n", ("s.yaml: frames: expected a frame count >= 1",)),
    ("rig: {fx: 1e-2}\nframes: 0\n", ("s.yaml: frames",)),  # 1e-2 is a number, so frames is the first error
])
def test_synth_config_out_of_range_is_one_line(capsys, tmp_path, text, fragments):
    (tmp_path / "s.yaml").write_text(text)
    code, _, err = run(capsys, "synth", tmp_path / "out", "--config", tmp_path / "s.yaml", "--quiet")
    assert_one_line_error(code, err, *fragments)
    assert not (tmp_path / "out").exists()


def tiny_image_folder(path, n=3):
    import cv2
    import numpy as np

    path.mkdir()
    for i in range(n):
        cv2.imwrite(str(path / f"{i:03d}.png"), np.full((24, 32, 3), 40 * i, np.uint8))
    return path


@pytest.mark.parametrize("text, fragments", [
    ("delta_s: .inf\n", ("k.yaml.delta_s", "expected a finite number, got inf")),
    ("boundary_window_s: .nan\n", ("k.yaml.boundary_window_s", "expected a finite number, got nan")),
    ("seed: -1\n", ("k.yaml.seed", "expected a seed")),
])
def test_video_config_with_nonsense_numbers_is_one_line(capsys, tmp_path, text, fragments):
    (tmp_path / "k.yaml").write_text(text)
    code, _, err = run(capsys, "video", tiny_image_folder(tmp_path / "img"), "--out", tmp_path / "run",
                       "--config", tmp_path / "k.yaml", "--quiet")
    assert_one_line_error(code, err, *fragments)
    assert not (tmp_path / "run").exists()


def test_odometry_config_with_a_negative_seed_is_one_line(capsys, tmp_path):
    (tmp_path / "o.yaml").write_text("seed: -1\n")
    code, _, err = run(capsys, "odometry", tmp_path / "seq", "--selector", "geometric", "--config",
                       tmp_path / "o.yaml", "--out", tmp_path / "out", "--quiet")
    assert_one_line_error(code, err, "o.yaml.seed", "expected a seed")


def test_console_script_error_has_no_traceback(tmp_path):
    exe = PROJECT_ROOT / ".venv" / "bin" / "keyshot"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "keyshot_torch.cli"]
    result = subprocess.run(cmd + ["info", str(tmp_path / "nothing-here")], capture_output=True, text=True)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("command", ["synth", "info", "demo"])
def test_help_lists_defaults(capsys, command):
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    assert "--quiet" in capsys.readouterr().out


def test_ate_json_matches_published_fr2_desk_figures(capsys, tmp_path):
    folder = shared_path("tum_fr2_desk")
    plot = tmp_path / "ate.png"
    code, out, err = run(capsys, "ate", folder / "fr2_desk_groundtruth.txt", folder / "fr2_desk_ORB.txt",
                         "--json", "--plot", plot)
    assert code == 0, err
    stats = json.loads(out)
    assert set(stats) >= {"rmse", "mean", "median", "std", "min", "max", "count", "scale"}
    assert abs(stats["rmse"] - 0.008119) < 1e-6 and abs(stats["mean"] - 0.007492) < 1e-6
    assert abs(stats["median"] - 0.007415) < 1e-6 and stats["scale"] == 1.0
    assert plot.stat().st_size > 10_000


def test_ate_without_overlap_is_one_line(capsys, tmp_path):
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    a.write_text("".join(f"{t}.0 {t} 0 0 0 0 0 1\n" for t in range(10)))
    b.write_text("".join(f"{t + 100}.0 {t} 0 0 0 0 0 1\n" for t in range(10)))
    code, _, err = run(capsys, "ate", a, b)
    assert_one_line_error(code, err, "overlap")


@pytest.mark.parametrize("command", ["ate", "reconstruct"])
def test_tum_file_with_nanosecond_stamps_is_a_one_line_error(capsys, tmp_path, command):
    # EuRoC-style 19-digit stamps where TUM's seconds belong: once an OverflowError traceback.
    stamps = (1403715273262142976, 1403715273312143104, 1403715273362142976)
    poses = tmp_path / "ns.tum"
    poses.write_text("# timestamp tx ty tz qx qy qz qw\n" +
                     "".join(f"{t} {k} 0 0 0 0 0 1\n" for k, t in enumerate(stamps)))
    if command == "ate":
        code, _, err = run(capsys, "ate", poses, poses)
    else:
        code, _, err = run(capsys, "reconstruct", shared_path(*EUROC), "--out", tmp_path / "rec",
                           "--poses", poses, "--quiet")
        assert not (tmp_path / "rec").exists()
    assert_one_line_error(code, err, f"keyshot {command}: error: {poses}:2: timestamp",
                          "look like nanoseconds", "1403715273.262142976")
