"""Settings of dense reconstruction; these dataclass defaults are the only place a default lives.

A YAML file given to ``keyshot reconstruct --config`` holds any subset of these keys, nested as here
(``dense:``, ``voxel:``, ``surface:``); unknown keys are rejected by :func:`keyshot_torch.config.load_config`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from ..errors import InputError


@dataclass(frozen=True)
class DenseConfig:
    """Disparity by OpenCV semi-global block matching, and its conversion to 3D points.

    SGBM's smoothness penalties are ``P1 = p1 * block_size**2`` and ``P2 = p2 * block_size**2`` (OpenCV's
    recommended 8 and 32 per pixel of the block, for one channel). ``num_disparities`` must be a multiple of
    16 (OpenCV); 64 covers depths down to ``fx * b / 64``, about 0.8 m on a EuRoC rig.
    """

    min_disparity_px: int = 0
    num_disparities: int = 64
    block_size: int = 5
    p1: int = 8
    p2: int = 32
    uniqueness_ratio: int = 10
    speckle_window_px: int = 100
    speckle_range_px: int = 2
    mode: Literal["sgbm", "hh", "3way"] = "3way"
    lr_check: bool = True
    lr_tolerance_px: float = 1.0  # left and right disparities of a pixel agree within this
    min_depth_m: float = 0.3
    max_depth_m: float = 8.0
    pixel_stride: int = 2  # one point per stride x stride pixels (SGBM itself runs on every pixel)
    border_px: int = 4  # image margin without points (rectification borders, SGBM edge effects)
    normal_radius_px: int = 3  # tangents from the smoothed point map at +-radius pixels
    max_depth_jump: float = 0.05  # relative depth step to the local mean beyond which a point is an edge

    def __post_init__(self):
        if self.num_disparities <= 0 or self.num_disparities % 16:
            raise InputError(f"dense.num_disparities: expected a positive multiple of 16, got "
                             f"{self.num_disparities}")
        if self.block_size < 1 or self.block_size % 2 == 0:
            raise InputError(f"dense.block_size: expected an odd number >= 1, got {self.block_size}")
        if not 0 < self.min_depth_m < self.max_depth_m:
            raise InputError(f"dense: expected 0 < min_depth_m < max_depth_m, got {self.min_depth_m}, "
                             f"{self.max_depth_m}")
        if self.pixel_stride < 1 or self.normal_radius_px < 1 or self.border_px < 0:
            raise InputError("dense: pixel_stride and normal_radius_px must be >= 1 and border_px >= 0, got "
                             f"{self.pixel_stride}, {self.normal_radius_px}, {self.border_px}")


@dataclass(frozen=True)
class VoxelConfig:
    """The view-cuboid voxel map (see :mod:`keyshot_torch.reconstruction.voxel`)."""

    voxel_size_m: float = 0.02
    fov_fraction: float = 0.9  # share of the field of view (each axis) the cuboid covers at its far face
    depth_quantiles: tuple[float, float] = (0.02, 0.98)  # the main depth range of the key-frame
    color_threshold: float = 40.0  # mean absolute RGB difference (0-255) within one cluster
    normal_threshold_deg: float = 35.0  # largest angle between normals within one cluster
    max_points_per_voxel: int = 4
    max_points: int = 1_000_000  # point budget of the whole cloud

    def __post_init__(self):
        low, high = self.depth_quantiles
        if not self.voxel_size_m > 0:
            raise InputError(f"voxel.voxel_size_m: expected > 0, got {self.voxel_size_m}")
        if not 0 < self.fov_fraction <= 1:
            raise InputError(f"voxel.fov_fraction: expected in (0, 1], got {self.fov_fraction}")
        if not 0 <= low < high <= 1:
            raise InputError(f"voxel.depth_quantiles: expected 0 <= low < high <= 1, got {self.depth_quantiles}")
        if self.max_points_per_voxel < 1 or self.max_points < 1:
            raise InputError(f"voxel: max_points_per_voxel and max_points must be >= 1, got "
                             f"{self.max_points_per_voxel}, {self.max_points}")


@dataclass(frozen=True)
class SurfaceConfig:
    """Outlier removal and screened Poisson surface reconstruction (open3d)."""

    outlier_neighbors: int = 20
    outlier_std_ratio: float = 2.0
    max_points: int = 300_000  # points handed to Poisson; more are thinned evenly (every k-th point)
    poisson_depth: int = 8
    poisson_scale: float = 1.1
    density_quantile: float = 0.05  # mesh vertices of lower Poisson density than this quantile are cut
    crop_margin_m: float = 0.05  # the mesh is cut to the cloud's bounding box grown by this margin

    def __post_init__(self):
        if self.outlier_neighbors < 1 or self.max_points < 1 or not 1 <= self.poisson_depth <= 12:
            raise InputError("surface: expected outlier_neighbors >= 1, max_points >= 1 and poisson_depth "
                             f"in 1..12, got {self.outlier_neighbors}, {self.max_points}, {self.poisson_depth}")
        if not 0 <= self.density_quantile < 1:
            raise InputError(f"surface.density_quantile: expected in [0, 1), got {self.density_quantile}")


@dataclass(frozen=True)
class ReconstructionConfig:
    """Everything ``keyshot reconstruct`` uses.

    Attributes:
        keyframe_every: without a key-frame list, every this many-th frame (0, N, 2N, ...) is a key-frame.
        pose_tolerance_ns: a pose within this of a key-frame time is used as it is.
        max_pose_gap_ns: otherwise the two poses around the key-frame time are interpolated, if they are at
            most this far apart; a key-frame without such poses is an error.
        render_max_points, render_max_triangles: points and mesh triangles drawn in ``reconstruction.png``
            (evenly thinned).
    """

    keyframe_every: int = 10
    pose_tolerance_ns: int = 1_000_000
    max_pose_gap_ns: int = 100_000_000
    render_max_points: int = 60_000
    render_max_triangles: int = 200_000
    dense: DenseConfig = field(default_factory=DenseConfig)
    voxel: VoxelConfig = field(default_factory=VoxelConfig)
    surface: SurfaceConfig = field(default_factory=SurfaceConfig)

    def __post_init__(self):
        if self.keyframe_every < 1:
            raise InputError(f"keyframe_every: expected >= 1, got {self.keyframe_every}")
        if self.pose_tolerance_ns < 0 or self.max_pose_gap_ns < 0:
            raise InputError(f"pose_tolerance_ns and max_pose_gap_ns: expected >= 0, got "
                             f"{self.pose_tolerance_ns}, {self.max_pose_gap_ns}")
