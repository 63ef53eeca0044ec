"""Warp the previous frame onto the current one by the frame-to-frame motion (key-shot method, step 2).

Matrices are ``(B, 2, 3)`` in pixel coordinates and map previous-frame pixels to current-frame pixels (the
``matrix`` of :class:`keyshot_torch.appearance.motion.MotionEstimate`). Everything here is differentiable
in the image and in the matrix (kornia's ``warp_affine``: an affine grid and bilinear ``grid_sample``).
"""
from __future__ import annotations

import torch
from kornia.geometry.transform import warp_affine
from torch import Tensor, nn

from ..errors import ShapeError


def similarity_matrix(a: Tensor, b: Tensor, tx: Tensor, ty: Tensor) -> Tensor:
    r"""The 4-DOF similarity ``[[a, -b, tx], [b, a, ty]]`` with ``a = r cos(theta)``, ``b = r sin(theta)``.

    Differentiable in all four parameters.

    Shape:
        - a, b, tx, ty: :math:`(B,)`
        - output: :math:`(B, 2, 3)`
    """
    params = {"a": a, "b": b, "tx": tx, "ty": ty}
    for name, value in params.items():
        if not isinstance(value, Tensor) or value.ndim != 1 or value.shape != a.shape:
            raise ShapeError(f"similarity_matrix: {name}: expected a 1-D tensor of the shape of a "
                             f"{tuple(getattr(a, 'shape', ()))}, got {getattr(value, 'shape', type(value).__name__)}")
    row0 = torch.stack([a, -b, tx], dim=-1)
    row1 = torch.stack([b, a, ty], dim=-1)
    return torch.stack([row0, row1], dim=-2)


def warp_previous(previous: Tensor, matrix: Tensor, padding_mode: str = "border") -> tuple[Tensor, Tensor]:
    r"""Warp the previous frame into the current frame's pixel grid.

    Current pixel ``x`` takes the bilinear sample of ``previous`` at ``matrix^-1 x``. Outside the previous
    frame the image is continued by ``padding_mode`` (``"border"`` repeats the edge rather than darkening it),
    and the valid mask says how much of each output pixel came from inside the previous frame: it is the
    bilinear warp of an all-ones image with zero padding, 1 where the source lies within the previous frame's
    outer pixel centres, falling linearly to 0 one pixel outside them, 0 beyond. It is differentiable in the
    matrix, so gradients also see the border moving; threshold it (``mask > 0.5``) for a hard mask.

    Args:
        previous: the previous frame(s), floats in [0, 1].
        matrix: previous -> current pixel affine per frame, or one ``(1, 2, 3)`` for the batch; it is cast
            to the image's dtype.
        padding_mode: ``"border"``, ``"zeros"`` or ``"reflection"``.

    Returns:
        ``(warped, valid_mask)``.

    Shape:
        - previous: :math:`(B, C, H, W)`
        - matrix: :math:`(B, 2, 3)` or :math:`(1, 2, 3)`
        - warped: :math:`(B, C, H, W)`
        - valid_mask: :math:`(B, 1, H, W)` in [0, 1]

    Example:
        >>> warped, valid = warp_previous(torch.rand(1, 1, 8, 8), torch.eye(2, 3)[None])
        >>> bool(valid.min() > 0.999)
        True
    """
    if not isinstance(previous, Tensor) or previous.ndim != 4 or not previous.is_floating_point():
        raise ShapeError(f"warp_previous: previous: expected a float (B, C, H, W) tensor, "
                         f"got {getattr(previous, 'shape', type(previous).__name__)}")
    if not isinstance(matrix, Tensor) or matrix.ndim != 3 or tuple(matrix.shape[1:]) != (2, 3) \
            or matrix.shape[0] not in (1, previous.shape[0]):
        raise ShapeError(f"warp_previous: matrix: expected shape ({previous.shape[0]}, 2, 3) or (1, 2, 3), "
                         f"got {getattr(matrix, 'shape', type(matrix).__name__)}")
    if padding_mode not in ("border", "zeros", "reflection"):
        raise ShapeError(f"warp_previous: padding_mode: expected 'border', 'zeros' or 'reflection', "
                         f"got {padding_mode!r}")
    batch, _, height, width = previous.shape
    matrix = matrix.to(previous.dtype)
    warped = warp_affine(previous, matrix, (height, width), mode="bilinear", padding_mode=padding_mode,
                         align_corners=True)
    ones = previous.new_ones(batch, 1, height, width)
    valid_mask = warp_affine(ones, matrix, (height, width), mode="bilinear", padding_mode="zeros",
                             align_corners=True)
    return warped, valid_mask


class WarpPrevious(nn.Module):
    r"""Module form of :func:`warp_previous`.

    Shape:
        - previous: :math:`(B, C, H, W)`
        - matrix: :math:`(B, 2, 3)` or :math:`(1, 2, 3)`
        - output: ``(warped (B, C, H, W), valid_mask (B, 1, H, W))``
    """

    def __init__(self, padding_mode: str = "border"):
        super().__init__()
        self.padding_mode = padding_mode

    def forward(self, previous: Tensor, matrix: Tensor) -> tuple[Tensor, Tensor]:
        return warp_previous(previous, matrix, self.padding_mode)

    def extra_repr(self) -> str:
        return f"padding_mode={self.padding_mode!r}"
