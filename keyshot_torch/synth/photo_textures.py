"""Surface textures cut from real photographs, and plain (low-texture) patches painted over a texture.

A room surface is tiled, so its texture must wrap around: a square crop of ``size + blend`` pixels is made
periodic by cross-fading its last ``blend`` rows (and columns) into its first ones, then cut to ``size``.
Photographs are read once (:class:`PhotoLibrary`, gray photos given three equal channels; a video gives
:data:`FRAMES_PER_VIDEO` frames spread evenly over its length); each crop takes a
random photo, scale and position from the Generator, so a scene stays deterministic in its seed. Crops are
normalised to a muted range (their contrast is kept, their mean brought near mid-gray) so that the renderer's
lighting, not the photo's own exposure, sets the brightness.

:func:`paint_plain` replaces a share of a texture by plain paint (the texture's mean colour with a faint
low-frequency variation): blotches of a thresholded periodic noise field, so the plain parts wrap too.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..errors import FormatError, InputError
from .textures import periodic_noise

PHOTO_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv")
FRAMES_PER_VIDEO = 6
BLEND_SHARE = 0.125
MIN_PHOTO_PX = 32


def photo_files(entries: tuple[str, ...] | list[str], resolve=None) -> list[Path]:
    """The image (or video) files named by ``entries`` (files, or folders searched recursively), sorted, unique.

    Args:
        resolve: maps an entry to a :class:`Path` (e.g. relative to a config file); default ``Path``.

    Raises:
        InputError: an entry that does not exist, a file that is not an image, or no image at all.
    """
    found: set[Path] = set()
    suffixes = PHOTO_SUFFIXES + VIDEO_SUFFIXES
    for entry in entries:
        path = (resolve or Path)(entry)
        if path is None or not Path(path).exists():
            raise InputError(f"scene.photo_textures: {entry} not found")
        path = Path(path)
        if path.is_dir():
            found.update(p for p in path.rglob("*") if p.suffix.lower() in suffixes and p.is_file())
        elif path.suffix.lower() in suffixes:
            found.add(path)
        else:
            raise InputError(f"scene.photo_textures: {path} is not an image or video ({', '.join(suffixes)}) "
                             "or a folder of them")
    if not found:
        raise InputError(f"scene.photo_textures: no image or video ({', '.join(suffixes)}) in {list(entries)}")
    return sorted(found)


class PhotoLibrary:
    """Photographs to cut textures from, read once. ``photos``: list of ``(H, W, 3)`` float arrays in [0, 1]."""

    def __init__(self, files: list[Path]):
        self.photos = []
        for path in files:
            video = Path(path).suffix.lower() in VIDEO_SUFFIXES
            images = _video_frames(path) if video else [cv2.imread(str(path), cv2.IMREAD_COLOR)]
            if not images or images[0] is None:
                raise FormatError(path, f"not a readable {'video' if video else 'image'}")
            for image in images:
                if min(image.shape[:2]) < MIN_PHOTO_PX:
                    raise FormatError(path, f"expected an image of at least {MIN_PHOTO_PX} pixels a side, "
                                            f"got {image.shape[1]}x{image.shape[0]}")
                self.photos.append(image[..., ::-1].astype(np.float32) / 255.0)

    def crop(self, rng: np.random.Generator, size: int) -> np.ndarray:
        """A periodic ``(size, size, 3)`` texture in [0, 1] from a random photo, scale and place."""
        photo = self.photos[int(rng.integers(len(self.photos)))]
        blend = max(1, int(round(BLEND_SHARE * size)))
        full = size + blend
        side = min(photo.shape[:2])
        crop_px = int(round(side * rng.uniform(0.35, 0.8)))
        y0 = int(rng.integers(0, photo.shape[0] - crop_px + 1))
        x0 = int(rng.integers(0, photo.shape[1] - crop_px + 1))
        patch = cv2.resize(photo[y0:y0 + crop_px, x0:x0 + crop_px], (full, full), interpolation=cv2.INTER_AREA)
        return _normalise(_periodic(patch, blend))


def _video_frames(path: Path) -> list[np.ndarray]:
    """:data:`FRAMES_PER_VIDEO` BGR frames spread evenly over a video (fewer when it has fewer)."""
    capture = cv2.VideoCapture(str(path))
    try:
        count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        frames = []
        for index in np.unique(np.linspace(0, max(count - 1, 0), FRAMES_PER_VIDEO).astype(int)):
            capture.set(cv2.CAP_PROP_POS_FRAMES, int(index))
            ok, frame = capture.read()
            if ok:
                frames.append(frame)
        return frames
    finally:
        capture.release()


def _periodic(patch: np.ndarray, blend: int) -> np.ndarray:
    """Cross-fade the last ``blend`` rows and columns into the first ones. ``(S + b, S + b, 3)`` -> ``(S, S, 3)``."""
    ramp = (np.arange(blend, dtype=np.float32) + 0.5) / blend  # weight of the start, rising to 1
    for axis in (0, 1):
        size = patch.shape[axis] - blend
        head = np.take(patch, np.arange(blend), axis=axis)
        tail = np.take(patch, np.arange(size, size + blend), axis=axis)
        shape = [1, 1, 1]
        shape[axis] = blend
        weight = ramp.reshape(shape)
        mixed = weight * head + (1.0 - weight) * tail
        patch = np.concatenate([mixed, np.take(patch, np.arange(blend, size), axis=axis)], axis=axis)
    return patch


def _normalise(texture: np.ndarray, mean: float = 0.55, spread: float = 0.25) -> np.ndarray:
    """Shift and scale the luminance so its mean is ``mean`` and its std ``spread`` (gain at most 2; colours kept)."""
    luma = texture.mean(axis=2)
    scale = min(2.0, spread / max(float(luma.std()), 1e-6))
    return np.clip(mean + (texture - luma.mean()) * scale, 0.0, 1.0)


def paint_plain(rng: np.random.Generator, texture: np.ndarray, share: float) -> np.ndarray:
    """``texture`` with about ``share`` of its area painted plain (module docstring). Shape: unchanged."""
    if not 0.0 <= share < 1.0:
        raise InputError(f"scene.plain_share: expected a share in [0, 1), got {share}")
    if share == 0.0:
        return texture
    size = texture.shape[0]
    field = periodic_noise(rng, size, size / 6.0, float(size))
    plain = field <= np.quantile(field, share)
    paint = texture.reshape(-1, 3).mean(axis=0) * (0.92 + 0.16 * periodic_noise(rng, size, size / 4.0, size))[..., None]
    out = texture.copy()
    out[plain] = paint[plain]
    return out
