"""Frame-to-frame motion of the key-shot method: known similarities, affine shear, failure flags, streaming."""
from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from keyshot_torch.appearance.config import AppearanceConfig
from keyshot_torch.appearance.motion import MotionEstimate, MotionEstimator, estimate_motion
from keyshot_torch.config import from_dict
from keyshot_torch.errors import InputError, ShapeError

HEIGHT, WIDTH = 384, 512
CORNERS = np.array([[0, 0, 1], [WIDTH - 1, 0, 1], [0, HEIGHT - 1, 1], [WIDTH - 1, HEIGHT - 1, 1]], float).T


def smooth_texture(seed: int, sigma: float = 3.0) -> np.ndarray:
    """Random smooth noise, uint8 (H, W), mean 128."""
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.standard_normal((HEIGHT, WIDTH)).astype(np.float32), (0, 0), sigma)
    return np.clip(128 + 45 * noise / noise.std(), 0, 255).astype(np.uint8)


def similarity(scale: float, angle_deg: float, tx: float, ty: float) -> np.ndarray:
    """(2, 3) previous -> current: rotate and scale about the image centre, then translate."""
    theta = math.radians(angle_deg)
    a, b = scale * math.cos(theta), scale * math.sin(theta)
    centre = np.array([(WIDTH - 1) / 2, (HEIGHT - 1) / 2])
    linear = np.array([[a, -b], [b, a]])
    return np.hstack([linear, (centre - linear @ centre + [tx, ty])[:, None]])


