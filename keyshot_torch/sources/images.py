"""A folder of image files as a frame source (natural sort order, times from the names or from ``fps``).

Times: when every file stem is a number of ASCII digits that fits in int64, strictly increasing, with a median
step of at least 1 ms (as for EuRoC's ``<t_ns>.png``), the stems are the ``t_ns`` and ``fps`` is measured from
them; otherwise (``frame_0001.png``, ``1.png``, ``2.png``, ...) frame ``i`` gets ``t_ns = round(i * 1e9 / fps)``.

Images are read by :func:`read_image`, which checks a PNG's chunks before decoding and keeps OpenCV's and
libpng's own messages off stderr: a damaged file is one :class:`FormatError`, nothing else.
"""
from __future__ import annotations

import re
import struct
import threading
import zlib
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from ..errors import FormatError, InputError
from ..types import Frame

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
MIN_NAME_STEP_NS = 1_000_000
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_DIGITS = re.compile(r"([0-9]+)")


def check_every(every) -> int:
    """Validate a thinning stride: an integer >= 1 (bools refused)."""
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise InputError(f"every: expected an integer >= 1, got {every!r}")
    return int(every)


def check_resize(resize) -> tuple[int, int] | None:
    """Validate a ``(width, height)`` resize argument (None keeps the native size)."""
    if resize is None:
        return None
    try:
        width, height = (int(v) for v in resize)
    except (TypeError, ValueError):
        raise InputError(f"resize: expected (width, height), got {resize!r}") from None
    if width <= 0 or height <= 0:
        raise InputError(f"resize: expected positive (width, height), got {resize!r}")
    return width, height


def prepare_image(bgr: np.ndarray, resize: tuple[int, int] | None, gray: bool) -> np.ndarray:
    """OpenCV BGR pixels -> the frame's RGB or gray uint8, resized (area interpolation) when asked.

    Shape: ``(H, W, 3)`` -> ``(h, w, 3)`` or ``(h, w)``.
    """
    if resize is not None and (bgr.shape[1], bgr.shape[0]) != resize:
        bgr = cv2.resize(bgr, resize, interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY if gray else cv2.COLOR_BGR2RGB)


_quiet_lock = threading.Lock()
_quiet_users = 0
_saved_log_level = None


@contextmanager
def quiet_opencv() -> Iterator[None]:
    """Silence OpenCV's own logging (its ``[ERROR:...]`` lines) inside the block; safe across threads."""
    global _quiet_users, _saved_log_level
    with _quiet_lock:
        if _quiet_users == 0:
            _saved_log_level = cv2.utils.logging.getLogLevel()
            cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
        _quiet_users += 1
    try:
        yield
    finally:
        with _quiet_lock:
            _quiet_users -= 1
            if _quiet_users == 0:
                cv2.utils.logging.setLogLevel(_saved_log_level)


def png_problem(data: bytes) -> str | None:
    """What is wrong with the chunk structure of PNG bytes, or None: the signature, IHDR first, every chunk inside
    the file with a matching CRC, IEND last. (libpng prints its own complaints about these on stderr.)"""
    if not data.startswith(PNG_SIGNATURE):
        return "no PNG signature"
    view, offset, first = memoryview(data), len(PNG_SIGNATURE), True
    while offset + 12 <= len(data):
        length, kind = struct.unpack_from(">I4s", data, offset)
        end = offset + 12 + length
        if end > len(data):
            return f"chunk {kind!r} at byte {offset} runs past the end of the file (truncated)"
        if first and kind != b"IHDR":
            return "the first chunk is not IHDR"
        if zlib.crc32(view[offset + 4:end - 4]) != struct.unpack_from(">I", data, end - 4)[0]:
            return f"chunk {kind!r} at byte {offset} fails its CRC"
        if kind == b"IEND":
            return None
        offset, first = end, False
    return "no IEND chunk (truncated)"


