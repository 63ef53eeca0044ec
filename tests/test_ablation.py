"""The ablation runner: grid expansion, config errors, resumability, failures, results maths, backends."""
from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest
import yaml

from keyshot_torch.commands.ablate import ablate_command
from keyshot_torch.errors import InputError
from keyshot_torch.evaluation import ablation
from keyshot_torch.evaluation.ablation_config import (ablation_config_from_dict, expand_cells, load_ablation_config,
                                                      synth_config_dict)
from keyshot_torch.evaluation.ablation_report import SLAM_COLUMNS, relative_changes, results_csv_text, slam_markdown

from conftest import PROJECT_ROOT, shared_path

MH01 = str(PROJECT_ROOT / "configs" / "synth" / "euroc_mh01.yaml")
V101 = str(PROJECT_ROOT / "configs" / "synth" / "euroc_v101.yaml")


@pytest.fixture
def stereo_handheld(tmp_path) -> Path:
    """A stereo hand-held synthetic config (needs no shared data)."""
    path = tmp_path / "stereo_handheld.yaml"
    path.write_text(yaml.safe_dump({"trajectory": "handheld", "rig": {"stereo": True, "width": 64, "height": 48}}))
    return path


def test_grid_expands_to_every_cell_with_unique_names():
    shared_path("euroc_gt", "MH_01_easy.txt")
    config = ablation_config_from_dict({
        "kind": "slam", "seeds": [0, 1], "modes": ["stereo", "stereo-inertial"],
        "sequences": [{"path": MH01, "name": "mh01"}, V101],
        "selectors": [{"name": "geometric"}, {"name": "every5", "selector": "interval", "params": {"every_frames": 5}},
                      {"name": "orbslam3"}]})
    cells = expand_cells(config)
    assert len(cells) == 3 * 2 * 2 * 2
    names = [c.name for c in cells]
    assert len(set(names)) == len(names)
    assert names[:4] == ["geometric__mh01__seed0__stereo", "every5__mh01__seed0__stereo",
                         "orbslam3__mh01__seed0__stereo", "geometric__mh01__seed0__stereo-inertial"]
    assert names[-1] == "orbslam3__euroc_v101__seed1__stereo-inertial"
    assert config.baseline == "orbslam3"
    assert {c.variant.selector for c in cells} == {"geometric", "interval", "orbslam3"}


def test_every_shipped_config_loads():
    shared_path("euroc_gt", "MH_01_easy.txt")
    counts = {}
    for path in sorted((PROJECT_ROOT / "configs" / "ablation").glob("*.yaml")):
        if path.stem == "learned_vs_teacher" and not (PROJECT_ROOT / "out" / "policy_a" / "policy.onnx").exists():
            continue
        counts[path.stem] = len(expand_cells(load_ablation_config(path)))
    assert counts["demo_small"] == 2
    assert counts["euroc_selectors"] == 4 * 2 * 2 * 2
    assert counts["keyshot_parts"] == 9 * 3


def test_bad_config_names_the_entry(stereo_handheld, tmp_path):
    good = {"kind": "slam", "sequences": [str(stereo_handheld)], "selectors": ["interval"]}
    with pytest.raises(InputError, match=r"selectors\[1\] \(nosuch\).*unknown selector 'nosuch'"):
        ablation_config_from_dict({**good, "selectors": ["interval", "nosuch"]})
    with pytest.raises(InputError, match=r"sequences\[1\]: sequence no/such/world.yaml not found"):
        ablation_config_from_dict({**good, "sequences": [str(stereo_handheld), "no/such/world.yaml"]})
    with pytest.raises(InputError, match=r"selectors\[0\] \(interval\).*every_framez"):
        ablation_config_from_dict({**good, "selectors": [{"name": "interval", "params": {"every_framez": 3}}]})
    with pytest.raises(InputError, match="unknown key.*seedz"):
        ablation_config_from_dict({**good, "seedz": [0]})
    with pytest.raises(InputError, match="variant name.*interval.*repeated"):
        ablation_config_from_dict({**good, "selectors": ["interval", "interval"]})
    mono = PROJECT_ROOT / "configs" / "synth" / "handheld.yaml"
    with pytest.raises(InputError, match="needs a stereo rig"):
        ablation_config_from_dict({**good, "sequences": [str(mono)]})
    with pytest.raises(InputError, match=r"variants\[0\] \(x\)\.params.*motion_modl"):
        ablation_config_from_dict({"kind": "keyshot", "sequences": [str(mono)],
                                   "variants": [{"name": "x", "params": {"appearance": {"motion_modl": "affine"}}}]})
    path = tmp_path / "bad.yaml"
    path.write_text("kind: slam\nsequences: [nowhere/seq]\nselectors: [interval]\n")
    with pytest.raises(InputError, match=r"bad.yaml: sequences\[0\].*nowhere/seq"):
        load_ablation_config(path)


