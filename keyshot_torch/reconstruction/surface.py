"""A surface from the merged cloud: statistical outlier removal and screened Poisson (open3d), trimmed.

open3d is imported only here, lazily, by :func:`import_open3d`: its wheel links ``libusb-1.0.so.0``, which
a headless machine often lacks, so the library of the ``libusb-package`` wheel is loaded first when present.

Steps of :func:`reconstruct_surface`:

1. Statistical outlier removal: a point is dropped when its mean distance to its ``outlier_neighbors``
   nearest points exceeds the cloud's mean of that distance by ``outlier_std_ratio`` standard deviations.
2. When more than ``surface.max_points`` remain, every k-th point is kept (deterministic thinning).
3. Screened Poisson of depth ``poisson_depth`` on the points and their normals (the normals point towards
   the cameras that saw them, so the surface faces the free space). Colours are carried to the vertices.
4. Trimming: Poisson closes the surface far beyond the data; the vertices of lowest density (below the
   ``density_quantile`` quantile) and those outside the cloud's bounding box grown by ``crop_margin_m``
   are removed with their triangles.
"""
from __future__ import annotations

import ctypes
from dataclasses import dataclass

import numpy as np

from ..errors import InputError, ShapeError
from ..types import _check_array
from .config import SurfaceConfig
from .dense import PointCloud


@dataclass(frozen=True, eq=False)
class TriangleMesh:
    """A triangle mesh with vertex colours.

    Shape:
        vertices_xyz: ``(V, 3)`` float64; triangles: ``(F, 3)`` int64 vertex indices (counter-clockwise seen
        from the front); vertex_colors_rgb: ``(V, 3)`` uint8; vertex_normals_xyz: ``(V, 3)`` float32 or None.
    """

    vertices_xyz: np.ndarray
    triangles: np.ndarray
    vertex_colors_rgb: np.ndarray
    vertex_normals_xyz: np.ndarray | None = None

    def __post_init__(self):
        v = len(self.vertices_xyz)
        _check_array("TriangleMesh.vertices_xyz", self.vertices_xyz, (v, 3))
        _check_array("TriangleMesh.triangles", self.triangles, (len(self.triangles), 3))
        _check_array("TriangleMesh.vertex_colors_rgb", self.vertex_colors_rgb, (v, 3), np.uint8)
        if self.vertex_normals_xyz is not None:
            _check_array("TriangleMesh.vertex_normals_xyz", self.vertex_normals_xyz, (v, 3))
        if len(self.triangles) and (self.triangles.min() < 0 or self.triangles.max() >= v):
            raise ShapeError(f"TriangleMesh.triangles: indices must be in 0..{v - 1}")

    @property
    def area_m2(self) -> float:
        a, b, c = (self.vertices_xyz[self.triangles[:, k]] for k in range(3))
        return float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())

    @staticmethod
    def empty() -> "TriangleMesh":
        return TriangleMesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 3), np.uint8))


def import_open3d():
    """The open3d module, after loading ``libusb-1.0`` from the ``libusb-package`` wheel when installed."""
    try:
        import libusb_package

        ctypes.CDLL(str(libusb_package.get_library_path()))
    except (ImportError, OSError, TypeError):
        pass  # a system libusb may still satisfy open3d
    try:
        import open3d
    except ImportError as exc:
        raise InputError(f"surface reconstruction needs open3d (pip install open3d-cpu): {exc}") from None
    return open3d


def _to_open3d(cloud: PointCloud):
    o3d = import_open3d()
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(np.ascontiguousarray(cloud.positions_xyz, np.float64))
    pcd.normals = o3d.utility.Vector3dVector(np.ascontiguousarray(cloud.normals_xyz, np.float64))
    pcd.colors = o3d.utility.Vector3dVector(cloud.colors_rgb.astype(np.float64) / 255.0)
    return pcd


def remove_outliers(cloud: PointCloud, config: SurfaceConfig = SurfaceConfig()) -> np.ndarray:
    """Indices of the points that pass statistical outlier removal. Shape: returns ``(M,)`` int64."""
    if len(cloud) <= config.outlier_neighbors:
        return np.arange(len(cloud))
    _, kept = _to_open3d(cloud).remove_statistical_outlier(config.outlier_neighbors, config.outlier_std_ratio)
    return np.asarray(kept, dtype=np.int64)


def poisson_mesh(cloud: PointCloud, config: SurfaceConfig = SurfaceConfig()) -> TriangleMesh:
    """Screened Poisson surface of ``cloud`` (steps 3 and 4 of the module docstring)."""
    if len(cloud) < 4:
        return TriangleMesh.empty()
    o3d = import_open3d()
    mesh, densities = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
        _to_open3d(cloud), depth=config.poisson_depth, scale=config.poisson_scale, n_threads=1)
    vertices = np.asarray(mesh.vertices)
    densities = np.asarray(densities)
    low = cloud.positions_xyz.min(axis=0) - config.crop_margin_m
    high = cloud.positions_xyz.max(axis=0) + config.crop_margin_m
    keep = np.all((vertices >= low) & (vertices <= high), axis=1)
    if len(densities):
        keep &= densities >= np.quantile(densities, config.density_quantile)
    mesh.remove_vertices_by_mask(~keep)
    mesh.remove_unreferenced_vertices()
    mesh.compute_vertex_normals()
    colors = np.asarray(mesh.vertex_colors)
    vertices = np.asarray(mesh.vertices)
    colors = (np.clip(np.round(colors * 255.0), 0, 255).astype(np.uint8) if len(colors) == len(vertices)
              else np.full((len(vertices), 3), 128, np.uint8))
    return TriangleMesh(vertices.copy(), np.asarray(mesh.triangles, dtype=np.int64).copy(), colors,
                        np.asarray(mesh.vertex_normals, dtype=np.float32).copy())


def reconstruct_surface(cloud: PointCloud, config: SurfaceConfig = SurfaceConfig()
                        ) -> tuple[PointCloud, TriangleMesh]:
    """Outlier removal, thinning and the trimmed Poisson mesh; returns ``(cleaned cloud, mesh)``."""
    cleaned = cloud.subset(remove_outliers(cloud, config))
    step = int(np.ceil(len(cleaned) / config.max_points)) if len(cleaned) > config.max_points else 1
    return cleaned, poisson_mesh(cleaned.subset(np.arange(0, len(cleaned), step)), config)
