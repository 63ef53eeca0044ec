"""Dense 3D reconstruction from stereo key-frames: SGBM disparity -> coloured points with normals ->
view-cuboid voxel merging -> outlier removal and Poisson surface (open3d, imported lazily) -> PLY files
and a picture. ``keyshot reconstruct`` (:mod:`keyshot_torch.commands.reconstruct`) runs the whole chain.
"""
from .config import DenseConfig, ReconstructionConfig, SurfaceConfig, VoxelConfig
from .dense import PointCloud, compute_disparity, points_from_disparity
from .io import read_mesh_ply, read_points_ply, write_mesh_ply, write_points_ply
from .surface import TriangleMesh, reconstruct_surface
from .voxel import VoxelMap, view_cuboid

__all__ = ["DenseConfig", "ReconstructionConfig", "SurfaceConfig", "VoxelConfig", "PointCloud",
           "compute_disparity", "points_from_disparity", "read_mesh_ply", "read_points_ply", "write_mesh_ply",
           "write_points_ply", "TriangleMesh", "reconstruct_surface", "VoxelMap", "view_cuboid"]
