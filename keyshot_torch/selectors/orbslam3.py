"""ORB-SLAM3's key-frame rules (``Tracking::NeedNewKeyFrame``) over tracked map-point ids.

Per frame, with ``nKFs`` key-frames in the map and the last key-frame as reference:

* ``nMinObs = 3`` (2 when ``nKFs <= 2``); ``nRefMatches`` = the reference key-frame's map points observed at least
  ``nMinObs`` times; ``inliers`` = the frame's tracked points that are map points.
* Close points (stereo sensors only): depth below ``35 * baseline``; tracked close = close map points,
  non-tracked close = close points that are not map points yet; ``bNeedToInsertClose = nTrackedClose < 100 and
  nNonTrackedClose > 70``.
* ``thRefRatio`` = 0.75, 0.4 when ``nKFs < 2``, 0.9 for monocular; for IMU-monocular 0.75 when ``inliers > 350``
  else 0.9.
* ``c1a``: frames since the last key-frame ``>= mMaxFrames`` (= ``int(fps)``); ``c1b``: ``>= mMinFrames`` and
  local mapping idle; ``c1c`` (stereo without IMU only, as in ORB-SLAM3): ``inliers < 0.25 * nRefMatches`` or
  ``bNeedToInsertClose``; ``c2``: ``(inliers < thRefRatio * nRefMatches or bNeedToInsertClose) and inliers > 15``;
  ``c3`` (inertial): at least 0.5 s since the last key-frame; ``c4`` (IMU-monocular): ``15 < inliers < 75``.
* Insert when ``((c1a or c1b or c1c) and c2) or c3 or c4`` and local mapping accepts: when it is busy, stereo
  sensors still insert while fewer than 3 key-frames wait in its queue, monocular ones do not.

The map is modelled by its observation counts only: every key-frame adds an observation to each point it sees
(two for a stereo observation, i.e. a point with a valid depth, as ORB-SLAM3's ``MapPoint::AddObservation``
counts it); a map point is any id some key-frame has seen. ORB-SLAM3's monocular map starts from a two-view
initialisation in which two key-frames observe every initial point, so in monocular modes the first key-frame's
observations count two. Local mapping: with ``mapping_frames_per_keyframe = 0`` it is always idle (then ``c1b``
always holds and ``c2`` alone decides); with N > 0 each inserted key-frame keeps it busy for N more frames of
work (it is busy during the N frames after the insertion; a key-frame inserted while it is busy adds N more),
and its queue length is the remaining work divided by N, rounded up.

Inside a key-frame odometry with a map (``obs.map_counts``, :class:`~keyshot_torch.types.MapCounts`), the counts
come from that map instead: ``nKFs`` is the map's key-frame count, ``inliers`` its tracked map points (pose
inliers), ``nRefMatches`` the points of its reference key-frame (the most co-visible one) with at least
``nMinObs`` observations, and the close points are split by the same tracked mask. The model above is the
fallback outside an odometry (e.g. ``keyshot select``); it still records every key-frame, so a run may mix both.

Not modelled: relocalisation, IMU initialisation (ORB-SLAM3 inserts every 0.25 s until the IMU is
initialised), the recently-lost state, and (in the count model) the reference key-frame being the most
co-visible one rather than the last one.

Reasons: ``orb_c1a``, ``orb_c1b``, ``orb_c1c`` (the first of these that held, together with ``c2``), then
``orb_c3``, ``orb_c4``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..errors import InputError
from ..types import Decision, FrameObservation
from .base import FIRST, Selector, keyframe, non_key

Sensor = Literal["monocular", "stereo", "imu_monocular", "imu_stereo"]


@dataclass(frozen=True)
class OrbSlam3Config:
    """Settings of :class:`OrbSlam3Selector`; ``fps`` sets ``mMaxFrames``, ``close_depth_baselines`` the close
    depth (35 baselines), ``inertial_interval_s`` the inertial time rule. For budget sweeps: ``ref_ratio`` replaces
    ``thRefRatio`` once the map holds 2 key-frames (null: ORB-SLAM3's rule of the module docstring) and ``max_frames`` ``mMaxFrames`` (null:
    ``int(fps)``)."""

    sensor: Sensor = "stereo"
    fps: float = 20.0
    min_frames: int = 0
    close_depth_baselines: float = 35.0
    mapping_frames_per_keyframe: int = 0
    inertial_interval_s: float = 0.5
    ref_ratio: float | None = None
    max_frames: int | None = None

    def __post_init__(self):
        if not (self.fps >= 1 and self.min_frames >= 0 and self.close_depth_baselines > 0
                and self.mapping_frames_per_keyframe >= 0 and self.inertial_interval_s > 0):
            raise InputError("OrbSlam3Config: expected fps >= 1, min_frames >= 0, close_depth_baselines > 0, "
                             "mapping_frames_per_keyframe >= 0 and inertial_interval_s > 0")
        if self.ref_ratio is not None and not 0 < self.ref_ratio <= 1:
            raise InputError(f"OrbSlam3Config.ref_ratio: expected a ratio in (0, 1] or null, got {self.ref_ratio}")
        if self.max_frames is not None and self.max_frames < 1:
            raise InputError(f"OrbSlam3Config.max_frames: expected a frame count >= 1 or null, got {self.max_frames}")


class OrbSlam3Selector(Selector):
    """ORB-SLAM3's ``NeedNewKeyFrame`` (module docstring). Latency 0."""

    name = "orbslam3"
    stats_keys = ("keyframes_in_map", "inliers", "ref_matches", "tracked_close", "non_tracked_close",
                  "mapping_idle", "c1a", "c1b", "c1c", "c2", "c3", "c4")

    def __init__(self, config: OrbSlam3Config | None = None):
        super().__init__()
        self.config = config or OrbSlam3Config()
        self._stereo = self.config.sensor in ("stereo", "imu_stereo")
        self._inertial = self.config.sensor.startswith("imu_")
        self._max_frames = int(self.config.fps) if self.config.max_frames is None else self.config.max_frames
        self.reset()

    def reset(self) -> None:
        self._map_ids = np.zeros(0, dtype=np.int64)  # sorted
        self._map_obs = np.zeros(0, dtype=np.int64)
        self._ref_ids = np.zeros(0, dtype=np.int64)
        self._n_kfs = 0
        self._frame_counter = 0
        self._last_kf_frame = 0
        self._last_kf_t_ns = 0
        self._mapping_backlog = 0
        self.last_stats = {}

    def process(self, obs: FrameObservation) -> list[Decision]:
        cfg = self.config
        ids, depth = self._points(obs)
        if self._n_kfs == 0:
            self._insert(obs, ids, depth)
            self._record(keyframes_in_map=self._n_kfs, inliers=0, ref_matches=0, tracked_close=0,
                         non_tracked_close=0, mapping_idle=True, c1a=False, c1b=False, c1c=False, c2=False,
                         c3=False, c4=False)
            return [keyframe(obs, FIRST)]
        self._frame_counter += 1
        idle = self._mapping_backlog == 0

        counts = obs.map_counts
        n_kfs = self._n_kfs if counts is None else counts.keyframes_in_map
        n_min_obs = 3 if n_kfs > 2 else 2
        if counts is None:
            in_map = self._in_map(ids)
            ref_matches = int((self._observations(self._ref_ids) >= n_min_obs).sum())
        else:
            in_map = self._tracked_unique(obs, ids)
            ref_matches = int((counts.reference_observations >= n_min_obs).sum())
        inliers = int(in_map.sum())
        tracked_close = non_tracked_close = 0
        if self._stereo:
            close = np.isfinite(depth) & (depth > 0) & (depth < cfg.close_depth_baselines * obs.baseline_m)
            tracked_close = int((close & in_map).sum())
            non_tracked_close = int((close & ~in_map).sum())
        need_close = tracked_close < 100 and non_tracked_close > 70

        ratio = 0.4 if n_kfs < 2 else 0.75
        if cfg.sensor == "monocular":
            ratio = 0.9
        elif cfg.sensor == "imu_monocular":
            ratio = 0.75 if inliers > 350 else 0.9
        if cfg.ref_ratio is not None and n_kfs >= 2:
            ratio = cfg.ref_ratio
        since = self._frame_counter - self._last_kf_frame
        c1a = since >= self._max_frames
        c1b = since >= cfg.min_frames and idle
        c1c = cfg.sensor == "stereo" and (inliers < ref_matches * 0.25 or need_close)
        c2 = (inliers < ref_matches * ratio or need_close) and inliers > 15
        c3 = self._inertial and (obs.t_ns - self._last_kf_t_ns) >= cfg.inertial_interval_s * 1e9
        c4 = cfg.sensor == "imu_monocular" and 15 < inliers < 75
        self._record(keyframes_in_map=n_kfs, inliers=inliers, ref_matches=ref_matches,
                     tracked_close=tracked_close, non_tracked_close=non_tracked_close, mapping_idle=idle,
                     c1a=c1a, c1b=c1b, c1c=c1c, c2=c2, c3=c3, c4=c4)

        reason = None
        if (c1a or c1b or c1c) and c2:
            reason = "orb_c1a" if c1a else "orb_c1b" if c1b else "orb_c1c"
        elif c3:
            reason = "orb_c3"
        elif c4:
            reason = "orb_c4"
        if reason is None or not (idle or (self._stereo and self._mapping_queue() < 3)):
            self._mapping_backlog = max(0, self._mapping_backlog - 1)
            return [non_key(obs)]
        self._insert(obs, ids, depth)
        return [keyframe(obs, reason)]

    def _points(self, obs: FrameObservation) -> tuple[np.ndarray, np.ndarray]:
        """Unique point ids of the frame and their depths (NaN when unknown)."""
        ids, first = np.unique(obs.point_ids, return_index=True)
        if obs.depth_m is not None:
            depth = np.asarray(obs.depth_m, dtype=float)[first]
        elif self._stereo:
            raise InputError(f"selector {self.name} ({self.config.sensor}): frame {obs.index} has no depth_m; "
                             "the stereo close-point rule needs stereo depths")
        else:
            depth = np.full(len(ids), np.nan)
        if self._stereo and not obs.baseline_m > 0:
            raise InputError(f"selector {self.name} ({self.config.sensor}): frame {obs.index} has baseline_m "
                             f"{obs.baseline_m}; the stereo close-point rule needs a positive baseline")
        return ids, depth

    @staticmethod
    def _tracked_unique(obs: FrameObservation, ids: np.ndarray) -> np.ndarray:
        """The map's tracked mask on the unique ids of :meth:`_points` (an id is tracked when any row is)."""
        tracked = np.zeros(len(ids), dtype=bool)
        rows = np.searchsorted(ids, obs.point_ids)
        np.logical_or.at(tracked, rows, obs.map_counts.tracked)
        return tracked

    def _in_map(self, ids: np.ndarray) -> np.ndarray:
        if len(self._map_ids) == 0:
            return np.zeros(len(ids), dtype=bool)
        pos = np.minimum(np.searchsorted(self._map_ids, ids), len(self._map_ids) - 1)
        return self._map_ids[pos] == ids

    def _observations(self, ids: np.ndarray) -> np.ndarray:
        if len(self._map_ids) == 0:
            return np.zeros(len(ids), dtype=np.int64)
        pos = np.minimum(np.searchsorted(self._map_ids, ids), len(self._map_ids) - 1)
        return np.where(self._map_ids[pos] == ids, self._map_obs[pos], 0)

    def _mapping_queue(self) -> int:
        n = self.config.mapping_frames_per_keyframe
        return math.ceil(self._mapping_backlog / n) if n else 0

    def _insert(self, obs: FrameObservation, ids: np.ndarray, depth: np.ndarray) -> None:
        """Add a key-frame: observation counts, reference, counters, local-mapping work."""
        if self._stereo:
            weight = np.where(np.isfinite(depth) & (depth > 0), 2, 1)
        else:
            weight = np.full(len(ids), 2 if self._n_kfs == 0 else 1)
        merged, inverse = np.unique(np.concatenate([self._map_ids, ids]), return_inverse=True)
        self._map_obs = np.bincount(inverse, weights=np.concatenate([self._map_obs, weight]),
                                    minlength=len(merged)).astype(np.int64)
        self._map_ids = merged
        self._ref_ids = ids
        self._n_kfs += 1
        self._last_kf_frame = self._frame_counter
        self._last_kf_t_ns = obs.t_ns
        self._mapping_backlog += self.config.mapping_frames_per_keyframe
