"""The judge: structure-from-motion by pycolmap (COLMAP) on a folder of images.

SIFT on the CPU (images shrunk to ``SfmConfig.max_image_size`` for the features; one camera shared by all
images), every pair matched up to ``exhaustive_up_to`` images, else each image with its
``sequential_overlap`` successors in name order (``keyshot frames`` names carry the frame index, so name order is
time order), then incremental mapping. COLMAP may split the images into several models when they do not connect:
the figures are those of the largest (``registered``, ``points3D``, ``reprojection_error_px``, ``track_length``),
with ``registered_any`` the images registered in any model. Only models with 3D points count (COLMAP can register
images without triangulating anything, a structure-less fallback that is no reconstruction): a model with
registered images but no points is written neither to ``sparse/`` nor counted in ``models`` or ``registered_any``.
Models are written largest first as ``sparse/0``, ``sparse/1``, ... (COLMAP's binary layout, readable by COLMAP and pycolmap).

pycolmap is an optional dependency (``pip install -e ".[sfm]"``, which ``make setup`` installs); without it
:func:`require_pycolmap` raises an :class:`InputError` that says how to install it.
"""
from __future__ import annotations

import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..sources.images import IMAGE_SUFFIXES, natural_key
from ..types import Camera
from .config import SfmConfig

INSTALL_HINT = "pycolmap is not installed: pip install 'pycolmap==4.2.1' (or pip install -e \".[sfm]\")"


def require_pycolmap():
    """The pycolmap module, or :class:`InputError` with the install command."""
    try:
        import pycolmap
    except ImportError:
        raise InputError(INSTALL_HINT) from None
    return pycolmap


def image_names(folder: Path) -> list[str]:
    """The image files of ``folder`` in natural name order."""
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder of images")
    return sorted((p.name for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES),
                  key=natural_key)


@dataclass
class SfmResult:
    """The figures of one SfM run (see the module docstring) and the camera poses of the largest model.

    Attributes:
        T_world_cam: image name -> ``(4, 4)`` camera-to-world pose (OpenCV camera axes: x right, y down,
            z forward) in the largest model's world frame; intrinsics: the largest model's camera as
            ``{model, width, height, params}`` (None without a model); matching: ``"exhaustive"`` or
            ``"sequential"``.
    """

    images: int
    registered: int
    registered_any: int
    models: int
    points3D: int
    reprojection_error_px: float
    track_length: float
    seconds: float
    matching: str
    T_world_cam: dict[str, np.ndarray] = field(default_factory=dict)
    intrinsics: dict | None = None

    def summary(self) -> dict:
        """The ``--json`` object (plain values; the fraction registered included)."""
        return {"images": self.images, "registered": self.registered, "registered_any": self.registered_any,
                "registered_fraction": self.registered / self.images if self.images else 0.0,
                "models": self.models, "points3D": self.points3D,
                "reprojection_error_px": self.reprojection_error_px, "track_length": self.track_length,
                "seconds": self.seconds, "matching": self.matching}


def _reader_options(pycolmap, config: SfmConfig, camera: Camera | None):
    options = pycolmap.ImageReaderOptions()
    if camera is None:
        options.camera_model = config.camera_model
        return options
    if any(camera.distortion):
        options.camera_model = "OPENCV"
        params = [camera.fx, camera.fy, camera.cx, camera.cy, *camera.distortion]
    else:
        options.camera_model = "PINHOLE"
        params = [camera.fx, camera.fy, camera.cx, camera.cy]
    options.camera_params = ",".join(f"{v:.10g}" for v in params)
    return options


def run_sfm(image_dir: str | Path, work_dir: str | Path, config: SfmConfig | None = None,
            camera: Camera | None = None, sparse_dir: str | Path | None = None, quiet: bool = True) -> SfmResult:
    """SfM on the images of ``image_dir``; COLMAP's database and models go to ``work_dir`` (created), the models
    sorted largest first to ``sparse_dir`` (``work_dir/sparse`` when None).

    ``camera``: known intrinsics of the full images (kept fixed); None lets COLMAP estimate
    ``config.camera_model`` from a prior focal length. Fewer than 2 images, or images that do not match, give a
    result with nothing registered (no error).
    """
    pycolmap = require_pycolmap()
    config = config or SfmConfig()
    image_dir, work_dir = Path(image_dir), Path(work_dir)
    sparse_dir = Path(sparse_dir) if sparse_dir is not None else work_dir / "sparse"
    names = image_names(image_dir)
    started = time.perf_counter()
    exhaustive = len(names) <= config.exhaustive_up_to
    matching = "exhaustive" if exhaustive else "sequential"
    if len(names) < 2:
        return SfmResult(len(names), 0, 0, 0, 0, float("nan"), float("nan"), time.perf_counter() - started, matching)
    work_dir.mkdir(parents=True, exist_ok=True)
    database = work_dir / "database.db"
    database.unlink(missing_ok=True)
    if quiet:
        pycolmap.logging.minloglevel = 3  # fatal only: COLMAP logs every step, and "no model" is our result
    threads = config.thread_count
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = threads
    extraction.use_gpu = False
    extraction.max_image_size = config.max_image_size
    extraction.sift.max_num_features = config.max_features
    pycolmap.extract_features(database, image_dir, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=_reader_options(pycolmap, config, camera),
                              extraction_options=extraction, device=pycolmap.Device.cpu)
    match_options = pycolmap.FeatureMatchingOptions()
    match_options.num_threads = threads
    match_options.use_gpu = False
    if exhaustive:
        pycolmap.match_exhaustive(database, matching_options=match_options, device=pycolmap.Device.cpu)
    else:
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = config.sequential_overlap
        pairing.num_threads = threads
        pycolmap.match_sequential(database, matching_options=match_options, pairing_options=pairing,
                                  device=pycolmap.Device.cpu)
    mapping = pycolmap.IncrementalPipelineOptions()
    mapping.num_threads = threads
    mapping.random_seed = config.seed
    mapping.mapper.random_seed = config.seed
    mapping.mapper.num_threads = threads
    if camera is not None:
        mapping.ba_refine_focal_length = False
        mapping.ba_refine_extra_params = False
    models_dir = work_dir / "models"
    shutil.rmtree(models_dir, ignore_errors=True)
    models_dir.mkdir()
    models = pycolmap.incremental_mapping(database, image_dir, models_dir, options=mapping)
    seconds = time.perf_counter() - started
    return _result(pycolmap, list(models.values()), len(names), seconds, matching, sparse_dir)


