"""The focus measure: blur lowers it, its scale does not depend on the image's dtype, bad shapes raise."""
import cv2
import numpy as np
import pytest

from keyshot_torch.appearance.sharpness import laplacian_variance, relative_sharpness
from keyshot_torch.errors import ShapeError


def _texture(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return cv2.resize(rng.uniform(0, 255, (30, 40)).astype(np.uint8), (160, 120), interpolation=cv2.INTER_NEAREST)


def test_blur_lowers_sharpness_monotonically():
    image = _texture()
    values = [laplacian_variance(cv2.GaussianBlur(image, (0, 0), sigma)) if sigma else laplacian_variance(image)
              for sigma in (0, 1.0, 2.0, 4.0)]
    assert all(a > b for a, b in zip(values, values[1:]))
    assert values[-1] < 0.1 * values[0]


def test_uint8_and_float_agree_and_constant_is_zero():
    image = _texture(1)
    assert laplacian_variance(image) == pytest.approx(laplacian_variance(image / 255.0), rel=1e-4)
    assert laplacian_variance(np.full((20, 20), 7, np.uint8)) == 0.0


def test_relative_sharpness_is_median_normalised():
    assert relative_sharpness(np.array([0.0, 2.0, 4.0, 6.0])).tolist() == [0.0, 0.5, 1.0, 1.5]
    assert relative_sharpness(np.zeros(3)).tolist() == [0.0, 0.0, 0.0]


@pytest.mark.parametrize("bad", [np.zeros((4, 4, 3)), np.zeros((2, 10)), np.full((5, 5), np.nan)])
def test_bad_input_raises(bad):
    with pytest.raises(ShapeError, match="sharpness"):
        laplacian_variance(bad)
