"""``open_sequence``: one entry point for a EuRoC folder, a video file or a folder of images."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Iterable, Iterator, Protocol, runtime_checkable

from ..errors import InputError
from ..types import Frame
from .euroc import EurocSequence
from .images import FOLDER_FPS, ImageFolderSource, check_every
from .video import VideoSource


@runtime_checkable
class FrameSource(Protocol):
    """What every source offers: ``frames(every, gray_size)`` (every :class:`Frame` in time order, pixels only on
    every ``every``-th; iterating the source is ``frames()``), ``fps`` (always known: measured from the stamps,
    stated by the container, or given), and ``summary()``; ``len()`` is the frame count where known."""

    fps: float

    def __iter__(self) -> Iterator[Frame]: ...

    def frames(self, every: int = 1, gray_size: tuple[int, int] | None = None) -> Iterator[Frame]: ...

    def summary(self) -> dict: ...


def open_sequence(path: str | Path, *, resize: tuple[int, int] | None = None, gray: bool | None = None,
                  fps: float = FOLDER_FPS, allow_missing: bool = False
                  ) -> EurocSequence | VideoSource | ImageFolderSource:
    """Open ``path`` as the source it is.

    * a folder named ``mav0`` or holding ``mav0/``: :class:`EurocSequence` (gray by default; ``resize`` is
      refused because the calibration belongs to the native size; ``allow_missing`` skips cam0 rows whose
      image is missing instead of raising);
    * any other folder: :class:`ImageFolderSource` (RGB by default; ``fps`` when names are not ns stamps);
    * a file: :class:`VideoSource` (RGB by default).
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if path.is_dir():
        if path.name == "mav0" or (path / "mav0").is_dir():
            if resize is not None:
                raise InputError(f"{path}: resize is not supported for EuRoC sequences "
                                 "(their calibration is for the native image size)")
            return EurocSequence(path, gray=True if gray is None else gray, allow_missing_cam0=allow_missing)
        return ImageFolderSource(path, fps=fps, resize=resize, gray=bool(gray))
    return VideoSource(path, resize=resize, gray=bool(gray))


def thinned(source: Iterable[Frame], every: int = 1, gray_size: tuple[int, int] | None = None) -> Iterator[Frame]:
    """Every frame of ``source`` in order, with pixels only at positions 0, every, 2 * every, ...; the others come
    with ``image`` None: not read (image folders, EuRoC) or decoded but not converted (video files).

    A video's converted frames are gray at ``gray_size`` when it is given, with their full image on demand
    (:meth:`VideoSource.frames`); other sources ignore ``gray_size``.
    """
    if isinstance(source, FrameSource):
        return source.frames(every, gray_size)
    every = check_every(every)
    return (frame if i % every == 0 else replace(frame, image=None) for i, frame in enumerate(source))
