"""Undistortion of one camera and stereo rectification of a rig (OpenCV, radial-tangential model).

Rectified cameras are ideal pinholes; their ``T_body_cam`` includes the rectifying rotation, so a rectified
:class:`StereoRig` has ``T_left_right`` = pure translation ``(baseline, 0, 0)``.
"""
from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from ..errors import InputError, ShapeError
from ..types import Camera, StereoRig


def _pinhole(camera: Camera, P: np.ndarray, R_rect_cam: np.ndarray) -> Camera:
    """The ideal camera with intrinsics ``P[:3, :3]`` looking along ``R_rect_cam @`` camera axes."""
    T_cam_rect = np.eye(4)
    T_cam_rect[:3, :3] = R_rect_cam.T
    return replace(camera, fx=float(P[0, 0]), fy=float(P[1, 1]), cx=float(P[0, 2]), cy=float(P[1, 2]),
                   distortion=(0.0, 0.0, 0.0, 0.0), T_body_cam=camera.T_body_cam @ T_cam_rect)


def _check_image(image: np.ndarray, camera: Camera, name: str) -> None:
    if not isinstance(image, np.ndarray) or image.shape[:2] != (camera.height, camera.width):
        shape = getattr(image, "shape", None)
        raise ShapeError(f"{name}: expected an image of {camera.height}x{camera.width} (H x W), got {shape}")


def undistort_maps(camera: Camera, alpha: float | None = None) -> tuple[np.ndarray, np.ndarray, Camera]:
    """Remap tables that undistort ``camera``'s images, and the ideal pinhole camera they produce.

    ``alpha=None`` keeps the camera's own intrinsics (as ``cv2.undistort`` does); a number in [0, 1] picks
    them with ``cv2.getOptimalNewCameraMatrix`` (0: only valid pixels, 1: every source pixel).
    Shape: ``map1``, ``map2``: ``(H, W)`` float32 x and y source coordinates.
    """
    size = (camera.width, camera.height)
    D = np.array(camera.distortion, dtype=float)
    K_new = camera.K if alpha is None else cv2.getOptimalNewCameraMatrix(camera.K, D, size, alpha, size)[0]
    map1, map2 = cv2.initUndistortRectifyMap(camera.K, D, None, K_new, size, cv2.CV_32FC1)
    return map1, map2, _pinhole(camera, K_new, np.eye(3))


def undistort(image: np.ndarray, camera: Camera, alpha: float | None = None) -> np.ndarray:
    """Undistort one image (builds the maps each call; use :func:`undistort_maps` for a stream).

    Shape: ``(H, W)`` or ``(H, W, C)`` -> same.
    """
    _check_image(image, camera, "image")
    map1, map2, _ = undistort_maps(camera, alpha)
    return cv2.remap(image, map1, map2, cv2.INTER_LINEAR)


class StereoRectifier:
    """Rectifies a rig's image pairs (``cv2.stereoRectify``, zero disparity at infinity, ``alpha`` 0).

    Attributes:
        rig: the input rig; rectified: the rectified :class:`StereoRig` (ideal pinholes sharing
        fx, fy, cx, cy); Q: ``(4, 4)`` disparity-to-depth matrix; R_left, R_right: ``(3, 3)`` rotations from
        each camera's frame into its rectified frame; baseline_m.
    """

    def __init__(self, rig: StereoRig, alpha: float = 0.0):
        left, right = rig.left, rig.right
        if (left.width, left.height) != (right.width, right.height):
            raise InputError(f"stereo rig: left is {left.width}x{left.height}, right is "
                             f"{right.width}x{right.height}; rectification needs equal sizes")
        self.rig = rig
        size = (left.width, left.height)
        T_right_left = np.linalg.inv(rig.T_left_right)
        D_left, D_right = (np.array(c.distortion, dtype=float) for c in (left, right))
        R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
            left.K, D_left, right.K, D_right, size, T_right_left[:3, :3], T_right_left[:3, 3:].copy(),
            flags=cv2.CALIB_ZERO_DISPARITY, alpha=alpha)
        self.R_left, self.R_right, self.Q = R1, R2, Q
        self.P_left, self.P_right = P1, P2
        self._maps = [cv2.initUndistortRectifyMap(c.K, D, R, P, size, cv2.CV_32FC1)
                      for c, D, R, P in ((left, D_left, R1, P1), (right, D_right, R2, P2))]
        self.rectified = StereoRig(_pinhole(left, P1, R1), _pinhole(right, P2, R2))

    @property
    def baseline_m(self) -> float:
        return self.rectified.baseline_m

    def rectify(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rectify one pair. Shape: ``(H, W)`` or ``(H, W, C)`` each -> same."""
        _check_image(left, self.rig.left, "left")
        _check_image(right, self.rig.right, "right")
        (l1, l2), (r1, r2) = self._maps
        return cv2.remap(left, l1, l2, cv2.INTER_LINEAR), cv2.remap(right, r1, r2, cv2.INTER_LINEAR)
