"""The view-cuboid voxel map: key-frame point clouds merged into one cloud of bounded size.

For each key-frame, in order:

1. **Cuboid.** In the key-frame's camera frame (x right, y down, z forward) a box in front of the camera:
   ``z`` spans the key-frame's main depth range (the ``depth_quantiles`` of its points' depths) and ``x``,
   ``y`` span ``fov_fraction`` of the field of view at the far face (``|x| <= fov_fraction * z_far *
   (W / 2) / fx``, likewise ``y``). The box is cut into cubic voxels of ``voxel_size_m``, aligned with the
   camera axes, with a corner at the camera centre.
2. **Gather.** The existing cloud is moved into the key-frame's camera frame by the key-frame's pose (the
   cloud is stored in the world frame, so moving it by ``T_cam_world`` is the same as carrying it along by
   the motion from key-frame to key-frame, without accumulating rounding). Its points inside the cuboid and
   the key-frame's new points inside the cuboid go into the voxels; new points outside the cuboid are
   dropped (image margins, depth outliers), old points outside it stay as they are.
3. **Merge.** The points of each voxel are clustered by colour and normal (leader clustering): in order of
   decreasing weight (number of observations merged into a point; new points weigh 1), the first point
   not yet in a cluster leads a new one, and every free point of the voxel whose mean absolute RGB
   difference to the leader is at most ``color_threshold`` and whose normal is within
   ``normal_threshold_deg`` of the leader's joins it. At most ``max_points_per_voxel`` clusters are formed;
   points that fit none of them are dropped. Each cluster becomes one point: weighted means of position
   and colour, the normalised weighted sum of normals, the summed weight, and the key-frame it was last
   seen in. So a voxel on a uniform surface holds one point, and one on a texture edge or a corner keeps
   a point per colour or face.
4. **Budget.** When the cloud holds more than ``max_points``, points are evicted in this order: points
   outside the current cuboid before points inside it (the current view is never starved), then the
   least observed (lowest weight), then the longest unseen (oldest last key-frame), then the oldest in
   storage. The cloud thus keeps the current view and the best-confirmed parts of the rest.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ShapeError
from ..types import Camera, _check_array
from .config import VoxelConfig
from .dense import PointCloud


@dataclass(frozen=True)
class Cuboid:
    """An axis-aligned box in a camera frame. Shape: ``min_xyz``, ``max_xyz`` ``(3,)``."""

    min_xyz: np.ndarray
    max_xyz: np.ndarray

    def contains(self, points_xyz: np.ndarray) -> np.ndarray:
        """Shape: ``(N, 3)`` -> ``(N,)`` bool (``min <= p <= max``)."""
        return np.all((points_xyz >= self.min_xyz) & (points_xyz <= self.max_xyz), axis=1)


def view_cuboid(camera: Camera, depths_m: np.ndarray, config: VoxelConfig = VoxelConfig()) -> Cuboid | None:
    """The cuboid of one key-frame from its points' depths (None without points). Shape: ``depths_m`` ``(N,)``."""
    if len(depths_m) == 0:
        return None
    near, far = np.quantile(depths_m, config.depth_quantiles)
    far = max(far, near + config.voxel_size_m)
    half_x = config.fov_fraction * far * 0.5 * camera.width / camera.fx
    half_y = config.fov_fraction * far * 0.5 * camera.height / camera.fy
    return Cuboid(np.array([-half_x, -half_y, near]), np.array([half_x, half_y, far]))


@dataclass(frozen=True)
class IntegrationStats:
    """What one :meth:`VoxelMap.integrate` did (plain numbers, for ``reconstruction.json``)."""

    keyframe: int
    new_points: int  # the key-frame's dense points
    new_in_cuboid: int
    old_in_cuboid: int
    merged_points: int  # points the cuboid's voxels hold after merging
    dropped_by_voxel_cap: int
    evicted: int
    cloud_points: int  # the whole cloud after this key-frame
    voxels: int

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def _cluster(voxel: np.ndarray, colors: np.ndarray, normals: np.ndarray, config: VoxelConfig) -> np.ndarray:
    """Leader clustering of points already sorted by voxel (and by priority within a voxel).

    Returns the index of each point's leader (``-1`` for points dropped by the cluster cap).
    Shape: ``(N,)``, ``(N, 3)``, ``(N, 3)`` -> ``(N,)`` int64.
    """
    leader = np.full(len(voxel), -1, np.int64)
    cos_threshold = np.cos(np.radians(config.normal_threshold_deg))
    free = np.arange(len(voxel))
    for _ in range(config.max_points_per_voxel):
        if len(free) == 0:
            break
        vox = voxel[free]
        starts = np.r_[True, vox[1:] != vox[:-1]]
        lead = free[starts][np.cumsum(starts) - 1]  # the first free point of the same voxel
        close = np.abs(colors[free] - colors[lead]).mean(axis=1) <= config.color_threshold
        close &= np.einsum("ij,ij->i", normals[free], normals[lead]) >= cos_threshold
        close |= free == lead
        leader[free[close]] = lead[close]
        free = free[~close]
    return leader


