"""The run folder of ``keyshot frames``: frames for reconstruction from a video, an image folder or a EuRoC folder.

Written under a temporary name beside ``DIR`` and renamed when complete:

* ``images/frame_NNNNNN.jpg`` (or ``.png``): the kept frames at the source's full resolution, JPEG quality
  ``FramesConfig.jpeg_quality``; the name carries the source frame index, so name order is time order;
* ``frames.csv``: ``frame, t_ns, file, reason, sharpness, relative_sharpness, overlap`` (the estimated overlap
  with the previous kept frame) and, after SfM, ``registered``;
* ``selection.json``: what was read and kept (frames analysed, unreadable frames skipped, a truncated video,
  revisits, the selector and its budget);
* with SfM (``--sfm``, ``--format colmap`` or ``nerfstudio``): ``sparse/0`` (the largest COLMAP model,
  ``sparse/1``... the others), ``sfm.json`` (the judge's figures, :mod:`keyshot_torch.frames.sfm`; on a
  synthetic world also the camera-centre error against the truth), ``camera_path.png``, and for ``--sfm`` or
  ``--format nerfstudio`` ``transforms.json`` (:mod:`keyshot_torch.frames.nerfstudio`);
* ``report.html``; ``timing.json``.
"""
from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np

from ..appearance.sharpness import relative_sharpness
from ..errors import InputError
from ..evaluation.sfm_path import path_error, truth_camera_poses
from ..files import staged_directory, write_csv_atomic, write_timing
from ..keyshot.config import KeyShotConfig
from ..keyshot.video_run import frames_reading, prepare_out
from ..sources.euroc import EurocSequence
from ..sources.open import open_sequence
from ..types import Camera
from .analysis import Reading, analyse, write_images
from .config import FramesConfig
from .nerfstudio import write_transforms
from .report import CAMERA_PATH_PNG, REPORT_HTML, plot_camera_path, write_report
from .selection import select
from .sfm import require_pycolmap, run_sfm

FORMATS = ("images", "colmap", "nerfstudio")
IMAGES_DIR = "images"
FRAMES_CSV = "frames.csv"
SELECTION_JSON = "selection.json"
SFM_JSON = "sfm.json"
TRANSFORMS_JSON = "transforms.json"
SPARSE_DIR = "sparse"


def source_camera(source, pinhole: tuple[float, float, float, float] | None) -> Camera | None:
    """Known intrinsics of the full images: ``pinhole = (fx, fy, cx, cy)`` when given, else a EuRoC folder's
    cam0 (with its distortion), else None (SfM estimates them)."""
    if pinhole is not None:
        if len(pinhole) != 4 or not all(np.isfinite(pinhole)) or pinhole[0] <= 0 or pinhole[1] <= 0:
            raise InputError(f"--camera: expected fx,fy,cx,cy with positive focal lengths, got {pinhole}")
        width, height = source.resolution if hasattr(source, "resolution") else (source.cam0.width,
                                                                               source.cam0.height)
        return Camera(int(width), int(height), *map(float, pinhole))
    return source.cam0 if isinstance(source, EurocSequence) else None


def truth_of(source) -> dict[int, np.ndarray] | None:
    """The true camera poses of a EuRoC-layout source with ground truth (a synthetic world), else None."""
    if isinstance(source, EurocSequence) and source.groundtruth is not None:
        return truth_camera_poses(source.root)
    return None


def sfm_summary(result, truth: dict | None) -> dict:
    """The judge's figures, with the camera-centre error against ``truth`` when given."""
    summary = result.summary()
    if truth is not None:
        error = path_error(result.T_world_cam, truth)
        summary.update({"ate_m": error["ate"], "ate_relative": error["ate_relative"], "ate_matched": error["matched"]})
    return summary


