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
