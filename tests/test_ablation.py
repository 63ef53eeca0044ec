"""The ablation runner: grid expansion, config errors, resumability, failures, results maths, backends."""
from __future__ import annotations

import csv
import dataclasses
import json
import multiprocessing
import os
import shutil
import signal
import threading
import time
import typing
from pathlib import Path

import pytest
import yaml

from conftest import PROJECT_ROOT, shared_path
from keyshot_torch.commands.ablate import ablate_command
from keyshot_torch.errors import InputError
from keyshot_torch.evaluation import ablation
from keyshot_torch.evaluation.ablation_backends import Done, Failed, guarded, run_tasks
from keyshot_torch.evaluation.ablation_config import (
    ablation_config_from_dict,
    expand_cells,
    load_ablation_config,
    synth_config_dict,
)
from keyshot_torch.evaluation.ablation_report import (
    SLAM_COLUMNS,
    TIMING_COLUMNS,
    keyshot_markdown,
    keyshot_timing_markdown,
    relative_changes,
    results_csv_text,
    slam_markdown,
    slam_timing_markdown,
    timing_csv_text,
)

MH01 = str(PROJECT_ROOT / "configs" / "synth" / "euroc_mh01.yaml")
V101 = str(PROJECT_ROOT / "configs" / "synth" / "euroc_v101.yaml")
MONO_HANDHELD = str(PROJECT_ROOT / "configs" / "synth" / "handheld.yaml")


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
        data = yaml.safe_load(path.read_text())
        policies = [s["params"]["policy"] for s in data.get("selectors", []) if "policy" in s.get("params", {})]
        if any(not (PROJECT_ROOT / policy).exists() for policy in policies):
            continue  # a trained policy is needed (the config is rejected without it)
        counts[path.stem] = len(expand_cells(load_ablation_config(path)))
    assert counts["seed001_short"] == 10 * 2 * 3
    assert counts["seed001_tables"] == 2 * 10 * 2 * 2
    assert counts["demo_small"] == 2
    assert counts["euroc_selectors"] == 5 * 2 * 2 * 2
    assert counts["keyshot_parts"] == 9 * 3
    if "learned_vs_teacher" in counts:
        assert counts["learned_vs_teacher"] == 4 * 2 * 2 * 2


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
    with pytest.raises(InputError, match=r"seeds\[1\]: expected a seed \(integer\) in 0\.\.4294967295, got -1"):
        ablation_config_from_dict({**good, "seeds": [0, -1]})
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
    assert "| geo | stereo | -25.0 % | +0.0 % | 2 |" in text
    timing = slam_timing_markdown(rows, "t", "orbslam3")
    assert "| geo | stereo | +0.0 % | +9.0 % | 2 |" in timing and "| geo | 1.00 | 405.7 | 1.00 | 40.0 |" in timing
    assert "ms per frame" not in text and "total time" not in text
    assert "## Failed cells" in text and "orbslam3__c__seed0__stereo" in text
    ate_table = text.split("## ATE RMSE [m]")[1].split("## ")[0]
    assert "1 of the 8 values behind this table are missing" in ate_table  # 2 variants x 4 columns x 1 seed


def test_results_csv_has_the_slam_columns_and_empty_missing_values():
    rows = [_row("geo", "a", 0, "stereo", 0.1, 5.0), {**_row("geo", "a", 1, "stereo", None, None, "error"),
                                                      "message": "boom"}]
    table = list(csv.DictReader(results_csv_text(rows, "slam").splitlines()))
    assert tuple(table[0].keys()) == SLAM_COLUMNS and not any("ms_per_frame" in c or "wall" in c for c in SLAM_COLUMNS)
    assert table[0]["ate_rmse_m"] == "0.1" and table[1]["ate_rmse_m"] == "" and table[1]["message"] == "boom"
    timing = list(csv.DictReader(timing_csv_text(rows, "slam").splitlines()))
    assert tuple(timing[0].keys()) == TIMING_COLUMNS["slam"]
    assert timing[0]["total_ms_per_frame"] == "5.0" and timing[1]["total_ms_per_frame"] == ""


@pytest.mark.slow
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


def _keyshot_row(variant, sequence, seed, f1, views=True, status="ok"):
    row = {"cell": f"{variant}__{sequence}__seed{seed}", "kind": "keyshot", "variant": variant,
           "selector": "keyshot", "sequence": sequence, "seed": seed, "mode": None, "status": status}
    if status == "ok":
        row.update(items_precision=0.5, items_recall=0.5, items_f1=0.5, segments_f1=0.25, revisit_recall=1.0,
                   keyframes=10)
        if views:
            row.update(views_precision=f1 + 0.1, views_recall=f1 - 0.1, views_f1=f1)
    return row


