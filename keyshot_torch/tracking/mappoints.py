"""The map of tracked points: persistent ids, fused 3D positions and normals, observation counts.

Positions and normals are running means of the per-frame estimates (world frame): every frame in which a
point has a finite triangulation adds it to the point's position mean, and likewise for normals (the mean of
unit vectors, renormalised). A point that never had one reports NaN. Points not observed for more than
``max_unseen_frames`` frames are dropped by :meth:`MapPoints.cull`, so the memory stays bounded by the
number of points tracked in recent frames.
"""
from __future__ import annotations

import numpy as np

from ..errors import ShapeError


class MapPoints:
    """A store of map points keyed by int64 id (kept sorted by id).

    Attributes (one row per point, ordered by id):
        ids ``(M,)`` int64; observations ``(M,)`` int64 frames in which the point was seen;
        last_seen ``(M,)`` int64 index of the last such frame.
    """

    def __init__(self, max_unseen_frames: int):
        self.max_unseen_frames = int(max_unseen_frames)
        self.ids = np.zeros(0, np.int64)
        self.observations = np.zeros(0, np.int64)
        self.last_seen = np.zeros(0, np.int64)
        self._position_sum = np.zeros((0, 3))
        self._position_count = np.zeros(0, np.int64)
        self._normal_sum = np.zeros((0, 3))
        self._normal_count = np.zeros(0, np.int64)

    def __len__(self) -> int:
        return len(self.ids)

    def _rows(self, ids: np.ndarray) -> np.ndarray:
        """Row of each id; every id must be in the map."""
        rows = np.searchsorted(self.ids, ids)
        if len(ids) and (np.any(rows >= len(self.ids)) or np.any(self.ids[np.minimum(rows, len(self.ids) - 1)] != ids)):
            raise ShapeError("MapPoints: some ids are not in the map")
        return rows

    def _insert(self, ids: np.ndarray) -> None:
        new = np.setdiff1d(ids, self.ids)
        if len(new) == 0:
            return
        n = len(new)
        order = np.argsort(np.concatenate([self.ids, new]), kind="stable")
        extend = lambda a, fill: np.concatenate([a, np.full((n,) + a.shape[1:], fill, a.dtype)])[order]
        self.ids = np.concatenate([self.ids, new])[order]
        self.observations = extend(self.observations, 0)
        self.last_seen = extend(self.last_seen, -1)
        self._position_sum, self._position_count = extend(self._position_sum, 0.0), extend(self._position_count, 0)
        self._normal_sum, self._normal_count = extend(self._normal_sum, 0.0), extend(self._normal_count, 0)

    def update(self, frame_index: int, ids: np.ndarray, positions_xyz: np.ndarray,
               normals_xyz: np.ndarray) -> None:
        """Record that ``ids`` were seen in ``frame_index`` and fuse their finite estimates.

        Shape: ids ``(K,)`` int64 (unique), positions_xyz ``(K, 3)`` and normals_xyz ``(K, 3)`` world frame,
        NaN rows where the frame has no estimate.
        """
        ids = np.asarray(ids, np.int64)
        for name, value in (("positions_xyz", positions_xyz), ("normals_xyz", normals_xyz)):
            if np.shape(value) != (len(ids), 3):
                raise ShapeError(f"MapPoints.update {name}: expected shape ({len(ids)}, 3), got {np.shape(value)}")
        self._insert(ids)
        rows = self._rows(ids)
        self.observations[rows] += 1
        self.last_seen[rows] = frame_index
        for total, count, value in ((self._position_sum, self._position_count, positions_xyz),
                                    (self._normal_sum, self._normal_count, normals_xyz)):
            finite = np.isfinite(value).all(axis=1)
            total[rows[finite]] += value[finite]
            count[rows[finite]] += 1

    def positions(self, ids: np.ndarray) -> np.ndarray:
        """Mean positions, NaN for points never triangulated. Shape: ``(K,)`` -> ``(K, 3)``."""
        rows = self._rows(np.asarray(ids, np.int64))
        count = self._position_count[rows, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(count > 0, self._position_sum[rows] / count, np.nan)

    def normals(self, ids: np.ndarray) -> np.ndarray:
        """Mean unit normals, NaN for points without one (or whose estimates cancel out). Shape: ``(K,)`` ->
        ``(K, 3)``."""
        rows = self._rows(np.asarray(ids, np.int64))
        total = self._normal_sum[rows]
        norm = np.linalg.norm(total, axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where((self._normal_count[rows, None] > 0) & (norm > 1e-9), total / norm, np.nan)

    def cull(self, frame_index: int) -> int:
        """Drop the points last seen more than ``max_unseen_frames`` before ``frame_index``; returns how many."""
        keep = self.last_seen >= frame_index - self.max_unseen_frames
        dropped = int((~keep).sum())
        if dropped:
            for name in ("ids", "observations", "last_seen", "_position_sum", "_position_count", "_normal_sum",
                         "_normal_count"):
                setattr(self, name, getattr(self, name)[keep])
        return dropped