def read_image(path: str | Path, flags: int = cv2.IMREAD_COLOR) -> np.ndarray:
    """An image file decoded by OpenCV (``flags`` as for ``cv2.imread``): ``(H, W, 3)`` BGR or ``(H, W)`` gray.

    Raises:
        FormatError: an empty, unreadable or damaged file (a PNG is checked with :func:`png_problem` first).
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise FormatError(path, f"cannot read the image ({exc.strerror or exc})") from None
    if not data:
        raise FormatError(path, "empty image file")
    if data.startswith(PNG_SIGNATURE):
        problem = png_problem(data)
        if problem:
            raise FormatError(path, f"damaged PNG: {problem}")
    with quiet_opencv():
        image = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if image is None:
        raise FormatError(path, "unreadable image")
    return image


def natural_key(name: str) -> list:
    """Sort key putting ``img2`` before ``img10`` (runs of ASCII digits compare as numbers)."""
    return [int(part) if i % 2 else part.lower() for i, part in enumerate(_DIGITS.split(name))]


def _stamps_from_names(paths: list[Path]) -> np.ndarray | None:
    if not all(_DIGITS.fullmatch(p.stem) and len(p.stem) <= 19 and int(p.stem) < 2 ** 63 for p in paths):
        return None
    stamps = np.array([int(p.stem) for p in paths], dtype=np.int64)
    steps = np.diff(stamps)
    if np.any(steps <= 0) or (len(steps) and np.median(steps) < MIN_NAME_STEP_NS):
        return None
    return stamps


FOLDER_FPS = 10.0
"""The frame rate assumed for an image folder whose file names are not nanosecond stamps."""


class ImageFolderSource:
    """Images of a folder (png, jpg, jpeg, bmp, tif) as :class:`Frame` s. See the module docstring for times.

    Args:
        path: the folder.
        fps: frame rate used for times when the names are not nanosecond stamps.
        resize: ``(width, height)`` of the frames, or None for the native size.
        gray: ``(H, W)`` gray frames instead of ``(H, W, 3)`` RGB.

    Attributes:
        paths: the image files in order; t_ns: ``(N,)`` int64 frame times; fps; resize; gray;
        native_resolution: ``(width, height)`` of the first image; timestamps_from_names: bool.
    """

    def __init__(self, path: str | Path, fps: float = FOLDER_FPS, resize: tuple[int, int] | None = None,
                 gray: bool = False):
        self.path = Path(path)
        if not self.path.is_dir():
            raise InputError(f"{self.path}: not a folder of images")
        if not (isinstance(fps, (int, float)) and np.isfinite(fps) and fps > 0):
            raise InputError(f"fps: expected a positive number, got {fps!r}")
        self.resize = check_resize(resize)
        self.gray = gray
        self.paths = sorted((p for p in self.path.iterdir()
                             if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES), key=lambda p: natural_key(p.name))
        if not self.paths:
            raise InputError(f"{self.path}: no image files ({', '.join(IMAGE_SUFFIXES)})")
        stamps = _stamps_from_names(self.paths)
        self.timestamps_from_names = stamps is not None
        if stamps is not None:
            self.t_ns = stamps
            self.fps = 1e9 / float(np.median(np.diff(stamps))) if len(stamps) > 1 else float(fps)
        else:
            self.fps = float(fps)
            self.t_ns = np.array([round(i * 1e9 / self.fps) for i in range(len(self.paths))], dtype=np.int64)
        first = self._read_bgr(0)
        self.native_resolution = (first.shape[1], first.shape[0])

    def __len__(self) -> int:
        return len(self.paths)

    @property
    def resolution(self) -> tuple[int, int]:
        """``(width, height)`` of the frames this source yields."""
        return self.resize or self.native_resolution

    def _read_bgr(self, index: int) -> np.ndarray:
        path = self.paths[index]
        bgr = read_image(path, cv2.IMREAD_COLOR)
        if index and self.resize is None and (bgr.shape[1], bgr.shape[0]) != self.native_resolution:
            raise FormatError(path, f"image is {bgr.shape[1]}x{bgr.shape[0]}, the first image is "
                                    f"{self.native_resolution[0]}x{self.native_resolution[1]}; "
                                    "pass resize to use images of mixed sizes")
        return bgr

    def image(self, index: int) -> np.ndarray:
        """Frame ``index``'s pixels. Shape: ``(H, W, 3)`` RGB or ``(H, W)`` gray uint8."""
        if not 0 <= index < len(self):
            raise InputError(f"{self.path}: image index {index} out of range 0..{len(self) - 1}")
        return prepare_image(self._read_bgr(index), self.resize, self.gray)

    def __iter__(self) -> Iterator[Frame]:
        return self.frames()

    def frames(self, every: int = 1, gray_size: tuple[int, int] | None = None) -> Iterator[Frame]:
        """Every frame in order; only frames ``0, every, 2 * every, ...`` are read, the others come with ``image``
        None. ``gray_size`` is accepted for the :class:`~keyshot_torch.sources.open.FrameSource` protocol and
        ignored (a folder's images are read whole)."""
        every = check_every(every)
        for i, t in enumerate(self.t_ns.tolist()):
            yield Frame(i, int(t), self.image(i) if i % every == 0 else None)

    def summary(self) -> dict:
        """Plain-type facts for ``keyshot info``."""
        return {
            "format": "images",
            "path": str(self.path),
            "frames": len(self),
            "rate_hz": self.fps,
            "duration_s": (int(self.t_ns[-1]) - int(self.t_ns[0])) / 1e9,
            "resolution": list(self.resolution),
            "native_resolution": list(self.native_resolution),
            "timestamps_from_names": self.timestamps_from_names,
        }