def write_frames_run(input_path: str | Path, out_dir: str | Path, *, budget: int | None = None,
                     selector: str = "keyshot", output_format: str = "images", sfm: bool = False,
                     config: FramesConfig | None = None, keyshot_config: KeyShotConfig | None = None,
                     camera: tuple[float, float, float, float] | None = None, overwrite: bool = False,
                     progress: bool = True) -> dict:
    """The whole ``keyshot frames`` run (module docstring); returns its one-screen summary.

    ``budget`` None is ``--auto`` (the keyshot selector's own count); ``camera``: pinhole intrinsics of the
    full images for SfM.
    """
    config = config or FramesConfig()
    if output_format not in FORMATS:
        raise InputError(f"frames --format: expected one of {', '.join(FORMATS)}, got {output_format!r}")
    run_sfm_too = sfm or output_format != "images"
    if run_sfm_too:
        require_pycolmap()
    out_dir = Path(out_dir)
    prepare_out(out_dir, overwrite, (input_path,))
    source = open_sequence(input_path)
    intrinsics = source_camera(source, camera)
    started = time.perf_counter()
    reading = Reading()
    signals, result = analyse(source, keyshot_config, progress, reading, selection=config.selection)
    stride = int(result.parameters.get("analysis_stride", 1))
    kept = select(signals, selector, budget, config.selection)
    analysis_s = time.perf_counter() - started
    inputs = (input_path, getattr(source, "path", None), getattr(source, "root", None))
    summary = {"input": str(input_path), "selector": selector, "budget": budget if budget is not None else "auto",
               "frames": result.frames + len(reading.skipped), "analysed": len(signals),
               "unreadable_skipped": len(reading.skipped),
               "truncated": frames_reading(source, result.frames)["truncated"],
               "segments": len(signals.segments), "revisits": len(signals.revisits)}
    timing = {"analysis_s": analysis_s}
    with staged_directory(out_dir, inputs=inputs) as tmp:
        started = time.perf_counter()
        frames = [int(signals.frames[k.position]) for k in kept]
        written = write_images(source, frames, tmp / IMAGES_DIR, stride, config.image_format,
                               config.jpeg_quality, progress)
        timing["images_s"] = time.perf_counter() - started
        sharpness = relative_sharpness(signals.sharpness)
        rows = [{"frame": f, "t_ns": int(signals.t_ns[k.position]), "file": f"{IMAGES_DIR}/{written[f]}",
                 "reason": k.reason, "sharpness": float(signals.sharpness[k.position]),
                 "relative_sharpness": float(sharpness[k.position]), "overlap": k.overlap}
                for k, f in zip(kept, frames) if f in written]
        summary.update({"kept": len(rows), "kept_fraction": len(rows) / len(signals),
                        "unwritten": len(frames) - len(rows)})
        camera_path = None
        if run_sfm_too:
            started = time.perf_counter()
            judged = run_sfm(tmp / IMAGES_DIR, tmp / ".colmap", config.sfm, intrinsics, sparse_dir=tmp / SPARSE_DIR)
            shutil.rmtree(tmp / ".colmap", ignore_errors=True)
            timing["sfm_s"] = time.perf_counter() - started
            figures = sfm_summary(judged, truth_of(source))
            (tmp / SFM_JSON).write_text(json.dumps(figures, indent=1) + "\n")
            for row in rows:
                row["registered"] = Path(row["file"]).name in judged.T_world_cam
            if judged.T_world_cam and (sfm or output_format == "nerfstudio"):
                write_transforms(tmp / TRANSFORMS_JSON, judged.T_world_cam, judged.intrinsics, IMAGES_DIR)
            names = [Path(r["file"]).name for r in rows]
            if plot_camera_path(tmp / CAMERA_PATH_PNG, judged.T_world_cam, names) is not None:
                camera_path = CAMERA_PATH_PNG
            summary.update({f"sfm_{k}": v for k, v in figures.items()})
        _write_frames_csv(tmp / FRAMES_CSV, rows)
        selection = {**summary, "skipped_frames": [i for i, _ in reading.skipped],
                     "revisit_frames": [[int(signals.frames[p]), int(signals.frames[m])]
                                        for p, m, _ in signals.revisits]}
        (tmp / SELECTION_JSON).write_text(json.dumps(selection, indent=1) + "\n")
        write_report(tmp, summary, rows, camera_path)
        write_timing(tmp, timing)
    summary["seconds"] = sum(timing.values())
    summary["out"] = str(out_dir)
    summary["report"] = str(out_dir / REPORT_HTML)
    return summary


def _write_frames_csv(path: Path, rows: list[dict]) -> None:
    columns = ["frame", "t_ns", "file", "reason", "sharpness", "relative_sharpness", "overlap"]
    if rows and "registered" in rows[0]:
        columns.append("registered")
    write_csv_atomic(path, columns, [[f"{row[c]:.6g}" if isinstance(row[c], float) else row[c] for c in columns]
                                     for row in rows])