def _row(variant, sequence, seed, mode, ate, time, status="ok"):
    return {"cell": f"{variant}__{sequence}__seed{seed}__{mode}", "kind": "slam", "variant": variant,
            "selector": variant, "sequence": sequence, "seed": seed, "mode": mode, "status": status,
            "ate_rmse_m": ate, "keyframes": 10, "selector_ms_per_frame": 1.0, "total_ms_per_frame": time}


def test_relative_change_is_the_change_of_the_paired_means():
    rows = [_row("orbslam3", "a", 0, "stereo", 0.10, 100.0), _row("orbslam3", "b", 0, "stereo", 0.20, 100.0),
            _row("geo", "a", 0, "stereo", 0.075, 110.0), _row("geo", "b", 0, "stereo", 0.15, 108.0),
            # unpaired: the baseline of (c, 0) failed, so neither counts
            _row("orbslam3", "c", 0, "stereo", None, None, status="error"), _row("geo", "c", 0, "stereo", 9.0, 999.0),
            _row("orbslam3", "a", 0, "stereo-inertial", 0.10, 50.0), _row("geo", "a", 0, "stereo-inertial", 0.05, 40.0)]
    changes = {(c["variant"], c["mode"]): c
               for c in relative_changes(rows, "orbslam3", ("ate_rmse_m", "total_ms_per_frame"))}
    assert set(changes) == {("geo", "stereo"), ("geo", "stereo-inertial")}
    stereo = changes[("geo", "stereo")]
    assert stereo["pairs"] == 2
    assert stereo["ate_rmse_m_change_pct"] == pytest.approx(-25.0)        # 0.1125 / 0.15 - 1
    assert stereo["total_ms_per_frame_change_pct"] == pytest.approx(9.0)  # 109 / 100 - 1
    assert changes[("geo", "stereo-inertial")]["ate_rmse_m_change_pct"] == pytest.approx(-50.0)
    text = slam_markdown(rows, "t", "orbslam3", seeds=1)
    assert "| geo | stereo | -25.0 % | +0.0 % | +0.0 % | +9.0 % | 2 |" in text
    assert "## Failed cells" in text and "orbslam3__c__seed0__stereo" in text


def test_results_csv_has_the_slam_columns_and_empty_missing_values():
    rows = [_row("geo", "a", 0, "stereo", 0.1, 5.0), {**_row("geo", "a", 1, "stereo", None, None, "error"),
                                                      "message": "boom"}]
    table = list(csv.DictReader(results_csv_text(rows, "slam").splitlines()))
    assert tuple(table[0].keys()) == SLAM_COLUMNS
    assert table[0]["ate_rmse_m"] == "0.1" and table[1]["ate_rmse_m"] == "" and table[1]["message"] == "boom"


def test_rerun_skips_finished_cells_and_retries_failed_ones(stereo_handheld, tmp_path, monkeypatch):
    config = ablation_config_from_dict({"kind": "slam", "seeds": [0, 1], "sequences": [str(stereo_handheld)],
                                        "selectors": ["interval", "orbslam3"]})
    calls, worlds, failing = [], [], {"orbslam3__stereo_handheld__seed1__stereo"}

    def fake_world(task):
        worlds.append(task.out)
        Path(task.out).mkdir(parents=True)
        (Path(task.out) / "summary.json").write_text("{}")
        return task.out

    def fake_cell(task):
        calls.append(task.cell)
        if task.cell in failing:
            raise RuntimeError("simulated worker failure")
        return {"frames": 10, "keyframes": 2 + task.seed, "ate_rmse_m": 0.01 * (1 + task.seed),
                "total_ms_per_frame": 3.0, "selector_ms_per_frame": 0.5}

    monkeypatch.setattr(ablation, "generate_world_task", fake_world)
    monkeypatch.setattr(ablation, "run_cell_task", fake_cell)
    out = tmp_path / "run"
    first = ablation.run_ablation(config, out, backend="serial", progress=False)
    assert len(calls) == 4 and len(worlds) == 2 and first.computed == 4
    statuses = {r["cell"]: r["status"] for r in first.rows}
    assert statuses.pop("orbslam3__stereo_handheld__seed1__stereo") == "error"
    assert set(statuses.values()) == {"ok"}
    failed = json.loads((out / "cells" / "orbslam3__stereo_handheld__seed1__stereo.json").read_text())
    assert "simulated worker failure" in failed["message"]

    failing.clear()
    second = ablation.run_ablation(config, out, backend="serial", progress=False)
    assert calls[4:] == ["orbslam3__stereo_handheld__seed1__stereo"] and len(worlds) == 2
    assert (second.computed, second.skipped) == (1, 3)
    assert all(r["status"] == "ok" for r in second.rows)
    mtimes = {p.name: p.stat().st_mtime_ns for p in (out / "cells").iterdir()}
    third = ablation.run_ablation(config, out, backend="serial", progress=False)
    assert len(calls) == 5 and (third.computed, third.skipped) == (0, 4)
    assert {p.name: p.stat().st_mtime_ns for p in (out / "cells").iterdir()} == mtimes
    with open(out / "results.csv") as f:
        assert [row["status"] for row in csv.DictReader(f)] == ["ok"] * 4

    changed = ablation_config_from_dict({"kind": "slam", "seeds": [0, 1], "sequences": [str(stereo_handheld)],
                                         "selectors": [{"name": "interval", "params": {"every_frames": 3}},
                                                       "orbslam3"]})
    ablation.run_ablation(changed, out, backend="serial", progress=False)
    assert sorted(calls[5:]) == ["interval__stereo_handheld__seed0__stereo", "interval__stereo_handheld__seed1__stereo"]


