"""A video file as a frame source (decoded with PyAV, FFmpeg's Python binding).

Times: frame ``i`` takes its presentation time from the stream's start (``(pts - start_time) * time_base``, as
OpenCV's ``CAP_PROP_POS_MSEC`` gave) when that is greater than the previous frame's time; otherwise (no pts, or
containers that report zeros or repeat times) it takes the time of the last frame that had one plus the elapsed
frame periods, so times always increase, the first frame's time is clamped at >= 0, and a container without
timestamps gives ``round(i * 1e9 / fps)``. The source can be iterated more than once (each pass reopens the file);
a decode error in the middle of the file (truncated or corrupt) ends the pass quietly, so a pass may yield fewer
frames than ``frame_count``.

Images: RGB is FFmpeg's conversion (as OpenCV's ``VideoCapture`` gives, in RGB order); gray is the
full-range luma (Y) plane, which equals ``cv2.cvtColor(rgb, COLOR_RGB2GRAY)`` within 1 level except where the
RGB conversion clips saturated colours (there up to ~8 levels). ``frames(every, gray_size)`` is the fast
path for analysis: every frame is decoded (the codec needs them) but only every ``every``-th is converted,
straight from YUV to a small gray image.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import av
import cv2
import numpy as np
from av.video.reformatter import VideoReformatter

from ..errors import InputError
from ..types import Frame
from .images import check_every, check_resize

DEFAULT_FPS = 30.0  # used when the container does not state a frame rate
ESTIMATE_SLACK_FRAMES = 2  # a frame count estimated from the duration may be this far off without any loss


@dataclass(frozen=True)
class VideoFrame(Frame):
    """A :class:`Frame` whose ``image`` is the small gray analysis image of :meth:`VideoSource.frames`.

    :meth:`full_image` gives the image ``VideoSource.__iter__`` would give for this frame (RGB or gray at
    the source's ``resize`` or native size). It is converted on first call and cached; until then the frame
    keeps a reference to the decoded picture (memory of one decoded frame, e.g. 2.7 MB for 720p yuv444p).
    """

    _decoded: av.VideoFrame | None = field(default=None, repr=False, compare=False)
    _source: VideoSource | None = field(default=None, repr=False, compare=False)
    _full: np.ndarray | None = field(default=None, repr=False, compare=False)

    @property
    def full_shape(self) -> tuple[int, ...]:
        """The shape of :meth:`full_image`, ``(H, W, 3)`` or ``(H, W)``, without converting."""
        width, height = self._source.resolution
        return (height, width) if self._source.gray else (height, width, 3)

    def full_image(self) -> np.ndarray:
        """``(H, W, 3)`` RGB or ``(H, W)`` gray uint8, as ``VideoSource.__iter__`` yields for this frame."""
        decoded = self._decoded  # read first: a concurrent call sets _full before it drops _decoded
        if self._full is None:
            # Frozen dataclass: the cache is written past the freeze; the decoded picture is released.
            object.__setattr__(self, "_full", self._source._full_image(decoded))
            object.__setattr__(self, "_decoded", None)
        return self._full


def _decode_until_error(container: av.container.InputContainer, threads: bool) -> Iterator[av.VideoFrame]:
    """The decoded pictures of the first video stream, ending quietly at a decode error (truncated or
    corrupt file, as OpenCV's ``VideoCapture.read`` did). ``threads``: FFmpeg's frame and slice threads."""
    stream = container.streams.video[0]
    if threads:
        stream.thread_type = "AUTO"
    try:
        yield from container.decode(stream)
    except av.FFmpegError:
        return


def _frame_time_ns(decoded: av.VideoFrame) -> int | None:
    """The decoded frame's presentation time in nanoseconds, or None when it has none."""
    if decoded.pts is None or decoded.time_base is None:
        return None
    return round(decoded.pts * decoded.time_base * 1_000_000_000)


def _to_array(converted: av.VideoFrame, decoded: av.VideoFrame) -> np.ndarray:
    """A C-contiguous array that does not alias a codec buffer (``reformat`` returns ``decoded`` itself when it
    had nothing to do, and a decoded picture may be a reference frame of the codec; a converted frame is new)."""
    array = converted.to_ndarray()
    return array.copy() if converted is decoded else np.ascontiguousarray(array)


def _check_gray_size(gray_size) -> tuple[int, int] | None:
    try:
        return check_resize(gray_size)
    except InputError:
        raise InputError(f"gray_size: expected positive (width, height), got {gray_size!r}") from None


class VideoSource:
    """Frames of a video file as :class:`Frame` s (``(H, W, 3)`` RGB or ``(H, W)`` gray uint8).

    Args:
        path: the video file.
        resize: ``(width, height)`` of the frames (area interpolation), or None for the native size.
        gray: gray frames instead of RGB.

    Attributes:
        fps: the stream's average frame rate (else its guessed rate, else ``DEFAULT_FPS``); frame_count: the
        container's claim of its number of frames (0 when unknown; the decoded count may differ); codec:
        FFmpeg's codec name (``h264``, ``mjpeg``, ...); frame_count_estimated: the container states no count and
        ``frame_count`` is estimated from its duration; native_resolution: ``(width, height)`` of the stream;
        resize; gray.
    """

    def __init__(self, path: str | Path, resize: tuple[int, int] | None = None, gray: bool = False):
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"{self.path}: video file not found")
        if self.path.stat().st_size == 0:
            raise InputError(f"{self.path}: the file is empty")
        self.resize = check_resize(resize)
        self.gray = gray
        with self._open() as container:
            stream = container.streams.video[0]
            rate = stream.average_rate or stream.guessed_rate
            self.fps = float(rate) if rate is not None and math.isfinite(rate) and rate > 0 else DEFAULT_FPS
            self.frame_count = max(int(stream.frames or 0), 0)
            self.frame_count_estimated = self.frame_count == 0 and bool(container.duration)
            if self.frame_count_estimated:  # e.g. Matroska states no count: estimate it from the duration
                self.frame_count = round(container.duration / av.time_base * self.fps)
            self.codec = stream.codec_context.name
            first = next(_decode_until_error(container, threads=False), None)
            if first is None:
                raise InputError(f"{self.path}: the video has no decodable frame")
            self.native_resolution = (first.width, first.height)

    def _open(self) -> av.container.InputContainer:
        """The opened container (the caller closes it); InputError unless it has a video stream."""
        # FFmpeg's warnings (e.g. swscale's "deprecated pixel format" for MJPEG's full-range YUV) would print
        # through the progress bar: FFmpeg's log level is set to errors for the whole process (never restored).
        av.logging.set_libav_level(av.logging.ERROR)
        try:
            container = av.open(str(self.path))
        except av.FFmpegError as error:
            reason = getattr(error, "strerror", None) or error
            raise InputError(f"{self.path}: cannot open this file as a video ({reason})") from None
        if not container.streams.video:
            container.close()
            raise InputError(f"{self.path}: the file has no video stream")
        return container

    def __len__(self) -> int:
        return self.frame_count

    def missing_frames(self, frames_read: int) -> int:
        """How many of the frames the container declares a pass that read ``frames_read`` did not get (a
        truncated or damaged file); 0 when none are missing, the count is unknown, or an estimated count
        (from the duration) is off by at most ``ESTIMATE_SLACK_FRAMES``."""
        missing = self.frame_count - int(frames_read)
        if self.frame_count_estimated and missing <= ESTIMATE_SLACK_FRAMES:
            return 0
        return max(missing, 0)

    @property
    def resolution(self) -> tuple[int, int]:
        """``(width, height)`` of the frames this source yields."""
        return self.resize or self.native_resolution

    def __iter__(self) -> Iterator[Frame]:
        return self.frames()

    def frames(self, every: int = 1, gray_size: tuple[int, int] | None = None) -> Iterator[Frame]:
        """Every decoded frame, in order, with the index and ``t_ns`` of ``__iter__``.

        Args:
            every: frames whose ``index % every != 0`` are decoded but not converted (``image=None``).
            gray_size: ``(width, height)``: converted frames are :class:`VideoFrame` s whose image is gray
                uint8 ``(height, width)`` (area interpolation, full range, straight from the decoded YUV);
                None: converted frames carry the image of ``__iter__``.

        Raises:
            InputError: ``every < 1`` or a bad ``gray_size`` (at the call, not at the first frame).
        """
        return self._frames(check_every(every), _check_gray_size(gray_size))

    def _frames(self, every: int, gray_size: tuple[int, int] | None) -> Iterator[Frame]:
        period_ns = 1e9 / self.fps
        previous = None
        anchor_index, anchor_t_ns = 0, 0  # the last frame whose time came from the container
        # One scaler per pass for the gray path (full images use PyAV's own). Conversions run on one thread:
        # the decoder's frame threads already keep the cores busy (measured: swscale threads cost more CPU).
        reformatter = VideoReformatter()
        container = self._open()
        stream = container.streams.video[0]
        timed = stream.start_time is not None and stream.time_base is not None
        start_ns = round(stream.start_time * stream.time_base * 1_000_000_000) if timed else 0
        decoded_frames = _decode_until_error(container, threads=True)
        try:
            for index, decoded in enumerate(decoded_frames):
                t_ns = _frame_time_ns(decoded)
                t_ns = None if t_ns is None else t_ns - start_ns
                if previous is None:
                    t_ns = max(t_ns or 0, 0)
                    anchor_index, anchor_t_ns = index, t_ns
                elif t_ns is not None and t_ns > previous:
                    anchor_index, anchor_t_ns = index, t_ns
                else:
                    t_ns = anchor_t_ns + round((index - anchor_index) * period_ns)
                previous = t_ns
                if index % every:
                    yield Frame(index, t_ns, None)
                elif gray_size is None:
                    yield Frame(index, t_ns, self._full_image(decoded))
                else:
                    small = reformatter.reformat(decoded, width=gray_size[0], height=gray_size[1],
                                                 format="gray", interpolation="AREA", threads=1)
                    yield VideoFrame(index, t_ns, _to_array(small, decoded), _decoded=decoded, _source=self)
        finally:
            decoded_frames.close()
            container.close()

    def _full_image(self, decoded: av.VideoFrame) -> np.ndarray:
        """A decoded picture -> ``(H, W, 3)`` RGB or ``(H, W)`` gray uint8 at ``resize`` or native size."""
        image = _to_array(decoded.reformat(format="gray" if self.gray else "rgb24", threads=1), decoded)
        if self.resize is not None and (image.shape[1], image.shape[0]) != self.resize:
            image = cv2.resize(image, self.resize, interpolation=cv2.INTER_AREA)
        return image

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