def _result(pycolmap, models: list, images: int, seconds: float, matching: str, sparse_dir: Path) -> SfmResult:
    models = sorted(counted_models(models), key=lambda m: -m.num_reg_images())
    sparse_dir.mkdir(parents=True, exist_ok=True)
    for old in sparse_dir.iterdir():  # models of an earlier run
        shutil.rmtree(old) if old.is_dir() else old.unlink()
    for i, model in enumerate(models):
        (sparse_dir / str(i)).mkdir(parents=True)
        model.write(sparse_dir / str(i))
    return _figures(models, images, seconds, matching)


def counted_models(models) -> list:
    """The models that count as reconstructions: registered images and at least one 3D point."""
    return [m for m in models if m.num_reg_images() > 0 and m.num_points3D() > 0]


def read_models(sparse_dir: str | Path, images: int, seconds: float = 0.0, matching: str = "") -> SfmResult:
    """The figures of the models written under ``sparse_dir`` (``0``, ``1``, ...) by a run on ``images`` images,
    counted as :func:`run_sfm` counts them (only models with 3D points)."""
    pycolmap = require_pycolmap()
    sparse_dir = Path(sparse_dir)
    folders = sorted((p for p in sparse_dir.iterdir() if p.is_dir() and (p / "images.bin").is_file()),
                     key=lambda p: int(p.name) if p.name.isdigit() else 10**9) if sparse_dir.is_dir() else []
    models = sorted(counted_models([pycolmap.Reconstruction(p) for p in folders]), key=lambda m: -m.num_reg_images())
    return _figures(models, images, seconds, matching)


def _figures(models: list, images: int, seconds: float, matching: str) -> SfmResult:
    if not models:
        return SfmResult(images, 0, 0, 0, 0, float("nan"), float("nan"), seconds, matching)
    registered_any = set()
    for model in models:
        registered_any.update(model.images[i].name for i in model.reg_image_ids())
    largest = models[0]
    return SfmResult(images, largest.num_reg_images(), len(registered_any), len(models), largest.num_points3D(),
                     float(largest.compute_mean_reprojection_error()), float(largest.compute_mean_track_length()),
                     seconds, matching, camera_poses(largest), intrinsics_of(largest))


def camera_poses(model) -> dict[str, np.ndarray]:
    """Image name -> ``(4, 4)`` ``T_world_cam`` of every registered image of a pycolmap reconstruction."""
    out = {}
    for image_id in model.reg_image_ids():
        image = model.images[image_id]
        T_cam_world = np.eye(4)
        T_cam_world[:3, :] = image.cam_from_world().matrix()
        out[image.name] = np.linalg.inv(T_cam_world)
    return out


def intrinsics_of(model) -> dict:
    """The first camera of a reconstruction as ``{model, width, height, params}``."""
    camera = next(iter(model.cameras.values()))
    return {"model": camera.model.name, "width": int(camera.width), "height": int(camera.height),
            "params": [float(v) for v in camera.params]}


def read_model(folder: str | Path) -> SfmResult:
    """A COLMAP model folder (``sparse/0``) read back with pycolmap: its figures and poses (``images`` = the
    registered ones; no timing)."""
    pycolmap = require_pycolmap()
    folder = Path(folder)
    if not (folder / "images.bin").is_file() and not (folder / "images.txt").is_file():
        raise InputError(f"{folder}: not a COLMAP model (no images.bin or images.txt)")
    model = pycolmap.Reconstruction(folder)
    registered = model.num_reg_images()
    return SfmResult(registered, registered, registered, 1, model.num_points3D(),
                     float(model.compute_mean_reprojection_error()), float(model.compute_mean_track_length()),
                     0.0, "", camera_poses(model), intrinsics_of(model))
