"""nerfstudio's ``transforms.json``: the intrinsics and every registered image's camera-to-world pose.

nerfstudio's convention (its "data conventions" page, and what ``ns-process-data`` writes from COLMAP): each
frame's ``transform_matrix`` is the ``4 x 4`` camera-to-world matrix with OpenGL camera axes (x right, y up,
z pointing backwards, away from what the camera sees), ``file_path`` relative to the file. COLMAP's (and
OpenCV's) camera axes are x right, y down, z forward, so the camera's y and z columns change sign:
``transform_matrix = T_world_cam @ diag(1, -1, -1, 1)``. The world frame is the reconstruction's own (no
reorientation is applied: nerfstudio's data parser orients and centres the poses itself). Intrinsics are written
with ``camera_model: OPENCV`` (``fl_x, fl_y, cx, cy, w, h, k1, k2, p1, p2``).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import FormatError, InputError

OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])
"""Right-multiplied onto a camera-to-world pose: OpenCV camera axes -> OpenGL camera axes (its own inverse)."""


def opencv_intrinsics(intrinsics: dict) -> dict:
    """A COLMAP camera ``{model, width, height, params}`` as nerfstudio's OPENCV intrinsics."""
    model, params = intrinsics["model"], list(intrinsics["params"])
    k1 = k2 = p1 = p2 = 0.0
    if model == "SIMPLE_PINHOLE":
        f, cx, cy = params
        fx = fy = f
    elif model == "SIMPLE_RADIAL":
        f, cx, cy, k1 = params
        fx = fy = f
    elif model == "RADIAL":
        f, cx, cy, k1, k2 = params
        fx = fy = f
    elif model == "PINHOLE":
        fx, fy, cx, cy = params
    elif model == "OPENCV":
        fx, fy, cx, cy, k1, k2, p1, p2 = params
    else:
        raise InputError(f"transforms.json: camera model {model} has no OPENCV equivalent")
    return {"camera_model": "OPENCV", "fl_x": fx, "fl_y": fy, "cx": cx, "cy": cy,
            "w": int(intrinsics["width"]), "h": int(intrinsics["height"]), "k1": k1, "k2": k2, "p1": p1, "p2": p2}


def transforms(T_world_cam: dict[str, np.ndarray], intrinsics: dict, image_folder: str = "images") -> dict:
    """The transforms.json object: ``T_world_cam`` maps image names to ``(4, 4)`` camera-to-world poses with
    OpenCV camera axes; frames in name order."""
    frames = [{"file_path": f"{image_folder}/{name}",
               "transform_matrix": (np.asarray(T, float) @ OPENCV_TO_OPENGL).tolist()}
              for name, T in sorted(T_world_cam.items())]
    return {**opencv_intrinsics(intrinsics), "frames": frames}


def write_transforms(path: Path, T_world_cam: dict[str, np.ndarray], intrinsics: dict,
                     image_folder: str = "images") -> None:
    path.write_text(json.dumps(transforms(T_world_cam, intrinsics, image_folder), indent=2) + "\n")


def read_transforms(path: str | Path) -> tuple[dict, dict[str, np.ndarray]]:
    """A transforms.json back: ``(intrinsics, file name -> T_world_cam with OpenCV camera axes)``."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise FormatError(path, f"not a readable JSON file ({error})") from None
    if not isinstance(data, dict) or not isinstance(data.get("frames"), list):
        raise FormatError(path, "expected an object with a list of frames")
    poses = {}
    for i, frame in enumerate(data["frames"]):
        matrix = np.asarray(frame.get("transform_matrix"), dtype=float) if isinstance(frame, dict) else None
        if matrix is None or matrix.shape != (4, 4) or not np.isfinite(matrix).all():
            raise FormatError(path, f"frame {i}: expected a finite 4 x 4 transform_matrix")
        poses[Path(str(frame.get("file_path", ""))).name] = matrix @ OPENCV_TO_OPENGL
    intrinsics = {k: v for k, v in data.items() if k != "frames"}
    return intrinsics, poses
