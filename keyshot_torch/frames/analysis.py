"""The two passes of ``keyshot frames`` over a source: the key-shot method with sharpness, then the kept images.

Pass 1 (:func:`analyse`) runs the streaming key-shot pipeline (its measuring stage in a thread ahead, as
``keyshot video`` does), takes from it the variance of the Laplacian of every analysed frame at the working
size (:meth:`~keyshot_torch.keyshot.pipeline.KeyShotPipeline.analysed_sharpness`, the image the motion is measured
on) and notes its ORB features (:mod:`keyshot_torch.frames.features`, for the matched-feature overlap); the result becomes :class:`~keyshot_torch.frames.selection.FrameSignals`. Pass 2 (:func:`write_images`) reads the
source again and writes the kept frames at full resolution.

Unreadable images in an image folder or a EuRoC folder are skipped and counted (pass 1 never reads the frames
between analysed ones, so only analysed ones can be found unreadable); a video that stops decoding ends there, and
the count of frames it declared but did not give is reported (``truncated``).
"""
from __future__ import annotations

from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from ..errors import FormatError, InputError
from ..keyshot.pipeline import pipeline_for
from ..keyshot.result import KeyShotResult
from ..sources.euroc import EurocSequence
from ..sources.images import ImageFolderSource, check_every
from ..sources.open import thinned
from ..stream import drive, opencv_threads, staged_frames
from ..types import Frame
from .config import SelectionConfig
from .features import FrameFeatures, describe, detector
from .overlap import step_matrices
from .selection import FrameSignals


@dataclass
class Reading:
    """What a pass over the source met: ``skipped`` ``(frame index, reason)`` of unreadable images."""

    skipped: list[tuple[int, str]] = field(default_factory=list)


def _read_indexed(source, index: int) -> np.ndarray:
    if isinstance(source, EurocSequence):
        return source.image("cam0", index)
    return source.image(index)


def readable_frames(source, every: int, gray_size: tuple[int, int] | None, reading: Reading) -> Iterator[Frame]:
    """The frames of :func:`~keyshot_torch.sources.open.thinned` (pixels on every ``every``-th), except that an
    unreadable image of a folder source is left out and recorded in ``reading`` (the frames after it keep their
    source index; the thinning counts the frames given, so analysed frames stay ``every`` apart)."""
    if not isinstance(source, (ImageFolderSource, EurocSequence)):
        yield from thinned(source, every, gray_size)
        return
    every = check_every(every)
    t_ns = source.cam0_t_ns if isinstance(source, EurocSequence) else source.t_ns
    given = 0
    for index, t in enumerate(t_ns.tolist()):
        image = None
        if given % every == 0:
            try:
                image = _read_indexed(source, index)
            except FormatError as error:
                reading.skipped.append((index, str(error)))
                continue
        imu = source.imu_before(index) if isinstance(source, EurocSequence) else None
        yield Frame(index, int(t), image) if imu is None else Frame(index, int(t), image, imu)
        given += 1


class _FeatureTap:
    """The key-shot pipeline as a stage, noting each frame's source index and each analysed frame's ORB features
    (when ``selection.feature_overlap``) on the way."""

    def __init__(self, pipeline, selection: SelectionConfig):
        self.pipeline = pipeline
        self.latency = pipeline.latency
        self.source_index: list[int] = []
        self.max_features = selection.max_features
        self.orb = detector(selection.max_features, selection.fast_threshold) if selection.feature_overlap else None
        self.features: list[tuple[np.ndarray, np.ndarray]] = []

    def process(self, frame) -> list:
        self.source_index.append(int(frame.index))
        if frame.image is not None and self.orb is not None:
            self.features.append(describe(self.orb, frame.image, self.max_features))
        return self.pipeline.process(frame)

    def finish(self) -> list:
        return self.pipeline.finish()


def analyse(source, config=None, progress: bool = True, reading: Reading | None = None, limit: int | None = None,
            selection: SelectionConfig | None = None) -> tuple[FrameSignals, KeyShotResult]:
    """Pass 1: the key-shot method over ``source`` (``config``: a KeyShotConfig; ``limit``: only its first frames)
    and the sharpness and ORB features (``selection``'s settings) of every analysed frame. Returns the signals on the analysed frames and the key-shot result
    (every frame given)."""
    reading = reading if reading is not None else Reading()
    pipeline = pipeline_for(source, config)
    selection = selection or SelectionConfig()
    tap = _FeatureTap(pipeline, selection)
    total = len(source) if hasattr(source, "__len__") and len(source) > 0 else None
    frames_in = readable_frames(source, pipeline.stride, pipeline.working_size, reading)
    with opencv_threads(1), closing(staged_frames(frames_in, None, pipeline.measure)) as pairs:
        run = drive((frame for _, frame in pairs), tap, each=lambda frame, events: None, progress=progress,
                    desc="keyshot frames: analysis", total=total, limit=limit)
    if run.items == 0:
        raise InputError(f"{getattr(source, 'path', source)}: no readable frames")
    result = pipeline.result()
    features = FrameFeatures.stack(tap.features, tap.max_features) if tap.orb is not None else None
    return signals_from(result, pipeline.stride, pipeline.working_size, tap.source_index,
                        pipeline.analysed_sharpness().tolist(), features), result


