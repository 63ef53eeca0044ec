"""Focus and motion-blur measure of a frame: the variance of its Laplacian, and its per-video normalisation.

The variance of the Laplacian is the usual no-reference focus measure (Pech-Pacheco et al. 2000; the rule the
"sharpest frame per window" tools use): a blurred image loses the high frequencies the Laplacian responds to. The
raw value depends on the scene's texture and contrast, so a choice inside a video compares it relative to the
video's own values (:func:`relative_sharpness`), never against a fixed threshold.
"""
from __future__ import annotations

import cv2
import numpy as np

from ..errors import ShapeError


def laplacian_variance(gray: np.ndarray) -> float:
    """Variance of the 3 x 3 Laplacian of a gray image ``(H, W)``, uint8 (0..255) or float (0..1).

    Float images are scaled to 0..255 first, so that both kinds of the same picture give the same number.
    Constant images give 0; NaN in the input raises :class:`ShapeError`.
    """
    if gray.ndim != 2 or min(gray.shape) < 3:
        raise ShapeError(f"sharpness: expected a gray image (H, W) with H, W >= 3, got shape {gray.shape}")
    image = gray.astype(np.float32)
    if gray.dtype != np.uint8:
        if not np.isfinite(image).all():
            raise ShapeError("sharpness: the image holds NaN or infinite values")
        image = image * 255.0
    laplacian = cv2.Laplacian(image, cv2.CV_32F, ksize=1, borderType=cv2.BORDER_REFLECT)
    return float(laplacian[1:-1, 1:-1].astype(np.float64).var())


def relative_sharpness(values: np.ndarray) -> np.ndarray:
    """Sharpness values ``(N,)`` divided by their median over the video: 1 is a typical frame, < 1 blurrier.

    Zeros (blank frames) stay 0; an all-zero video gives all zeros.
    """
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 1:
        raise ShapeError(f"sharpness: expected values of shape (N,), got {values.shape}")
    positive = values[values > 0]
    if positive.size == 0:
        return np.zeros_like(values)
    return values / float(np.median(positive))
