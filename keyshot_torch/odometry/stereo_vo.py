"""Key-frame stereo(-inertial) odometry driven by a key-frame selector, frame by frame as in SLAM.

Per frame t (:meth:`StereoOdometry.process`):

1. **Front end** with a predicted pose: the observation (tracked ids, rectified pixels, stereo depths, and
   world positions and normals for the selector) needs a pose before this frame's pose is known, so the front
   end gets the odometry's own prediction (constant velocity from the last two frames; in stereo-inertial mode
   the IMU propagation from the last key-frame once the back end has estimated its velocity and biases). The
   front end fuses positions with it; its error is the prediction error (millimetres at 20 Hz).
2. **Tracking**, as ``config.tracking`` says. "last-keyframe": against the last key-frame K, the K points with
   a stereo depth that frame t still tracks (persistent ids) give a PnP (:func:`~.motion.pnp_pose`):
   ``T_K_t``. "local-map": against the map (:mod:`.map`) as ORB-SLAM3's ``TrackLocalMap``
   (:func:`~.local_tracking.track_local_map`): every map point of the local key-frames the frame still tracks,
   so a frame that left K's view but sees older key-frames' points is tracked; the observation then carries
   the map's counts (``map_counts``: tracked map points, the reference key-frame's observation counts), which
   ORB-SLAM3's rules read. The observation handed to the selector carries the estimate as ``T_world_cam``
   (never the ground truth).
3. **Selector**: its decisions re-anchor the tracking. A key-frame decision for frame k computes the key-frame
   to key-frame motion K -> k from the stereo 3D points of both (essential-matrix RANSAC inliers, then the
   closed-form rigid motion in RANSAC, :mod:`.motion`; with local-map tracking and ``keyframe_pose="tracked"``
   the tracked pose instead), gives it to the map (its observations, new map points) and the back end
   (:mod:`.backend`, whose refined poses and landmarks go back into the map), and k becomes the anchor of the
   frames that follow. Selectors with a latency decide frame k while processing a
   later frame t: the frames k+1..t were tracked against K; they are re-expressed relative to k from their
   own tracked poses (``T_k_f = T_K_k^-1 T_K_f``), so they follow k's refined pose, and the frame records
   for the last ``latency + 1`` frames are kept for that.

Poses. Every frame stores its anchor key-frame and its pose relative to it; a frame's world pose is its
anchor's current estimate times that relative pose (as ORB-SLAM3 saves trajectories), so the final trajectory
reflects the back end's last refinement. The world frame is the body frame of the first frame (stereo) or,
in stereo-inertial mode, the first body position with z up along the measured gravity (yaw 0).

Tracking loss. A frame with fewer than ``min_track_matches`` key-frame points, or a PnP with fewer than
``min_track_inliers`` inliers, is a :class:`TrackingFailure` (stage ``"track"``): its pose is the prediction
(constant velocity, or IMU) and the odometry re-initialises there: the frame becomes a key-frame with reason
``"recovery"`` (with that predicted pose), the anchor of the next frames. A selector's own key-frame history
is not told about it; a late decision for a frame before a recovery key-frame is still reported as a key-frame
but no longer re-anchors. With local-map tracking a failed frame first tries **relocalisation** against the
stored key-frames (:mod:`.relocalisation`: ORB descriptors of each key-frame's map points, PnP); a relocalised
frame keeps its found pose, its matched ids become aliases of the map points, and it is recorded in
``map_stats["relocalisations"]`` instead of a failure. A key-frame whose motion from the previous one cannot be computed (fewer than
``min_keyframe_matches`` common stereo points, or too few rigid inliers) is a failure of stage ``"keyframe"``:
its pose is then its tracked (PnP) pose.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Iterable

import numpy as np

from ..errors import InputError
from ..selectors.base import Selector
from ..stream import discard, drive
from ..tracking.frontend import FrontEndConfig, StereoFrontEnd
from ..types import Decision, FrameObservation, ImuSamples, MapCounts, StereoFrame, StereoRig, Trajectory
from .backend import (ClosedFormBackEnd, ImuModel, KeyframeData, LocalBundleAdjustment, concatenate_imu,
                      gravity_aligned_rotation)
from .config import OdometryConfig
from .covisibility_ba import CovisibilityBundleAdjustment
from .imu_gaps import ImuGaps
from .inertial_covisibility_ba import InertialCovisibilityBundleAdjustment
from .keyframe_culling import CulledKeyframe, cull_keyframes
from .local_tracking import LocalMapTrack, track_local_map
from .map import KeyframeMap
from .relocalisation import KeyframeDescriptors, relocalise
from .motion import essential_inliers, pnp_pose, rigid_motion_ransac

RECOVERY = "recovery"


@dataclass(frozen=True)
class TrackingFailure:
    """A frame the odometry could not localise as usual, and what it did instead.

    ``stage``: ``"track"`` (frame against its key-frame) or ``"keyframe"`` (key-frame to key-frame motion);
    ``recovery``: ``"constant-velocity"``, ``"imu"`` or ``"tracked-pose"``.
    """

    frame_index: int
    t_ns: int
    stage: str
    detail: str
    recovery: str

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class _Frame:
    """What the odometry keeps of a recent frame. Shape: ids ``(K,)``, uv ``(K, 2)``, depth_m ``(K,)``."""

    index: int
    t_ns: int
    ids: np.ndarray
    uv: np.ndarray
    depth_m: np.ndarray
    tracked: np.ndarray | None = None  # (K,) bool map-point inliers (local-map tracking)
    reference: int = -1  # the reference key-frame (local-map tracking)
    image: np.ndarray | None = None  # the rectified left image (relocalisation)


@dataclass(frozen=True)
class OdometryResult:
    """The whole run.

    Attributes:
        t_ns: ``(N,)`` frame times; T_world_body: ``(N, 4, 4)`` every frame's body pose.
        keyframes: one Decision per key-frame in frame order (selector reasons, or ``"recovery"``).
        failures: every tracking failure, in frame order.
        seconds: total time spent in ``front_end``, ``tracking`` (prediction and the frame's pose),
            ``selector`` and ``local_mapping`` (key-frame motion, map insertion and bundle adjustment).
        imu: stereo-inertial only (else empty): ``gaps`` (each ``start_ns``, ``end_ns``, ``seconds``: the IMU
            stream's stretches longer than ``imu_max_gap_s`` without a sample; ``end_ns`` null for one still open
            at the end), ``frames_without_imu`` (frames predicted by constant velocity after the IMU was in use,
            because of a gap) and ``keyframe_pairs_without_imu_factor``.
        map_stats: ``keyframes_inserted``, ``keyframes_culled``, ``keyframes_alive``, ``map_points`` of the
            map at the end, ``map_points_culled`` (recent-point culling) and ``observations_erased`` (the
            bundle adjustment's outliers), ``map_points_refound`` (by projection) and ``relocalisations`` over
            the run.
    """

    t_ns: np.ndarray
    T_world_body: np.ndarray
    keyframes: list[Decision]
    failures: list[TrackingFailure]
    seconds: dict = field(default_factory=dict)
    map_stats: dict = field(default_factory=dict)
    imu: dict = field(default_factory=dict)
    initialisation: dict | None = None  # mono-inertial: when and how the map and the IMU were initialised

    @property
    def frames(self) -> int:
        return len(self.t_ns)

    @property
    def trajectory(self) -> Trajectory:
        return Trajectory.from_poses(self.t_ns, self.T_world_body)

    @property
    def keyframe_trajectory(self) -> Trajectory:
        rows = np.searchsorted(self.t_ns, [d.t_ns for d in self.keyframes])
        return Trajectory.from_poses(self.t_ns[rows], self.T_world_body[rows])

    def ms_per_frame(self) -> dict:
        n = max(self.frames, 1)
        return {key: 1e3 * value / n for key, value in self.seconds.items()}


def _inverse(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


class StereoOdometry:
    """The frame loop of the module docstring.

    Args:
        rig: the stereo rig (cam0 = left).
        selector: any :class:`Selector`; it is reset here.
        config: :class:`OdometryConfig`.
        imu: the IMU model, required in stereo-inertial mode.
        gravity_samples: the first IMU samples, for the gravity direction (stereo-inertial); None uses the
            samples attached to the first frame within ``gravity_init_s`` before it.
        clock: the clock of ``seconds`` (``time.thread_time`` measures this thread's CPU time, which a
            shared machine does not inflate).
        front_end: a front end with ``process(frame, T_world_cam) -> FrameObservation``, ``camera``,
            ``T_cam0_rect`` and ``baseline_m`` (default: a :class:`StereoFrontEnd` of ``rig``).

    Raises:
        InputError: stereo-inertial mode without an IMU model; a selector needing what the front end
            does not give (raised by the selector at the first frame, e.g. the geometric one without normals).
    """

    def __init__(self, rig: StereoRig, selector: Selector, config: OdometryConfig = OdometryConfig(), *,
                 imu: ImuModel | None = None, gravity_samples: ImuSamples | None = None,
                 front_end=None, front_end_config: FrontEndConfig = FrontEndConfig(), clock=time.perf_counter):
        if config.inertial and imu is None:
            raise InputError("odometry mode 'stereo-inertial' needs the IMU (imu0 with its sensor.yaml noise "
                             "densities); this sequence has none")
        self.config = config
        self._clock = clock
        self.selector = selector
        self.relocalises = config.tracking == "local-map" and config.relocalise
        if self.relocalises:  # the key-frames' descriptors need the images
            front_end_config = dataclasses.replace(front_end_config, keep_image=True)
        self.front_end = front_end if front_end is not None else StereoFrontEnd(rig, front_end_config)
        self.descriptors = KeyframeDescriptors()
        self.relocalisations: list[dict] = []
        self.camera = self.front_end.camera
        self.baseline_m = float(self.front_end.baseline_m)
        self.T_body_cam0 = np.asarray(rig.left.T_body_cam, float)
        self.T_body_rect = self.T_body_cam0 @ self.front_end.T_cam0_rect
        self.T_rect_body = _inverse(self.T_body_rect)
        self.imu_model = imu if config.inertial else None
        self.gravity_samples = gravity_samples
        self.map = KeyframeMap(self.camera, self.baseline_m, config.min_depth_m, config.max_depth_m,
                               config.min_covisible, config.distance_range_ratio)
        on_map = config.tracking == "local-map"  # the local-mapping path
        covisibility = config.back_end == "local-ba" and on_map and config.local_ba == "covisibility"
        if covisibility and config.inertial:
            self.back_end = InertialCovisibilityBundleAdjustment(self.map, self.T_body_rect, config, self.imu_model)
        elif covisibility:
            self.back_end = CovisibilityBundleAdjustment(self.map, self.T_body_rect, config)
        elif config.back_end == "local-ba":
            self.back_end = LocalBundleAdjustment(self.camera, self.baseline_m, self.T_body_rect, config,
                                                  self.imu_model)
        else:
            self.back_end = ClosedFormBackEnd()
        self.culls_keyframes = on_map and config.cull_keyframes
        self.rng = np.random.default_rng(config.seed)
        self.selector.reset()
        self._t_ns: list[int] = []
        self._finished = False
        self._row: dict[int, int] = {}  # frame index -> row of the per-frame lists
        self._anchor_of: list[int] = []  # anchor key-frame index of each frame
        self._relative: list[np.ndarray] = []  # T_anchor_body_frame of each frame
        self._keyframe_pose: dict[int, np.ndarray] = {}  # T_world_body of each key-frame
        self._keyframes: dict[int, Decision] = {}
        self._failures: list[TrackingFailure] = []
        self._recent: dict[int, _Frame] = {}
        self._anchor: _Frame | None = None
        self._imu = ImuSamples.empty()  # samples after the anchor's time
        self._local_keyframes: list[int] = []  # the last tracked frame's local key-frames
        self.imu_gaps = ImuGaps(config.imu_max_gap_s)
        self.refound = 0  # map points re-found by projection over the run
        self.seconds = {"front_end": 0.0, "tracking": 0.0, "selector": 0.0, "local_mapping": 0.0}

    # ------------------------------------------------------------------------------------------ the loop

    def run(self, frames: Iterable[StereoFrame], progress: bool = False, total: int | None = None) -> OdometryResult:
        """Every frame through the frame loop (:func:`~keyshot_torch.stream.drive`), then the result."""
        drive(frames, self, each=discard, progress=progress, total=total, desc="odometry")
        return self.result()

    def process(self, frame: StereoFrame) -> list[FrameObservation]:
        """One frame through the loop; returns the observation the selector saw (with the estimated pose)."""
        started = self._clock()
        first = not self._t_ns
        if not first and frame.t_ns <= self._t_ns[-1]:
            raise InputError(f"odometry frame {frame.index}: time {frame.t_ns} ns does not follow the previous "
                             f"frame's {self._t_ns[-1]} ns")
        self._imu = concatenate_imu(self._imu, frame.imu)
        if self.imu_model is not None:
            self.imu_gaps.observe(frame.imu)
        predicted = self._initial_pose(frame) if first else self._predict(frame.t_ns)
        self.seconds["tracking"] += self._clock() - started

        started = self._clock()
        obs = self.front_end.process(frame, predicted[0] @ self.T_body_cam0)
        self.seconds["front_end"] += self._clock() - started

        started = self._clock()
        record = _Frame(obs.index, obs.t_ns, np.asarray(obs.point_ids), np.asarray(obs.uv, float),
                        np.full(obs.num_points, np.nan) if obs.depth_m is None else np.asarray(obs.depth_m, float),
                        image=obs.image if self.relocalises and obs.image is not None and obs.image.ndim == 2 else None)
        self._row[obs.index] = len(self._t_ns)
        self._t_ns.append(int(obs.t_ns))
        self._recent[obs.index] = record
        for old in [i for i in self._recent if i < obs.index - self.selector.latency - 1]:
            del self._recent[old]
        if first:
            self._anchor_of.append(obs.index)
            self._relative.append(np.eye(4))
            self.seconds["tracking"] += self._clock() - started
            started = self._clock()
            self._insert_keyframe(record, predicted[0])
            self.seconds["local_mapping"] += self._clock() - started
        else:
            self._track(record, *predicted)
            self.seconds["tracking"] += self._clock() - started
        T_world_body = self._world_pose(len(self._t_ns) - 1)
        obs = dataclasses.replace(obs, T_world_cam=T_world_body @ self.T_body_rect,
                                  map_counts=self._map_counts(record))

        started = self._clock()
        decisions = self.selector.process(obs)
        self.seconds["selector"] += self._clock() - started
        self._apply(decisions)
        return [obs]

    def finish(self) -> list[FrameObservation]:
        """End of the stream: the selector's last decisions still refine the key-frames (later calls do nothing)."""
        if not self._finished:
            self._finished = True
            started = self._clock()
            decisions = self.selector.finish()
            self.seconds["selector"] += self._clock() - started
            self._apply(decisions)
        return []

    def result(self) -> OdometryResult:
        """Every frame's pose, the key-frames, failures and timings (finishes the stream first)."""
        self.finish()
        poses = np.array([self._world_pose(i) for i in range(len(self._t_ns))]).reshape(-1, 4, 4)
        keyframes = [self._keyframes[i] for i in sorted(self._keyframes)]
        stats = {"keyframes_inserted": self.map.inserted, "keyframes_culled": self.map.culled,
                 "keyframes_alive": len(self.map.keyframes), "map_points": len(self.map),
                 "map_points_culled": self.map.points_culled, "observations_erased": self.map.observations_erased,
                 "map_points_refound": self.refound, "relocalisations": len(self.relocalisations)}
        imu = {}
        if self.imu_model is not None:
            pairs = getattr(self.back_end, "pairs_without_imu", set())
            imu = self.imu_gaps.summary(self._t_ns[-1] if self._t_ns else None, len(pairs))
        return OdometryResult(np.array(self._t_ns, np.int64), poses, keyframes, list(self._failures),
                              dict(self.seconds), stats, imu)

    # ------------------------------------------------------------------------------------------ poses

    def _world_pose(self, row: int) -> np.ndarray:
        return self._keyframe_pose[self._anchor_of[row]] @ self._relative[row]

    def _initial_pose(self, frame: StereoFrame) -> tuple[np.ndarray, str]:
        T = np.eye(4)
        if self.imu_model is not None:
            samples = self.gravity_samples
            if samples is None or len(samples) == 0:
                samples = frame.imu.between(frame.t_ns - int(self.config.gravity_init_s * 1e9), frame.t_ns)
            if len(samples) == 0:
                raise InputError(f"odometry frame {frame.index}: no IMU sample to initialise gravity")
            T[:3, :3] = gravity_aligned_rotation(samples.accel_m_s2, self.imu_model.T_body_imu[:3, :3])
        return T, "initial"

    def _predict(self, t_ns: int) -> tuple[np.ndarray, str]:
        """The pose guess of a new frame: IMU propagation when available, else constant velocity."""
        if self.imu_model is not None:  # stereo-inertial: the back end predicts by the IMU
            T = self.back_end.predict(self._imu, t_ns)
            self.imu_gaps.predicted(T is not None)
            if T is not None:
                return T, "imu"
        last = self._world_pose(len(self._t_ns) - 1)
        if len(self._t_ns) < 2:
            return last, "constant-velocity"
        before = self._world_pose(len(self._t_ns) - 2)
        return last @ (_inverse(before) @ last), "constant-velocity"

    # ------------------------------------------------------------------------------------------ tracking

    def _points(self, record: _Frame) -> tuple[np.ndarray, np.ndarray]:
        """Ids and rectified-camera 3D points of the record's stereo points within the depth range."""
        z = record.depth_m
        ok = np.isfinite(z) & (z >= self.config.min_depth_m) & (z <= self.config.max_depth_m)
        c = self.camera
        uv, z = record.uv[ok], z[ok]
        xyz = np.column_stack([(uv[:, 0] - c.cx) * z / c.fx, (uv[:, 1] - c.cy) * z / c.fy, z])
        return record.ids[ok], xyz

    def _map_counts(self, record: _Frame) -> MapCounts | None:
        """The map's counts for a frame tracked on the local map (None with last-keyframe tracking)."""
        if record.tracked is None:
            return None
        reference = self.map.keyframes.get(record.reference)
        if reference is None:
            return MapCounts(len(self.map.keyframes), -1, record.tracked, np.zeros(0, np.int64))
        ids = np.fromiter(reference.point_ids, np.int64, len(reference.point_ids))
        return MapCounts(len(self.map.keyframes), reference.index, record.tracked, self.map.observation_counts(ids))

    def _track(self, record: _Frame, predicted: np.ndarray, how: str) -> None:
        """Pose of a new frame relative to the anchor; on failure the prediction and a recovery anchor."""
        if self.config.tracking == "local-map":
            self._track_local_map(record, predicted, how)
            return
        cfg, anchor = self.config, self._anchor
        ids, xyz = self._points(anchor)
        _, rows_anchor, rows_frame = np.intersect1d(ids, record.ids, assume_unique=True, return_indices=True)
        detail = None
        if len(rows_anchor) < cfg.min_track_matches:
            detail = (f"{len(rows_anchor)} points of key-frame {anchor.index} with depth tracked "
                      f"(need {cfg.min_track_matches})")
        else:
            pnp = pnp_pose(xyz[rows_anchor], record.uv[rows_frame], self.camera.K, cfg.pnp_reprojection_px,
                           cfg.pnp_iterations, cfg.ransac_confidence, cfg.min_track_inliers)
            if pnp is None:
                detail = (f"PnP against key-frame {anchor.index} found fewer than {cfg.min_track_inliers} "
                          f"inliers among {len(rows_anchor)} matches")
        if detail is None:
            T_anchor_frame = self.T_body_rect @ _inverse(pnp.T_cam_ref) @ self.T_rect_body
            self._anchor_of.append(anchor.index)
            self._relative.append(T_anchor_frame)
            return
        self._recover(record, predicted, how, detail)

    def _track_local_map(self, record: _Frame, predicted: np.ndarray, how: str) -> None:
        """Local-map tracking (:func:`~.local_tracking.track_local_map`), pose kept relative to the anchor."""
        track = track_local_map(self.map, record.ids, record.uv, record.depth_m, predicted @ self.T_body_rect,
                                self.config, self._local_keyframes)
        if isinstance(track, LocalMapTrack):
            self._local_keyframes = track.local_keyframes
            self.refound += track.refound
            record.tracked, record.reference = track.tracked, track.reference
            T_world_rect = track.T_world_rect
        else:
            T_world_rect = self._relocalise(record, track)
            if T_world_rect is None:
                record.tracked = np.zeros(len(record.ids), bool)
                self._recover(record, predicted, how, track)
                return
        T_world_body = T_world_rect @ self.T_rect_body
        self._anchor_of.append(self._anchor.index)
        self._relative.append(_inverse(self._keyframe_pose[self._anchor.index]) @ T_world_body)

    def _relocalise(self, record: _Frame, why: str) -> np.ndarray | None:
        """After a local-map tracking failure: the frame's ``T_world_rect`` found against the stored key-frames
        (:mod:`.relocalisation`), its matched ids aliased to their map points, or None."""
        if not self.relocalises or record.image is None:
            return None
        found = relocalise(self.map, self.descriptors, record.image, record.uv, self.config)
        if found is None:
            return None
        for row, pid in zip(found.rows.tolist(), found.point_ids.tolist()):
            track_id = int(record.ids[row])
            if track_id != pid and track_id not in self.map.points and track_id not in self.map.aliases:
                self.map.alias(track_id, pid)
        record.tracked = np.zeros(len(record.ids), bool)
        record.tracked[found.rows] = True
        record.reference = found.keyframe
        self._local_keyframes = [found.keyframe] + self.map.best_covisible(found.keyframe, self.config.local_neighbours)
        self.relocalisations.append({"frame_index": record.index, "keyframe": found.keyframe,
                                     "inliers": len(found.rows), "after": why})
        return _inverse(found.T_rect_world)

    def _recover(self, record: _Frame, predicted: np.ndarray, how: str, detail: str) -> None:
        """A tracking failure: the frame becomes a recovery key-frame at the predicted pose."""
        self._failures.append(TrackingFailure(record.index, record.t_ns, "track", detail, how))
        self._anchor_of.append(record.index)
        self._relative.append(np.eye(4))
        self._keyframes[record.index] = Decision(record.index, record.t_ns, True, RECOVERY)
        started = self._clock()
        self._insert_keyframe(record, predicted)
        self.seconds["local_mapping"] += self._clock() - started
        self.seconds["tracking"] -= self._clock() - started

    def _keyframe_motion(self, anchor: _Frame, record: _Frame) -> tuple[np.ndarray | None, str]:
        """``T_anchor_body_k`` from the stereo points of both key-frames, or None and why not."""
        cfg, c = self.config, self.camera
        ids_a, xyz_a = self._points(anchor)
        ids_k, xyz_k = self._points(record)
        _, rows_a, rows_k = np.intersect1d(ids_a, ids_k, assume_unique=True, return_indices=True)
        if len(rows_a) < cfg.min_keyframe_matches:
            return None, (f"{len(rows_a)} stereo points shared with key-frame {anchor.index} "
                          f"(need {cfg.min_keyframe_matches})")
        xyz_a, xyz_k = xyz_a[rows_a], xyz_k[rows_k]
        normalise = lambda p: np.column_stack([p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]])
        inliers = essential_inliers(normalise(xyz_a), normalise(xyz_k), cfg.essential_threshold_px / c.fx,
                                    cfg.ransac_confidence)
        if inliers.sum() < cfg.min_keyframe_inliers:  # no usable epipolar model: let the rigid RANSAC decide
            inliers = np.ones(len(xyz_a), bool)
        xyz_a, xyz_k = xyz_a[inliers], xyz_k[inliers]
        sigma_px = cfg.disparity_sigma_px / (c.fx * self.baseline_m)
        sigma = np.hypot(xyz_a[:, 2] ** 2, xyz_k[:, 2] ** 2) * sigma_px
        tolerance = np.maximum(cfg.rigid_min_tolerance_m, cfg.rigid_sigmas * sigma)
        motion = rigid_motion_ransac(xyz_k, xyz_a, tolerance, self.rng, cfg.rigid_iterations,
                                     cfg.ransac_confidence, cfg.min_keyframe_inliers)
        if motion is None:
            return None, (f"rigid motion from key-frame {anchor.index}: fewer than {cfg.min_keyframe_inliers} "
                          f"inliers among {len(xyz_a)} points")
        return self.T_body_rect @ motion.matrix @ self.T_rect_body, ""

    # ------------------------------------------------------------------------------------------ key-frames

    def _apply(self, decisions: list[Decision]) -> None:
        started = self._clock()
        for decision in decisions:
            if decision.is_keyframe:
                self._on_keyframe(decision)
        self.seconds["local_mapping"] += self._clock() - started

    def _on_keyframe(self, decision: Decision) -> None:
        k = decision.index
        known = self._keyframes.get(k)
        self._keyframes[k] = decision if known is None or known.reason == RECOVERY else known
        if k <= self._anchor.index:
            return  # the anchor itself (the first frame), or a frame before a recovery key-frame
        record = self._recent.get(k)
        if record is None:
            raise RuntimeError(f"selector {self.selector.name} decided frame {k} later than its declared latency "
                               f"{self.selector.latency}")
        row_k = self._row[k]
        T_anchor_k_tracked = self._relative[row_k]
        if self.config.tracking == "local-map" and self.config.keyframe_pose == "tracked":
            T_anchor_k = T_anchor_k_tracked
        else:
            T_anchor_k, detail = self._keyframe_motion(self._anchor, record)
            if T_anchor_k is None:
                self._failures.append(TrackingFailure(k, record.t_ns, "keyframe", detail, "tracked-pose"))
                T_anchor_k = T_anchor_k_tracked
        guess = self._keyframe_pose[self._anchor.index] @ T_anchor_k
        # Frames after k, tracked against the old anchor, follow k from now on.
        for row in range(row_k + 1, len(self._t_ns)):
            if self._anchor_of[row] == self._anchor.index:
                self._relative[row] = _inverse(T_anchor_k_tracked) @ self._relative[row]
                self._anchor_of[row] = k
        self._anchor_of[row_k], self._relative[row_k] = k, np.eye(4)
        self._insert_keyframe(record, guess)

    def _insert_keyframe(self, record: _Frame, T_world_body: np.ndarray) -> None:
        """Make ``record`` the anchor and hand it to the back end."""
        previous_t = self._anchor.t_ns if self._anchor is not None else record.t_ns - 1
        with np.errstate(divide="ignore", invalid="ignore"):
            disparity = self.camera.fx * self.baseline_m / record.depth_m
        keyframe = KeyframeData(record.index, record.t_ns, np.array(T_world_body, float), record.ids, record.uv,
                                disparity, imu=self._imu.between(previous_t, record.t_ns))
        self._keyframe_pose[record.index] = keyframe.T_world_body
        self.map.add_keyframe(record.index, record.t_ns, keyframe.T_world_body @ self.T_body_rect, record.ids,
                              record.uv, disparity, record.tracked)
        if self.relocalises and record.image is not None:
            self.descriptors.add(record.index, record.image, self.map.resolve(record.ids), record.uv)
        if self.config.tracking == "local-map" and self.config.cull_map_points:
            self.map.cull_recent_points(self.config.min_found_ratio, self.config.max_cull_observations)
        for index, T in self.back_end.add_keyframe(keyframe).items():
            self._keyframe_pose[index] = T
            if index in self.map.keyframes:
                self.map.set_pose(index, T @ self.T_body_rect)
        self.map.set_positions(getattr(self.back_end, "landmarks", {}))
        self._anchor = record
        self._imu = self._imu.between(record.t_ns, np.iinfo(np.int64).max)
        if self.culls_keyframes:
            self._cull_keyframes(record.index)

    @property
    def imu_initialised(self) -> bool:
        """Stereo-inertial: ORB-SLAM3's initialisation point reached (``imu_init_keyframes`` key-frames
        inserted, ``imu_init_s`` since the first key-frame) and the back end has estimated the IMU state."""
        if self.imu_model is None or not self._keyframe_pose or not getattr(self.back_end, "optimisations", 0):
            return False
        span_s = (self._anchor.t_ns - self._t_ns[0]) * 1e-9 if self._anchor is not None else 0.0
        return self.map.inserted >= self.config.imu_init_keyframes and span_s >= self.config.imu_init_s

    def _cull_keyframes(self, current: int) -> list[CulledKeyframe]:
        """``KeyFrameCulling`` (:mod:`.keyframe_culling`) around the new key-frame; the frames anchored on a
        culled key-frame are re-anchored on its neighbour with their world poses unchanged."""
        cfg = self.config
        first = min(self._keyframe_pose)
        max_gap_ns = old_gap_ns = None
        if cfg.inertial:
            max_gap_ns = int(cfg.cull_inertial_gap_s * 1e9)
            if self.imu_initialised:
                old_gap_ns = int(cfg.cull_old_gap_s * 1e9)
        culled = cull_keyframes(self.map, current, {first, current}, cfg.cull_redundant_ratio,
                                cfg.cull_min_observers, cfg.cull_close_baselines * self.baseline_m, max_gap_ns,
                                old_gap_ns, cfg.cull_recent_keyframes, cfg.cull_recent_keyframes)
        for item in culled:
            self.back_end.remove_keyframe(item.index)
            self.descriptors.remove(item.index)
            # The exact matrix inverse (not the rigid one): W = T_neighbour (T_neighbour^-1 W) to rounding, even
            # for rotations a few 1e-12 off orthonormal, so repeated re-anchoring does not accumulate error.
            T_neighbour_world = np.linalg.inv(self._keyframe_pose[item.neighbour])
            T_world_culled = self._keyframe_pose[item.index]
            for row, anchor in enumerate(self._anchor_of):
                if anchor == item.index:
                    self._anchor_of[row] = item.neighbour
                    self._relative[row] = T_neighbour_world @ (T_world_culled @ self._relative[row])
            del self._keyframe_pose[item.index]
        return culled