# --------------------------------------------------------------------------------- end to end, real cells

@pytest.fixture(scope="module")
def tiny_grid(tmp_path_factory):
    """A 10-frame synthetic MH_01 flight, 3 variants: two selectors and one that fails in its worker (the
    learned selector without a policy raises at its first frame). The world is generated once, here, and the
    cache copied into each backend's run folder."""
    shared_path("euroc_gt", "MH_01_easy.txt")
    root = tmp_path_factory.mktemp("ablation")
    config = {"kind": "slam", "seeds": [0], "modes": ["stereo"], "frames": 10,
              "sequences": [{"path": MH01, "name": "mh01", "synth": {"euroc": {"start_s": 48.0, "duration_s": 1.0}}}],
              "selectors": [{"name": "every4", "selector": "interval", "params": {"every_frames": 4}},
                            {"name": "orbslam3"}, {"name": "learned"}]}
    path = root / "tiny.yaml"
    path.write_text(yaml.safe_dump(config))
    loaded = load_ablation_config(path)
    cell = expand_cells(loaded)[0]
    folder = ablation.world_folder(root / "seed", cell, loaded.frames)
    ablation.generate_world_task(ablation.WorldTask(synth_config_dict(cell.sequence, cell.seed, loaded.frames),
                                                    str(cell.sequence.path), str(folder)))
    return path, root / "seed" / "cache"


def _check_tiny_run(out: Path, summary: dict) -> None:
    assert (summary["cells"], summary["computed"], summary["failed"], summary["worlds_generated"]) == (3, 3, 1, 0)
    with open(out / "results.csv") as f:
        rows = {row["variant"]: row for row in csv.DictReader(f)}
    assert rows["learned"]["status"] == "error" and "policy" in rows["learned"]["message"]
    for name in ("every4", "orbslam3"):
        assert rows[name]["status"] == "ok" and int(rows[name]["frames"]) == 10
        assert 0 <= float(rows[name]["ate_rmse_m"]) < 0.05
        assert (out / rows[name]["run_dir"] / "trajectory.tum").is_file()
    assert int(rows["every4"]["keyframes"]) == 3  # frames 0, 4, 8
    text = (out / "results.md").read_text()
    assert "## Change against orbslam3" in text and "| every4 | stereo |" in text
    for plot in ("ate_vs_keyframes.png", "trajectories.png", "ate_cdf.png"):
        assert (out / plot).stat().st_size > 1000


def test_local_backend_end_to_end(tiny_grid, tmp_path):
    config_path, cache = tiny_grid
    out = tmp_path / "local"
    shutil.copytree(cache, out / "cache")
    summary = ablate_command(config_path, out, backend="local", workers=2, progress=False)
    _check_tiny_run(out, summary)


def test_ray_backend_end_to_end(tiny_grid, tmp_path):
    pytest.importorskip("ray", reason="the ray backend needs ray, which is not importable here")
    config_path, cache = tiny_grid
    out = tmp_path / "ray"
    shutil.copytree(cache, out / "cache")
    summary = ablate_command(config_path, out, backend="ray", workers=1, progress=False)
    _check_tiny_run(out, summary)


def test_unknown_backend_is_an_input_error(tiny_grid, tmp_path):
    with pytest.raises(InputError, match="backend 'slurm'"):
        ablate_command(tiny_grid[0], tmp_path / "x", backend="slurm", progress=False)