class VoxelMap:
    """The merged cloud (world frame) and the steps of the module docstring.

    Args:
        camera: the rectified left camera (its field of view shapes the cuboids).
        config: voxel, clustering and budget settings.

    Attributes (all in the world frame):
        positions_xyz ``(N, 3)`` float64, normals_xyz ``(N, 3)`` float32 unit, colors_rgb ``(N, 3)`` float32,
        weights ``(N,)`` float32 observation counts, last_seen ``(N,)`` int64 key-frame number.
    """

    def __init__(self, camera: Camera, config: VoxelConfig = VoxelConfig()):
        self.camera, self.config = camera, config
        self.positions_xyz = np.zeros((0, 3))
        self.normals_xyz = np.zeros((0, 3), np.float32)
        self.colors_rgb = np.zeros((0, 3), np.float32)
        self.weights = np.zeros(0, np.float32)
        self.last_seen = np.zeros(0, np.int64)

    def __len__(self) -> int:
        return len(self.positions_xyz)

    def cloud(self) -> PointCloud:
        """The merged cloud in the world frame (colours rounded to uint8)."""
        colors = np.clip(np.round(self.colors_rgb), 0, 255).astype(np.uint8)
        return PointCloud(self.positions_xyz.copy(), self.normals_xyz.copy(), colors)

    def integrate(self, points_cam: PointCloud, T_world_cam: np.ndarray, keyframe: int) -> IntegrationStats:
        """Merge one key-frame's points (in its camera frame) into the map.

        Args:
            points_cam: the key-frame's dense points, camera frame.
            T_world_cam: ``(4, 4)`` the key-frame's camera -> world.
            keyframe: the key-frame's number (increasing; recorded as ``last_seen``).
        """
        _check_array("T_world_cam", np.asarray(T_world_cam, float), (4, 4))
        if not np.all(np.isfinite(T_world_cam)):
            raise ShapeError("T_world_cam: expected finite values")
        T_world_cam = np.asarray(T_world_cam, float)
        R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
        cuboid = view_cuboid(self.camera, points_cam.positions_xyz[:, 2], self.config)
        if cuboid is None:
            return IntegrationStats(keyframe, 0, 0, 0, 0, 0, 0, len(self), 0)
        new_in = cuboid.contains(points_cam.positions_xyz)
        old_cam = (self.positions_xyz - t) @ R
        old_in = cuboid.contains(old_cam)

        positions = np.concatenate([old_cam[old_in], points_cam.positions_xyz[new_in]])
        normals = np.concatenate([self.normals_xyz[old_in] @ R.astype(np.float32),
                                  points_cam.normals_xyz[new_in].astype(np.float32)])
        colors = np.concatenate([self.colors_rgb[old_in], points_cam.colors_rgb[new_in].astype(np.float32)])
        weights = np.concatenate([self.weights[old_in], np.ones(int(new_in.sum()), np.float32)])
        last_seen = np.concatenate([self.last_seen[old_in], np.full(int(new_in.sum()), keyframe, np.int64)])

        size = self.config.voxel_size_m
        first_cell = np.floor(cuboid.min_xyz / size).astype(np.int64)
        cells = np.floor(positions / size).astype(np.int64) - first_cell
        shape = np.floor(cuboid.max_xyz / size).astype(np.int64) - first_cell + 1
        voxel = np.ravel_multi_index(cells.T, tuple(shape), mode="clip")
        order = np.lexsort((np.arange(len(voxel)), -weights, voxel))
        leader = _cluster(voxel[order], colors[order], normals[order], self.config)
        kept = leader >= 0
        is_leader = np.zeros(len(leader), bool)
        is_leader[leader[kept]] = True
        label = (np.cumsum(is_leader) - 1)[leader[kept]]  # clusters numbered in sorted order
        count = int(is_leader.sum())
        members = order[kept]
        merged = self._merge(label, count, positions[members], normals[members], colors[members],
                             weights[members], last_seen[members])

        outside = ~old_in
        self.positions_xyz = np.concatenate([self.positions_xyz[outside], merged[0] @ R.T + t])
        self.normals_xyz = np.concatenate([self.normals_xyz[outside], merged[1] @ R.T.astype(np.float32)])
        self.colors_rgb = np.concatenate([self.colors_rgb[outside], merged[2]])
        self.weights = np.concatenate([self.weights[outside], merged[3]])
        self.last_seen = np.concatenate([self.last_seen[outside], merged[4]])
        in_view = np.r_[np.zeros(int(outside.sum()), bool), np.ones(count, bool)]
        evicted = self._enforce_budget(in_view)
        voxels = int(np.count_nonzero(np.diff(voxel[order]))) + 1 if len(voxel) else 0
        return IntegrationStats(keyframe, len(points_cam), int(new_in.sum()), int(old_in.sum()), count,
                                int((~kept).sum()), evicted, len(self), voxels)

    @staticmethod
    def _merge(label, count, positions, normals, colors, weights, last_seen):
        """Weighted means per cluster ``label`` (0..count-1)."""
        total = np.bincount(label, weights, count)

        def mean(values):
            sums = [np.bincount(label, weights * values[:, k], count) for k in range(3)]
            return np.column_stack(sums) / total[:, None]

        normal_sum = mean(normals)
        normal_sum /= np.maximum(np.linalg.norm(normal_sum, axis=1, keepdims=True), 1e-12)
        seen = np.full(count, np.iinfo(np.int64).min)
        np.maximum.at(seen, label, last_seen)
        return (mean(positions), normal_sum.astype(np.float32), mean(colors).astype(np.float32),
                total.astype(np.float32), seen)

    def _enforce_budget(self, in_view: np.ndarray) -> int:
        """Evict points beyond ``max_points`` in the order of the module docstring; returns how many."""
        excess = len(self) - self.config.max_points
        if excess <= 0:
            return 0
        order = np.lexsort((np.arange(len(self)), self.last_seen, self.weights, in_view))
        keep = np.sort(order[excess:])
        for name in ("positions_xyz", "normals_xyz", "colors_rgb", "weights", "last_seen"):
            setattr(self, name, getattr(self, name)[keep])
        return int(excess)
