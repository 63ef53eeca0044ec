"""`keyshot demo`: its inputs are checked before any work, with one line naming what is missing."""
from __future__ import annotations

import json

import pytest

from keyshot_torch import cli, demo
from keyshot_torch.errors import InputError


def test_missing_repository_configs_are_named(tmp_path, monkeypatch):
    monkeypatch.setattr(demo, "PROJECT_ROOT", tmp_path)
    with pytest.raises(InputError, match="configs/train/demo.yaml"):
        demo._check_inputs()


def test_missing_euroc_trajectories_fail_in_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(demo, "PROJECT_ROOT", tmp_path / "project")
    for relative in (demo.TRAIN_CONFIG, demo.ABLATION_CONFIG, demo.EUROC_CONFIG):
        (tmp_path / "project" / relative).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / "project" / relative).write_text("{}\n")
    assert cli.main(["demo", "--out", str(tmp_path / "out"), "--quiet"]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "MH_01_easy.txt" in error and "euroc_gt" in error
    assert not (tmp_path / "out").exists()


def _fake_results(scale: float) -> dict:
    odometry = {name: {"frames": 300, "keyframes": 12, "ate_rmse_m": 0.01, "ate_keyframes_rmse_m": 0.02,
                       "front_end_ms_per_frame": 30.0 * scale, "selector_ms_per_frame": 1.0 * scale}
                for name in demo.SELECTORS}
    return {"odometry": odometry, "segment": {"start": 0, "end": 50, "keyshot": 20, "keyframes": [10, 20]},
            "policy": {"config_hash": "abc", "parameters": 1000}, "export": "policy.onnx",
            "capture": {"frames": 530, "events": 40, "latency_total_median_ms": 50.0 * scale},
            "reconstruction": {"keyframes": 5, "points": 1000, "seconds": 12.0 * scale},
            "frames": {"kept": 24, "sfm_registered": 24, "sfm_seconds": 30.0 * scale, "seconds": 40.0 * scale}}


def test_the_index_holds_no_wall_clock_time(tmp_path):
    """Two runs that differ only in their timings write the same index.html; timing.json holds the times."""
    for relative, text in (("keyshot/score.txt", "scores\n"), ("ablation/results.md", "# Ablation\n")):
        (tmp_path / relative).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / relative).write_text(text)
    pages, timings = [], []
    for scale in (1.0, 1.7):
        index = demo._write_index(tmp_path, _fake_results(scale), {"synthetic worlds": 100.0 * scale})
        pages.append(index.read_bytes())
        timings.append(json.loads((tmp_path / "timing.json").read_text()))
    assert pages[0] == pages[1] and b'href="timing.json"' in pages[0]
    assert timings[1]["steps_s"] == {"synthetic worlds": 170.0}
    assert timings[1]["odometry"]["geometric"]["front_end_ms_per_frame"] == 51.0
    assert timings[1]["capture"] == {"latency_total_median_ms": 85.0}
    assert timings[1]["reconstruction"] == {"seconds": 20.4}
    assert timings[1]["frames"] == {"sfm_seconds": 51.0, "seconds": 68.0}
