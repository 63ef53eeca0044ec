"""Edited test material: frame lists spliced, reversed, blacked out, faded and blurred, with their labels.

The key-shot method must hold on recordings that were cut together (an edit, a camera stopped and restarted),
that go black (a covered lens, a fade), and that hold blurred frames; this module makes such recordings, with
labels in the layout ``keyshot score`` reads (``labels.json`` of ``keyshot synth``: ``frames``, ``fps``,
``segments`` [{``start``, ``end``, ``kind``, ``item``}], ``revisits`` [{``start``, ``end``, ``item``,
``first_seen``}]), from any frames: a rendered world's, a real clip's, or a synthetic pan over a texture
(:func:`pan_frames`, for fast tests). Every part is a :class:`Piece` (frames and what they show); :func:`assemble`
joins pieces into one :class:`EditedClip`.

Labels: each piece is one labelled segment. A ``shot`` piece shows ``item`` (an id for the place filmed: two
pieces of the same place share it, so a return to it after other places is a labelled revisit); a ``blank``
piece (black, covered lens) and a ``fade`` piece are labelled ``kind: "transit"`` with ``item: None`` (scoring
treats them as no item in focus), and a fade is joined with the blank stretch next to it into one labelled
segment, as the method reports them. Boundaries are every segment start (``true_boundaries(labels,
"segments")``).

Frames are ``(H, W, 3)`` uint8 RGB throughout.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError, ShapeError

BLANK_KINDS = ("blank", "fade")


@dataclass(frozen=True)
class Piece:
    """Consecutive frames of one kind: ``shot`` (a view of place ``item``), ``blank`` or ``fade``."""

    frames: tuple[np.ndarray, ...]
    kind: str = "shot"
    item: int | None = None

    def __post_init__(self):
        if self.kind not in ("shot", *BLANK_KINDS):
            raise InputError(f"Piece.kind: expected 'shot', 'blank' or 'fade', got {self.kind!r}")
        if self.kind == "shot" and self.item is None:
            raise InputError("Piece: a shot needs the item (place) it shows")
        if not self.frames:
            raise InputError("Piece: expected at least one frame")
        shape = self.frames[0].shape
        for i, frame in enumerate(self.frames):
            if not (isinstance(frame, np.ndarray) and frame.dtype == np.uint8 and frame.ndim == 3
                    and frame.shape[2] == 3 and frame.shape == shape):
                raise ShapeError(f"Piece: frame {i}: expected uint8 (H, W, 3) like frame 0 {shape}, got "
                                 f"{getattr(frame, 'dtype', type(frame).__name__)} {getattr(frame, 'shape', '')}")


@dataclass(frozen=True)
class EditedClip:
    """An edited recording: its frames and labels (see the module docstring)."""

    frames: tuple[np.ndarray, ...]
    labels: dict = field(default_factory=dict)

    def write_images(self, folder: str | Path) -> Path:
        """Write the frames as ``frame_00000.png`` ... into ``folder`` (an image folder ``open_sequence`` reads)
        and ``labels.json`` beside them; returns the folder."""
        import json

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        for i, frame in enumerate(self.frames):
            cv2.imwrite(str(folder / f"frame_{i:05d}.png"), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
        (folder / "labels.json").write_text(json.dumps(self.labels, indent=1))
        return folder


def pan_frames(count: int, seed: int, size: tuple[int, int] = (160, 120), speed_px: float = 2.0,
               texture_scale: float = 6.0) -> tuple[np.ndarray, ...]:
    """A camera panning slowly over a random colour texture (a place that looks like nothing else).

    Args:
        count: frames; seed: the texture; size: ``(width, height)``; speed_px: pan per frame in pixels;
        texture_scale: blob size of the texture in pixels (smoothing of white noise).
    """
    width, height = size
    rng = np.random.default_rng(seed)
    span = int(np.ceil(speed_px * count)) + width + 1
    noise = rng.random((height, span, 3)).astype(np.float32)
    texture = cv2.GaussianBlur(noise, (0, 0), texture_scale)
    low, high = np.percentile(texture, (1, 99))
    texture = np.clip((texture - low) / (high - low + 1e-9), 0, 1)
    tint = rng.uniform(0.4, 1.0, 3).astype(np.float32)
    texture = texture ** rng.uniform(0.4, 2.5)  # each place its own brightness distribution
    texture = (texture * tint * 255).astype(np.uint8)
    return tuple(np.ascontiguousarray(texture[:, int(round(i * speed_px)):int(round(i * speed_px)) + width])
                 for i in range(count))


def black(count: int, shape: tuple[int, int, int], level: int = 0) -> tuple[np.ndarray, ...]:
    """``count`` uniform frames of gray ``level`` (0: black)."""
    return tuple(np.full(shape, level, np.uint8) for _ in range(count))


def covered_lens(count: int, shape: tuple[int, int, int], seed: int = 0) -> tuple[np.ndarray, ...]:
    """A hand over the lens: dark reddish frames with a soft glow towards one edge and sensor noise."""
    height, width = shape[:2]
    rng = np.random.default_rng(seed)
    ramp = np.linspace(0.0, 1.0, width, dtype=np.float32)[None, :, None]
    base = np.array([22.0, 9.0, 6.0], np.float32) + np.array([10.0, 4.0, 2.0], np.float32) * ramp
    out = []
    for _ in range(count):
        noisy = base + rng.normal(0.0, 1.5, (height, width, 3)).astype(np.float32)
        out.append(np.clip(noisy, 0, 255).astype(np.uint8))
    return tuple(out)


def fade(frames, to_black: bool) -> tuple[np.ndarray, ...]:
    """The frames faded linearly to black (``to_black``) or in from black: frame k of n is scaled by
    ``1 - (k + 1) / (n + 1)`` (out) or ``(k + 1) / (n + 1)`` (in), so no frame is fully black or untouched."""
    frames = tuple(frames)
    n = len(frames)
    out = []
    for k, frame in enumerate(frames):
        factor = (k + 1) / (n + 1)
        factor = 1.0 - factor if to_black else factor
        out.append(np.clip(frame.astype(np.float32) * factor + 0.5, 0, 255).astype(np.uint8))
    return tuple(out)


def motion_blur(frame: np.ndarray, length_px: int, angle_deg: float = 0.0) -> np.ndarray:
    """The frame smeared along a line of ``length_px`` pixels at ``angle_deg`` (a shaken exposure)."""
    if length_px < 2:
        return frame.copy()
    kernel = np.zeros((length_px, length_px), np.float32)
    kernel[length_px // 2, :] = 1.0
    centre = ((length_px - 1) / 2.0, (length_px - 1) / 2.0)
    kernel = cv2.warpAffine(kernel, cv2.getRotationMatrix2D(centre, angle_deg, 1.0), (length_px, length_px))
    kernel /= kernel.sum()
    return cv2.filter2D(frame, -1, kernel, borderType=cv2.BORDER_REFLECT)


def read_video(path: str | Path, stride: int = 1, limit: int | None = None,
               size: tuple[int, int] | None = None) -> tuple[tuple[np.ndarray, ...], float]:
    """Every ``stride``-th frame of a video (at most ``limit``), resized to ``size`` ``(width, height)`` if
    given, as RGB; and the rate of the frames returned."""
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise InputError(f"{path}: cannot open the video")
    fps = float(capture.get(cv2.CAP_PROP_FPS) or 0.0) / stride
    frames, index = [], 0
    while limit is None or len(frames) < limit:
        ok, image = capture.read()
        if not ok:
            break
        if index % stride == 0:
            if size is not None:
                image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
            frames.append(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
        index += 1
    capture.release()
    if not frames:
        raise InputError(f"{path}: no frame decoded")
    return tuple(frames), fps


def assemble(pieces, fps: float) -> EditedClip:
    """Join pieces into one clip with its labels (module docstring): a blank stretch and the fades around it
    are one labelled segment; a return to an item seen in an earlier, separate shot is a revisit."""
    pieces = list(pieces)
    if not pieces:
        raise InputError("assemble: expected at least one piece")
    shape = pieces[0].frames[0].shape
    frames, segments, revisits = [], [], []
    first_seen: dict[int, tuple[int, int]] = {}
    for piece in pieces:
        if piece.frames[0].shape != shape:
            raise ShapeError(f"assemble: every piece needs frames of shape {shape}, got {piece.frames[0].shape}")
        start, end = len(frames), len(frames) + len(piece.frames) - 1
        frames.extend(piece.frames)
        blank = piece.kind in BLANK_KINDS
        previous = segments[-1] if segments else None
        if previous is not None and blank and previous["item"] is None:
            previous["end"] = end  # a fade or blank next to another: one blank stretch
            continue
        if previous is not None and not blank and previous["item"] == piece.item:
            raise InputError(f"assemble: two consecutive shots of item {piece.item}: put a cut between places")
        segments.append({"start": start, "end": end, "kind": "transit" if blank else "shot",
                         "item": None if blank else piece.item})
        if not blank:
            if piece.item in first_seen:
                revisits.append({"start": start, "end": end, "item": piece.item,
                                 "first_seen": list(first_seen[piece.item])})
            else:
                first_seen[piece.item] = (start, end)
    labels = {"frames": len(frames), "fps": float(fps), "segments": segments, "revisits": revisits}
    return EditedClip(tuple(frames), labels)
