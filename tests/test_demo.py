"""`keyshot demo`: its inputs are checked before any work, with one line naming what is missing."""
from __future__ import annotations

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
