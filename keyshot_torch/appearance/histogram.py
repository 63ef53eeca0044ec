"""Grid gray-value histograms and their intersection (key-shot method, step 2).

The image is divided into ``columns x rows`` cells; every cell gets a ``bins``-bin gray-value histogram
normalised to sum 1, and the similarity of two cells is the histogram intersection
``S = sum_i min(H1_i, H2_i)``.

Bins split ``[0, 1]`` evenly: bin ``k`` spans ``[k / bins, (k + 1) / bins)`` with its centre at
``(k + 0.5) / bins``. The soft (differentiable) histogram spreads each pixel's unit mass uniformly over an
interval ``kernel_width`` bins wide around its value and gives every bin the part that falls into it. With
``kernel_width = 1`` this is linear interpolation between the two nearest bin centres (the triangular
kernel); as it goes to 0 it becomes hard binning. Mass beyond the outer bin centres stays in the outer
bins, so every pixel contributes exactly its weight.

When the grid does not divide the image, pixel row ``y`` belongs to cell row ``y * rows // H`` (and the same
for columns), so cell sizes differ by at most one pixel. A cell with no mass (all of it masked out) gets an
all-zero histogram, which intersects to a similarity of 0 with anything.

The streaming pipeline's numpy / OpenCV form of :func:`grid_hard_histogram` is
:class:`~keyshot_torch.appearance.cell_histograms.CellHistograms`.
"""
from __future__ import annotations

import functools

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..errors import ShapeError
from .config import AppearanceConfig

Grid = tuple[int, int]


def _check_image(name: str, image: Tensor, allow_bool: bool = False) -> None:
    if not isinstance(image, Tensor):
        raise ShapeError(f"{name}: expected a torch.Tensor, got {type(image).__name__}")
    if image.ndim != 4 or image.shape[1] != 1:
        raise ShapeError(f"{name}: expected shape (B, 1, H, W), got {tuple(image.shape)}")
    if allow_bool and image.dtype == torch.bool:
        return
    if not image.is_floating_point():
        raise ShapeError(f"{name}: expected a floating-point tensor in [0, 1], got {image.dtype}")
    if not torch.isfinite(image.sum()):  # one cheap pass; NaN and infinities propagate into the sum
        raise ShapeError(f"{name}: contains NaN or infinite values")


def _check_inputs(image: Tensor, mask: Tensor | None, grid: Grid, bins: int) -> None:
    _check_image("image", image)
    if mask is not None:
        _check_image("mask", mask, allow_bool=True)
        if mask.shape != image.shape:
            raise ShapeError(f"mask: expected the image's shape {tuple(image.shape)}, got {tuple(mask.shape)}")
    if len(grid) != 2 or not all(isinstance(n, int) and n > 0 for n in grid):
        raise ShapeError(f"grid: expected (columns, rows) of positive integers, got {grid!r}")
    height, width = image.shape[-2:]
    if grid[0] > width or grid[1] > height:
        raise ShapeError(f"grid: {grid[0]} x {grid[1]} cells do not fit an image of {width} x {height} pixels")
    if not isinstance(bins, int) or bins < 2:
        raise ShapeError(f"bins: expected an integer >= 2, got {bins!r}")


@functools.lru_cache(maxsize=8)
def _cell_offsets(batch: int, height: int, width: int, grid: Grid, stride: int, device: torch.device) -> Tensor:
    """Flat index of each pixel's cell times ``stride`` (the cell's first slot in a flat histogram).

    Cached: it depends only on the sizes. Shape: ``(B, H * W)`` int32 (int32 indices halve the memory
    traffic of int64 ones, which dominates on CPU); do not modify in place.
    """
    columns, rows = grid
    cell_row = torch.arange(height, device=device) * rows // height
    cell_col = torch.arange(width, device=device) * columns // width
    cell = (cell_row[:, None] * columns + cell_col[None, :]).reshape(1, -1)
    image_offset = torch.arange(batch, device=device)[:, None] * (rows * columns)
    return ((image_offset + cell) * stride).int()


def _normalise(counts: Tensor) -> Tensor:
    total = counts.sum(-1, keepdim=True)
    return counts / torch.where(total > 0, total, torch.ones_like(total))


def _hard_bin(image: Tensor, bins: int) -> Tensor:
    """``floor(v * bins)`` clamped to ``[0, bins - 1]``. Shape: ``(B, 1, H, W)`` -> ``(B, H * W)`` int32."""
    return (image.detach().flatten(1) * bins).floor_().clamp_(0, bins - 1).int()


