"""The key-shot method's differentiable layers: grid histograms, intersection, warp (kornia-style tests)."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch.autograd import gradcheck

from keyshot_torch.appearance.histogram import (
    GridHistogram,
    GridSimilarity,
    HistogramIntersection,
    grid_hard_histogram,
    grid_similarity,
    grid_soft_histogram,
    histogram_intersection,
)
from keyshot_torch.appearance.warp import WarpPrevious, similarity_matrix, warp_previous
from keyshot_torch.errors import ShapeError


def _rand(*shape, seed=0, dtype=torch.float32):
    return torch.rand(*shape, generator=torch.Generator().manual_seed(seed), dtype=dtype)


def _reference_hard(image, grid, bins, mask=None):
    """A straight one-hot hard histogram with a Python loop over cells (the slow, obvious way)."""
    batch, _, height, width = image.shape
    columns, rows = grid
    one_hot = F.one_hot((image[:, 0] * bins).floor().clamp(0, bins - 1).long(), bins).double()
    if mask is not None:
        one_hot = one_hot * mask[:, 0, ..., None].double()
    cell_row = torch.arange(height) * rows // height
    cell_col = torch.arange(width) * columns // width
    out = torch.zeros(batch, rows, columns, bins, dtype=torch.float64)
    for r in range(rows):
        for c in range(columns):
            counts = one_hot[:, cell_row == r][:, :, cell_col == c].sum((1, 2))
            total = counts.sum(-1, keepdim=True)
            out[:, r, c] = torch.where(total > 0, counts / total.clamp_min(1e-300), 0.0)
    return out


def _smooth_texture(height, width, seed, sigma=1.5):
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.standard_normal((height, width)).astype(np.float32), (0, 0), sigma)
    return (noise - noise.min()) / (noise.max() - noise.min())


# ---------------------------------------------------------------------------------------------- histogram


class TestGridHistogram:
    @pytest.mark.parametrize("fn", [grid_soft_histogram, grid_hard_histogram])
    @pytest.mark.parametrize("size", [(12, 16), (13, 17)])
    def test_cardinality_and_normalised(self, fn, size):
        image = _rand(2, 1, *size)
        hist = fn(image, grid=(4, 3), bins=5)
        assert hist.shape == (2, 3, 4, 5)
        torch.testing.assert_close(hist.sum(-1), torch.ones(2, 3, 4))
        assert hist.min() >= 0

    def test_default_grid_is_32_columns_24_rows(self):
        assert grid_soft_histogram(_rand(1, 1, 48, 64)).shape == (1, 24, 32, 16)

    def test_known_soft_bins(self):
        bins = 4
        values = torch.tensor([0.5 / bins,           # bin 0's centre: all in bin 0
                               (1.75) / bins,        # a quarter past bin 1's centre: 3/4 bin 1, 1/4 bin 2
                               0.0, 1.0,             # beyond the outer centres: all in the outer bins
                               -0.3, 1.4])           # outside [0, 1]: clamped, mass kept
        expected = torch.tensor([[1, 0, 0, 0], [0, 0.75, 0.25, 0], [1, 0, 0, 0], [0, 0, 0, 1],
                                 [1, 0, 0, 0], [0, 0, 0, 1]], dtype=torch.float32)
        for value, row in zip(values, expected):
            hist = grid_soft_histogram(torch.full((1, 1, 4, 4), float(value)), grid=(1, 1), bins=bins)
            torch.testing.assert_close(hist[0, 0, 0], row)

    def test_kernel_width_narrows_the_split(self):
        # value 0.2 bins past a centre: box of width 0.5 straddles no edge -> all in its own bin;
        # value 0.4 bins past: box [0.15, 0.65] past the centre, 0.15 of 0.5 beyond the edge at 0.5.
        bins = 4
        near = grid_soft_histogram(torch.full((1, 1, 2, 2), (1.7) / bins), (1, 1), bins, kernel_width=0.5)
        torch.testing.assert_close(near[0, 0, 0], torch.tensor([0, 1.0, 0, 0]))
        far = grid_soft_histogram(torch.full((1, 1, 2, 2), (1.9) / bins), (1, 1), bins, kernel_width=0.5)
        torch.testing.assert_close(far[0, 0, 0], torch.tensor([0, 0.7, 0.3, 0]))

    def test_mask_counts_only_valid_pixels(self):
        image = torch.full((1, 1, 4, 8), 7.5 / 8)   # bin 7's centre (of 8)
        image[..., :2] = 1.5 / 8                     # bin 1's centre, in the left cell's valid half
        mask = torch.zeros_like(image)
        mask[..., :2] = 1.0                          # left cell: half valid; right cell: none
        for fn in (grid_soft_histogram, grid_hard_histogram):
            unmasked = fn(image, grid=(2, 1), bins=8)
            assert unmasked[0, 0, 0, 1] == pytest.approx(0.5) and unmasked[0, 0, 0, 7] == pytest.approx(0.5)
            hist = fn(image, grid=(2, 1), bins=8, mask=mask)
            torch.testing.assert_close(hist[0, 0, 0], F.one_hot(torch.tensor(1), 8).float())
            assert torch.all(hist[0, 0, 1] == 0), "a cell with no valid pixel is all zeros"

    def test_bool_mask_equals_float_mask(self):
        image = _rand(1, 1, 12, 16)
        mask = _rand(1, 1, 12, 16, seed=1) > 0.5
        torch.testing.assert_close(grid_soft_histogram(image, (4, 3), 4, mask),
                                   grid_soft_histogram(image, (4, 3), 4, mask.float()))

    def test_batch_items_are_independent(self):
        image = _rand(3, 1, 12, 16)
        together = grid_soft_histogram(image, (4, 3), 6)
        for i in range(3):
            torch.testing.assert_close(together[i:i + 1], grid_soft_histogram(image[i:i + 1], (4, 3), 6))

    @pytest.mark.parametrize("masked", [False, True])
    def test_fast_hard_path_equals_one_hot_reference(self, masked):
        image = _rand(2, 1, 37, 45)
        mask = _rand(2, 1, 37, 45, seed=3) if masked else None
        expected = _reference_hard(image, (7, 5), 16, mask)
        fast = grid_hard_histogram(image, (7, 5), 16, mask)
        assert (fast.double() - expected).abs().max() < 1e-6
        zero_width = grid_soft_histogram(image, (7, 5), 16, mask, kernel_width=0.0)
        assert (zero_width.double() - expected).abs().max() < 1e-6

    def test_soft_equals_hard_on_bin_centres(self):
        bins = 16
        k = torch.randint(0, bins, (2, 1, 24, 32), generator=torch.Generator().manual_seed(4))
        image = (k + 0.5) / bins
        assert (grid_soft_histogram(image, (8, 6), bins) - grid_hard_histogram(image, (8, 6), bins)).abs().max() < 1e-6

    def test_soft_converges_to_hard_as_kernel_narrows(self):
        bins = 16
        image = _rand(1, 1, 24, 32, dtype=torch.float64)
        # keep every value at least 1e-3 bins away from a bin edge
        offset = (image * bins) % 1
        image = image + ((offset < 1e-3).double() * 2e-3 - (offset > 1 - 1e-3).double() * 2e-3) / bins
        hard = grid_hard_histogram(image, (8, 6), bins)
        errors = [(grid_soft_histogram(image, (8, 6), bins, kernel_width=w) - hard).abs().max().item()
                  for w in (1.0, 0.5, 0.1, 0.01, 1e-3)]
        assert errors[0] > 0.05
        assert all(a >= b for a, b in zip(errors, errors[1:]))
        assert errors[-1] < 1e-6

    def test_hard_path_has_no_gradient(self):
        image = _rand(1, 1, 12, 16).requires_grad_()
        assert not grid_hard_histogram(image, (4, 3), 4).requires_grad
        assert grid_soft_histogram(image, (4, 3), 4).requires_grad

    def test_gradcheck_image(self):
        image = _rand(1, 1, 12, 16, dtype=torch.float64).requires_grad_()
        assert gradcheck(lambda x: grid_soft_histogram(x, (4, 3), 4), (image,), eps=1e-6, atol=1e-5)
        assert gradcheck(lambda x: grid_soft_histogram(x, (4, 3), 4, kernel_width=0.6), (image,),
                         eps=1e-6, atol=1e-5)

    def test_gradcheck_mask(self):
        image = _rand(1, 1, 12, 16, dtype=torch.float64)
        mask = (_rand(1, 1, 12, 16, seed=5, dtype=torch.float64) * 0.9 + 0.1).requires_grad_()
        assert gradcheck(lambda m: grid_soft_histogram(image, (4, 3), 4, m), (mask,), eps=1e-6, atol=1e-5)

    def test_module_equals_function(self):
        image, mask = _rand(2, 1, 12, 16), _rand(2, 1, 12, 16, seed=1)
        torch.testing.assert_close(GridHistogram((4, 3), 4)(image, mask), grid_soft_histogram(image, (4, 3), 4, mask))
        torch.testing.assert_close(GridHistogram((4, 3), 4, soft=False)(image, mask),
                                   grid_hard_histogram(image, (4, 3), 4, mask))

    @pytest.mark.parametrize("bad, message", [
        (torch.rand(12, 16), "(B, 1, H, W)"),
        (torch.rand(1, 3, 12, 16), "(B, 1, H, W)"),
        (torch.randint(0, 255, (1, 1, 12, 16), dtype=torch.uint8), "floating-point"),
        (torch.full((1, 1, 12, 16), float("nan")), "NaN"),
        (torch.full((1, 1, 12, 16), float("inf")), "infinite"),
    ])
    def test_bad_image_raises(self, bad, message):
        for fn in (grid_soft_histogram, grid_hard_histogram):
            with pytest.raises(ShapeError, match=message.replace("(", r"\(").replace(")", r"\)")):
                fn(bad, (4, 3), 4)

    def test_bad_settings_raise(self):
        image = torch.rand(1, 1, 12, 16)
        with pytest.raises(ShapeError, match="mask"):
            grid_soft_histogram(image, (4, 3), 4, torch.rand(1, 1, 12, 15))
        with pytest.raises(ShapeError, match="do not fit"):
            grid_soft_histogram(image, (17, 3), 4)
        with pytest.raises(ShapeError, match="grid"):
            grid_soft_histogram(image, (4, 0), 4)
        with pytest.raises(ShapeError, match="bins"):
            grid_hard_histogram(image, (4, 3), 1)
        with pytest.raises(ShapeError, match="kernel_width"):
            grid_soft_histogram(image, (4, 3), 4, kernel_width=1.5)


# --------------------------------------------------------------------------------------------- similarity


class TestSimilarity:
    def test_intersection_known_values(self):
        h1 = torch.tensor([[0.5, 0.5, 0.0], [1.0, 0.0, 0.0]])
        h2 = torch.tensor([[0.25, 0.25, 0.5], [0.0, 0.0, 1.0]])
        torch.testing.assert_close(histogram_intersection(h1, h2), torch.tensor([0.5, 0.0]))
        torch.testing.assert_close(HistogramIntersection()(h1, h2), histogram_intersection(h1, h2))

    def test_intersection_shape_mismatch_raises(self):
        with pytest.raises(ShapeError, match="hist2"):
            histogram_intersection(torch.rand(2, 3, 4), torch.rand(2, 3, 5))

    def test_gradcheck_intersection(self):
        h1 = _rand(1, 3, 4, 4, dtype=torch.float64).requires_grad_()
        h2 = _rand(1, 3, 4, 4, seed=1, dtype=torch.float64).requires_grad_()
        assert gradcheck(histogram_intersection, (h1, h2), eps=1e-6, atol=1e-5)

    @pytest.mark.parametrize("soft", [True, False])
    def test_identical_images_are_fully_similar(self, soft):
        image = _rand(2, 1, 48, 64)
        similarity = grid_similarity(image, image.clone(), grid=(8, 6), bins=16, soft=soft)
        assert similarity.shape == (2, 6, 8)
        torch.testing.assert_close(similarity, torch.ones(2, 6, 8))

    @pytest.mark.parametrize("soft", [True, False])
    def test_inverse_contrast_with_disjoint_ranges_is_dissimilar(self, soft):
        image = _rand(1, 1, 48, 64) * 0.4           # values in [0, 0.4]
        similarity = grid_similarity(image, 1.0 - image, grid=(8, 6), bins=16, soft=soft)   # [0.6, 1]
        assert torch.all(similarity == 0)

    def test_known_shift_is_compensated_by_the_true_translation(self):
        texture = _smooth_texture(140, 170, seed=0)
        previous = torch.from_numpy(texture[20:116, 20:148].copy())[None, None]
        current = torch.from_numpy(texture[18:114, 17:145].copy())[None, None]   # content moved (+3, +2) px
        true_shift = similarity_matrix(*torch.tensor([[1.0], [0.0], [3.0], [2.0]]))
        warped, valid = warp_previous(previous, true_shift)
        compensated = grid_similarity(current, warped, valid, grid=(8, 6), bins=16)
        warped0, valid0 = warp_previous(previous, torch.eye(2, 3)[None])
        uncompensated = grid_similarity(current, warped0, valid0, grid=(8, 6), bins=16)
        assert compensated.min() > 0.999
        assert uncompensated.mean() < 0.95
        assert uncompensated.mean() < compensated.mean() - 0.05

    def test_module_equals_function(self):
        current, previous, mask = _rand(1, 1, 12, 16), _rand(1, 1, 12, 16, seed=1), _rand(1, 1, 12, 16, seed=2)
        for soft in (True, False):
            torch.testing.assert_close(GridSimilarity((4, 3), 4, soft=soft)(current, previous, mask),
                                       grid_similarity(current, previous, mask, (4, 3), 4, soft=soft))

    def test_shape_mismatch_raises(self):
        with pytest.raises(ShapeError, match="previous_warped"):
            grid_similarity(torch.rand(1, 1, 12, 16), torch.rand(1, 1, 12, 17), grid=(4, 3), bins=4)


# --------------------------------------------------------------------------------------------------- warp


class TestWarp:
    def test_similarity_matrix_layout(self):
        r, theta = 1.1, 0.3
        matrix = similarity_matrix(torch.tensor([r * math.cos(theta)]), torch.tensor([r * math.sin(theta)]),
                                   torch.tensor([4.0]), torch.tensor([-2.0]))
        expected = torch.tensor([[[r * math.cos(theta), -r * math.sin(theta), 4.0],
                                  [r * math.sin(theta), r * math.cos(theta), -2.0]]])
        torch.testing.assert_close(matrix, expected)
        with pytest.raises(ShapeError, match="tx"):
            similarity_matrix(torch.ones(2), torch.ones(2), torch.ones(3), torch.ones(2))

    def test_identity_keeps_image_and_full_mask(self):
        image = _rand(2, 3, 12, 16)
        warped, valid = warp_previous(image, torch.eye(2, 3)[None])
        assert warped.shape == (2, 3, 12, 16) and valid.shape == (2, 1, 12, 16)
        torch.testing.assert_close(warped, image, atol=1e-5, rtol=0)
        assert valid.min() > 0.9999

    def test_integer_shift_moves_content_and_masks_the_uncovered_border(self):
        image = _rand(1, 1, 12, 16)
        matrix = similarity_matrix(*torch.tensor([[1.0], [0.0], [2.0], [-1.0]]))   # x + 2, y - 1
        warped, valid = WarpPrevious()(image, matrix)
        torch.testing.assert_close(warped[0, 0, :-1, 2:], image[0, 0, 1:, :-2], atol=1e-5, rtol=0)
        assert valid[0, 0, :, :2].max() < 1e-5 and valid[0, 0, -1].max() < 1e-5
        assert valid[0, 0, :-1, 2:].min() > 0.9999

    def test_module_equals_function(self):
        image, matrix = _rand(2, 1, 12, 16), torch.tensor([[[0.98, -0.05, 0.7], [0.05, 0.98, -0.3]]] * 2)
        for got, want in zip(WarpPrevious("zeros")(image, matrix), warp_previous(image, matrix, "zeros")):
            torch.testing.assert_close(got, want)

    def test_bad_inputs_raise(self):
        with pytest.raises(ShapeError, match="previous"):
            warp_previous(torch.rand(12, 16), torch.eye(2, 3)[None])
        with pytest.raises(ShapeError, match="matrix"):
            warp_previous(torch.rand(2, 1, 12, 16), torch.eye(3)[None])
        with pytest.raises(ShapeError, match="matrix"):
            warp_previous(torch.rand(2, 1, 12, 16), torch.eye(2, 3).repeat(3, 1, 1))
        with pytest.raises(ShapeError, match="padding_mode"):
            warp_previous(torch.rand(1, 1, 12, 16), torch.eye(2, 3)[None], "wrap")

    def test_gradcheck_warp_image_and_matrix(self):
        image = _rand(1, 1, 12, 16, dtype=torch.float64).requires_grad_()
        # bilinear sampling has kinks at integer source coordinates: this matrix keeps every pixel's source
        # more than 1e-3 px away from them (finite differences move it by less than 2e-5 px)
        matrix = torch.tensor([[[0.99, -0.06, 0.41], [0.06, 0.99, -0.27]]], dtype=torch.float64,
                              requires_grad=True)
        assert gradcheck(lambda x, m: warp_previous(x, m), (image, matrix), eps=1e-6, atol=1e-5)

    def test_gradcheck_similarity_through_warp_and_histogram(self):
        current = _rand(1, 1, 12, 16, dtype=torch.float64)
        previous = _rand(1, 1, 12, 16, seed=1, dtype=torch.float64).requires_grad_()
        # the matrix of test_gradcheck_warp_image_and_matrix: no source lands near a bilinear kink
        params = [torch.tensor([v], dtype=torch.float64, requires_grad=True) for v in (0.99, 0.06, 0.41, -0.27)]

        def similarity(prev, a, b, tx, ty):
            warped, valid = warp_previous(prev, similarity_matrix(a, b, tx, ty))
            return grid_similarity(current, warped, valid, grid=(4, 3), bins=4)

        assert gradcheck(similarity, (previous, *params), eps=1e-6, atol=1e-5)