def test_keyshot_report_judges_by_views_and_falls_back_to_items():
    rows = [_keyshot_row("a", "synth", 0, 0.8), _keyshot_row("a", "synth", 1, 0.6),
            _keyshot_row("a", "real", 0, None, views=False), _keyshot_row("a", "real", 1, None, status="error")]
    text = keyshot_markdown(rows, "t", seeds=2, tolerance=5)
    assert "views P | views R | views F1 | items P" in text and "`views` (the rule the method is judged by)" in text
    assert "ms/frame" not in text and "| variant | ms/frame | cells |" in keyshot_timing_markdown(rows, "t")
    scores = text.split("## Scores")[1].split("## ")[0]
    assert "| a | 0.800 | 0.600 | 0.700 | 0.500 |" in scores  # views P, R, F1 (mean of the synth seeds), items P
    f1 = text.split("## Boundary F1 (views rule; items where the labels lack item_in_view) per sequence")[1]
    f1 = f1.split("## ")[0]
    assert "| variant | synth (views) | real (items) | mean |" in f1
    assert "| a | 0.700 | 0.500* | 0.633 |" in f1  # real: items F1 of its only finished seed
    assert "1 of the 4 values behind this table are missing" in f1


@dataclasses.dataclass(frozen=True)
class _Square:
    crash: int = -1
    interrupt: int = -1
    sleep_s: float = 0.0


def _square(args: tuple[int, _Square]) -> int:
    i, how = args
    if i == how.crash:
        os._exit(3)  # the worker process dies
    if i == how.interrupt:
        raise KeyboardInterrupt
    time.sleep(how.sleep_s)
    return i * i


@pytest.mark.slow
def test_a_crashing_task_fails_alone_on_the_local_backend():
    tasks = [(i, _Square(crash=1)) for i in range(6)]
    outcomes = dict(run_tasks(_square, tasks, "local", workers=1))
    assert sorted(outcomes) == list(range(6))
    assert isinstance(outcomes.pop(1), Failed)
    assert outcomes == {i: Done(i * i) for i in (0, 2, 3, 4, 5)}


@pytest.mark.slow
def test_an_interrupt_is_no_failure_and_stops_the_local_backend_at_once():
    with pytest.raises(KeyboardInterrupt):
        guarded(_square, (0, _Square(interrupt=0)))
    started = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):  # raised in a worker
        list(run_tasks(_square, [(0, _Square(interrupt=0, sleep_s=60)), (1, _Square(interrupt=0, sleep_s=60))],
                       "local", workers=2))
    timer = threading.Timer(4.0, os.kill, (os.getpid(), signal.SIGINT))  # Ctrl-C while the workers are busy
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            list(run_tasks(_square, [(i, _Square(sleep_s=60)) for i in range(3)], "local", workers=2))
    finally:
        timer.cancel()
    deadline = time.perf_counter() + 10
    while multiprocessing.active_children() and time.perf_counter() < deadline:
        time.sleep(0.1)
    assert not multiprocessing.active_children()
    assert time.perf_counter() - started < 30  # not the 60 s the tasks would take


def _with_default(cls, name: str, value):
    """``cls`` with another default for its field ``name`` (as if its source had changed)."""
    hint = typing.get_type_hints(cls)[name]
    return dataclasses.make_dataclass(cls.__name__, [(name, hint, dataclasses.field(default=value))], bases=(cls,),
                                      frozen=True)