def grid_soft_histogram(image: Tensor, grid: Grid = AppearanceConfig.grid, bins: int = AppearanceConfig.bins,
                        mask: Tensor | None = None, kernel_width: float = AppearanceConfig.kernel_width) -> Tensor:
    r"""Differentiable per-cell gray-value histograms, normalised to sum 1 per cell.

    Each pixel's mass (its mask value, or 1) is split between the two bins nearest to its value by the
    overlap of a box ``kernel_width`` bins wide centred on the value (see the module docstring); the
    histograms are accumulated by a vectorised ``index_add`` over (cell, bin pair) slots. Differentiable
    with respect to the image and the mask; the gradient with respect to the image is zero for
    ``kernel_width = 0``.

    Args:
        image: gray values in [0, 1] (values outside fall into the outer bins).
        grid: ``(columns, rows)`` of cells.
        bins: bins per histogram.
        mask: per-pixel weights in [0, 1] (float or bool); a pixel counts with its weight.
        kernel_width: in bins, in [0, 1]; 1 is linear interpolation, 0 is hard binning.

    Shape:
        - image: :math:`(B, 1, H, W)`
        - mask: :math:`(B, 1, H, W)`
        - output: :math:`(B, rows, columns, bins)`

    Example:
        >>> grid_soft_histogram(torch.rand(2, 1, 48, 64), grid=(8, 6), bins=16).shape
        torch.Size([2, 6, 8, 16])
    """
    _check_inputs(image, mask, grid, bins)
    if not 0.0 <= kernel_width <= 1.0:
        raise ShapeError(f"kernel_width: expected a value in [0, 1], got {kernel_width!r}")
    batch, _, height, width = image.shape
    columns, rows = grid

    # Every pixel puts its mass on the pair of bins (lower, lower + 1) around it, a share of it on the upper.
    position = image.flatten(1).mul(bins).sub_(0.5).clamp(0, bins - 1)  # in units of bin centres
    lower = position.detach().floor().clamp_(max=bins - 2)
    if kernel_width == 1.0:  # the general form below, without its no-op arithmetic
        upper_share = position - lower
    elif kernel_width > 0:
        upper_share = ((position - lower - 0.5) / kernel_width + 0.5).clamp(0, 1)
    else:
        upper_share = (_hard_bin(image, bins) - lower).to(image.dtype)

    # Accumulate per (cell, pair): the mass and its upper share; the pair's lower bin gets their difference.
    pairs = batch * rows * columns * (bins - 1)
    index = lower.int().add_(_cell_offsets(batch, height, width, tuple(grid), bins - 1, image.device)).flatten()
    if mask is None:
        weight = image.new_ones(1).expand(index.numel())
    else:
        weight = mask.flatten().to(image.dtype)
        upper_share = upper_share * mask.flatten(1).to(image.dtype)
    mass = image.new_zeros(pairs).index_add(0, index, weight)
    upper = image.new_zeros(pairs).index_add(0, index, upper_share.flatten())
    mass = mass.reshape(batch, rows, columns, bins - 1)
    upper = upper.reshape(batch, rows, columns, bins - 1)
    return _normalise(F.pad(mass - upper, (0, 1)) + F.pad(upper, (1, 0)))


@torch.no_grad()
def grid_hard_histogram(image: Tensor, grid: Grid = AppearanceConfig.grid, bins: int = AppearanceConfig.bins,
                        mask: Tensor | None = None) -> Tensor:
    r"""Fast, non-differentiable per-cell histograms with hard binning ``floor(v * bins)``.

    Gives the numbers of :func:`grid_soft_histogram` with ``kernel_width = 0`` (to float rounding) from a
    single ``bincount``; the output carries no gradient.

    Shape:
        - image: :math:`(B, 1, H, W)`
        - mask: :math:`(B, 1, H, W)`
        - output: :math:`(B, rows, columns, bins)`
    """
    _check_inputs(image, mask, grid, bins)
    batch, _, height, width = image.shape
    columns, rows = grid
    index = _hard_bin(image, bins).add_(_cell_offsets(batch, height, width, tuple(grid), bins, image.device))
    weights = None if mask is None else mask.flatten().to(image.dtype)
    counts = torch.bincount(index.flatten(), weights=weights, minlength=batch * rows * columns * bins)
    return _normalise(counts.to(image.dtype).reshape(batch, rows, columns, bins))


