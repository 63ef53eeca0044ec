"""Key-frame stereo(-inertial) odometry that scores a key-frame selector by ATE.

:class:`StereoOdometry` runs the front end, tracking, the selector and a back end (the closed-form chain or a
gtsam local bundle adjustment, optionally stereo-inertial) frame by frame; see :mod:`.stereo_vo`. That module
(gtsam, OpenCV) loads on first use of its names, so the settings in :mod:`.config` read cheaply (the CLI's choices).
"""
from .config import OdometryConfig

__all__ = ["OdometryConfig", "OdometryResult", "StereoOdometry", "TrackingFailure"]
_LAZY = ("OdometryResult", "StereoOdometry", "TrackingFailure")


def __getattr__(name: str):
    if name in _LAZY:
        from . import stereo_vo

        return getattr(stereo_vo, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
