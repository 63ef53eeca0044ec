"""PySceneDetect baselines (a dev dependency, imported only when called): scene boundaries of a sequence.

Detectors are used with their default parameters (:func:`detector_defaults` reads them from PySceneDetect's
own signatures, so the table states what actually ran); with PySceneDetect 0.7.3 they are
``AdaptiveDetector(adaptive_threshold=3.0, min_scene_len=15, window_width=2, min_content_val=15.0)`` and
``ContentDetector(threshold=27.0, min_scene_len=15)``, run through a default ``SceneManager`` (automatic
downscaling to a width of about 256 pixels) on PySceneDetect's OpenCV video backend.

PySceneDetect reads video files only (its image-sequence support needs ``%d`` file names, which EuRoC's
nanosecond names are not), so a folder (EuRoC cam0 or images) is first written to a temporary MJPG video
(quality 95) at the source's frame rate; a video file is given to it unchanged.
"""
from __future__ import annotations

import inspect
import tempfile
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from ..errors import InputError

DETECTORS = ("adaptive", "content")
_CLASS_NAMES = {"adaptive": "AdaptiveDetector", "content": "ContentDetector"}
TEMPORARY_VIDEO_QUALITY = 95


def _scenedetect():
    try:
        import scenedetect
    except ImportError as exc:
        raise InputError("the PySceneDetect baselines need the 'scenedetect' package (a dev dependency: "
                         f"pip install --no-deps scenedetect click platformdirs); import failed: {exc}") from None
    return scenedetect


def _detector_class(name: str):
    if name not in DETECTORS:
        raise InputError(f"detector: expected one of {', '.join(DETECTORS)}, got {name!r}")
    return getattr(_scenedetect(), _CLASS_NAMES[name])


def detector_defaults(name: Literal["adaptive", "content"]) -> dict:
    """The default parameters of PySceneDetect's detector ``name``, as its constructor declares them."""
    signature = inspect.signature(_detector_class(name).__init__)
    return {p.name: p.default for p in signature.parameters.values()
            if p.name != "self" and p.default is not inspect.Parameter.empty
            and isinstance(p.default, (int, float, bool))}


def describe_detector(name: Literal["adaptive", "content"]) -> str:
    """``"AdaptiveDetector(adaptive_threshold=3.0, ...)"`` with the defaults that run."""
    params = ", ".join(f"{k}={v}" for k, v in detector_defaults(name).items())
    return f"{_CLASS_NAMES[name]}({params})"


def video_boundaries(video_path: str | Path, detector: Literal["adaptive", "content"] = "adaptive",
                     backend: Literal["opencv", "pyav"] = "opencv") -> tuple[list[int], int]:
    """``(boundaries, frames)``: scene start frames (0 excluded) found by ``detector`` in a video file, and
    the number of frames PySceneDetect processed. ``backend``: PySceneDetect's default OpenCV reader, or its
    PyAV one with PyAV's frame and slice threading (``threading_mode="AUTO"``)."""
    scenedetect = _scenedetect()
    detector_class = _detector_class(detector)
    video_path = Path(video_path)
    if not video_path.is_file():
        raise InputError(f"{video_path}: video file not found")
    try:
        options = {"threading_mode": "AUTO"} if backend == "pyav" else {}
        video = scenedetect.open_video(str(video_path), backend=backend, **options)
    except scenedetect.VideoOpenFailure as exc:
        raise InputError(f"{video_path}: PySceneDetect cannot open this video ({exc})") from None
    manager = scenedetect.SceneManager()
    manager.add_detector(detector_class())
    frames = manager.detect_scenes(video)
    starts = [start.frame_num for start, _ in manager.get_scene_list()]
    return sorted(s for s in starts if s != 0), int(frames)


def write_temporary_video(path: str | Path, out_path: str | Path) -> tuple[Path, int]:
    """Write the frames of the sequence at ``path`` (EuRoC folder or image folder) to an MJPG video.

    Returns ``(out_path, frames written)``.
    """
    from ..sources.open import open_sequence

    source = open_sequence(path)
    out_path = Path(out_path)
    writer = None
    count = 0
    try:
        for frame in source:
            image = frame.image
            bgr = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR if image.ndim == 2 else cv2.COLOR_RGB2BGR)
            if writer is None:
                size = (bgr.shape[1], bgr.shape[0])
                writer = cv2.VideoWriter(str(out_path), cv2.VideoWriter_fourcc(*"MJPG"), float(source.fps), size)
                if not writer.isOpened():
                    raise InputError(f"{out_path}: OpenCV cannot write an MJPG video here")
                writer.set(cv2.VIDEOWRITER_PROP_QUALITY, TEMPORARY_VIDEO_QUALITY)
            writer.write(np.ascontiguousarray(bgr))
            count += 1
    finally:
        if writer is not None:
            writer.release()
    return out_path, count


def scenedetect_boundaries(path: str | Path, detector: Literal["adaptive", "content"] = "adaptive"
                           ) -> tuple[list[int], int]:
    """``(boundaries, frames)`` of PySceneDetect's ``detector`` on a video file, a EuRoC folder (cam0) or
    an image folder (see the module docstring)."""
    return scenedetect_runs(path, (detector,))[detector]


def scenedetect_runs(path: str | Path, detectors: tuple[str, ...] = DETECTORS) -> dict[str, tuple[list[int], int]]:
    """:func:`scenedetect_boundaries` for several detectors; a folder is converted to a video only once."""
    path = Path(path)
    for name in detectors:
        _detector_class(name)  # fail early on a bad name or a missing package
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if path.is_file():
        return {name: video_boundaries(path, name) for name in detectors}
    with tempfile.TemporaryDirectory(prefix="keyshot-scenedetect-") as tmp:
        video_path, _ = write_temporary_video(path, Path(tmp) / "frames.avi")
        return {name: video_boundaries(video_path, name) for name in detectors}
