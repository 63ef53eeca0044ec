"""Image overlap from the key-shot method's frame-to-frame 2D motion.

A step's motion is the similarity ``(a, b, tx, ty)`` mapping the previous analysed frame's pixels to the current
one's at the working size (``[[a, -b, tx], [b, a, ty]]``). Chained, they map a kept frame onto a later frame; the
overlap is the share of the later frame's area that the kept frame's warped rectangle covers. Shake that comes
back cancels out in the chain, which a sum of per-step changes would not.
"""
from __future__ import annotations

import cv2
import numpy as np

from ..errors import ShapeError


def step_matrices(motion: np.ndarray) -> np.ndarray:
    """``(N, 4)`` rows ``(a, b, tx, ty)`` -> ``(N, 3, 3)`` homogeneous similarity matrices."""
    motion = np.asarray(motion, dtype=np.float64)
    if motion.ndim != 2 or motion.shape[1] != 4:
        raise ShapeError(f"overlap: expected motion of shape (N, 4), got {motion.shape}")
    a, b, tx, ty = motion.T
    out = np.zeros((len(motion), 3, 3))
    out[:, 0, 0], out[:, 0, 1], out[:, 0, 2] = a, -b, tx
    out[:, 1, 0], out[:, 1, 1], out[:, 1, 2] = b, a, ty
    out[:, 2, 2] = 1.0
    return out


def covered_fraction(T_later_kept: np.ndarray, size: tuple[int, int]) -> float:
    """The overlap of two ``size = (width, height)`` frames related by ``(3, 3)`` ``T_later_kept`` (earlier pixels
    -> later pixels): their common area over the larger of the two areas in the later frame's pixels, so that
    moving towards the scene (the earlier frame mapped larger) counts as a change as moving sideways does; 0 when
    the map is degenerate."""
    width, height = size
    corners = np.array([[0, 0], [width, 0], [width, height], [0, height]], dtype=np.float64)
    mapped = corners @ T_later_kept[:2, :2].T + T_later_kept[:2, 2]
    if not np.isfinite(mapped).all():
        return 0.0
    if np.linalg.det(T_later_kept[:2, :2]) <= 1e-9:  # collapsed or mirrored
        return 0.0
    area, _ = cv2.intersectConvexConvex(corners.astype(np.float32), mapped.astype(np.float32))
    mapped_area = abs(np.linalg.det(T_later_kept[:2, :2])) * width * height
    return float(np.clip(area / max(width * height, mapped_area), 0.0, 1.0))
