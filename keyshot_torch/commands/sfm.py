"""``keyshot sfm DIR``: the SfM judge (pycolmap) on a folder of images, or on a ``keyshot frames`` run folder
(its ``images/``). Writes ``DIR/sfm.json`` and the models to ``DIR/sparse/`` (largest first)."""
from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

from ..errors import InputError
from ..evaluation.sfm_path import truth_camera_poses
from ..files import check_output, staged_directory, write_text_atomic
from ..frames.config import SfmConfig
from ..frames.run import IMAGES_DIR, SELECTION_JSON, SFM_JSON, SPARSE_DIR, sfm_summary
from ..frames.sfm import image_names, require_pycolmap, run_sfm
from ..sources.euroc import EurocSequence


def _truth(folder: Path, truth: Path | None):
    """The true camera poses: of ``truth`` (a synthetic world) when given, else of the input a run folder's
    selection.json names when that is a world with ground truth, else None."""
    if truth is None and (folder / SELECTION_JSON).is_file():
        try:
            named = Path(json.loads((folder / SELECTION_JSON).read_text())["input"])
        except (OSError, ValueError, KeyError, TypeError):
            return None
        if not (named.is_dir() and (named / "mav0").is_dir()):
            return None
        truth = named
    if truth is None:
        return None
    if EurocSequence(truth).groundtruth is None:
        raise InputError(f"{truth}: no ground truth (mav0/state_groundtruth_estimate0/data.csv)")
    return truth_camera_poses(truth)


def sfm_command(folder: str | Path, *, truth: str | Path | None = None, max_image_size: int | None = None) -> dict:
    """Run the judge; returns the ``--json`` object (also written to ``DIR/sfm.json``)."""
    require_pycolmap()
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder")
    images = folder / IMAGES_DIR if (folder / IMAGES_DIR).is_dir() else folder
    names = image_names(images)
    if not names:
        raise InputError(f"{folder}: no images (png, jpg, ...) here or in {IMAGES_DIR}/")
    inputs = [images / n for n in names]
    for output, kind in ((folder / SFM_JSON, "file"), (folder / SPARSE_DIR, "folder")):
        check_output(output, inputs, kind=kind)
    config = SfmConfig() if max_image_size is None else SfmConfig(max_image_size=max_image_size)
    poses = _truth(folder, Path(truth) if truth is not None else None)
    work = Path(tempfile.mkdtemp(prefix="keyshot-sfm-"))
    try:
        with staged_directory(folder / SPARSE_DIR, inputs=inputs) as sparse:
            result = run_sfm(images, work, config, sparse_dir=sparse)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    summary = {"folder": str(folder), **sfm_summary(result, poses)}
    write_text_atomic(folder / SFM_JSON, json.dumps(summary, indent=1) + "\n", inputs)
    return summary
