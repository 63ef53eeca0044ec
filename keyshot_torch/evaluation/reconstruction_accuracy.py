"""Accuracy and completeness of a reconstruction of a synthetic world, against its true geometry.

* **Accuracy**: the distance of every cloud point (or mesh vertex) to the nearest true surface, a quad of the
  world's ``world/scene.json``; its median and 95th percentile in mm.
* **Completeness**: the share of the true surface the key-frames saw that has a cloud point within 2 cm (and
  5 cm). The true surface is sampled by the world's landmarks (a few per m², on every quad) that are visible
  in a key-frame at most ``max_depth_m`` away: a dense stereo rig of 0.11 m baseline has no useful depth
  much farther.
* **Poses not from ground truth** (odometry) put the cloud in the odometry's own world frame. The cloud is
  first moved by the SE(3) that best maps the key-frame camera positions onto their true positions (the
  Umeyama fit ATE uses), so the figures measure the map's shape, not the odometry's choice of origin; the
  fit's residual is reported as ``keyframe_ate_rmse_m``.
"""
from __future__ import annotations

import numpy as np

from ..errors import InputError
from .ate import fit_alignment

COMPLETENESS_RADII_M = (0.02, 0.05)


def distance_to_quads(points_xyz: np.ndarray, quads) -> np.ndarray:
    """Shortest distance of each point to any quad (a solid parallelogram with ``origin``, ``edge_u``,
    ``edge_v`` and unit ``normal``).

    Shape: ``points_xyz`` ``(N, 3)`` -> ``(N,)``.
    """
    points_xyz = np.asarray(points_xyz, float).reshape(-1, 3)

    def to_segment(a, b):
        t = np.clip((points_xyz - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
        return np.linalg.norm(points_xyz - (a + t[:, None] * (b - a)), axis=1)

    best = np.full(len(points_xyz), np.inf)
    for q in quads:
        basis = np.stack([q.edge_u, q.edge_v])
        st = (points_xyz - q.origin) @ basis.T @ np.linalg.inv(basis @ basis.T)
        inside = np.all((st >= 0) & (st <= 1), axis=1)
        corners = [q.origin, q.origin + q.edge_u, q.origin + q.edge_u + q.edge_v, q.origin + q.edge_v]
        edge = np.min([to_segment(corners[k], corners[(k + 1) % 4]) for k in range(4)], axis=0)
        best = np.minimum(best, np.where(inside, np.abs((points_xyz - q.origin) @ q.normal), edge))
    return best


def align_to_truth(camera_xyz: np.ndarray, true_camera_xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """``(R, t, rmse_m)``: the SE(3) fit of the key-frame positions onto the true ones and its residual.

    Shape: ``(K, 3)`` each, K >= 3 (not all on a line).
    """
    if len(camera_xyz) < 3:
        raise InputError(f"aligning a reconstruction needs at least 3 key-frames, got {len(camera_xyz)}")
    R, t, _ = fit_alignment(camera_xyz, true_camera_xyz, "se3")
    residual = camera_xyz @ R.T + t - true_camera_xyz
    return R, t, float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))


def surface_scores(points_xyz: np.ndarray, world, keyframe_indices, max_depth_m: float = 3.0,
                   mesh_vertices_xyz: np.ndarray | None = None) -> dict:
    """Accuracy and completeness of ``points_xyz`` (world frame) against a :class:`SyntheticSequence`.

    Args:
        points_xyz: ``(N, 3)`` the cloud, in the world frame of the synthetic sequence (already aligned).
        world: the :class:`~keyshot_torch.synth.world.SyntheticSequence` it was reconstructed from.
        keyframe_indices: the cam0 frames the cloud was made of (their landmarks define the seen surface).
        max_depth_m: landmarks farther than this from every key-frame do not count for completeness.
        mesh_vertices_xyz: ``(V, 3)`` optionally, the mesh, whose vertex accuracy is added.

    Returns:
        ``median_mm``, ``p95_mm``, ``completeness_2cm``, ``completeness_5cm``, ``surface_samples`` (the
        landmarks counted) and, with a mesh, ``mesh_median_mm``, ``mesh_p95_mm``.
    """
    from scipy.spatial import cKDTree

    points_xyz = np.asarray(points_xyz, float).reshape(-1, 3)
    if not len(points_xyz):
        raise InputError("surface scores: the cloud is empty")
    quads = world.scene().quads
    distance = distance_to_quads(points_xyz, quads)
    views = [world.observations(int(k)) for k in keyframe_indices]
    ids = np.concatenate([v.ids for v in views]) if views else np.zeros(0, np.int64)
    depth = np.concatenate([v.depth for v in views]) if views else np.zeros(0)
    seen = np.unique(ids[depth <= max_depth_m])
    scores = {"median_mm": float(np.median(distance) * 1e3), "p95_mm": float(np.percentile(distance, 95) * 1e3),
              "surface_samples": int(len(seen)), "max_depth_m": float(max_depth_m)}
    nearest = (cKDTree(points_xyz).query(world.landmarks.positions_xyz[seen])[0] if len(seen)
               else np.zeros(0))
    for radius in COMPLETENESS_RADII_M:
        scores[f"completeness_{round(radius * 100)}cm"] = float(np.mean(nearest <= radius)) if len(seen) else 0.0
    if mesh_vertices_xyz is not None and len(mesh_vertices_xyz):
        mesh_distance = distance_to_quads(mesh_vertices_xyz, quads)
        scores.update(mesh_median_mm=float(np.median(mesh_distance) * 1e3),
                      mesh_p95_mm=float(np.percentile(mesh_distance, 95) * 1e3))
    return scores
