"""A picture of a reconstruction without a display: matplotlib (Agg, object API) orthographic views.

Four panels: the cloud and the mesh, each from the top (world x-y, looking down -z) and from the side
(world x-z, looking along +y). The world of EuRoC and of the synthetic worlds has z up. A room's ceiling
would hide everything from the top and its near wall from the side, so the views are cut-aways through
the key-frame cameras: the top view shows what lies below the highest camera plus ``cut_margin_m``, the
side view what lies beyond (in +y) the camera with the smallest y minus ``cut_margin_m``. Without camera
positions the cloud's median stands in for them.

Points are drawn far to near (painter's order) as small squares in their own colour; triangles likewise,
their colour the mean of their vertex colours times a Lambert shade towards the viewer. At most
``max_points`` points and ``max_triangles`` triangles are drawn (evenly thinned).
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError
from ..figure import new_figure, save_png
from .dense import PointCloud
from .surface import TriangleMesh

if TYPE_CHECKING:
    from matplotlib.figure import Figure

# image axes, the axis along which the view looks, and its sign (depth = sign * coordinate)
VIEWS = {"top": ((0, 1), 2, -1.0), "side": ((0, 2), 1, 1.0)}


def _thin(count: int, limit: int) -> np.ndarray:
    return np.arange(0, count, int(np.ceil(count / limit))) if count > limit else np.arange(count)


def _visible(points_xyz: np.ndarray, view: str, cuts: dict) -> np.ndarray:
    """Mask of the points a cut-away view shows. Shape: ``(N, 3)`` -> ``(N,)``."""
    return points_xyz[:, 2] <= cuts["top"] if view == "top" else points_xyz[:, 1] >= cuts["side"]


def _cuts(cloud: PointCloud, camera_xyz: np.ndarray | None, margin_m: float) -> dict:
    """The top view's highest shown z and the side view's smallest shown y."""
    if camera_xyz is not None and len(camera_xyz):
        reference = camera_xyz
    elif len(cloud):
        reference = np.median(cloud.positions_xyz, axis=0)[None]
    else:
        return {"top": np.inf, "side": -np.inf}
    return {"top": reference[:, 2].max() + margin_m, "side": reference[:, 1].min() - margin_m}


def _draw_points(ax, cloud: PointCloud, view: str, cuts: dict, max_points: int) -> None:
    (a, b), depth_axis, direction = VIEWS[view]
    xyz = cloud.positions_xyz
    shown = np.flatnonzero(_visible(xyz, view, cuts))
    shown = shown[_thin(len(shown), max_points)]
    shown = shown[np.argsort(-direction * xyz[shown, depth_axis], kind="stable")]  # far first
    ax.scatter(xyz[shown, a], xyz[shown, b], c=cloud.colors_rgb[shown] / 255.0, s=0.5, marker="s",
               linewidths=0, rasterized=True)


def _draw_mesh(ax, mesh: TriangleMesh, view: str, cuts: dict, max_triangles: int) -> None:
    (a, b), depth_axis, direction = VIEWS[view]
    corners = mesh.vertices_xyz[mesh.triangles]  # (F, 3, 3)
    shown = np.flatnonzero(_visible(corners.mean(axis=1), view, cuts))
    shown = shown[_thin(len(shown), max_triangles)]
    corners = corners[shown]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    shade = 0.35 + 0.65 * np.abs(normals[:, depth_axis])
    colors = mesh.vertex_colors_rgb[mesh.triangles[shown]].mean(axis=1) / 255.0 * shade[:, None]
    order = np.argsort(-direction * corners[:, :, depth_axis].mean(axis=1), kind="stable")
    polygons = corners[order][:, :, [a, b]]
    colors = np.clip(colors[order], 0, 1)  # edges in the face colour close the hairline gaps between faces
    from matplotlib.collections import PolyCollection

    ax.add_collection(PolyCollection(polygons, facecolors=colors, edgecolors=colors, linewidths=0.3,
                                     antialiaseds=False, rasterized=True))
    if len(polygons):
        ax.update_datalim(polygons.reshape(-1, 2))
        ax.autoscale_view()


def reconstruction_figure(cloud: PointCloud, mesh: TriangleMesh, camera_xyz: np.ndarray | None = None,
                          max_points: int = 60_000, max_triangles: int = 200_000,
                          cut_margin_m: float = 0.3, title: str = "") -> "Figure":
    """The four-panel figure of the module docstring. Shape: ``camera_xyz`` ``(K, 3)`` world, or None."""
    figure = new_figure(13, 10)
    axes = figure.subplots(2, 2)
    cuts = _cuts(cloud, camera_xyz, cut_margin_m)
    for col, view in enumerate(VIEWS):
        (a, b), _, _ = VIEWS[view]
        labels = dict(xlabel=f"{'xyz'[a]} [m]", ylabel=f"{'xyz'[b]} [m]", aspect="equal")
        if len(cloud):
            _draw_points(axes[0, col], cloud, view, cuts, max_points)
        _draw_mesh(axes[1, col], mesh, view, cuts, max_triangles)
        for row, what in enumerate((f"cloud, {len(cloud)} points", f"mesh, {len(mesh.triangles)} triangles")):
            ax = axes[row, col]
            ax.set(title=f"{what}: {view} view (cut-away)", facecolor="0.92", **labels)
            if camera_xyz is not None and len(camera_xyz):
                ax.plot(camera_xyz[:, a], camera_xyz[:, b], "-o", color="tab:red", ms=2, lw=0.8,
                        label="key-frame cameras")
                ax.legend(loc="upper right", fontsize="small")
    if title:
        figure.suptitle(title)
    return figure


def save_reconstruction_png(path: str | Path, cloud: PointCloud, mesh: TriangleMesh,
                            camera_xyz: np.ndarray | None = None, **options) -> Path:
    """Write :func:`reconstruction_figure` as a PNG, atomically (temporary name, then rename)."""
    path = Path(path)
    if not path.parent.is_dir():
        raise InputError(f"{path}: folder {path.parent} does not exist")
    return save_png(reconstruction_figure(cloud, mesh, camera_xyz, **options), path)
