"""IND zones: which angular zone around its surface normal each map point is seen from, and zone changes.

The viewing angle of point j from a camera centre ``c`` is the angle between the viewing vector ``c - p_j`` and
the point's surface normal ``n_j``. It falls in zone ``floor(angle / zone_width_deg)`` for zones
``0 .. zone_count - 1``; larger angles (including points seen from behind) are "beyond" (``zone_count``).
With ``azimuth_quadrants`` each ring is also split into four quadrants by the azimuth of the viewing vector
projected onto the tangent plane (zone ``4 * ring + quadrant``, beyond = ``4 * zone_count``); the tangent basis
is a deterministic function of the normal alone (:func:`tangent_basis`).

Zones depend only on the frame (its camera centre and its points), so a :class:`ZoneRecord` is computed once per
frame and compared against any key-frame's record by :func:`compare_zones`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..geometry import GRID, INVALID, cell_counts, grid_cells
from ..types import FrameObservation


def tangent_basis(normals_xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A right-handed tangent basis ``(e1, e2)`` per unit normal, with ``e1 x e2 = n``.

    ``e1`` is the world x axis projected onto the tangent plane, or the world y axis when the normal is within
    about 25 degrees of x, so the basis depends only on the normal.

    Shape: ``(K, 3)`` -> ``(K, 3)``, ``(K, 3)``.
    """
    n = np.asarray(normals_xyz, dtype=float)
    helper = np.zeros_like(n)
    near_x = np.abs(n[:, 0]) > 0.9
    helper[~near_x, 0] = 1.0
    helper[near_x, 1] = 1.0
    e1 = helper - np.sum(helper * n, axis=1, keepdims=True) * n
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(n, e1)


def ind_zones(positions_xyz: np.ndarray, normals_xyz: np.ndarray, centre_xyz: np.ndarray, *,
              zone_width_deg: float, zone_count: int, azimuth_quadrants: bool) -> np.ndarray:
    """Zone index of each point seen from camera centre ``centre_xyz``; ``-1`` for unusable points.

    A point is unusable when its position or normal is not finite, its normal has zero length, or it sits on
    the camera centre. Normals need not be unit length.

    Shape: positions_xyz ``(K, 3)``, normals_xyz ``(K, 3)``, centre_xyz ``(3,)`` -> ``(K,)`` int64.
    """
    n = np.asarray(normals_xyz, dtype=float)
    view = np.asarray(centre_xyz, dtype=float)[None, :] - np.asarray(positions_xyz, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        scale = np.sqrt(np.einsum("ij,ij->i", view, view) * np.einsum("ij,ij->i", n, n))
        cos = np.einsum("ij,ij->i", view, n) / scale
    valid = np.isfinite(cos) & (scale > 1e-24)
    # angle >= k * width  <=>  cos(angle) <= cos(k * width): count the boundaries passed.
    boundaries = -np.cos(np.radians(zone_width_deg * np.arange(1, zone_count + 1)))
    ring = np.searchsorted(boundaries, -np.where(valid, cos, 1.0), side="right").astype(np.int64)
    if azimuth_quadrants:
        unit_n = n / np.sqrt(np.einsum("ij,ij->i", n, n))[:, None] if valid.all() else _safe_unit(n, valid)
        e1, e2 = tangent_basis(unit_n)
        azimuth = np.arctan2(np.einsum("ij,ij->i", view, e2), np.einsum("ij,ij->i", view, e1))  # [-pi, pi]
        azimuth = np.where(valid, azimuth, 0.0)
        quadrant = np.floor((azimuth + np.pi) / (np.pi / 2)).astype(np.int64) % 4
        ring = np.where(ring < zone_count, 4 * ring + quadrant, 4 * zone_count)
    return np.where(valid, ring, INVALID)


def _safe_unit(n: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Unit normals where valid, the z axis elsewhere (those points are dropped anyway)."""
    out = np.tile([0.0, 0.0, 1.0], (len(n), 1))
    out[valid] = n[valid] / np.linalg.norm(n[valid], axis=1, keepdims=True)
    return out


@dataclass(frozen=True)
class ZoneRecord:
    """One frame's usable points with their zones and balance-grid cells.

    Shape: ids ``(P,)`` int64 sorted and unique; zones ``(P,)``; cells ``(P,)``.
    """

    index: int
    t_ns: int
    ids: np.ndarray
    zones: np.ndarray
    cells: np.ndarray

    @property
    def count(self) -> int:
        return len(self.ids)


@dataclass(frozen=True)
class ZoneComparison:
    """``matched`` points seen in both frames, ``changed`` of them in another zone, ``zoned`` of them inside the
    zones (not beyond) in at least one of the two frames (only those can change), and the changed points per
    balance-grid cell of the current frame. Shape: cell_counts ``(3, 3)``."""

    matched: int
    changed: int
    zoned: int
    cell_counts: np.ndarray


def zone_record(obs: FrameObservation, *, zone_width_deg: float, zone_count: int, azimuth_quadrants: bool,
                who: str = "geometric") -> ZoneRecord:
    """Zones of the points of one frame. Points with a non-finite position, normal or pixel are dropped, and a
    repeated id keeps its first occurrence.

    Raises:
        InputError: naming ``who`` when the observation lacks positions_xyz, normals_xyz or T_world_cam.
    """
    for field in ("positions_xyz", "normals_xyz", "T_world_cam"):
        if getattr(obs, field) is None:
            raise InputError(f"selector {who}: frame {obs.index} has no {field}; the IND zones need map point "
                             "positions, surface normals and the camera pose")
    zones = ind_zones(obs.positions_xyz, obs.normals_xyz, obs.T_world_cam[:3, 3], zone_width_deg=zone_width_deg,
                      zone_count=zone_count, azimuth_quadrants=azimuth_quadrants)
    cells = grid_cells(obs.uv, obs.image_size)
    keep = (zones != INVALID) & (cells != INVALID)
    ids, zones, cells = obs.point_ids[keep], zones[keep], cells[keep]
    if len(ids) > 1 and not (ids[1:] > ids[:-1]).all():  # front ends usually list ids sorted: skip the sort
        ids, first = np.unique(ids, return_index=True)
        zones, cells = zones[first], cells[first]
    return ZoneRecord(obs.index, obs.t_ns, ids, zones, cells)


def empty_record(index: int, t_ns: int) -> ZoneRecord:
    none = np.zeros(0, dtype=np.int64)
    return ZoneRecord(index, t_ns, none, none, none)


def compare_zones(key: ZoneRecord, current: ZoneRecord, beyond: int) -> ZoneComparison:
    """Match ``current`` against the key-frame ``key`` by point id and count zone changes; ``beyond`` is the
    zone number of "beyond"."""
    if key.count == 0 or current.count == 0:
        return ZoneComparison(0, 0, 0, np.zeros((GRID, GRID), dtype=np.int64))
    pos = np.minimum(np.searchsorted(key.ids, current.ids), key.count - 1)
    matched = key.ids[pos] == current.ids
    key_zones = key.zones[pos]
    changed = matched & (key_zones != current.zones)
    zoned = matched & ((key_zones != beyond) | (current.zones != beyond))
    return ZoneComparison(int(matched.sum()), int(changed.sum()), int(zoned.sum()), cell_counts(current.cells[changed]))
