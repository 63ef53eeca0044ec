"""Undistortion and stereo rectification: known-answer geometry and the real EuRoC rig."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from keyshot_torch.errors import InputError, ShapeError
from keyshot_torch.geometry import so3_exp
from keyshot_torch.sources.calibration import StereoRectifier, undistort, undistort_maps
from keyshot_torch.sources.euroc import EurocSequence
from keyshot_torch.types import Camera, StereoRig

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
MICRO = DATA / "euroc_micro_V1_01"
needs_micro = pytest.mark.skipif(not (MICRO / "mav0").is_dir(), reason=f"real EuRoC data absent: {MICRO}")

DISTORTION = (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05)


def distort_normalized(xy: np.ndarray, k1, k2, p1, p2) -> np.ndarray:
    """Radial-tangential model written out by hand (independent of OpenCV)."""
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2
    return np.stack([x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                     y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y], axis=1)


def synthetic_rig() -> StereoRig:
    T_body_left = np.eye(4)
    T_body_left[:3, :3] = so3_exp(np.array([0.01, -0.02, 0.015]))
    T_left_right = np.eye(4)
    T_left_right[:3, :3] = so3_exp(np.array([0.004, 0.01, -0.003]))
    T_left_right[:3, 3] = [0.11, 0.002, -0.001]
    left = Camera(752, 480, 458.654, 457.296, 367.215, 248.375, DISTORTION, T_body_left)
    right = Camera(752, 480, 457.587, 456.134, 379.999, 255.238, (-0.28368365, 0.07451284, -0.00010473, -3.5559e-05),
                   T_body_left @ T_left_right)
    return StereoRig(left, right)


def project(camera: Camera, points_cam: np.ndarray) -> np.ndarray:
    """Distorted pixel coordinates of camera-frame points. Shape: (N, 3) -> (N, 2)."""
    xy = distort_normalized(points_cam[:, :2] / points_cam[:, 2:], *camera.distortion)
    return xy * [camera.fx, camera.fy] + [camera.cx, camera.cy]


def test_undistort_maps_point_to_the_distorted_pixel():
    camera = synthetic_rig().left
    map1, map2, ideal = undistort_maps(camera)
    assert map1.shape == map2.shape == (480, 752)
    assert ideal.distortion == (0.0, 0.0, 0.0, 0.0) and (ideal.fx, ideal.cx) == (camera.fx, camera.cx)
    v, u = np.mgrid[20:480:37, 30:752:41]
    xy = np.stack([(u.ravel() - ideal.cx) / ideal.fx, (v.ravel() - ideal.cy) / ideal.fy], axis=1)
    source = distort_normalized(xy, *camera.distortion) * [camera.fx, camera.fy] + [camera.cx, camera.cy]
    np.testing.assert_allclose(map1[v.ravel(), u.ravel()], source[:, 0], atol=1e-3)
    np.testing.assert_allclose(map2[v.ravel(), u.ravel()], source[:, 1], atol=1e-3)
    # With alpha, OpenCV picks new intrinsics; the maps stay consistent with them.
    _, _, cropped = undistort_maps(camera, alpha=0.0)
    assert cropped.fx != camera.fx and cropped.distortion == (0.0, 0.0, 0.0, 0.0)


def test_undistort_straightens_a_distorted_image_of_a_point():
    camera = synthetic_rig().left
    u, v = 600.0, 100.0  # ideal pixel of a bright dot
    xy = np.array([[(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy]])
    du, dv = (distort_normalized(xy, *camera.distortion) * [camera.fx, camera.fy] + [camera.cx, camera.cy])[0]
    image = np.zeros((480, 752), np.uint8)
    cv2.circle(image, (round(du), round(dv)), 3, 255, -1)
    out = undistort(image, camera)
    ys, xs = np.nonzero(out > 128)
    assert abs(xs.mean() - u) < 1.5 and abs(ys.mean() - v) < 1.5
    with pytest.raises(ShapeError, match="480x752"):
        undistort(image[:100], camera)


def test_rectification_known_geometry():
    rig = synthetic_rig()
    rect = StereoRectifier(rig)
    assert rect.baseline_m == pytest.approx(rig.baseline_m, abs=1e-12)
    np.testing.assert_allclose(rect.rectified.T_left_right[:3, :3], np.eye(3), atol=1e-9)
    np.testing.assert_allclose(rect.rectified.T_left_right[:3, 3], [rig.baseline_m, 0, 0], atol=1e-9)
    left, right = rect.rectified.left, rect.rectified.right
    assert (left.fx, left.fy, left.cx, left.cy) == (right.fx, right.fy, right.cx, right.cy)
    assert rect.Q[3, 2] == pytest.approx(1 / rig.baseline_m)
    # Points seen by both distorted cameras land on the same rectified row, at disparity f * B / Z.
    rng = np.random.default_rng(0)
    points_left = np.column_stack([rng.uniform(-1.5, 1.5, 50), rng.uniform(-1, 1, 50), rng.uniform(2, 8, 50)])
    T_right_left = np.linalg.inv(rig.T_left_right)
    points_right = points_left @ T_right_left[:3, :3].T + T_right_left[:3, 3]
    exact = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-14)  # the default 5 steps miss the corners
    rect_left = cv2.undistortPoints(project(rig.left, points_left)[:, None], rig.left.K, np.array(rig.left.distortion),
                                    R=rect.R_left, P=rect.P_left, criteria=exact)[:, 0]
    rect_right = cv2.undistortPoints(project(rig.right, points_right)[:, None], rig.right.K,
                                     np.array(rig.right.distortion), R=rect.R_right, P=rect.P_right, criteria=exact)[:, 0]
    np.testing.assert_allclose(rect_left[:, 1], rect_right[:, 1], atol=1e-3)
    depth_rect = (points_left @ rect.R_left.T)[:, 2]
    np.testing.assert_allclose(rect_left[:, 0] - rect_right[:, 0], left.fx * rig.baseline_m / depth_rect, atol=1e-3)


def test_rectifier_rejects_bad_input():
    rig = synthetic_rig()
    with pytest.raises(InputError, match="equal sizes"):
        StereoRectifier(StereoRig(rig.left, Camera(640, 480, 400, 400, 320, 240)))
    rect = StereoRectifier(rig)
    with pytest.raises(ShapeError, match="right"):
        rect.rectify(np.zeros((480, 752), np.uint8), np.zeros((480, 751), np.uint8))


def orb_row_offsets(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """|dy| of cross-checked ORB matches with a plausible disparity."""
    orb = cv2.ORB_create(1500)
    kl, dl = orb.detectAndCompute(left, None)
    kr, dr = orb.detectAndCompute(right, None)
    matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(dl, dr)
    d = np.array([np.subtract(kl[m.queryIdx].pt, kr[m.trainIdx].pt) for m in matches])
    plausible = (d[:, 0] > -2) & (d[:, 0] < 150) & (np.abs(d[:, 1]) < 30)
    return np.abs(d[plausible, 1])


@needs_micro
def test_real_euroc_rectification_aligns_rows():
    seq = EurocSequence(MICRO)
    rect = StereoRectifier(seq.rig)
    assert rect.baseline_m == pytest.approx(0.110, abs=0.001)
    pair = next(seq.stereo_frames(start=10, stop=11))
    before = orb_row_offsets(pair.left, pair.right)
    left, right = rect.rectify(pair.left, pair.right)
    after = orb_row_offsets(left, right)
    assert len(after) > 200
    assert np.median(after) < 0.5
    assert np.median(before) > 5  # the raw pair is far from row-aligned (about 12 px)
