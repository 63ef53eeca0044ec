"""Per-cell gray-value histograms and their intersection in numpy and OpenCV: the streaming pipeline's form.

The numbers of the torch layers' hard binning (:func:`~keyshot_torch.appearance.histogram.grid_hard_histogram`
and :func:`~keyshot_torch.appearance.histogram.grid_similarity` with ``soft=False``; cells and bins as defined
in :mod:`keyshot_torch.appearance.histogram`), without torch: on a 32 x 24 grid of a 512 x 384 frame the
per-call tensor overhead costs more than the arithmetic.
"""
from __future__ import annotations

import cv2
import numpy as np

from ..errors import ShapeError

Grid = tuple[int, int]


class CellHistograms:
    """Hard-binned per-cell histograms of numpy images of one size: the numbers of
    :func:`~keyshot_torch.appearance.histogram.grid_hard_histogram`.

    The streaming pipeline's path: no torch, no gradient. An image is first turned into its *bin image*, every
    pixel's bin ``floor(v * bins)`` clamped to ``[0, bins - 1]`` (a uint8 gray value ``g`` is binned as the
    float32 ``g * float32(1 / 255)``, the pipeline's conversion, through a 256-entry table), and the per-cell
    counts are one OpenCV ``calcHist`` over (bin, cell row, cell column), cells as in the torch layers. Grids
    or bins beyond 256 (which uint8 index images cannot hold) fall back to a ``bincount``.

    Args:
        grid: ``(columns, rows)`` of cells.
        size: ``(width, height)`` of the images.
        bins: bins per histogram.
    """

    def __init__(self, grid: Grid, size: tuple[int, int], bins: int):
        columns, rows = grid
        width, height = size
        if not (isinstance(bins, int) and bins >= 2 and 0 < columns <= width and 0 < rows <= height):
            raise ShapeError(f"CellHistograms: expected bins >= 2 and a grid {grid} that fits {size}, "
                             f"got bins {bins!r}")
        self.grid, self.size, self.bins = (columns, rows), (width, height), bins
        self._dtype = np.uint8 if bins <= 256 else np.uint16
        values = np.arange(256, dtype=np.float32) * np.float32(1.0 / 255.0)
        self._uint8_bins = np.clip(np.floor(values * np.float32(bins)), 0, bins - 1).astype(self._dtype)
        cell_row = np.arange(height) * rows // height
        cell_column = np.arange(width) * columns // width
        if max(bins, rows, columns) <= 256:
            self._rows = np.ascontiguousarray(np.broadcast_to(cell_row[:, None], (height, width)), np.uint8)
            self._columns = np.ascontiguousarray(np.broadcast_to(cell_column[None, :], (height, width)), np.uint8)
            self._offsets = None
        else:
            self._offsets = ((cell_row[:, None] * columns + cell_column[None, :]) * bins).ravel()

    def _check(self, image: np.ndarray, name: str) -> None:
        width, height = self.size
        if not isinstance(image, np.ndarray) or image.shape != (height, width):
            raise ShapeError(f"CellHistograms: {name}: expected shape ({height}, {width}), "
                             f"got {getattr(image, 'shape', type(image).__name__)}")

    def bins_uint8(self, gray: np.ndarray) -> np.ndarray:
        """Bin image of a uint8 gray image. Shape: ``(H, W)`` -> ``(H, W)`` uint8 (uint16 beyond 256 bins)."""
        self._check(gray, "gray")
        if gray.dtype != np.uint8:
            raise ShapeError(f"CellHistograms.bins_uint8: expected uint8, got {gray.dtype}")
        return cv2.LUT(gray, self._uint8_bins) if self._dtype == np.uint8 else self._uint8_bins[gray]

    def bins_float(self, image: np.ndarray) -> np.ndarray:
        """Bin image of a float image in [0, 1]. Shape: ``(H, W)`` -> ``(H, W)`` uint8 (uint16 beyond 256 bins)."""
        self._check(image, "image")
        scaled = image.astype(np.float32, copy=False) * np.float32(self.bins)
        # the clamp before truncating equals floor then the clamp for every finite value
        return np.clip(scaled, 0, self.bins - 1, out=scaled).astype(self._dtype)

    def counts(self, bin_image: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
        """Pixel counts per cell and bin, of the pixels ``valid`` marks (all when None).

        Shape: bin_image ``(H, W)`` (:meth:`bins_uint8`, :meth:`bins_float`), valid ``(H, W)`` bool ->
        ``(rows, columns, bins)`` float32 (whole numbers).
        """
        self._check(bin_image, "bin_image")
        columns, rows = self.grid
        if valid is not None:
            self._check(valid, "valid")
        if self._offsets is None:
            mask = None if valid is None else valid.view(np.uint8)
            counts = cv2.calcHist([bin_image, self._rows, self._columns], [0, 1, 2], mask,
                                  [self.bins, rows, columns], [0, self.bins, 0, rows, 0, columns])
            return counts.transpose(1, 2, 0)
        slots = self._offsets + bin_image.ravel()
        if valid is not None:
            slots = slots[valid.ravel()]
        counts = np.bincount(slots, minlength=rows * columns * self.bins)
        return counts.astype(np.float32).reshape(rows, columns, self.bins)

    def histograms(self, bin_image: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
        """Per-cell histograms normalised to sum 1 (all zeros for a cell without pixels).

        Shape: ``(rows, columns, bins)`` float64.
        """
        counts = self.counts(bin_image, valid).astype(np.float64)
        return counts / np.maximum(counts.sum(-1, keepdims=True), 1)

    def similarity(self, bins_a: np.ndarray, bins_b: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
        """Histogram intersection per cell of two images over the same pixels (those ``valid`` marks).

        Both histograms count the same pixels, so they share their totals and the intersection is that of the
        counts divided once; 0 for a cell without pixels.

        Shape: bin images ``(H, W)``, valid ``(H, W)`` bool -> ``(rows, columns)`` float64 in [0, 1].
        """
        counts_a, counts_b = self.counts(bins_a, valid), self.counts(bins_b, valid)
        common = np.minimum(counts_a, counts_b).sum(-1, dtype=np.float64)
        return common / np.maximum(counts_a.sum(-1, dtype=np.float64), 1)
