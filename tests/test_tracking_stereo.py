"""Sparse stereo matching, triangulation and normal estimation against known answers."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from keyshot_torch.errors import InputError, ShapeError
from keyshot_torch.tracking.corners import FeatureConfig, detect_features
from keyshot_torch.tracking.normals import NormalConfig, estimate_normals
from keyshot_torch.tracking.stereo import (StereoConfig, backproject, depth_from_disparity, match_stereo,
                                           normalize_contrast)
from keyshot_torch.types import Camera
from conftest import shared_path


def texture(height=240, width=320, seed=0) -> np.ndarray:
    noise = np.random.default_rng(seed).uniform(0, 255, (height, width)).astype(np.float32)
    return cv2.normalize(cv2.GaussianBlur(noise, (0, 0), 1.5), None, 20, 235, cv2.NORM_MINMAX).astype(np.uint8)


def shifted(image: np.ndarray, dx: float, dy: float = 0.0) -> np.ndarray:
    """``out(u, v) = image(u + dx, v + dy)``: a point at u in ``image`` is at ``u - dx`` in ``out``."""
    M = np.array([[1.0, 0.0, -dx], [0.0, 1.0, -dy]])
    return cv2.warpAffine(image, M, image.shape[::-1], flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)


@pytest.fixture(scope="module")
def pair():
    left = texture()
    uv = detect_features(left, FeatureConfig(max_features=200, border_px=20))
    return left, uv


def test_known_subpixel_disparity_recovered_despite_exposure_change(pair):
    left, uv = pair
    right = np.clip(0.75 * shifted(left, 6.4).astype(float) + 12, 0, 255).astype(np.uint8)  # darker, less contrast
    disparity = match_stereo(left, right, uv)
    inner = uv[:, 0] > 30  # the shifted image has no content for the left-most columns
    assert len(uv) > 150
    assert np.isfinite(disparity[inner]).mean() > 0.95
    assert np.nanmedian(np.abs(disparity[inner] - 6.4)) < 0.05


def test_guessed_and_searched_matches_agree(pair):
    left, uv = pair
    right = shifted(left, 9.3)
    searched = match_stereo(left, right, uv)
    guessed = match_stereo(left, right, uv, guess_disparity=np.full(len(uv), 9.0))
    both = np.isfinite(searched) & np.isfinite(guessed)
    assert both.mean() > 0.9
    assert np.abs(searched[both] - guessed[both]).max() < 0.05


def test_matches_off_the_row_or_with_negative_disparity_are_rejected(pair):
    left, uv = pair
    assert np.isnan(match_stereo(left, shifted(left, 5.0, 3.0), uv)).mean() > 0.97  # 3 px off the epipolar row
    assert np.isnan(match_stereo(left, shifted(left, -5.0), uv)).mean() > 0.97  # the point moved right
    assert np.isnan(match_stereo(left, shifted(left, 40.0), uv, StereoConfig(max_disparity_px=30))).mean() > 0.97


def test_flat_images_give_no_matches():
    flat = np.full((120, 160), 90, np.uint8)
    uv = np.array([[50.0, 60.0], [80.0, 40.0]])
    assert np.isnan(match_stereo(flat, flat, uv)).all()
    assert match_stereo(flat, flat, np.zeros((0, 2))).shape == (0,)


def test_bad_guess_shape_and_config_raise(pair):
    left, uv = pair
    with pytest.raises(ShapeError, match="guess_disparity"):
        match_stereo(left, left, uv, guess_disparity=np.zeros(3))
    with pytest.raises(InputError, match="min_disparity_px"):
        StereoConfig(min_disparity_px=5.0, max_disparity_px=2.0)


def test_normalize_contrast_removes_gain_and_offset():
    image = texture()
    darker = np.clip(0.6 * image.astype(float) + 30, 0, 255).astype(np.uint8)
    a, b = normalize_contrast(image, 8), normalize_contrast(darker, 8)
    assert np.abs(a.astype(int) - b.astype(int))[10:-10, 10:-10].mean() < 2.0
    assert np.abs(image.astype(int) - darker.astype(int)).mean() > 10
    assert normalize_contrast(image, 0) is image


def test_tsukuba_disparities_match_the_ground_truth():
    folder = shared_path("stereo_tsukuba")
    left = cv2.imread(str(folder / "imL2l.bmp"), cv2.IMREAD_GRAYSCALE)
    right = cv2.imread(str(folder / "imL2.bmp"), cv2.IMREAD_GRAYSCALE)
    truth = cv2.imread(str(folder / "groundtruth.bmp"), cv2.IMREAD_GRAYSCALE) / 16.0  # stored as disparity x 16
    uv = detect_features(left, FeatureConfig(max_features=400))
    disparity = match_stereo(left, right, uv, StereoConfig(max_disparity_px=30))
    pixel = np.round(uv).astype(int)
    true = truth[pixel[:, 1], pixel[:, 0]]
    known = np.isfinite(disparity) & (true > 0)
    error = np.abs(disparity[known] - true[known])
    assert np.isfinite(disparity).mean() > 0.7
    assert np.median(error) < 0.5  # the ground truth is in whole pixels
    assert np.mean(error < 1.0) > 0.85


def test_triangulation_known_numbers():
    camera = Camera(640, 480, fx=400.0, fy=400.0, cx=320.0, cy=240.0)
    depth = depth_from_disparity(np.array([8.0, 0.0, np.nan, 16.0]), camera.fx, 0.1)
    assert depth[0] == pytest.approx(5.0) and depth[3] == pytest.approx(2.5)
    assert np.isnan(depth[1]) and np.isnan(depth[2])
    points = backproject(np.array([[360.0, 220.0], [320.0, 240.0]]), np.array([5.0, np.nan]), camera)
    assert points[0] == pytest.approx([0.5, -0.25, 5.0])
    assert np.isnan(points[1]).all()


# ----------------------------------------------------------------------------------------- normals

CAMERA = Camera(640, 480, fx=400.0, fy=400.0, cx=320.0, cy=240.0)


def plane_points(normal, distance, uv, noise_m=0.0, seed=0):
    """Intersect the rays of pixels ``uv`` with the plane ``normal . X = distance`` (camera frame)."""
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    rays = np.column_stack([(uv[:, 0] - CAMERA.cx) / CAMERA.fx, (uv[:, 1] - CAMERA.cy) / CAMERA.fy, np.ones(len(uv))])
    points = rays * (distance / (rays @ normal))[:, None]
    return points + np.random.default_rng(seed).normal(0.0, noise_m, points.shape)


def pixel_grid(u0, u1, v0, v1, step=12.0):
    u, v = np.meshgrid(np.arange(u0, u1, step), np.arange(v0, v1, step))
    return np.column_stack([u.ravel(), v.ravel()])


def angle_deg(a, b):
    return np.degrees(np.arccos(np.clip((a * b).sum(axis=-1), -1.0, 1.0)))


def test_plane_normal_recovered_and_oriented_towards_the_camera():
    uv = pixel_grid(100, 540, 80, 400)
    true = np.array([0.0, 0.6, 0.8])  # a slanted wall 4 m ahead; its normal points away from the camera
    points = plane_points(true, 4.0, uv, noise_m=0.003)
    normals = estimate_normals(uv, points)
    assert np.isfinite(normals).all()
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)
    assert np.median(angle_deg(normals, -true)) < 2.0  # flipped towards the camera
    assert np.all((normals * points).sum(axis=1) < 0)


def test_two_planes_keep_their_own_normals_away_from_the_edge():
    uv = pixel_grid(60, 580, 80, 400, step=10.0)
    wall_a, wall_b = np.array([0.6, 0.0, 0.8]), np.array([-0.6, 0.0, 0.8])  # a ridge along the column u = cx
    on_a = uv[:, 0] < CAMERA.cx
    points = np.where(on_a[:, None], plane_points(wall_a, 3.0, uv), plane_points(wall_b, 3.0, uv))
    normals = estimate_normals(uv, points)
    far_a, far_b = uv[:, 0] < CAMERA.cx - 50, uv[:, 0] > CAMERA.cx + 50
    assert np.isfinite(normals[far_a | far_b]).all()
    assert angle_deg(normals[far_a], -wall_a).max() < 1.0
    assert angle_deg(normals[far_b], -wall_b).max() < 1.0
    near_edge = np.isfinite(normals[:, 0]) & ~(far_a | far_b)
    # near the ridge the refit drops the other side's points: most normals are one wall's, none is far off
    nearest = np.minimum(angle_deg(normals[near_edge], -wall_a), angle_deg(normals[near_edge], -wall_b))
    assert near_edge.sum() > 200
    assert np.median(nearest) < 1.0 and nearest.max() < 20.0


def test_degenerate_neighbourhoods_give_nan():
    uv_line = np.column_stack([np.arange(100.0, 400.0, 10.0), np.full(30, 240.0)])
    line = plane_points([0.0, 0.0, 1.0], 3.0, uv_line)  # a single image row: points on a line
    assert np.isnan(estimate_normals(uv_line, line)).all()
    uv_sparse = np.array([[100.0, 100.0], [300.0, 300.0], [500.0, 100.0]])  # no neighbours within the radius
    sparse = plane_points([0.0, 0.0, 1.0], 3.0, uv_sparse)
    assert np.isnan(estimate_normals(uv_sparse, sparse)).all()
    uv = pixel_grid(100, 540, 80, 400)
    points = plane_points([0.0, 0.0, 1.0], 3.0, uv)
    points[::7] = np.nan  # no depth for these
    normals = estimate_normals(uv, points)
    assert np.isnan(normals[::7]).all()
    rest = np.ones(len(uv), bool)
    rest[::7] = False
    assert np.median(angle_deg(normals[rest], np.array([0.0, 0.0, -1.0]))) < 1.0


def test_normals_input_checks():
    with pytest.raises(ShapeError, match="points_xyz"):
        estimate_normals(np.zeros((4, 2)), np.zeros((3, 3)))
    with pytest.raises(InputError, match="min_neighbours"):
        NormalConfig(min_neighbours=2)
    assert estimate_normals(np.zeros((0, 2)), np.zeros((0, 3))).shape == (0, 3)
