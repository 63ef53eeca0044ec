"""`keyshot select` end to end, and the still-camera behaviour on the real (static) EuRoC window."""
from __future__ import annotations

import csv

import pytest

from keyshot_torch.cli import main
from keyshot_torch.config import load_config
from keyshot_torch.selectors import make_selector, run_selector
from keyshot_torch.sources.euroc import EurocSequence
from keyshot_torch.synth.config import SynthConfig
from keyshot_torch.synth.generate import generate_world
from keyshot_torch.tracking.frontend import stereo_observations
from conftest import shared_path

pytestmark = pytest.mark.slow  # end-to-end runs over whole sequences


def test_real_static_euroc_window_gives_no_visual_keyframes():
    """The vehicle stands still in this window: only the first frame is a key-frame, whatever the rule."""
    sequence = EurocSequence(shared_path("euroc_micro_V1_01"))
    observations = list(stereo_observations(sequence, poses="groundtruth"))
    assert len(observations) == 95 and min(o.num_points for o in observations) > 300
    for name, params in (("geometric", None), ("orbslam3", {"sensor": "stereo"}),
                         ("orbslam3", {"sensor": "imu_stereo"}), ("vins", None)):
        decisions, _ = run_selector(make_selector(name, params), observations)
        keyframes = [d for d in decisions if d.is_keyframe]
        if params and params["sensor"] == "imu_stereo":
            # ORB-SLAM3's inertial modes insert every 0.5 s regardless of motion (rule c3)
            assert {d.reason for d in keyframes[1:]} == {"orb_c3"}
            continue
        assert [(d.index, d.reason) for d in keyframes] == [(0, "first")], name


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    out = tmp_path_factory.mktemp("select") / "world"
    generate_world(load_config(SynthConfig, frames=60), out, progress=False)
    return out


def test_select_writes_keyframes_and_stats(world, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["select", str(world), "--selector", "geometric", "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    with open(out / "keyframes.csv") as f:
        rows = list(csv.DictReader(f))
    assert rows and rows[0] == {"t_ns": rows[0]["t_ns"], "frame_index": "0", "reason": "first"}
    assert f"keyframes               {len(rows)}" in printed
    with open(out / "stats.csv") as f:
        stats = list(csv.DictReader(f))
    assert len(stats) == 60 and {"frame_index", "t_ns", "matched", "changed"} <= set(stats[0])


def test_select_bad_input_is_one_line(world, tmp_path, capsys):
    assert main(["select", str(world), "--selector", "nonsense", "--quiet"]) == 2
    assert "unknown selector 'nonsense'" in capsys.readouterr().err
    config = tmp_path / "params.yaml"
    config.write_text("zone_widht_deg: 5\n")
    assert main(["select", str(world), "--selector", "geometric", "--config", str(config), "--quiet"]) == 2
    assert "zone_widht_deg" in capsys.readouterr().err
    real = shared_path("euroc_micro_V1_01")
    assert main(["select", str(real), "--selector", "geometric", "--front-end", "oracle", "--quiet"]) == 2
    assert "synthetic world" in capsys.readouterr().err


def damaged_copy(world, tmp_path, name, damage):
    import shutil

    copy = tmp_path / name
    shutil.copytree(world, copy, ignore=shutil.ignore_patterns("data"))
    for camera in (world / "mav0").iterdir():
        if (camera / "data").is_dir():  # the images are not damaged: link them
            (copy / "mav0" / camera.name / "data").symlink_to(camera / "data")
        elif (camera / "data.csv").is_file():
            shutil.copy(camera / "data.csv", copy / "mav0" / camera.name / "data.csv")
    damage(copy)
    return copy


def _cut(path, keep):
    data = path.read_bytes()
    path.write_bytes(data[:int(len(data) * keep)])


def _landmark_value(text):
    def damage(copy):
        lines = (copy / "landmarks.csv").read_text().splitlines()
        fields = lines[3].split(",")  # line 4: the header, then landmarks 0, 1, 2
        fields[2] = text
        lines[3] = ",".join(fields)
        (copy / "landmarks.csv").write_text("\n".join(lines) + "\n")
    return damage


def _observation_arrays(**changes):
    import numpy as np

    def damage(copy):
        with np.load(copy / "observations.npz") as data:
            arrays = {k: data[k] for k in data.files}
        for key, value in changes.items():
            if value is None:
                del arrays[key]
            else:
                arrays[key] = value(arrays[key])
        np.savez(copy / "observations.npz", **arrays)
    return damage


@pytest.mark.parametrize("damage, fragments", [
    (lambda c: _cut(c / "observations.npz", 0.5), ("observations.npz", "not a readable .npz")),
    (lambda c: _cut(c / "observations.npz", 0.98), ("observations.npz", "not a readable .npz")),
    (_landmark_value("abc"), ("landmarks.csv:4", "y: expected a number, got 'abc'")),
    (_landmark_value("nan"), ("landmarks.csv:4", "y: expected a finite number, got 'nan'")),
    (_landmark_value("1,2"), ("landmarks.csv:4", "expected 8 fields, got 9")),
    (_observation_arrays(depth=None), ("observations.npz", "missing array(s) depth")),
    (_observation_arrays(u=lambda u: u.astype(object)), ("observations.npz", "not a readable .npz")),
    (_observation_arrays(landmark_id=lambda i: i + 10 ** 6), ("observations.npz", "landmark_id: expected")),
    (_observation_arrays(depth=lambda d: -d), ("observations.npz", "depth: expected depths > 0")),
    (_observation_arrays(v=lambda v: v * float("nan")), ("observations.npz", "v: expected finite")),
    (_observation_arrays(frame_index=lambda f: f[::-1]), ("observations.npz", "sorted by frame")),
])
def test_a_damaged_world_is_one_line(world, tmp_path, capfd, damage, fragments):
    copy = damaged_copy(world, tmp_path, "damaged", damage)
    code = main(["select", str(copy), "--selector", "geometric", "--quiet"])
    err = capfd.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert all(f in err for f in fragments), err
