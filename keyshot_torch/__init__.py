"""keyshot_torch: differentiable and learned key-frame selection.

The public API, one call per main job (:mod:`keyshot_torch.api`):

* ``keyshot_torch.keyshots(video)``: the key-shot method's segments, key-shots, key-frames and revisits;
* ``keyshot_torch.select(sequence, "geometric")``: a key-frame selector over a sequence;
* ``keyshot_torch.run_odometry(sequence, "geometric", mode="stereo-inertial")``: the odometry with that selector,
  scored by ATE.

Importing the package has no side effects and loads none of the heavy modules: the API is imported on first use.
"""
from .errors import FormatError, InputError, KeyshotError, ShapeError
from .types import Camera, Frame, ImuSamples, StereoFrame, StereoRig, Trajectory

__version__ = "0.1.0"

_API = ("keyshots", "select", "run_odometry", "OdometryRun")

__all__ = [
    "Camera", "Frame", "FormatError", "ImuSamples", "InputError", "KeyshotError", "ShapeError",
    "StereoFrame", "StereoRig", "Trajectory", "__version__", *_API,
]


def __getattr__(name: str):
    if name in _API:
        from . import api

        return getattr(api, name)
    raise AttributeError(f"module 'keyshot_torch' has no attribute {name!r}")
