"""Key-frame culling (ORB-SLAM3's ``LocalMapping::KeyFrameCulling``), stereo mode.

After a new key-frame K, each covisible key-frame of K (most shared points first), except the map's first
key-frame and K itself, is **redundant** when at least ``ratio`` of its *close* stereo map points (observed
there with a depth ``0 < z <= close_depth_m``; ORB-SLAM3's ``mThDepth``, monocular observations are left out in
stereo) have more than ``min_observers`` observation counts (``nObs``) and are seen by at least
``min_observers`` other key-frames. ORB-SLAM3 also asks those key-frames to see the point at the same or a finer
scale; the front end has no scale pyramid, so every observation counts. Monocular (``close_depth_m`` None):
every map point of the key-frame counts, as in ORB-SLAM3's monocular modes. A redundant key-frame is erased from the
map (:meth:`~.map.KeyframeMap.erase_keyframe`: its observations and covisibility links go) at once, so later
candidates are judged on the map without it.

Its **neighbour** (the key-frame it shared most points with, else the nearest older one still alive) is where
the caller re-anchors the frames that were expressed relative to it.

Stereo-inertial (``max_gap_ns`` given), as ORB-SLAM3: nothing is culled while the map holds at most
``min_keyframes`` key-frames (``Nd = 21``); the two newest key-frames are never culled; a key-frame is culled
only while its two neighbours in time are less than ``max_gap_ns`` apart (``cull_inertial_gap_s``, 0.5 s), or,
once the IMU is initialised (``old_gap_ns`` given), less than ``old_gap_ns`` apart (``cull_old_gap_s``, 3 s)
for a key-frame older than the newest ``recent`` (21) ones. The caller merges the culled key-frame's IMU
samples into the next key-frame's (:meth:`~.backend.LocalBundleAdjustment.remove_keyframe`), so the IMU chain
keeps linking consecutive alive key-frames.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .map import KeyframeMap


@dataclass(frozen=True)
class CulledKeyframe:
    """A culled key-frame, its neighbour, and its pose ``T_world_rect`` ``(4, 4)`` at the time of culling."""

    index: int
    neighbour: int
    T_world_rect: np.ndarray


def is_redundant(world_map: KeyframeMap, index: int, ratio: float, min_observers: int,
                 close_depth_m: float | None) -> bool:
    """Whether key-frame ``index`` is redundant (module docstring)."""
    c = world_map.camera
    close = redundant = 0
    for pid in world_map.keyframes[index].point_ids:
        point = world_map.points[pid]
        if close_depth_m is not None:  # stereo: only close stereo points count (None: monocular, all count)
            disparity = point.observations[index][2]
            if not (np.isfinite(disparity) and disparity > 0):
                continue
            if c.fx * world_map.baseline_m / disparity > close_depth_m:
                continue
        close += 1
        if point.num_observations > min_observers and len(point.observations) - 1 >= min_observers:
            redundant += 1
    return close > 0 and redundant >= ratio * close


def _neighbour(world_map: KeyframeMap, index: int) -> int | None:
    best = world_map.best_covisible(index, 1)
    if best:
        return best[0]
    older = [k for k in world_map.keyframes if k != index and k < index]
    newer = [k for k in world_map.keyframes if k != index and k > index]
    return max(older) if older else (min(newer) if newer else None)


def _gap_ns(world_map: KeyframeMap, index: int) -> int | None:
    """Time between the key-frames before and after ``index`` in the map, None when it has no later one."""
    before = [k for k in world_map.keyframes if k < index]
    after = [k for k in world_map.keyframes if k > index]
    if not after:
        return None
    start = world_map.keyframes[max(before)].t_ns if before else world_map.keyframes[index].t_ns
    return world_map.keyframes[min(after)].t_ns - start


def cull_keyframes(world_map: KeyframeMap, current: int, protected: set, ratio: float, min_observers: int,
                   close_depth_m: float | None, max_gap_ns: int | None = None, old_gap_ns: int | None = None,
                   recent: int = 21, min_keyframes: int = 0) -> list[CulledKeyframe]:
    """Cull the redundant covisible key-frames of ``current`` (never ``current`` nor ``protected`` ones).

    ``max_gap_ns``, ``old_gap_ns``, ``recent``, ``min_keyframes``: the stereo-inertial conditions of the module
    docstring (``max_gap_ns`` None: stereo, none of them applies), so that no IMU factor spans too long.

    Returns the culled key-frames in culling order.
    """
    links = world_map.covisibility(current)
    candidates = sorted(links, key=lambda k: (-links[k], -k))
    culled = []
    if max_gap_ns is not None:
        order = sorted(world_map.keyframes)
        newest_two, recent_set = set(order[-2:]), set(order[-recent:]) if recent > 0 else set()
    for index in candidates:
        if index == current or index in protected or index not in world_map.keyframes:
            continue
        if max_gap_ns is not None:
            if len(world_map.keyframes) <= min_keyframes:
                break
            if index in newest_two:
                continue
            gap = _gap_ns(world_map, index)
            limit = max_gap_ns if old_gap_ns is None or index in recent_set else max(max_gap_ns, old_gap_ns)
            if gap is None or gap >= limit:
                continue
        if not is_redundant(world_map, index, ratio, min_observers, close_depth_m):
            continue
        neighbour = _neighbour(world_map, index)
        if neighbour is None:
            continue
        T_world_rect = world_map.keyframes[index].T_world_rect.copy()
        world_map.erase_keyframe(index)
        culled.append(CulledKeyframe(index, neighbour, T_world_rect))
    return culled