def test_a_changed_default_runs_the_cells_it_affects_again(stereo_handheld, tmp_path, monkeypatch):
    import keyshot_torch.keyshot.config as keyshot_config
    import keyshot_torch.odometry as odometry
    import keyshot_torch.synth.config as synth_config
    from keyshot_torch.selectors import SELECTORS

    calls, worlds = [], []

    def fake_world(task):
        worlds.append(task.out)
        Path(task.out).mkdir(parents=True)
        (Path(task.out) / "summary.json").write_text("{}")
        return task.out

    def fake_cell(task):
        calls.append(task.cell)
        return {"frames": 10, "keyframes": 2}

    monkeypatch.setattr(ablation, "generate_world_task", fake_world)
    monkeypatch.setattr(ablation, "run_cell_task", fake_cell)
    slam = ablation_config_from_dict({"kind": "slam", "sequences": [str(stereo_handheld)],
                                      "selectors": ["interval", "orbslam3"]})

    def cells_run(config, out):
        before = len(calls)
        run = ablation.run_ablation(config, tmp_path / out, backend="serial", progress=False)
        assert run.workers == (1 if run.computed else 0)
        return sorted(c.split("__")[0] for c in calls[before:])

    assert cells_run(slam, "slam") == ["interval", "orbslam3"]
    assert cells_run(slam, "slam") == []
    interval_selector, interval_config = SELECTORS["interval"]
    monkeypatch.setitem(SELECTORS, "interval", (interval_selector, _with_default(interval_config, "every_frames", 7)))
    assert cells_run(slam, "slam") == ["interval"]
    monkeypatch.setattr(odometry, "OdometryConfig", _with_default(odometry.OdometryConfig, "min_depth_m", 0.25))
    assert cells_run(slam, "slam") == ["interval", "orbslam3"]

    keyshot = ablation_config_from_dict({"kind": "keyshot", "sequences": [MONO_HANDHELD],
                                         "variants": ["published", {"name": "short", "params": {"delta_s": 1.6}}]})
    assert cells_run(keyshot, "keyshot") == ["published", "short"] and len(worlds) == 2
    monkeypatch.setattr(keyshot_config, "KeyShotConfig", _with_default(keyshot_config.KeyShotConfig, "delta_s", 3.0))
    assert cells_run(keyshot, "keyshot") == ["published"]  # "short" sets delta_s itself
    monkeypatch.setattr(synth_config, "SynthConfig", _with_default(synth_config.SynthConfig, "frames", 30))
    assert cells_run(keyshot, "keyshot") == ["published", "short"] and len(worlds) == 3  # a new world too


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


def _check_tiny_run(out: Path, summary: dict, workers: int) -> None:
    assert (summary["cells"], summary["computed"], summary["failed"], summary["worlds_generated"]) == (3, 3, 1, 0)
    assert summary["workers"] == workers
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
    with open(out / "timing.csv") as f:
        timing = {row["cell"]: row for row in csv.DictReader(f)}
    assert all(float(timing[row["cell"]]["total_ms_per_frame"]) > 0 for row in rows.values() if row["status"] == "ok")
    assert "## Processing time" in (out / "timing.md").read_text() and "## Processing time" not in text
    assert all(not Path(row["sequence_path"]).is_absolute() for row in rows.values())  # the cached world
    for plot in ("ate_vs_keyframes.png", "trajectories.png", "ate_cdf.png"):
        assert (out / plot).stat().st_size > 1000


@pytest.mark.slow
def test_keyshot_cell_end_to_end_scores_every_rule_its_labels_support(tmp_path):
    """200 frames (64 x 48) of a synthetic hand-held investigation: its labels carry item_in_view, so the cell
    has views scores beside items and segments, and the report judges by views."""
    world = tmp_path / "handheld.yaml"
    world.write_text(yaml.safe_dump({"trajectory": "handheld", "rig": {"width": 64, "height": 48}}))
    config = ablation_config_from_dict({"kind": "keyshot", "frames": 200, "sequences": [str(world)],
                                        "variants": ["published"]})
    out = tmp_path / "run"
    (row,) = ablation.run_ablation(config, out, backend="serial", progress=False).rows
    assert row["status"] == "ok" and row["frames"] == 200
    for rule in ("views", "items", "segments"):
        assert 0 <= row[f"{rule}_precision"] <= 1 and 0 <= row[f"{rule}_recall"] <= 1
    assert "| variant | handheld (views) | mean |" in (out / "results.md").read_text()
    assert (out / "f1_vs_keyframes.png").stat().st_size > 1000


@pytest.mark.slow
def test_local_backend_end_to_end(tiny_grid, tmp_path):
    config_path, cache = tiny_grid
    out = tmp_path / "local"
    shutil.copytree(cache, out / "cache")
    summary = ablate_command(config_path, out, backend="local", workers=2, progress=False)
    _check_tiny_run(out, summary, workers=2)


@pytest.mark.slow
def test_ray_backend_end_to_end(tiny_grid, tmp_path):
    pytest.importorskip("ray", reason="the ray backend needs ray, which is not importable here")
    config_path, cache = tiny_grid
    out = tmp_path / "ray"
    shutil.copytree(cache, out / "cache")
    summary = ablate_command(config_path, out, backend="ray", workers=1, progress=False)
    _check_tiny_run(out, summary, workers=1)


@pytest.mark.slow
def test_unknown_backend_is_an_input_error(tiny_grid, tmp_path):
    with pytest.raises(InputError, match="backend 'slurm'"):
        ablate_command(tiny_grid[0], tmp_path / "x", backend="slurm", progress=False)
