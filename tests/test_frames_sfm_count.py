"""The judge counts only models with 3D points (COLMAP's structure-less registrations are no reconstruction)."""
from __future__ import annotations

import numpy as np

from keyshot_torch.frames.sfm import _figures, counted_models


class _Pose:
    def __init__(self, x: float):
        self.x = x

    def matrix(self):
        return np.hstack([np.eye(3), [[-self.x], [0.0], [0.0]]])


class _Image:
    def __init__(self, name: str, x: float):
        self.name, self.pose = name, _Pose(x)

    def cam_from_world(self):
        return self.pose


class _Camera:
    class model:
        name = "PINHOLE"
    width, height, params = 640, 480, [500.0, 500.0, 320.0, 240.0]


class _Model:
    """What the judge reads of a pycolmap Reconstruction."""

    def __init__(self, names: list[str], points: int):
        self.images = {i: _Image(n, float(i)) for i, n in enumerate(names)}
        self.points, self.cameras = points, {1: _Camera()}

    def num_reg_images(self):
        return len(self.images)

    def reg_image_ids(self):
        return list(self.images)

    def num_points3D(self):
        return self.points

    def compute_mean_reprojection_error(self):
        return 0.5

    def compute_mean_track_length(self):
        return 3.0


def test_models_without_points_are_not_counted():
    with_points = _Model(["a.jpg", "b.jpg", "c.jpg"], 120)
    pointless = _Model(["d.jpg", "e.jpg", "f.jpg", "g.jpg"], 0)  # the largest by images, but nothing triangulated
    small = _Model(["h.jpg", "i.jpg"], 15)
    kept = counted_models([pointless, with_points, small])
    assert kept == [with_points, small]
    result = _figures(sorted(kept, key=lambda m: -m.num_reg_images()), 9, 1.0, "exhaustive")
    assert (result.registered, result.registered_any, result.models, result.points3D) == (3, 5, 2, 120)
    assert sorted(result.T_world_cam) == ["a.jpg", "b.jpg", "c.jpg"]
    assert np.allclose(result.T_world_cam["b.jpg"][:3, 3], [1.0, 0.0, 0.0])


def test_only_pointless_models_register_nothing():
    result = _figures(counted_models([_Model(["a.jpg", "b.jpg"], 0)]), 2, 1.0, "exhaustive")
    assert (result.registered, result.registered_any, result.models, result.points3D) == (0, 0, 0, 0)
