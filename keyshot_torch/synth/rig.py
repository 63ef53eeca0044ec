"""The rendered camera rig: cameras and their mounting on the body, from a :class:`RigConfig`."""
from __future__ import annotations

import numpy as np

from ..types import Camera, StereoRig
from .config import RigConfig

# EuRoC MAV cam0 extrinsics (T_BS of cam0/sensor.yaml, body = IMU frame), so that a real EuRoC body trajectory
# points the synthetic camera where the real one looked.
EUROC_T_BODY_CAM0 = np.array([
    [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975],
    [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768],
    [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949],
    [0.0, 0.0, 0.0, 1.0],
])


def build_rig(config: RigConfig) -> tuple[Camera, Camera | None]:
    """cam0 and (for stereo) an ideal rectified cam1 ``baseline_m`` to the right of cam0.

    Returns:
        ``(cam0, cam1)``; ``cam1`` is None for a mono rig. Both are distortion-free pinholes.
    """
    T_body_cam0 = EUROC_T_BODY_CAM0.copy() if config.body_cam == "euroc" else np.eye(4)
    make = lambda T: Camera(config.width, config.height, config.fx, config.fy, config.cx, config.cy,
                            T_body_cam=T, rate_hz=config.fps)
    cam0 = make(T_body_cam0)
    if not config.stereo:
        return cam0, None
    T_cam0_cam1 = np.eye(4)
    T_cam0_cam1[0, 3] = config.baseline_m
    return cam0, make(T_body_cam0 @ T_cam0_cam1)


def stereo_rig(config: RigConfig) -> StereoRig | None:
    cam0, cam1 = build_rig(config)
    return None if cam1 is None else StereoRig(cam0, cam1)
