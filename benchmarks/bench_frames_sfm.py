"""Frames for reconstruction judged by SfM: the keyshot selection against uniform sampling and the sharpest frame
per window at the same budgets, and every analysed frame (the dense reference).

For each input: the key-shot analysis runs once; budgets are fractions of the analysed frames (default 10 % and
20 %) and the keyshot selection's own ``--auto`` count (the baselines then get the same count). Every selection's
frames are judged by :func:`keyshot_torch.frames.sfm.run_sfm` (SIFT at ``--max-size`` pixels). Path error:
against the truth on a synthetic world (``ate_m``, metres, Sim(3)); against the dense reconstruction on a real video
(``ate_rel``: RMSE after Sim(3) over the dense path's RMS extent, cameras matched by frame).

Usage (from the project root, nice'd; ~10 min per input on 2 cores)::

    python benchmarks/bench_frames_sfm.py --out bench_frames --input NAME=PATH[@fx,fy,cx,cy][:FRAMES] ...

(``@...``: known pinhole intrinsics; ``:FRAMES``: only the first FRAMES frames of the input; a synthetic world
has its own intrinsics and truth, and needs no dense reference: ``--no-dense-for NAME``.)

Writes ``OUT/results.csv`` and ``OUT/results.md`` (the table, with the command) and caches each input's analysis
and images under ``OUT/cache/NAME`` (delete it to redo an input).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from keyshot_torch.evaluation.sfm_path import path_error, truth_camera_poses
from keyshot_torch.frames.analysis import analyse, image_name, write_images
from keyshot_torch.frames.config import SelectionConfig, SfmConfig
from keyshot_torch.frames.features import FrameFeatures
from keyshot_torch.frames.run import source_camera
from keyshot_torch.frames.selection import FrameSignals, select
from keyshot_torch.frames.sfm import read_models, run_sfm
from keyshot_torch.sources.euroc import EurocSequence
from keyshot_torch.sources.open import open_sequence

COLUMNS = ["input", "budget", "selector", "kept", "registered", "registered_any", "models", "points3D",
           "reprojection_error_px", "track_length", "ate_m", "ate_rel", "seconds"]
VIDEO = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "video"
DEFAULT_CLIPS = (("room", "ridgesfm_room_walk_first_14s.mp4@667.0068,667.6848,431.9735,239.3123"),
                 ("cockatoo", "cockatoo_handheld.mp4"), ("bear", "cotracker_bear.mp4"), ("cat", "cotracker_cat.mp4"))
"""The room walk's intrinsics are the phone's at 854x480 (SOURCES.md)."""
SIGNAL_FIELDS = ("frames", "t_ns", "steps", "measured", "similarity", "sharpness", "segments", "revisits")
FEATURE_FIELDS = ("points", "descriptors", "counts")


def cached_signals(name: str, source, cache: Path, limit: int | None) -> tuple[FrameSignals, int]:
    path = cache / "signals.npz"
    if path.is_file():
        data = np.load(path)
        if all(f"features_{k}" in data for k in FEATURE_FIELDS):  # else an older cache: analyse again
            fields = {k: data[k] for k in SIGNAL_FIELDS}
            features = FrameFeatures(*(data[f"features_{k}"] for k in FEATURE_FIELDS))
            return FrameSignals(**fields, size=tuple(int(v) for v in data["size"]), features=features), \
                int(data["stride"])
    signals, result = analyse(source, progress=False, limit=limit)
    stride = int(result.parameters["analysis_stride"])
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(path, **{k: getattr(signals, k) for k in SIGNAL_FIELDS}, size=np.array(signals.size),
             stride=np.array(stride), **{f"features_{k}": getattr(signals.features, k) for k in FEATURE_FIELDS})
    return signals, stride


def judge(name, selector, budget_label, frames, source, stride, cache, camera, config, truth, dense_poses):
    """SfM on ``frames`` (source indices); one row of the table, and the poses."""
    pool = cache / "images"
    missing = [f for f in frames if not (pool / image_name(f, "jpg")).is_file()]
    if missing:
        write_images(source, missing, pool, stride, progress=False)
    folder = cache / "runs" / f"{selector}_{budget_label}"
    reused = _reuse(folder, frames)
    if reused is not None:
        row, poses = reused
    else:
        shutil.rmtree(folder, ignore_errors=True)
        (folder / "images").mkdir(parents=True)
        for f in frames:
            os.link(pool / image_name(f, "jpg"), folder / "images" / image_name(f, "jpg"))
        result = run_sfm(folder / "images", folder / "work", config, camera, sparse_dir=folder / "sparse")
        shutil.rmtree(folder / "work", ignore_errors=True)
        row = {"input": name, "budget": budget_label, "selector": selector, "kept": len(frames),
               **{k: v for k, v in result.summary().items() if k in COLUMNS}}
        poses = result.T_world_cam
    row["ate_m"], row["ate_rel"] = float("nan"), float("nan")
    if truth is not None:
        error = path_error(poses, truth)
        row["ate_m"], row["ate_rel"] = error["ate"], error["ate_relative"]
    elif dense_poses is not None and selector != "all":
        row["ate_rel"] = path_error(poses, dense_poses)["ate_relative"]
    (folder / "sfm.json").write_text(json.dumps(row, indent=1) + "\n")
    print(("reused " if reused is not None else "") + " ".join(f"{k}={_text(row[k])}" for k in COLUMNS), flush=True)
    return row, poses


def _reuse(folder: Path, frames: list[int]):
    """The row and poses of an earlier run of exactly these frames (its images and sfm.json are there)."""
    if not (folder / "sfm.json").is_file() or not (folder / "images").is_dir():
        return None
    if sorted(p.name for p in (folder / "images").iterdir()) != sorted(image_name(f, "jpg") for f in frames):
        return None
    row = json.loads((folder / "sfm.json").read_text())
    counted = read_models(folder / "sparse", len(frames))  # recounted: only models with 3D points
    row.update({k: v for k, v in counted.summary().items() if k in COLUMNS and k != "seconds"})
    return row, counted.T_world_cam


def _text(value) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def bench_input(name: str, path: Path, camera_text: str | None, fractions, config: SfmConfig, out: Path,
                dense: bool, limit: int | None = None) -> list[dict]:
    source = open_sequence(path)
    cache = out / "cache" / name
    signals, stride = cached_signals(name, source, cache, limit)
    camera = source_camera(source, tuple(float(v) for v in camera_text.split(",")) if camera_text else None)
    truth = truth_camera_poses(source.root) if isinstance(source, EurocSequence) and source.groundtruth is not None \
        else None
    rows, dense_poses = [], None
    if dense:
        row, dense_poses = judge(name, "all", "all", [int(f) for f in signals.frames], source, stride, cache, camera,
                                 config, truth, None)
        rows.append(row)
    auto = select(signals, "keyshot", None, SelectionConfig())
    budgets = [(f"{round(100 * f)}%", max(2, round(f * len(signals)))) for f in fractions]
    budgets.append((f"auto({len(auto)})", len(auto)))
    for label, budget in budgets:
        for selector in ("keyshot", "uniform", "sharpest"):
            kept = auto if (selector == "keyshot" and label.startswith("auto")) else select(signals, selector, budget)
            frames = [int(signals.frames[k.position]) for k in kept]
            row, _ = judge(name, selector, label, frames, source, stride, cache, camera, config, truth, dense_poses)
            rows.append(row)
    return rows


def write_tables(rows: list[dict], out: Path, command: str) -> None:
    with open(out / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, COLUMNS, lineterminator="\n")
        writer.writeheader()
        writer.writerows([{k: _text(r[k]) for k in COLUMNS} for r in rows])
    lines = [f"Made by: `{command}`", "", "| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(_text(r[k]) for k in COLUMNS) + " |" for r in rows]
    (out / "results.md").write_text("\n".join(lines) + "\n")


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench_frames"))
    parser.add_argument("--input", action="append", default=None, metavar="NAME=PATH[@fx,fy,cx,cy][:FRAMES]",
                        help="default: the real clips of ../shared/data/video that exist (the room walk with its "
                             "phone intrinsics)")
    parser.add_argument("--fractions", type=float, nargs="+", default=[0.1, 0.2])
    parser.add_argument("--max-size", type=int, default=SfmConfig().max_image_size)
    parser.add_argument("--no-dense-for", nargs="*", default=[], metavar="NAME",
                        help="inputs without the dense reference (synthetic worlds: the truth is the reference)")
    args = parser.parse_args(argv)
    if args.input is None:
        args.input = [f"{name}={VIDEO / file}" for name, file in DEFAULT_CLIPS if (VIDEO / file.split("@")[0]).is_file()]
    if not args.input:
        print(f"no inputs: {VIDEO} is missing; give --input NAME=PATH", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    config = SfmConfig(max_image_size=args.max_size)
    command = "python benchmarks/bench_frames_sfm.py " + " ".join(argv)
    rows = []
    results = args.out / "rows.jsonl"
    done = [json.loads(line) for line in results.read_text().splitlines()] if results.is_file() else []
    finished = {r["input"] for r in done}
    rows += done
    for spec in args.input:
        name, _, rest = spec.partition("=")
        rest, _, frames = rest.partition(":")
        path, _, camera = rest.partition("@")
        if name in finished:
            continue
        started = time.perf_counter()
        new = bench_input(name, Path(path), camera or None, args.fractions, config, args.out,
                          name not in args.no_dense_for, int(frames) if frames else None)
        with open(results, "a") as f:
            f.writelines(json.dumps(r) + "\n" for r in new)
        rows += new
        write_tables(rows, args.out, command)
        print(f"{name}: {time.perf_counter() - started:.0f} s", flush=True)
    write_tables(rows, args.out, command)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
