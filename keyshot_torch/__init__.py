"""keyshot_torch: differentiable and learned key-frame selection.

The curated public API is re-exported here; importing the package has no side effects.
"""
from .errors import FormatError, InputError, KeyshotError, ShapeError
from .types import Camera, Frame, ImuSamples, StereoFrame, StereoRig, Trajectory

__version__ = "0.1.0"

__all__ = [
    "Camera", "Frame", "FormatError", "ImuSamples", "InputError", "KeyshotError", "ShapeError",
    "StereoFrame", "StereoRig", "Trajectory", "__version__",
]
