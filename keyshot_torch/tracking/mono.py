"""Monocular 2D front ends: corners tracked frame to frame with persistent ids, for a video or an image folder
(:class:`MonoFrontEnd`) and for the mono-inertial odometry on a calibrated camera (:class:`UndistortedTracker`)."""
from __future__ import annotations

import cv2
import numpy as np

from ..errors import InputError
from ..types import Camera, Frame, FrameObservation
from .corners import FeatureConfig, FeatureTracker, check_gray

MONO_MAX_WIDTH = 800


class MonoFrontEnd:
    """The 2D front end of a monocular stream: corners tracked frame to frame with persistent ids.

    Frames wider than ``max_width`` are shrunk to it (aspect kept, area interpolation) before tracking, so a
    1080p video is tracked at about EuRoC's size: the cost stays bounded, the policy's features do not change
    (their pixel terms are divided by the image diagonal) and pixel thresholds such as VINS's 10 px at focal 460
    keep their EuRoC meaning. Observations carry ids, pixels of the tracked image (``image_size`` is its size)
    and the frame's IMU; no depth, 3D map or pose (``T_world_cam`` is passed through when given).
    ``keep_image`` attaches the tracked gray image (for selectors that read it).
    """

    def __init__(self, config: FeatureConfig = FeatureConfig(), keep_image: bool = False,
                 max_width: int | None = MONO_MAX_WIDTH):
        if max_width is not None and max_width < 16:
            raise InputError(f"MonoFrontEnd max_width: expected None or at least 16 pixels, got {max_width}")
        self.tracker = FeatureTracker(config)
        self.keep_image = keep_image
        self.max_width = max_width

    def process(self, frame: Frame, T_world_cam: np.ndarray | None = None) -> FrameObservation:
        gray = check_gray(frame.image, f"frame {frame.index}")
        height, width = gray.shape
        if self.max_width is not None and width > self.max_width:
            size = (self.max_width, max(1, round(height * self.max_width / width)))
            gray = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
        ids, uv = self.tracker.track(gray)
        return FrameObservation(index=frame.index, t_ns=int(frame.t_ns), image_size=(gray.shape[1], gray.shape[0]),
                                point_ids=ids.copy(), uv=uv.astype(float), T_world_cam=T_world_cam, imu=frame.imu,
                                image=gray if self.keep_image else None)


class UndistortedTracker:
    """The default front end: the left image (a :class:`Frame`'s, or a stereo frame's left one) undistorted to
    the pinhole of ``camera`` and corners tracked with persistent ids."""

    def __init__(self, camera: Camera, features: FeatureConfig = FeatureConfig()):
        self.tracker = FeatureTracker(features)
        self._maps = None
        if camera.is_distorted:
            self._maps = cv2.initUndistortRectifyMap(camera.K, np.array(camera.distortion, float), None, camera.K,
                                                     (camera.width, camera.height), cv2.CV_16SC2)

    def track(self, frame) -> tuple[np.ndarray, np.ndarray]:
        """Shape: -> ids ``(K,)`` int64, uv ``(K, 2)`` undistorted pixels."""
        image = frame.left if hasattr(frame, "left") else frame.image
        gray = check_gray(image, f"frame {frame.index}")
        if self._maps is not None:
            gray = cv2.remap(gray, *self._maps, cv2.INTER_LINEAR)
        ids, uv = self.tracker.track(gray)
        return ids.copy(), uv.astype(float)