def histogram_intersection(hist1: Tensor, hist2: Tensor) -> Tensor:
    r"""Histogram intersection ``sum_i min(hist1_i, hist2_i)`` over the last (bin) axis.

    For histograms normalised to sum 1 the result is in [0, 1]: 1 for identical histograms, 0 for disjoint
    ones. Differentiable (the gradient of a tie is split between the two inputs).

    Shape:
        - hist1, hist2: :math:`(..., bins)`, e.g. :math:`(B, rows, columns, bins)`
        - output: :math:`(...)`, e.g. :math:`(B, rows, columns)`
    """
    for name, hist in (("hist1", hist1), ("hist2", hist2)):
        if not isinstance(hist, Tensor) or hist.ndim < 1:
            raise ShapeError(f"{name}: expected a tensor of shape (..., bins), got {getattr(hist, 'shape', hist)!r}")
    if hist1.shape != hist2.shape:
        raise ShapeError(f"hist2: expected the shape of hist1 {tuple(hist1.shape)}, got {tuple(hist2.shape)}")
    return torch.minimum(hist1, hist2).sum(-1)


def grid_similarity(current: Tensor, previous_warped: Tensor, mask: Tensor | None = None,
                    grid: Grid = AppearanceConfig.grid, bins: int = AppearanceConfig.bins,
                    kernel_width: float = AppearanceConfig.kernel_width, soft: bool = True) -> Tensor:
    r"""Per-cell similarity of the current frame and the previous frame warped onto it.

    Both histograms count only the pixels the mask marks valid (e.g. the ``valid_mask`` of
    :func:`keyshot_torch.appearance.warp.warp_previous`), so the two compare the same region. ``soft=False``
    takes the fast hard-binning path (no gradient).

    Shape:
        - current, previous_warped, mask: :math:`(B, 1, H, W)`
        - output: :math:`(B, rows, columns)` in [0, 1]
    """
    _check_image("current", current)
    _check_image("previous_warped", previous_warped)
    if previous_warped.shape != current.shape:
        raise ShapeError(f"previous_warped: expected the shape of current {tuple(current.shape)}, "
                         f"got {tuple(previous_warped.shape)}")
    if soft:
        hist_current = grid_soft_histogram(current, grid, bins, mask, kernel_width)
        hist_previous = grid_soft_histogram(previous_warped, grid, bins, mask, kernel_width)
    else:
        hist_current = grid_hard_histogram(current, grid, bins, mask)
        hist_previous = grid_hard_histogram(previous_warped, grid, bins, mask)
    return histogram_intersection(hist_current, hist_previous)


class GridHistogram(nn.Module):
    r"""Module form of :func:`grid_soft_histogram` (``soft=True``) or :func:`grid_hard_histogram`.

    Shape:
        - image, mask: :math:`(B, 1, H, W)`
        - output: :math:`(B, rows, columns, bins)`
    """

    def __init__(self, grid: Grid = AppearanceConfig.grid, bins: int = AppearanceConfig.bins,
                 kernel_width: float = AppearanceConfig.kernel_width, soft: bool = True):
        super().__init__()
        self.grid, self.bins, self.kernel_width, self.soft = tuple(grid), bins, kernel_width, soft

    def forward(self, image: Tensor, mask: Tensor | None = None) -> Tensor:
        if self.soft:
            return grid_soft_histogram(image, self.grid, self.bins, mask, self.kernel_width)
        return grid_hard_histogram(image, self.grid, self.bins, mask)

    def extra_repr(self) -> str:
        return f"grid={self.grid}, bins={self.bins}, kernel_width={self.kernel_width}, soft={self.soft}"


class HistogramIntersection(nn.Module):
    r"""Module form of :func:`histogram_intersection`.

    Shape:
        - hist1, hist2: :math:`(..., bins)`
        - output: :math:`(...)`
    """

    def forward(self, hist1: Tensor, hist2: Tensor) -> Tensor:
        return histogram_intersection(hist1, hist2)


class GridSimilarity(nn.Module):
    r"""Module form of :func:`grid_similarity`.

    Shape:
        - current, previous_warped, mask: :math:`(B, 1, H, W)`
        - output: :math:`(B, rows, columns)`
    """

    def __init__(self, grid: Grid = AppearanceConfig.grid, bins: int = AppearanceConfig.bins,
                 kernel_width: float = AppearanceConfig.kernel_width, soft: bool = True):
        super().__init__()
        self.grid, self.bins, self.kernel_width, self.soft = tuple(grid), bins, kernel_width, soft

    def forward(self, current: Tensor, previous_warped: Tensor, mask: Tensor | None = None) -> Tensor:
        return grid_similarity(current, previous_warped, mask, self.grid, self.bins, self.kernel_width, self.soft)

    def extra_repr(self) -> str:
        return f"grid={self.grid}, bins={self.bins}, kernel_width={self.kernel_width}, soft={self.soft}"
