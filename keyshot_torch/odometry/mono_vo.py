"""Key-frame mono-inertial odometry (the left camera and the IMU) driven by a key-frame selector.

Per frame (:meth:`MonoInertialOdometry.process`), a :class:`~keyshot_torch.stream.Stage` like
:class:`~.stereo_vo.StereoOdometry`:

1. **Front end**: the left image undistorted to its pinhole (``camera``), corners tracked with persistent ids
   (:class:`~keyshot_torch.tracking.corners.FeatureTracker`).
2. **Initialisation** until it succeeds: the two-view initialisation (:mod:`.mono_init`) between a reference
   frame and the current one, retried on every frame; the reference moves on to the current frame once too
   few of its points are still tracked (a static start never gets parallax, so it keeps retrying). On success
   the reference and the current frame are the first two key-frames of the map (world = the reference camera,
   unit median depth), the frames between are localised on the initial points, and the selector starts at the
   current frame. Frames before the reference get no pose and are not in the trajectory; ``initialisation``
   in the result says when it happened (frames and seconds from the first frame) and how many attempts failed.
3. **Tracking** on the local map (:func:`~.local_tracking.track_local_map`, monocular residuals) from the
   prediction: constant velocity before the visual-inertial initialisation, the IMU propagation from the last
   key-frame's state after it. A failure becomes a recovery key-frame at the prediction, as in stereo.
   The observation handed to the selector carries the estimated camera pose, the map's counts (ORB-SLAM3's
   ``imu_monocular`` rules read them), the world positions of its tracked map points and their **normals from
   the local monocular map** (:func:`~keyshot_torch.tracking.normals.estimate_normals` on the tracked map points
   in the camera frame, fused over frames by :class:`~keyshot_torch.tracking.mappoints.MapPoints`, as the
   stereo front end does with its stereo points).
4. **Local mapping** on a key-frame: its observations of map points, new points triangulated from the
   key-frames that tracked them (:func:`~.mono_init.triangulate_views`), recent map-point culling, the local
   bundle adjustment (:mod:`.inertial_ba`; its outliers erased), and key-frame culling (every map point
   counts, inertial gap rule as in stereo-inertial).
5. **Visual-inertial initialisation** (:mod:`.vi_init`) at the first key-frame once the map spans
   ``vi_init_s`` seconds and ``vi_init_keyframes`` key-frames (retried at later key-frames when it fails),
   after one bundle adjustment over the whole monocular map, the accelerometer bias held at zero: the map,
   the key-frames and the frames' relative poses are scaled and rotated into the gravity-aligned world, and
   the bundle adjustment turns inertial. It is run again over the whole map, the bias estimated, each of
   ``vi_refine_s`` seconds after it (the scale and gravity corrections applied the same way).

Poses: each frame keeps its anchor key-frame and its camera pose relative to it (``T_anchorcam_cam``, whose
translation scales with the map), so a similarity applied to the key-frames carries the frames along.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Iterable

import cv2
import numpy as np

from ..errors import InputError
from ..geometry import interpolate_pose
from ..selectors.base import Selector
from ..stream import discard, drive
from ..tracking.corners import FeatureConfig
from ..tracking.mono import UndistortedTracker
from ..tracking.mappoints import MapPoints
from ..tracking.normals import NormalConfig, estimate_normals
from ..types import Camera, Decision, Frame, FrameObservation, ImuSamples, MapCounts
from .backend import ImuModel, KeyframeData, concatenate_imu
from .config import OdometryConfig
from .inertial_ba import MonoLocalBundleAdjustment
from .keyframe_culling import cull_keyframes
from .local_tracking import LocalMapTrack, refine_pose, track_local_map
from .map import KeyframeMap
from .mono_init import two_view_initialisation, triangulate_views
from .stereo_vo import RECOVERY, OdometryResult, TrackingFailure
from .vi_init import gyro_rotation, initialise_inertial

LATEST = np.iinfo(np.int64).max
ZERO_ACCEL_BIAS_SIGMA = 1e-5  # m/s^2: the first initialisation holds the bias at zero (ORB-SLAM3: prior 1e10)


@dataclass
class _Frame:
    """What the odometry keeps of a recent frame. Shape: ids ``(K,)``, uv ``(K, 2)`` undistorted pixels."""

    index: int
    t_ns: int
    ids: np.ndarray
    uv: np.ndarray
    tracked: np.ndarray | None = None
    reference: int = -1


class MonoInertialOdometry:
    """The frame loop of the module docstring.

    Args:
        camera: cam0 (its distortion is undone), with ``T_body_cam``.
        selector: any :class:`Selector`; it is reset here.
        config: :class:`OdometryConfig` with ``mode="mono-inertial"``.
        imu: the IMU model (required).
        front_end: an object with ``track(frame) -> (ids, uv)`` (undistorted pixels of ``camera`` without its
            distortion); default :class:`UndistortedTracker`.

    Raises:
        InputError: no IMU model.
    """

    def __init__(self, camera: Camera, selector: Selector, config: OdometryConfig, *, imu: ImuModel | None,
                 front_end=None, features: FeatureConfig = FeatureConfig(), normals: NormalConfig = NormalConfig(),
                 max_unseen_frames: int = 20):
        if imu is None:
            raise InputError("odometry mode 'mono-inertial' needs the IMU (imu0 with its sensor.yaml noise "
                             "densities); this sequence has none")
        self.config, self.selector, self.imu_model = config, selector, imu
        cv2.setRNGSeed(config.seed)  # the two-view RANSACs draw from OpenCV's generator: identical runs agree
        self.camera = Camera(camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy,
                             T_body_cam=np.asarray(camera.T_body_cam, float), rate_hz=camera.rate_hz)
        self.T_body_cam = np.asarray(camera.T_body_cam, float)
        self.T_cam_body = np.linalg.inv(self.T_body_cam)
        self.front_end = front_end if front_end is not None else UndistortedTracker(camera, features)
        self.normal_config = normals
        self.normals = MapPoints(max_unseen_frames)
        self.map = KeyframeMap(self.camera, 0.0, config.min_depth_m, config.max_depth_m, config.min_covisible,
                               config.distance_range_ratio)
        self.back_end = MonoLocalBundleAdjustment(self.map, self.camera, self.T_body_cam, config, imu)
        self.selector.reset()
        self.seconds = {"front_end": 0.0, "initialisation": 0.0, "tracking": 0.0, "selector": 0.0,
                        "local_mapping": 0.0}
        self._t_ns: list[int] = []
        self._row: dict[int, int] = {}
        self._anchor_of: list[int] = []
        self._relative: list[np.ndarray] = []  # T_anchorcam_cam of each frame
        self._keyframe_cam: dict[int, np.ndarray] = {}  # T_world_cam of each key-frame
        self._tracks: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # key-frame index -> (ids, uv)
        self._keyframes: dict[int, Decision] = {}
        self._failures: list[TrackingFailure] = []
        self._recent: dict[int, _Frame] = {}
        self._anchor: _Frame | None = None
        self._imu = ImuSamples.empty()  # samples after the anchor
        self._imu_log = ImuSamples.empty()  # every sample since the map began, until the inertial initialisation
        self._waiting: list[_Frame] = []  # frames since the initialisation's reference
        self._first_t_ns: int | None = None
        self._frames_seen = 0
        self._attempts = 0
        self._last_reason = "no frame"
        self._init: dict | None = None
        self._vi: dict | None = None
        self._vi_attempts: list[str] = []
        self._refined: set[float] = set()
        self._vi_t_ns = 0
        self._finished = False

    # ------------------------------------------------------------------------------------------ the loop

    def run(self, frames: Iterable[Frame], progress: bool = False, total: int | None = None) -> OdometryResult:
        drive(frames, self, each=discard, progress=progress, total=total, desc="odometry")
        return self.result()

    def process(self, frame: Frame) -> list[FrameObservation]:
        """One frame (a :class:`Frame` or a stereo frame, whose left image is used) through the loop."""
        started = time.perf_counter()
        ids, uv = self.front_end.track(frame)
        record = _Frame(frame.index, int(frame.t_ns), np.asarray(ids, np.int64), np.asarray(uv, float))
        self.seconds["front_end"] += time.perf_counter() - started
        last_t = self._t_ns[-1] if self._t_ns else (self._waiting[-1].t_ns if self._waiting else None)
        if last_t is not None and record.t_ns <= last_t:
            raise InputError(f"odometry frame {frame.index}: time {record.t_ns} ns does not follow the previous "
                             f"frame's {last_t} ns")
        if self._first_t_ns is None:
            self._first_t_ns = record.t_ns
        self._frames_seen += 1
        self._imu = concatenate_imu(self._imu, frame.imu)
        if self._init is None:
            started = time.perf_counter()
            done = self._initialise(record)
            self.seconds["initialisation"] += time.perf_counter() - started
            if not done:
                return [FrameObservation(index=record.index, t_ns=record.t_ns, point_ids=record.ids, uv=record.uv,
                                         image_size=(self.camera.width, self.camera.height), imu=frame.imu)]
        else:
            if self._vi is None or len(self._refined) < len(self.config.vi_refine_s):
                self._imu_log = concatenate_imu(self._imu_log, frame.imu)
            started = time.perf_counter()
            self._remember(record)
            predicted, how = self._predict(record.t_ns)
            self._track(record, predicted, how)
            self.seconds["tracking"] += time.perf_counter() - started
        obs = self._observation(record, frame.imu)
        started = time.perf_counter()
        decisions = self.selector.process(obs)
        self.seconds["selector"] += time.perf_counter() - started
        started = time.perf_counter()
        for decision in decisions:
            if decision.is_keyframe:
                self._on_keyframe(decision)
        self.seconds["local_mapping"] += time.perf_counter() - started
        return [obs]

    def finish(self) -> list[FrameObservation]:
        if not self._finished:
            self._finished = True
            if self._init is not None:
                for decision in self.selector.finish():
                    if decision.is_keyframe:
                        self._on_keyframe(decision)
        return []

    def result(self) -> OdometryResult:
        """The whole run; raises InputError when the monocular initialisation never succeeded."""
        self.finish()
        if self._init is None:
            raise InputError(f"mono-inertial odometry never initialised: {self._attempts} two-view attempts over "
                             f"{self._frames_seen} frames failed (last: {self._last_reason})")
        poses = np.array([self._world_cam(row) @ self.T_cam_body for row in range(len(self._t_ns))])
        stats = {"keyframes_inserted": self.map.inserted, "keyframes_culled": self.map.culled,
                 "keyframes_alive": len(self.map.keyframes), "map_points": len(self.map),
                 "map_points_culled": self.map.points_culled}
        initialisation = {**self._init, "frames_seen": self._frames_seen,
                          "inertial": self._vi, "inertial_failures": list(self._vi_attempts)}
        keyframes = [self._keyframes[i] for i in sorted(self._keyframes)]
        return OdometryResult(np.array(self._t_ns, np.int64), poses.reshape(-1, 4, 4), keyframes,
                              list(self._failures), dict(self.seconds), stats, initialisation=initialisation)

    # ------------------------------------------------------------------------------------------ initialisation

    def _initialise(self, record: _Frame) -> bool:
        """One two-view attempt against the reference frame; True once the map exists."""
        self._waiting.append(record)
        reference = self._waiting[0]
        if reference is record:
            return False
        self._attempts += 1
        two_view = two_view_initialisation(reference.ids, reference.uv, record.ids, record.uv, self.camera.K,
                                           self.config, self._gyro_rotation(reference.t_ns, record.t_ns))
        if isinstance(two_view, str):
            self._last_reason = f"frame {record.index} against frame {reference.index}: {two_view}"
            shared = np.intersect1d(reference.ids, record.ids, assume_unique=True)
            if len(shared) < self.config.init_min_matches:
                self._waiting = [record]
                self._imu = self._imu.between(record.t_ns, LATEST)
            return False
        T_world_ref, T_world_cur = np.eye(4), np.linalg.inv(two_view.T_cur_ref)
        self._imu_log = self._imu.between(reference.t_ns, LATEST)
        self._start_row(reference, reference.index, np.eye(4))
        self._keyframes[reference.index] = Decision(reference.index, reference.t_ns, True, "initialisation")
        self._add_keyframe(reference, T_world_ref, triangulate=False)
        points = {int(pid): p for pid, p in zip(two_view.ids, two_view.points_ref)}
        self._add_keyframe(record, T_world_cur, triangulate=False, before=lambda: self._seed(points, reference,
                                                                                            record))
        for waiting in self._waiting[1:-1]:
            self._localise_between(waiting, reference, record)
        self._start_row(record, record.index, np.eye(4))
        self._remember(record)
        self._waiting = []
        self._init = {"frame_index": record.index, "reference_index": reference.index,
                      "frames": self._frames_seen, "seconds": (record.t_ns - self._first_t_ns) * 1e-9,
                      "failed_attempts": self._attempts - 1, "model": two_view.model,
                      "median_parallax_deg": two_view.median_parallax_deg, "points": len(points)}
        return True

    def _gyro_rotation(self, start_ns: int, end_ns: int) -> np.ndarray:
        """``R_cam_end_cam_start`` from the gyroscope samples ``start < t <= end`` (bias 0)."""
        R = gyro_rotation(self._imu.between(start_ns, end_ns), start_ns, self.imu_model.T_body_imu[:3, :3])
        R_cam = self.T_body_cam[:3, :3]
        return (R_cam.T @ R @ R_cam).T

    def _seed(self, points: dict, reference: _Frame, current: _Frame) -> None:
        uv_ref = dict(zip(reference.ids.tolist(), reference.uv))
        uv_cur = dict(zip(current.ids.tolist(), current.uv))
        for pid, p in points.items():
            self.map.add_point(pid, p, {reference.index: uv_ref[pid], current.index: uv_cur[pid]})

    def _localise_between(self, record: _Frame, reference: _Frame, current: _Frame) -> None:
        """A frame between the two initial key-frames: motion-only refinement on the initial points, from the
        pose interpolated in time between them."""
        f = (record.t_ns - reference.t_ns) / max(current.t_ns - reference.t_ns, 1)
        guess = interpolate_pose(self._keyframe_cam[reference.index], self._keyframe_cam[current.index], f)
        is_map = self.map.is_map_point(record.ids)
        T_world_cam = guess
        if is_map.sum() >= self.config.min_track_inliers:
            T_cam_world, inliers = refine_pose(np.linalg.inv(guess), self.map.positions(record.ids[is_map]),
                                               record.uv[is_map], np.full(int(is_map.sum()), np.nan), self.camera,
                                               0.0, self.config)
            if inliers.sum() >= self.config.min_track_inliers:
                T_world_cam = np.linalg.inv(T_cam_world)
        self._start_row(record, reference.index, np.linalg.inv(self._keyframe_cam[reference.index]) @ T_world_cam)

    # ------------------------------------------------------------------------------------------ tracking

    def _start_row(self, record: _Frame, anchor: int, T_anchor_cam: np.ndarray) -> None:
        self._row[record.index] = len(self._t_ns)
        self._t_ns.append(record.t_ns)
        self._anchor_of.append(anchor)
        self._relative.append(T_anchor_cam)

    def _remember(self, record: _Frame) -> None:
        self._recent[record.index] = record
        for old in [i for i in self._recent if i < record.index - self.selector.latency - 1]:
            del self._recent[old]

    def _world_cam(self, row: int) -> np.ndarray:
        return self._keyframe_cam[self._anchor_of[row]] @ self._relative[row]

    def _predict(self, t_ns: int) -> tuple[np.ndarray, str]:
        if self.back_end.inertial:
            T_world_body = self.back_end.predict(self._imu, t_ns)
            if T_world_body is not None:
                return T_world_body @ self.T_body_cam, "imu"
        last = self._world_cam(len(self._t_ns) - 1)
        if len(self._t_ns) < 2:
            return last, "constant-velocity"
        before = self._world_cam(len(self._t_ns) - 2)
        return last @ (np.linalg.inv(before) @ last), "constant-velocity"

    def _track(self, record: _Frame, predicted: np.ndarray, how: str) -> None:
        track = track_local_map(self.map, record.ids, record.uv, np.full(len(record.ids), np.nan), predicted,
                                self.config)
        if isinstance(track, LocalMapTrack):
            record.tracked, record.reference = track.tracked, track.reference
            self._start_row(record, self._anchor.index,
                            np.linalg.inv(self._keyframe_cam[self._anchor.index]) @ track.T_world_rect)
            return
        record.tracked = np.zeros(len(record.ids), bool)
        self._failures.append(TrackingFailure(record.index, record.t_ns, "track", track, how))
        self._start_row(record, record.index, np.eye(4))
        self._keyframes[record.index] = Decision(record.index, record.t_ns, True, RECOVERY)
        started = time.perf_counter()
        self._add_keyframe(record, predicted)
        self.seconds["local_mapping"] += time.perf_counter() - started
        self.seconds["tracking"] -= time.perf_counter() - started

    def _observation(self, record: _Frame, imu: ImuSamples) -> FrameObservation:
        """The selector's input: estimated pose, map counts, map-point positions and local-map normals."""
        row = self._row[record.index]
        T_world_cam = self._world_cam(row)
        tracked = record.tracked if record.tracked is not None else self.map.is_map_point(record.ids)
        positions = np.full((len(record.ids), 3), np.nan)
        normals_world = np.full((len(record.ids), 3), np.nan)
        if tracked.any():
            positions[tracked] = self.map.positions(record.ids[tracked])
            T_cam_world = np.linalg.inv(T_world_cam)
            p_cam = positions @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
            normals_cam = estimate_normals(record.uv, p_cam, self.normal_config)
            normals_world = normals_cam @ T_world_cam[:3, :3].T
        self.normals.update(record.index, record.ids, positions, normals_world)
        self.normals.cull(record.index)
        reference = self.map.keyframes.get(record.reference)
        if reference is None:
            counts = MapCounts(len(self.map.keyframes), -1, tracked, np.zeros(0, np.int64))
        else:
            ids = np.fromiter(reference.point_ids, np.int64, len(reference.point_ids))
            counts = MapCounts(len(self.map.keyframes), reference.index, tracked, self.map.observation_counts(ids))
        return FrameObservation(index=record.index, t_ns=record.t_ns, image_size=(self.camera.width,
                                self.camera.height), point_ids=record.ids, uv=record.uv, positions_xyz=positions,
                                normals_xyz=self.normals.normals(record.ids), T_world_cam=T_world_cam, imu=imu,
                                map_counts=counts)

    # ------------------------------------------------------------------------------------------ key-frames

    def _on_keyframe(self, decision: Decision) -> None:
        k = decision.index
        known = self._keyframes.get(k)
        self._keyframes[k] = decision if known is None or known.reason == RECOVERY else known
        if k <= self._anchor.index:
            return
        record = self._recent.get(k)
        if record is None:
            raise RuntimeError(f"selector {self.selector.name} decided frame {k} later than its declared latency "
                               f"{self.selector.latency}")
        row_k = self._row[k]
        T_world_k = self._world_cam(row_k)
        T_k_world = np.linalg.inv(T_world_k)
        for row in range(row_k + 1, len(self._t_ns)):
            if self._anchor_of[row] == self._anchor.index:
                self._relative[row] = T_k_world @ self._world_cam(row)
                self._anchor_of[row] = k
        self._anchor_of[row_k], self._relative[row_k] = k, np.eye(4)
        self._add_keyframe(record, T_world_k)

    def _add_keyframe(self, record: _Frame, T_world_cam: np.ndarray, triangulate: bool = True,
                      before=None) -> None:
        """Local mapping for a new key-frame (module docstring, step 4)."""
        cfg = self.config
        previous_t = self._anchor.t_ns if self._anchor is not None else record.t_ns - 1
        self._keyframe_cam[record.index] = np.array(T_world_cam, float)
        self._tracks[record.index] = (record.ids, record.uv)
        self.map.add_keyframe(record.index, record.t_ns, T_world_cam, record.ids, record.uv,
                              np.full(len(record.ids), np.nan), record.tracked)
        if before is not None:
            before()
        if triangulate:
            self._triangulate(record)
        if cfg.cull_map_points:
            self.map.cull_recent_points(cfg.min_found_ratio, min(cfg.max_cull_observations, 2))
        keyframe = KeyframeData(record.index, record.t_ns, T_world_cam @ self.T_cam_body, record.ids, record.uv,
                                np.full(len(record.ids), np.nan), imu=self._imu.between(previous_t, record.t_ns))
        self._apply_poses(self.back_end.add_keyframe(keyframe))
        self._erase_outliers()
        self._anchor = record
        self._imu = self._imu.between(record.t_ns, LATEST)
        if cfg.cull_keyframes:
            self._cull(record.index)
        if self._init is not None:
            self._initialise_inertial(record)

    def _apply_poses(self, updated: dict) -> None:
        for index, T_world_body in updated.items():
            if index in self.map.keyframes:
                T_world_cam = T_world_body @ self.T_body_cam
                self._keyframe_cam[index] = T_world_cam
                self.map.set_pose(index, T_world_cam)
        self.map.set_positions(self.back_end.landmarks)
        self.map.update_geometry(self.back_end.landmarks)

    def _erase_outliers(self) -> None:
        for pid in self.back_end.outliers:
            if pid in self.map.points:
                self.map.erase_point(pid)
        self.back_end.outliers = []

    def _triangulate(self, record: _Frame) -> None:
        """New map points: ids of the key-frame that are no map point yet, seen by recent key-frames."""
        cfg = self.config
        recent = sorted(k for k in self._tracks if k in self.map.keyframes)[-cfg.mono_triangulation_keyframes:]
        new = ~self.map.is_map_point(record.ids)
        views: dict[int, dict] = {int(pid): {} for pid in record.ids[new]}
        for k in recent:
            ids, uv = self._tracks[k]
            _, rows, _ = np.intersect1d(ids, record.ids[new], assume_unique=True, return_indices=True)
            for row in rows.tolist():
                views[int(ids[row])][k] = uv[row]
        T_cam_world = {k: np.linalg.inv(self.map.keyframes[k].T_world_rect) for k in recent}
        groups: dict[tuple, list[int]] = {}  # the same views: one batched triangulation
        for pid, seen in views.items():
            if len(seen) >= 2:
                groups.setdefault(tuple(seen), []).append(pid)
        for keys, pids in groups.items():
            uv = np.array([[views[pid][k] for k in keys] for pid in pids])
            positions = triangulate_views(np.array([T_cam_world[k] for k in keys]), uv, self.camera.K,
                                          cfg.init_reprojection_px, cfg.mono_min_parallax_deg)
            for pid, position in zip(pids, positions):
                if np.isfinite(position).all():
                    self.map.add_point(pid, position, views[pid])

    def _cull(self, current: int) -> None:
        cfg = self.config
        first = min(self._keyframe_cam)
        old_gap_ns = int(cfg.cull_old_gap_s * 1e9) if self._vi is not None else None
        culled = cull_keyframes(self.map, current, {first, current}, cfg.cull_redundant_ratio, cfg.cull_min_observers,
                                None, int(cfg.cull_inertial_gap_s * 1e9), old_gap_ns, cfg.cull_recent_keyframes,
                                cfg.cull_recent_keyframes)
        for item in culled:
            self.back_end.remove_keyframe(item.index)
            T_world_culled = self._keyframe_cam.pop(item.index)
            T_neighbour_world = np.linalg.inv(self._keyframe_cam[item.neighbour])
            for row, anchor in enumerate(self._anchor_of):
                if anchor == item.index:
                    self._anchor_of[row] = item.neighbour
                    self._relative[row] = T_neighbour_world @ (T_world_culled @ self._relative[row])
            self._tracks.pop(item.index, None)

    # ------------------------------------------------------------------------------------------ inertial init

    def _initialise_inertial(self, record: _Frame) -> None:
        """The visual-inertial initialisation once the map is long enough, then its refinements (``vi_refine_s``)."""
        cfg = self.config
        indices = sorted(self.map.keyframes)
        span_s = (record.t_ns - self.map.keyframes[indices[0]].t_ns) * 1e-9
        first = self._vi is None
        since_s = (record.t_ns - self._vi_t_ns) * 1e-9 if self._vi is not None else 0.0
        due = [t for t in cfg.vi_refine_s if t not in self._refined and since_s >= t]
        if first and (span_s < cfg.vi_init_s or len(indices) < cfg.vi_init_keyframes) or not first and not due:
            return
        started = time.perf_counter()
        if first:  # ORB-SLAM3's global bundle adjustment of the monocular map before it
            everything = [KeyframeData(k, self.map.keyframes[k].t_ns, self._keyframe_cam[k] @ self.T_cam_body,
                                       np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0)) for k in indices]
            self._apply_poses(self.back_end.optimise_all(everything))
            self._erase_outliers()
        t_ns = np.array([self.map.keyframes[k].t_ns for k in indices], np.int64)
        poses = np.array([self.map.keyframes[k].T_world_rect for k in indices])
        blocks = [self._imu_log.between(int(a), int(b)) for a, b in zip(t_ns[:-1], t_ns[1:])]
        vi = initialise_inertial(t_ns, poses, blocks, self.imu_model, self.T_body_cam, cfg,
                                 accel_bias_sigma=ZERO_ACCEL_BIAS_SIGMA if first else None)
        if isinstance(vi, str):
            self._vi_attempts.append(f"key-frame {record.index}: {vi}")
            return
        self._rescale(vi.scale, vi.R_world_visual)
        velocities = dict(zip(indices, vi.velocities))
        self.back_end.start_inertial({kf.index: velocities[kf.index] for kf in self.back_end.keyframes}, vi.bias)
        summary = {"frame_index": record.index, "seconds": (record.t_ns - self._first_t_ns) * 1e-9,
                   "keyframes": len(indices), "scale": vi.scale, "linear_scale": vi.linear_scale,
                   "accel_bias": vi.bias[:3].tolist(), "gyro_bias": vi.bias[3:].tolist(), "cost": vi.cost,
                   "solve_s": time.perf_counter() - started}
        if first:
            self._vi = {**summary, "refinements": []}
            self._vi_t_ns = record.t_ns
        else:
            self._vi["refinements"].append(summary)
            self._refined.update(due)
        if len(self._refined) == len(cfg.vi_refine_s):
            self._imu_log = ImuSamples.empty()

    def _rescale(self, scale: float, R: np.ndarray) -> None:
        """Apply ``x -> scale R x`` to the map, the key-frames (map, back end) and the frames' relative poses."""
        S = np.eye(4)
        S[:3, :3] = R

        def move(T_world_cam):
            out = np.array(T_world_cam, float)
            out[:3, 3] *= scale
            return S @ out

        for index in list(self._keyframe_cam):
            self._keyframe_cam[index] = move(self._keyframe_cam[index])
            self.map.set_pose(index, self._keyframe_cam[index])
        for point in self.map.points.values():
            point.p_anchor_rect = point.p_anchor_rect * scale
            if point.position_world is not None:
                point.position_world = scale * (R @ point.position_world)
        self.map.update_geometry(list(self.map.points))
        for row, T in enumerate(self._relative):
            T = T.copy()
            T[:3, 3] *= scale
            self._relative[row] = T
        for kf in self.back_end.keyframes:
            kf.T_world_body = self._keyframe_cam[kf.index] @ self.T_cam_body
        self.back_end.landmarks = {}