def moved(image: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    return cv2.warpAffine(image, matrix, (WIDTH, HEIGHT), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


@pytest.fixture(scope="module")
def texture() -> np.ndarray:
    return smooth_texture(seed=0)


def assert_identity_failure(estimate: MotionEstimate, flag: str | None = None) -> None:
    np.testing.assert_array_equal(estimate.matrix, np.eye(2, 3))
    assert (estimate.scale, estimate.angle_rad, estimate.tx, estimate.ty) == (1.0, 0.0, 0.0, 0.0)
    assert estimate.confidence == 0.0 and not estimate.ok and estimate.inliers == 0
    if flag is not None:
        assert estimate.flag == flag


@pytest.mark.parametrize("scale, angle_deg, tx, ty", [
    (1.0, 0.0, 3.3, -2.1),     # shift
    (1.0, 2.5, 0.0, 0.0),      # rotation about the centre
    (1.04, 0.0, 0.0, 0.0),     # zoom in
    (0.97, -3.0, -8.4, 4.6),   # all together
])
@pytest.mark.parametrize("robust_method", ["ransac", "lmeds"])
def test_recovers_known_similarity(texture, scale, angle_deg, tx, ty, robust_method):
    truth = similarity(scale, angle_deg, tx, ty)
    config = AppearanceConfig(robust_method=robust_method)
    estimate = estimate_motion(texture, moved(texture, truth), config)
    assert estimate.ok and estimate.flag is None
    assert abs(estimate.tx - truth[0, 2]) < 0.5 and abs(estimate.ty - truth[1, 2]) < 0.5
    assert abs(math.degrees(estimate.angle_rad) - angle_deg) < 0.5
    assert abs(estimate.scale / scale - 1) < 0.01
    assert np.abs(estimate.matrix @ CORNERS - truth @ CORNERS).max() < 0.5, "image corners within 0.5 px"
    assert 0.8 < estimate.confidence <= 1.0
    # the 4-DOF form [a -b; b a] exactly
    assert estimate.matrix[0, 0] == estimate.matrix[1, 1] and estimate.matrix[0, 1] == -estimate.matrix[1, 0]


def test_affine_model_recovers_a_shear(texture):
    truth = np.array([[1.0, 0.06, -3.0], [0.0, 1.0, 2.0]])
    curr = moved(texture, truth)
    estimate = estimate_motion(texture, curr, AppearanceConfig(motion_model="affine"))
    assert estimate.ok
    np.testing.assert_allclose(estimate.matrix[:, :2], truth[:, :2], atol=0.003)
    assert np.abs(estimate.matrix @ CORNERS - truth @ CORNERS).max() < 0.5
    # the similarity model cannot represent the shear: its corners are off by more than a pixel
    similar = estimate_motion(texture, curr, AppearanceConfig(motion_model="similarity"))
    assert np.abs(similar.matrix @ CORNERS - truth @ CORNERS).max() > 1.0


def test_none_model_returns_identity(texture):
    estimate = estimate_motion(texture, moved(texture, similarity(1.0, 0.0, 5.0, 0.0)),
                               AppearanceConfig(motion_model="none"))
    np.testing.assert_array_equal(estimate.matrix, np.eye(2, 3))
    assert estimate.ok and estimate.flag is None and estimate.confidence == 1.0


def test_outliers_lower_confidence_but_not_the_fit(texture):
    truth = similarity(1.0, 1.0, 4.0, -2.0)
    clean = estimate_motion(texture, moved(texture, truth))
    curr = moved(texture, truth)
    curr[:, WIDTH // 2:] = smooth_texture(seed=1)[:, WIDTH // 2:]   # right half: unrelated content
    estimate = estimate_motion(texture, curr)
    assert estimate.ok
    assert np.abs(estimate.matrix @ CORNERS - truth @ CORNERS).max() < 0.5
    assert estimate.inliers < clean.inliers and estimate.confidence < clean.confidence - 0.2


@pytest.mark.parametrize("which", ["previous", "current", "both"])
def test_blank_frame_gives_identity_with_flag(texture, which):
    blank = np.full((HEIGHT, WIDTH), 90, np.uint8)
    prev, curr = (blank if which in ("previous", "both") else texture), (blank if which != "previous" else texture)
    assert_identity_failure(estimate_motion(prev, curr), "blank")


def test_blurred_to_nothing_frame_gives_identity_with_flag(texture):
    assert_identity_failure(estimate_motion(texture, cv2.GaussianBlur(texture, (0, 0), 80)), "blank")
    # blurred heavily but not to nothing: tracking fails, still identity with zero confidence
    assert_identity_failure(estimate_motion(texture, cv2.GaussianBlur(texture, (0, 0), 20)))


def test_textureless_frame_has_too_few_features():
    ramp = np.tile(np.linspace(40, 200, WIDTH).astype(np.uint8), (HEIGHT, 1))
    assert_identity_failure(estimate_motion(ramp, ramp), "too_few_features")


def test_unrelated_frames_are_not_ok(texture):
    estimate = estimate_motion(texture, smooth_texture(seed=7))
    assert_identity_failure(estimate)
    assert estimate.flag in ("too_few_features", "degenerate")


def test_streaming_matches_pairwise_and_is_deterministic(texture):
    truths = [similarity(1.0, 0.5, 2.0, 1.0), similarity(1.01, -0.5, -1.5, 2.5)]
    frames = [texture, moved(texture, truths[0])]
    frames.append(moved(frames[1], truths[1]))
    runs = []
    for _ in range(2):
        estimator = MotionEstimator()
        runs.append([estimator.update(frame) for frame in frames])
    first, *rest = runs[0]
    assert first.flag == "first" and not first.ok
    for i, estimate in enumerate(rest):
        pairwise = estimate_motion(frames[i], frames[i + 1])
        np.testing.assert_array_equal(estimate.matrix, pairwise.matrix)
        assert estimate.confidence == pairwise.confidence
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a.matrix, b.matrix)
    estimator.reset()
    assert estimator.update(frames[0]).flag == "first"


def test_bad_inputs_raise(texture):
    with pytest.raises(ShapeError, match="previous"):
        estimate_motion(texture.astype(np.float32), texture)
    with pytest.raises(ShapeError, match="current"):
        estimate_motion(texture, np.dstack([texture] * 3))
    with pytest.raises(ShapeError, match="shape"):
        estimate_motion(texture, texture[:-2])
    estimator = MotionEstimator()
    estimator.update(texture)
    with pytest.raises(ShapeError, match="shape"):
        estimator.update(texture[:, :-4])
    with pytest.raises(ShapeError, match="matrix"):
        MotionEstimate(np.eye(3), 1, 0, 0, 0, 0, 0, False)
    with pytest.raises(ShapeError, match="flag"):
        MotionEstimate(np.eye(2, 3), 1, 0, 0, 0, 0, 0, False, "lost")


def test_estimate_is_read_only(texture):
    estimate = estimate_motion(texture, texture)
    with pytest.raises(ValueError):
        estimate.matrix[0, 0] = 2.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        estimate.tx = 1.0


def test_config_defaults_and_validation():
    config = AppearanceConfig()
    assert (config.working_size, config.grid, config.bins, config.motion_model) == \
        ((512, 384), (32, 24), 16, "similarity")
    loaded = from_dict(AppearanceConfig, {"grid": [16, 12], "motion_model": "affine"})
    assert loaded.grid == (16, 12) and loaded.motion_model == "affine"
    with pytest.raises(InputError, match="motion_model"):
        from_dict(AppearanceConfig, {"motion_model": "homography"})
    with pytest.raises(InputError, match="bins"):
        AppearanceConfig(bins=1)
    with pytest.raises(InputError, match="lowres_factor"):
        AppearanceConfig(lowres_factor=0.0)