def signals_from(result: KeyShotResult, stride: int, size: tuple[int, int], source_index: list[int],
                 sharpness: list[float], features: FrameFeatures | None = None) -> FrameSignals:
    """The analysed frames' :class:`FrameSignals` from a key-shot result (rows = stream positions, analysed every
    ``stride``-th) with the source index of every stream position, the sharpness of every analysed frame and
    their features (None: none)."""
    analysed = np.arange(0, result.frames, stride)
    if len(analysed) != len(sharpness):
        raise InputError(f"frames: {len(sharpness)} sharpness values for {len(analysed)} analysed frames")
    flags = [result.motion_flags[p] for p in analysed]

    def position(frame: int) -> int:
        return min(int(frame) // stride, len(analysed) - 1)

    segments = np.array([[position(s.start), position(s.end), position(s.keyshot)] for s in result.segments],
                        dtype=np.int64).reshape(-1, 3)
    revisits = np.array([[position(c.frame), position(c.matched_frame), round(1000 * c.similarity)]
                         for c in result.loop_closures], dtype=np.int64).reshape(-1, 3)
    return FrameSignals(
        frames=np.asarray(source_index, np.int64)[analysed], t_ns=np.asarray(result.t_ns, np.int64)[analysed],
        steps=step_matrices(result.motion[analysed]), measured=np.array([f is None for f in flags], bool),
        similarity=np.asarray(result.mean_similarity, np.float64)[analysed],
        sharpness=np.asarray(sharpness, np.float64), segments=segments, revisits=revisits, size=tuple(size),
        features=features)


def image_name(index: int, image_format: str) -> str:
    """The file name of source frame ``index`` (the name carries the frame index; sorted names are in time order)."""
    return f"frame_{int(index):06d}.{image_format}"


class _ImageWriter:
    """A stage writing the wanted frames' full images into a folder."""

    latency = 0

    def __init__(self, folder: Path, wanted: set[int], image_format: str, jpeg_quality: int):
        self.folder, self.wanted = folder, wanted
        self.image_format, self.quality = image_format, int(jpeg_quality)
        self.written: dict[int, str] = {}

    def process(self, frame: Frame) -> list:
        if frame.index in self.wanted and frame.image is not None:
            image = frame.full_image() if hasattr(frame, "full_image") else frame.image
            bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
            name = image_name(frame.index, self.image_format)
            params = [cv2.IMWRITE_JPEG_QUALITY, self.quality] if self.image_format == "jpg" else []
            if not cv2.imwrite(str(self.folder / name), bgr, params):
                raise InputError(f"{self.folder / name}: could not write the image")
            self.written[int(frame.index)] = name
        return []

    def finish(self) -> list:
        return []


def write_images(source, frames: list[int], folder: Path, stride: int, image_format: str = "jpg",
                 jpeg_quality: int = 95, progress: bool = True) -> dict[int, str]:
    """Pass 2: the full images of source frames ``frames`` (analysed ones, ``stride`` apart in pass 1) into
    ``folder``; returns frame index -> file name. A frame that cannot be read this time is missing from it."""
    folder.mkdir(parents=True, exist_ok=True)
    writer = _ImageWriter(folder, set(int(f) for f in frames), image_format, jpeg_quality)
    reading = Reading()
    if isinstance(source, (ImageFolderSource, EurocSequence)):
        items = (Frame(i, 0, _read_or_none(source, i, reading)) for i in sorted(writer.wanted))
    else:
        items = readable_frames(source, stride, (64, 48), reading)
    with opencv_threads(1):
        drive(items, writer, each=lambda frame, outputs: None, progress=progress, desc="keyshot frames: images",
              total=len(writer.wanted) if isinstance(source, (ImageFolderSource, EurocSequence)) else None)
    return writer.written


def _read_or_none(source, index: int, reading: Reading) -> np.ndarray | None:
    try:
        if isinstance(source, EurocSequence):
            return source.image("cam0", index, gray=source.gray)
        return source.image(index)
    except FormatError as error:
        reading.skipped.append((index, str(error)))
        return None
