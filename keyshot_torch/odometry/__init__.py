"""Key-frame stereo(-inertial) odometry that scores a key-frame selector by ATE.

:class:`StereoOdometry` runs the front end, tracking, the selector and a back end (the closed-form chain or a
gtsam local bundle adjustment, optionally stereo-inertial) frame by frame; see :mod:`.stereo_vo`.
"""
from .config import OdometryConfig
from .stereo_vo import OdometryResult, StereoOdometry, TrackingFailure

__all__ = ["OdometryConfig", "OdometryResult", "StereoOdometry", "TrackingFailure"]
