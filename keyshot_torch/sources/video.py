"""A video file as a frame source (OpenCV ``VideoCapture``).

Times: frame ``i`` takes the container's timestamp (``CAP_PROP_POS_MSEC`` after decoding it) when that is
greater than the previous frame's time; otherwise (containers that report zeros or repeat times) it takes
the previous time plus one frame period, so times always increase and a container without timestamps
gives ``round(i * 1e9 / fps)``. The source can be iterated more than once (each pass reopens the file).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Iterator

import cv2

from ..errors import InputError
from ..types import Frame
from .images import check_resize, prepare_image

DEFAULT_FPS = 30.0  # used when the container does not state a frame rate


class VideoSource:
    """Frames of a video file as :class:`Frame` s (``(H, W, 3)`` RGB or ``(H, W)`` gray uint8).

    Args:
        path: the video file.
        resize: ``(width, height)`` of the frames, or None for the native size.
        gray: gray frames instead of RGB.

    Attributes:
        fps: the container's frame rate (``DEFAULT_FPS`` when it states none); frame_count: the container's
        claim of its number of frames (0 when unknown; the decoded count may differ);
        native_resolution: ``(width, height)`` of the stream; resize; gray.
    """

    def __init__(self, path: str | Path, resize: tuple[int, int] | None = None, gray: bool = False):
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"{self.path}: video file not found")
        self.resize = check_resize(resize)
        self.gray = gray
        capture = self._open()
        try:
            fps = capture.get(cv2.CAP_PROP_FPS)
            self.fps = float(fps) if math.isfinite(fps) and fps > 0 else DEFAULT_FPS
            count = capture.get(cv2.CAP_PROP_FRAME_COUNT)
            self.frame_count = int(count) if math.isfinite(count) and count > 0 else 0
            fourcc = int(capture.get(cv2.CAP_PROP_FOURCC))
            self.codec = "".join(chr((fourcc >> (8 * k)) & 0xFF) for k in range(4)).strip("\x00 ")
            ok, first = capture.read()
            if not ok or first is None:
                raise InputError(f"{self.path}: the video has no decodable frame")
            self.native_resolution = (first.shape[1], first.shape[0])
        finally:
            capture.release()

    def _open(self) -> cv2.VideoCapture:
        capture = cv2.VideoCapture(str(self.path))
        if not capture.isOpened():
            capture.release()
            raise InputError(f"{self.path}: OpenCV cannot open this file as a video")
        return capture

    def __len__(self) -> int:
        return self.frame_count

    @property
    def resolution(self) -> tuple[int, int]:
        """``(width, height)`` of the frames this source yields."""
        return self.resize or self.native_resolution

    def __iter__(self) -> Iterator[Frame]:
        capture = self._open()
        period_ns = round(1e9 / self.fps)
        previous = None
        try:
            index = 0
            while True:
                ok, bgr = capture.read()
                if not ok or bgr is None:
                    return
                msec = capture.get(cv2.CAP_PROP_POS_MSEC)
                t_ns = round(msec * 1e6) if math.isfinite(msec) else -1
                if previous is None:
                    t_ns = max(t_ns, 0)
                elif t_ns <= previous:
                    t_ns = previous + period_ns
                previous = t_ns
                yield Frame(index, t_ns, prepare_image(bgr, self.resize, self.gray))
                index += 1
        finally:
            capture.release()

    def summary(self) -> dict:
        """Plain-type facts for ``keyshot info`` (frames and duration are the container's claims)."""
        return {
            "format": "video",
            "path": str(self.path),
            "frames": self.frame_count,
            "rate_hz": self.fps,
            "duration_s": self.frame_count / self.fps,
            "resolution": list(self.resolution),
            "native_resolution": list(self.native_resolution),
            "codec": self.codec,
        }
