"""The frames a key-shot pass keeps for its run folder: recent frames (decoded, or as JPEG bytes) and a sparse
archive of thumbnails, with JPEG encoding made only when an image is written."""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import InputError
from ..types import Frame


JPEG_QUALITY = 92


THUMBNAIL_WIDTH = 240


RAW_BUFFER_BYTES = 512 * 2**20
"""The recent frames are kept decoded (and JPEG-encoded only when one is needed) while they fit in this."""


def _bgr(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR if image.ndim == 2 else cv2.COLOR_RGB2BGR)


def encode_jpeg(image: np.ndarray, width: int | None = None) -> bytes:
    """JPEG bytes of an RGB or gray uint8 image, resized to ``width`` (aspect kept) when given.

    Shape: ``(H, W)`` or ``(H, W, 3)``.
    """
    if width is not None and image.shape[1] > width:
        height = max(1, round(image.shape[0] * width / image.shape[1]))
        image = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
    ok, data = cv2.imencode(".jpg", _bgr(image), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise InputError(f"cannot encode an image of shape {image.shape} as JPEG")
    return data.tobytes()


@dataclass(frozen=True)
class EncodedFrame:
    """A frame as the run folder stores it: full-size JPEG bytes and a thumbnail's JPEG bytes."""

    index: int
    jpeg: bytes
    thumbnail: bytes


def full_image(frame: Frame) -> np.ndarray:
    """The frame's image at the source's size: ``full_image()`` of a video frame decoded to the working gray size
    (:meth:`~keyshot_torch.sources.video.VideoSource.frames`), else its ``image``."""
    full = getattr(frame, "full_image", None)
    return frame.image if full is None else full()


def full_nbytes(frame: Frame) -> int:
    """The size of :func:`full_image` of the frame, without converting a video frame."""
    shape = getattr(frame, "full_shape", None)
    return frame.image.nbytes if shape is None else int(np.prod(shape))


def encode_frame(frame: Frame, thumbnail_width: int = THUMBNAIL_WIDTH) -> EncodedFrame:
    image = full_image(frame)
    return EncodedFrame(frame.index, encode_jpeg(image), encode_jpeg(image, thumbnail_width))


class DecodedFrame:
    """A frame kept decoded, with the ``jpeg`` and ``thumbnail`` bytes of :class:`EncodedFrame` made on first use
    (from :func:`full_image`: a video frame's conversion to RGB also waits until then).

    Encoding every frame of a pass costs more than the whole analysis; only key-frame candidates and key-model
    frames are ever written.
    """

    def __init__(self, frame: Frame, thumbnail_width: int = THUMBNAIL_WIDTH):
        self.index = frame.index
        self.frame = frame
        self.thumbnail_width = thumbnail_width
        self._jpeg: bytes | None = None
        self._thumbnail: bytes | None = None

    @property
    def jpeg(self) -> bytes:
        if self._jpeg is None:
            self._jpeg = encode_jpeg(full_image(self.frame))
        return self._jpeg

    @property
    def thumbnail(self) -> bytes:
        if self._thumbnail is None:
            self._thumbnail = encode_jpeg(full_image(self.frame), self.thumbnail_width)
        return self._thumbnail


class FrameKeeper:
    """The last ``recent`` frames, and thumbnails of every ``stride``-th frame of the pass.

    Frames are :class:`EncodedFrame` s (JPEG bytes) or :class:`DecodedFrame` s (the decoded image, whose JPEG
    bytes are made when first asked for and then kept with it); :func:`run_pass` gives decoded ones while
    ``recent`` of them fit in ``RAW_BUFFER_BYTES``, encoded ones otherwise.

    Memory is bounded: ``recent`` frames (decoded, or about 150 kB each encoded at 720p) plus at most
    ``archive_size`` thumbnails; the stride doubles (dropping every other archived thumbnail) whenever the
    archive would grow beyond that.
    """

    def __init__(self, recent: int, archive_size: int = 512, stride: int = 1):
        if recent < 1 or archive_size < 2 or stride < 1:
            raise InputError(f"FrameKeeper: expected recent >= 1, archive_size >= 2 and stride >= 1, got {recent}, "
                             f"{archive_size}, {stride}")
        self.recent = recent
        self.archive_size = archive_size
        self.stride = stride
        self._frames: OrderedDict[int, EncodedFrame | DecodedFrame] = OrderedDict()
        self._archive: dict[int, bytes] = {}

    def add(self, frame: EncodedFrame | DecodedFrame) -> None:
        self._frames[frame.index] = frame
        while len(self._frames) > self.recent:
            self._frames.popitem(last=False)
        if frame.index % self.stride == 0:
            self._archive[frame.index] = frame.thumbnail
            if len(self._archive) > self.archive_size:
                self.stride *= 2
                self._archive = {i: data for i, data in self._archive.items() if i % self.stride == 0}

    def image(self, index: int) -> bytes | None:
        """Frame ``index`` as full-size JPEG bytes, when it is still among the recent ones."""
        frame = self._frames.get(index)
        return None if frame is None else frame.jpeg

    def thumbnail(self, index: int) -> tuple[int, bytes] | None:
        """``(stored frame, JPEG bytes)``: frame ``index`` itself when recent or archived, else the nearest
        archived frame; None before any frame."""
        if index in self._frames:
            return index, self._frames[index].thumbnail
        if index in self._archive:
            return index, self._archive[index]
        if not self._archive:
            return None
        nearest = min(self._archive, key=lambda i: (abs(i - index), i))
        return nearest, self._archive[nearest]
