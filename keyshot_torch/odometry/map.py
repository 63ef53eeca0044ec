"""The odometry's map: key-frames, map points with their observations, and the covisibility graph.

As in ORB-SLAM3 (``Map``, ``MapPoint``, ``KeyFrame``), with the front end's persistent track ids as the data
association (one id = one map point):

* A **map point** is created by the key-frame in which it first has a stereo depth within the depth range; it
  keeps its observations in every key-frame that sees it (pixel and disparity, NaN without stereo), its world
  position (the creating key-frame's stereo point at that key-frame's current pose, until a bundle adjustment
  sets it), its **viewing direction** (the mean of the unit vectors from the observing key-frames' centres to
  the point, normalised) and its **distance range** ``[d_min / r, d_max * r]`` over the observing key-frames'
  distances, ``r = distance_range_ratio`` (ORB-SLAM3 takes it from the scale pyramid). Its observation count
  is ORB-SLAM3's ``nObs``: two per stereo observation, one per monocular one. ``visible`` and ``found`` count
  the frames whose predicted pose put it in view and the frames that matched it (``GetFoundRatio``).
* A **key-frame** holds its rectified-camera pose ``T_world_rect`` and the ids of its map points.
* **Recent map-point culling** (``MapPointCulling``, :meth:`KeyframeMap.cull_recent_points`): a point
  created by one of the last key-frames is dropped when its found ratio is below ``min_found_ratio`` (0.25),
  or, two key-frames after its creation, when its observation count is at most ``max_observations`` (3 for
  stereo, i.e. one key-frame's stereo observation); three key-frames after its creation it stays for good.
* The **covisibility graph** links two key-frames that share at least ``min_covisible`` map points, weighted
  by the count; the weights are kept incrementally as observations come and go.
* **Aliases**: a map point re-found by projection (:mod:`.local_tracking`) under a new track id keeps its own
  id; the map records ``track id -> point id`` (:meth:`KeyframeMap.alias`) and every method taking a frame's
  ids resolves them (:meth:`KeyframeMap.resolve`), so the frames and key-frames that follow observe the old
  point. An alias whose point has gone resolves to the track id itself.

Shapes: ids ``(K,)`` int64, uv ``(K, 2)`` rectified left pixels, disparity ``(K,)``, poses ``(4, 4)``.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from itertools import chain

import numpy as np

from ..errors import InputError
from ..types import Camera


@dataclass
class MapPoint:
    """One map point (module docstring). ``p_anchor_rect`` ``(3,)``: the point in the creating key-frame's
    rectified camera; ``position_world`` ``(3,)`` once a bundle adjustment has set it, else None."""

    id: int
    anchor: int
    p_anchor_rect: np.ndarray
    first_keyframe: int  # sequence number (KeyframeMap.inserted) of the creating key-frame
    observations: dict = field(default_factory=dict)  # key-frame index -> (u, v, disparity)
    position_world: np.ndarray | None = None
    viewing_direction: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    min_distance_m: float = 0.0
    max_distance_m: float = np.inf
    visible: int = 1
    found: int = 1
    num_observations: int = 0  # ORB-SLAM3's ``Observations()``: two per stereo observation, one per monocular one

    @property
    def found_ratio(self) -> float:
        return self.found / max(self.visible, 1)


@dataclass
class MapKeyframe:
    """A key-frame of the map: its frame index, time, ``T_world_rect`` and the ids of its map points."""

    index: int
    t_ns: int
    T_world_rect: np.ndarray
    point_ids: set = field(default_factory=set)


class KeyframeMap:
    """Key-frames, map points and covisibility (module docstring).

    Args:
        camera: the rectified left pinhole; baseline_m: the stereo baseline.
        min_depth_m, max_depth_m: the stereo depths that create map points.
        min_covisible: shared points that make a covisibility edge (ORB-SLAM3: 15).
        distance_range_ratio: ``r`` of the distance range.
    """

    def __init__(self, camera: Camera, baseline_m: float, min_depth_m: float, max_depth_m: float,
                 min_covisible: int = 15, distance_range_ratio: float = 2.0):
        self.camera, self.baseline_m = camera, float(baseline_m)
        self.min_depth_m, self.max_depth_m = float(min_depth_m), float(max_depth_m)
        self.min_covisible = int(min_covisible)
        self.distance_range_ratio = float(distance_range_ratio)
        self.keyframes: dict[int, MapKeyframe] = {}
        self.points: dict[int, MapPoint] = {}
        self._shared: dict[int, dict[int, int]] = {}  # key-frame -> other key-frame -> shared map points
        self.inserted = 0
        self.culled = 0
        self.points_culled = 0
        self.observations_erased = 0
        self._recent: list[int] = []  # ids of recently created points, oldest first
        self.aliases: dict[int, int] = {}  # track id -> map point id (re-found points)
        self._aliased_by: dict[int, list[int]] = {}  # map point id -> its track ids
        self._alias_table: tuple[np.ndarray, np.ndarray] | None = None  # sorted keys and values of aliases

    def __len__(self) -> int:
        return len(self.points)

    def resolve(self, ids) -> np.ndarray:
        """The map point id of each track id (module docstring: aliases). Shape: ``(K,)`` -> ``(K,)`` int64."""
        ids = np.asarray(ids, np.int64)
        if not self.aliases or len(ids) == 0:
            return ids
        if self._alias_table is None:
            keys = np.fromiter(self.aliases, np.int64, len(self.aliases))
            order = np.argsort(keys)
            self._alias_table = keys[order], np.fromiter(self.aliases.values(), np.int64, len(keys))[order]
        keys, values = self._alias_table
        rows = np.minimum(np.searchsorted(keys, ids), len(keys) - 1)
        return np.where(keys[rows] == ids, values[rows], ids)

    def alias(self, track_id: int, point_id: int) -> None:
        """Track id ``track_id`` is map point ``point_id`` from now on (a point re-found by projection)."""
        if track_id == point_id or track_id in self.points or point_id not in self.points:
            raise InputError(f"map: cannot alias track {track_id} to map point {point_id}")
        self.aliases[int(track_id)] = int(point_id)
        self._aliased_by.setdefault(int(point_id), []).append(int(track_id))
        self._alias_table = None

    def _forget_aliases(self, pid: int) -> None:
        """A point has gone: its aliases resolve to the track ids themselves again."""
        for track_id in self._aliased_by.pop(pid, ()):
            del self.aliases[track_id]
            self._alias_table = None

    # ------------------------------------------------------------------------------------------ building

    def add_keyframe(self, index: int, t_ns: int, T_world_rect: np.ndarray, ids: np.ndarray, uv: np.ndarray,
                     disparity: np.ndarray, associate: np.ndarray | None = None) -> np.ndarray:
        """Insert a key-frame: observations of its existing map points, new points from its stereo points.

        Args:
            associate: ``(K,)`` bool, the rows allowed to observe an existing map point (the pose inliers);
                None allows every row.

        Returns:
            ``(N,)`` ids of the map points it created.
        """
        if index in self.keyframes:
            raise InputError(f"map: key-frame {index} is already in the map")
        ids = self.resolve(ids)
        uv, disparity = np.asarray(uv, float), np.asarray(disparity, float)
        keyframe = MapKeyframe(index, int(t_ns), np.array(T_world_rect, float))
        self.keyframes[index] = keyframe
        self._shared[index] = {}
        self.inserted += 1
        c = self.camera
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = c.fx * self.baseline_m / disparity
        creates = np.isfinite(depth) & (depth >= self.min_depth_m) & (depth <= self.max_depth_m)
        created = []
        for row, pid in enumerate(ids.tolist()):
            point = self.points.get(pid)
            if point is None:
                if not creates[row]:
                    continue
                z = depth[row]
                p = np.array([(uv[row, 0] - c.cx) * z / c.fx, (uv[row, 1] - c.cy) * z / c.fy, z])
                point = MapPoint(pid, index, p, self.inserted)
                self.points[pid] = point
                created.append(pid)
            elif (associate is not None and not associate[row]) or index in point.observations:
                continue
            self._observe(point, keyframe, (float(uv[row, 0]), float(uv[row, 1]), float(disparity[row])))
        self.update_geometry(keyframe.point_ids)
        self._recent.extend(created)
        return np.array(created, np.int64)

    def add_point(self, pid: int, position_world: np.ndarray, observations: dict) -> None:
        """A map point triangulated elsewhere (monocular local mapping) with its observations
        ``{key-frame index: (u, v)}``; its anchor is the newest observing key-frame. Shape: position ``(3,)``."""
        if pid in self.points:
            raise InputError(f"map: point {pid} is already in the map")
        anchor = max(observations)
        T = self.keyframes[anchor].T_world_rect
        position = np.asarray(position_world, float)
        point = MapPoint(pid, anchor, T[:3, :3].T @ (position - T[:3, 3]), self.inserted, position_world=position)
        self.points[pid] = point
        for index, (u, v) in observations.items():
            self._observe(point, self.keyframes[index], (float(u), float(v), np.nan))
        self.update_geometry([pid])
        self._recent.append(pid)

    def cull_recent_points(self, min_found_ratio: float = 0.25, max_observations: int = 3) -> int:
        """``MapPointCulling`` (module docstring) after the latest key-frame; returns how many points went."""
        keep, dropped = [], 0
        for pid in self._recent:
            point = self.points.get(pid)
            if point is None:
                continue
            age = self.inserted - point.first_keyframe
            if point.found_ratio < min_found_ratio or (age >= 2 and point.num_observations <= max_observations):
                self.erase_point(pid)
                dropped += 1
            elif age < 3:
                keep.append(pid)
        self._recent = keep
        self.points_culled += dropped
        return dropped

    def _observe(self, point: MapPoint, keyframe: MapKeyframe, observation: tuple) -> None:
        for other in point.observations:
            self._link(keyframe.index, other, +1)
        point.observations[keyframe.index] = observation
        point.num_observations += _weight(observation)
        keyframe.point_ids.add(point.id)

    def _link(self, a: int, b: int, step: int) -> None:
        for x, y in ((a, b), (b, a)):
            weight = self._shared[x].get(y, 0) + step
            if weight > 0:
                self._shared[x][y] = weight
            else:
                self._shared[x].pop(y, None)

    def erase_point(self, pid: int) -> None:
        """Remove a map point and its observations."""
        point = self.points.pop(pid)
        self._forget_aliases(pid)
        observers = list(point.observations)
        for k, a in enumerate(observers):
            self.keyframes[a].point_ids.discard(pid)
            for b in observers[k + 1:]:
                self._link(a, b, -1)

    def erase_observation(self, pid: int, index: int) -> None:
        """Remove the observation of map point ``pid`` in key-frame ``index`` (a bundle adjustment's outlier,
        ``EraseMapPointMatch`` and ``EraseObservation``); a point left with no observation goes."""
        point = self.points.get(pid)
        if point is None or index not in point.observations:
            return
        keyframe = self.keyframes[index]
        if point.anchor == index and point.position_world is None:
            point.position_world = self._position_from(keyframe, point.p_anchor_rect)
        point.num_observations -= _weight(point.observations.pop(index))
        keyframe.point_ids.discard(pid)
        for other in point.observations:
            self._link(index, other, -1)
        self.observations_erased += 1
        if not point.observations:
            del self.points[pid]
            self._forget_aliases(pid)
        else:
            self.update_geometry([pid])

    def erase_keyframe(self, index: int) -> None:
        """Remove a key-frame and its observations; points left with no observation go too."""
        keyframe = self.keyframes[index]
        for pid in keyframe.point_ids:  # points placed by this key-frame keep their world position
            point = self.points[pid]
            if point.anchor == index and point.position_world is None:
                point.position_world = self._position_from(keyframe, point.p_anchor_rect)
        del self.keyframes[index]
        for pid in list(keyframe.point_ids):
            point = self.points[pid]
            point.num_observations -= _weight(point.observations.pop(index))
            for other in point.observations:
                self._link(index, other, -1)
            if not point.observations:
                del self.points[pid]
                self._forget_aliases(pid)
        del self._shared[index]
        self.culled += 1

    # ------------------------------------------------------------------------------------------ geometry

    def set_pose(self, index: int, T_world_rect: np.ndarray) -> None:
        self.keyframes[index].T_world_rect = np.array(T_world_rect, float)

    def set_positions(self, positions: dict[int, np.ndarray]) -> None:
        """World positions from a bundle adjustment (ids not in the map are ignored)."""
        for pid, xyz in positions.items():
            point = self.points.get(pid)
            if point is not None:
                point.position_world = np.asarray(xyz, float)

    def _position(self, point: MapPoint) -> np.ndarray:
        if point.position_world is not None:
            return point.position_world
        return self._position_from(self.keyframes[point.anchor], point.p_anchor_rect)

    @staticmethod
    def _position_from(keyframe: MapKeyframe, p_rect: np.ndarray) -> np.ndarray:
        T = keyframe.T_world_rect
        return T[:3, :3] @ p_rect + T[:3, 3]

    def positions(self, ids) -> np.ndarray:
        """World positions of map points. Shape: ``(K,)`` -> ``(K, 3)``."""
        points = [self.points[pid] for pid in self.resolve(ids).tolist()]
        if not points:
            return np.zeros((0, 3))
        anchor = np.array([-1 if p.position_world is not None else p.anchor for p in points])
        out = np.array([p.p_anchor_rect if p.position_world is None else p.position_world for p in points], float)
        for index in np.unique(anchor[anchor >= 0]).tolist():
            rows = anchor == index
            T = self.keyframes[index].T_world_rect
            out[rows] = out[rows] @ T[:3, :3].T + T[:3, 3]
        return out

    def update_geometry(self, ids) -> None:
        """Recompute viewing direction and distance range of the given points (``UpdateNormalAndDepth``), in
        one vectorised pass over all their observations."""
        points = [p for p in (self.points.get(int(pid)) for pid in ids) if p is not None and p.observations]
        if not points:
            return
        centre = {k: kf.T_world_rect[:3, 3] for k, kf in self.keyframes.items()}
        counts = np.array([len(p.observations) for p in points])
        centres = np.array([centre[k] for p in points for k in p.observations]).reshape(-1, 3)
        positions = self.positions(np.array([p.id for p in points], np.int64))
        rays = np.repeat(positions, counts, axis=0) - centres
        distances = np.linalg.norm(rays, axis=1)
        starts = np.r_[0, np.cumsum(counts)[:-1]]
        mean = np.add.reduceat(rays / np.maximum(distances, 1e-12)[:, None], starts, axis=0)
        direction = mean / np.maximum(np.linalg.norm(mean, axis=1), 1e-12)[:, None]
        lo = np.minimum.reduceat(distances, starts) / self.distance_range_ratio
        hi = np.maximum.reduceat(distances, starts) * self.distance_range_ratio
        for point, d, a, b in zip(points, direction, lo.tolist(), hi.tolist()):
            point.viewing_direction, point.min_distance_m, point.max_distance_m = d, a, b

    def in_view(self, ids: np.ndarray, T_world_rect: np.ndarray, min_view_cos: float = 0.5,
                margin_px: float = 0.0) -> np.ndarray:
        """``isInFrustum``: in front of the camera, inside the image, within the distance range and seen at
        most ``acos(min_view_cos)`` from the mean viewing direction. Shape: ``(K,)`` -> ``(K,)`` bool."""
        ids = np.asarray(ids, np.int64)
        if len(ids) == 0:
            return np.zeros(0, bool)
        xyz = self.positions(ids)
        points = [self.points[int(pid)] for pid in ids]
        direction = np.array([p.viewing_direction for p in points])
        lo = np.array([p.min_distance_m for p in points])
        hi = np.array([p.max_distance_m for p in points])
        T_rect_world = np.linalg.inv(T_world_rect)
        p = xyz @ T_rect_world[:3, :3].T + T_rect_world[:3, 3]
        c = self.camera
        with np.errstate(divide="ignore", invalid="ignore"):
            u = c.fx * p[:, 0] / p[:, 2] + c.cx
            v = c.fy * p[:, 1] / p[:, 2] + c.cy
        ray = xyz - T_world_rect[:3, 3]
        distance = np.linalg.norm(ray, axis=1)
        cos = np.einsum("ij,ij->i", ray, direction) / np.maximum(distance, 1e-12)
        return ((p[:, 2] > 0) & (u >= -margin_px) & (u < c.width + margin_px) & (v >= -margin_px)
                & (v < c.height + margin_px) & (distance >= lo) & (distance <= hi) & (cos >= min_view_cos))

    # ------------------------------------------------------------------------------------------ covisibility

    def covisibility(self, index: int) -> dict[int, int]:
        """The key-frames linked to ``index`` (sharing at least ``min_covisible`` points) and the counts."""
        return {k: w for k, w in self._shared[index].items() if w >= self.min_covisible}

    def best_covisible(self, index: int, n: int) -> list[int]:
        """The ``n`` key-frames sharing most points with ``index`` among its links, best first."""
        links = self.covisibility(index)
        return sorted(links, key=lambda k: (-links[k], -k))[:n]

    def sharing(self, ids: np.ndarray) -> dict[int, int]:
        """Key-frame -> how many of ``ids`` (a frame's map points) it observes."""
        points = self.points
        return dict(Counter(chain.from_iterable(points[p].observations for p in self.resolve(ids).tolist()
                                                if p in points)))

    def reference_keyframe(self, ids: np.ndarray) -> int | None:
        """The key-frame sharing most map points with a frame that tracks ``ids`` (ties: the newest)."""
        counts = self.sharing(ids)
        return max(counts, key=lambda k: (counts[k], k)) if counts else None

    def local_keyframes(self, ids: np.ndarray, neighbours: int = 10, limit: int = 80) -> list[int]:
        """``UpdateLocalKeyFrames``: the key-frames observing ``ids``, most shared first, then the best
        ``neighbours`` covisible key-frames of each (one new one per key-frame, as ORB-SLAM3), at most
        ``limit`` in all."""
        counts = self.sharing(ids)
        local = sorted(counts, key=lambda k: (-counts[k], -k))[:limit]
        chosen = set(local)
        for k in list(local):
            if len(local) >= limit:
                break
            for other in self.best_covisible(k, neighbours):
                if other not in chosen:
                    chosen.add(other)
                    local.append(other)
                    break
        return local

    def observation_counts(self, ids) -> np.ndarray:
        """ORB-SLAM3 observation count of each id (0 for an id that is not a map point). ``(K,)`` int64."""
        points = self.points
        return np.array([points[p].num_observations if p in points else 0
                         for p in self.resolve(ids).tolist()], np.int64)

    def is_map_point(self, ids: np.ndarray) -> np.ndarray:
        """Whether each (track) id is a map point, directly or through an alias. ``(K,)`` -> ``(K,)`` bool."""
        points = self.points
        return np.array([p in points for p in self.resolve(ids).tolist()], bool)


def _weight(observation: tuple) -> int:
    return 2 if np.isfinite(observation[2]) else 1
