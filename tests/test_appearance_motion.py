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


# ------------------------------------------------------------------------------------- the streaming fast path
@pytest.mark.parametrize("grid, size, bins", [
    ((32, 24), (128, 96), 16),   # the default grid, every cell 4 x 4 pixels
    ((7, 5), (50, 37), 10),      # cells of unequal sizes, bins that do not divide 256
    ((300, 2), (301, 5), 300),   # beyond uint8 index images: the bincount fallback
])
def test_fast_cell_histograms_give_the_torch_layer_numbers(grid, size, bins):
    import torch

    from keyshot_torch.appearance.cell_histograms import CellHistograms
    from keyshot_torch.appearance.histogram import grid_hard_histogram

    rng = np.random.default_rng(3)
    gray = rng.integers(0, 256, size[::-1], dtype=np.uint8)
    gray[0, :3] = (0, 255, 128)
    image = gray.astype(np.float32) * np.float32(1.0 / 255.0)
    valid = rng.random(size[::-1]) > 0.3
    cells = CellHistograms(grid, size, bins)
    np.testing.assert_array_equal(cells.bins_uint8(gray), cells.bins_float(image))
    for mask in (None, valid):
        torch_mask = None if mask is None else torch.from_numpy(mask)[None, None]
        reference = grid_hard_histogram(torch.from_numpy(image)[None, None], grid, bins, torch_mask)[0].numpy()
        fast = cells.histograms(cells.bins_uint8(gray), mask)
        assert fast.shape == (grid[1], grid[0], bins)
        np.testing.assert_allclose(fast, reference, atol=1e-6)
    empty = np.zeros(size[::-1], bool)
    assert not cells.histograms(cells.bins_uint8(gray), empty).any()  # no pixels: all-zero histograms
    with pytest.raises(ShapeError, match="expected shape"):
        cells.bins_uint8(gray[:-1])


def test_fast_warped_similarity_gives_the_reference_path_numbers(texture):
    """The pipeline's fused path against an OpenCV warp followed by the torch hard-binned similarity."""
    import torch

    from keyshot_torch.appearance.histogram import grid_similarity
    from keyshot_torch.keyshot.pipeline import WarpedCellSimilarity

    matrix = similarity(1.02, 3.0, 9.5, -6.25)
    previous = texture.astype(np.float32) * np.float32(1.0 / 255.0)
    current_gray = moved(texture, similarity(1.02, 3.0, 12.5, -4.25))  # 3.6 px from the warp: cells differ
    current = current_gray.astype(np.float32) * np.float32(1.0 / 255.0)
    warped = cv2.warpAffine(previous, matrix, (WIDTH, HEIGHT), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    valid = cv2.warpAffine(np.ones_like(previous), matrix, (WIDTH, HEIGHT), flags=cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=0.0) > 0.5
    as_tensor = lambda a: torch.from_numpy(a)[None, None]  # noqa: E731
    reference = grid_similarity(as_tensor(current), as_tensor(warped), as_tensor(valid), soft=False)[0].numpy()
    fast_path = WarpedCellSimilarity((32, 24), (WIDTH, HEIGHT), 16)
    fast = fast_path(previous, fast_path.cells.bins_uint8(current_gray), matrix)
    np.testing.assert_allclose(fast, reference, atol=1e-6)
    assert 0.5 < fast.mean() < 0.97 and fast.min() < 0.8  # a real comparison: similar, not identical everywhere


def test_measuring_ahead_gives_the_same_result_and_order_is_checked(texture):
    from keyshot_torch.keyshot.pipeline import KeyShotPipeline
    from keyshot_torch.types import Frame

    truths = [similarity(1.0, 0.3 * k, 2.0 * k, -1.0 * k) for k in range(12)]
    frames = [Frame(k, k * 100_000_000, moved(texture, truth)) for k, truth in enumerate(truths)]
    direct, ahead = KeyShotPipeline(fps=10.0), KeyShotPipeline(fps=10.0)
    for frame in frames:
        direct.process(frame)
    for measured in [ahead.measure(frame) for frame in frames]:  # all measured before any is processed
        ahead.process(measured)
    first, second = direct.result(), ahead.result()
    np.testing.assert_array_equal(first.motion, second.motion)
    np.testing.assert_array_equal(first.consistency, second.consistency)
    assert first.segments == second.segments and first.keyframes == second.keyframes
    assert np.abs(first.motion[1:, 2]).min() > 1.0  # real motions were measured

    pipeline = KeyShotPipeline(fps=10.0)
    measured = [pipeline.measure(frame) for frame in frames[:2]]
    with pytest.raises(InputError, match="order measured"):
        pipeline.process(measured[1])
    with pytest.raises(InputError, match="measured frames are still to be processed"):
        pipeline.process(frames[2])
