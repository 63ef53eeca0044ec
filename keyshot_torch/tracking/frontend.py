"""The stereo tracking front end: rectified stereo pairs in, :class:`FrameObservation` per frame out.

Per frame: rectify the pair, track the left corners from the previous frame and top them up
(:mod:`.features`), match them in the right image and triangulate (:mod:`.stereo`), fit normals
(:mod:`.normals`), and fuse positions and normals into the map (:mod:`.mappoints`).

Frames. Everything the front end reports is in the **rectified left camera** ("rect"), an ideal pinhole
(:attr:`StereoFrontEnd.camera`) rotated from cam0 by the rectifying rotation: ``uv`` are pixels of the
rectified left image (``image_size`` is its size), ``depth_m`` is z in that frame, and the reported
``T_world_cam`` is ``T_world_rect = T_world_cam0 @ T_cam0_rect`` (:attr:`StereoFrontEnd.T_cam0_rect`; both
share the camera centre). For an ideal rig (the synthetic one) rect is cam0 up to a resampling.

Poses. The front end does not estimate motion. ``process(frame, T_world_cam)`` takes the cam0 pose
``T_world_cam0`` when one is known (ground truth, odometry); positions and normals are then in that world
frame, fused as running means over the frames (:mod:`.mappoints`). Without a pose the front end assumes
the camera stands still at ``T_world_cam0 = I``: positions and normals are in the cam0 frame (of the first
frame, which is every frame's), meaningful only for a static camera, and the reported ``T_world_cam`` is
None (the pose is unknown). Do not mix frames with and without poses in one run.

Degenerate input. A frame without a right image is tracked only: its ``depth_m`` is all NaN and nothing is
fused for it. A blank image gives an observation with zero points.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator, Literal

import cv2
import numpy as np

from ..errors import InputError, ShapeError
from ..geometry import interpolate_pose
from ..sources.calibration import StereoRectifier
from ..sources.euroc import GROUNDTRUTH_DIR, EurocSequence
from ..types import FrameObservation, StereoFrame, StereoRig
from .corners import FeatureConfig, FeatureTracker, check_gray
from .mappoints import MapPoints
from .normals import NormalConfig, estimate_normals
from .stereo import StereoConfig, backproject, depth_from_disparity, match_stereo


@dataclass(frozen=True)
class FrontEndConfig:
    """Every setting of the stereo front end; ``keep_image`` attaches the rectified left image."""

    features: FeatureConfig = FeatureConfig()
    stereo: StereoConfig = StereoConfig()
    normals: NormalConfig = NormalConfig()
    max_unseen_frames: int = 20
    keep_image: bool = False
    groundtruth_tolerance_ns: int = 10_000_000


class StereoFrontEnd:
    """Streams stereo frames of one rig into observations (frames and poses: see the module docstring).

    Attributes:
        rectifier: the :class:`StereoRectifier` of ``rig``; camera: the rectified left pinhole;
        T_cam0_rect: ``(4, 4)`` rectified left camera -> cam0; baseline_m; tracker; map.
    """

    def __init__(self, rig: StereoRig, config: FrontEndConfig = FrontEndConfig()):
        if not isinstance(rig, StereoRig):
            raise InputError(f"StereoFrontEnd: expected a StereoRig, got {type(rig).__name__}")
        self.config = config
        self.rig = rig
        self.rectifier = StereoRectifier(rig)
        self.camera = self.rectifier.rectified.left
        self.baseline_m = self.rectifier.baseline_m
        self.T_cam0_rect = np.eye(4)
        self.T_cam0_rect[:3, :3] = self.rectifier.R_left.T
        size = (rig.left.width, rig.left.height)
        self._maps = [cv2.initUndistortRectifyMap(cam.K, np.array(cam.distortion, float), R, P, size, cv2.CV_16SC2)
                      for cam, R, P in ((rig.left, self.rectifier.R_left, self.rectifier.P_left),
                                        (rig.right, self.rectifier.R_right, self.rectifier.P_right))]
        self.tracker = FeatureTracker(config.features)
        self.reset()

    def reset(self) -> None:
        """Start a new stream: no tracked points and an empty map (ids keep increasing)."""
        self.tracker.reset()
        self.map = MapPoints(self.config.max_unseen_frames)
        self._disparity_ids = np.zeros(0, np.int64)
        self._disparity = np.zeros(0)

    def _rectify(self, image: np.ndarray, which: int, name: str) -> np.ndarray:
        camera = self.rig.left if which == 0 else self.rig.right
        gray = check_gray(image, name)
        if gray.shape != (camera.height, camera.width):
            raise ShapeError(f"{name}: expected an image of {camera.height}x{camera.width} (H x W), got {gray.shape}")
        map1, map2 = self._maps[which]
        return cv2.remap(gray, map1, map2, cv2.INTER_LINEAR)

    def _previous_disparity(self, ids: np.ndarray) -> np.ndarray:
        """Last frame's disparity of each id (NaN where it had none); both id arrays are sorted."""
        if len(self._disparity_ids) == 0:
            return np.full(len(ids), np.nan)
        rows = np.minimum(np.searchsorted(self._disparity_ids, ids), len(self._disparity_ids) - 1)
        return np.where(self._disparity_ids[rows] == ids, self._disparity[rows], np.nan)

    def process(self, frame: StereoFrame, T_world_cam: np.ndarray | None = None) -> FrameObservation:
        """One frame -> its observation. ``T_world_cam``: the cam0 pose ``(4, 4)``, or None (static camera)."""
        if T_world_cam is not None:
            T_world_cam = np.asarray(T_world_cam, float)
            if T_world_cam.shape != (4, 4) or not np.all(np.isfinite(T_world_cam)):
                raise ShapeError(f"StereoFrontEnd.process frame {frame.index}: T_world_cam must be a finite "
                                 f"(4, 4) pose, got shape {T_world_cam.shape}")
        left = self._rectify(frame.left, 0, f"frame {frame.index} left")
        ids, uv = self.tracker.track(left)
        ids, uv = ids.copy(), uv.astype(float)
        disparity = np.full(len(ids), np.nan)
        if frame.right is not None and len(ids):
            right = self._rectify(frame.right, 1, f"frame {frame.index} right")
            disparity = match_stereo(left, right, uv, self.config.stereo,
                                     guess_disparity=self._previous_disparity(ids))
        self._disparity_ids, self._disparity = ids, disparity
        depth = depth_from_disparity(disparity, self.camera.fx, self.baseline_m)
        points_rect = backproject(uv, depth, self.camera)
        normals_rect = estimate_normals(uv, points_rect, self.config.normals)

        T_world_rect = (np.eye(4) if T_world_cam is None else T_world_cam) @ self.T_cam0_rect
        R, t = T_world_rect[:3, :3], T_world_rect[:3, 3]
        self.map.update(frame.index, ids, points_rect @ R.T + t, normals_rect @ R.T)
        self.map.cull(frame.index)
        return FrameObservation(
            index=frame.index, t_ns=int(frame.t_ns), image_size=(self.camera.width, self.camera.height),
            point_ids=ids, uv=uv, positions_xyz=self.map.positions(ids), normals_xyz=self.map.normals(ids),
            depth_m=depth, T_world_cam=None if T_world_cam is None else T_world_rect, imu=frame.imu,
            baseline_m=self.baseline_m, image=left if self.config.keep_image else None)


def interpolate_poses(t_ns: np.ndarray, poses: np.ndarray, query_ns: np.ndarray,
                      tolerance_ns: int) -> np.ndarray:
    """Poses at ``query_ns``: translation linear and rotation geodesic between the bracketing samples.

    A query more than ``tolerance_ns`` before the first or after the last sample raises InputError.
    Shape: t_ns ``(N,)``, poses ``(N, 4, 4)``, query_ns ``(M,)`` -> ``(M, 4, 4)``.
    """
    t_ns = np.asarray(t_ns, np.int64)
    query_ns = np.asarray(query_ns, np.int64)
    if len(t_ns) == 0:
        raise InputError("ground truth is empty; it has no pose for the frames")
    outside = np.flatnonzero((query_ns < t_ns[0] - tolerance_ns) | (query_ns > t_ns[-1] + tolerance_ns))
    if len(outside):
        raise InputError(f"ground truth spans {t_ns[0]}..{t_ns[-1]} ns; time {query_ns[outside[0]]} ns is "
                         f"outside it (tolerance {tolerance_ns} ns)")
    hi = np.clip(np.searchsorted(t_ns, query_ns), 0, len(t_ns) - 1)
    lo = np.maximum(hi - 1, 0)
    span = t_ns[hi] - t_ns[lo]
    fractions = np.where(span > 0, np.clip((query_ns - t_ns[lo]) / np.maximum(span, 1), 0.0, 1.0), 0.0)
    poses = np.asarray(poses, float)
    return interpolate_pose(poses[lo], poses[hi], fractions)


def groundtruth_cam0_poses(sequence: EurocSequence, indices: np.ndarray | None = None,
                           tolerance_ns: int = FrontEndConfig.groundtruth_tolerance_ns) -> np.ndarray:
    """``T_world_cam0`` at cam0 frames ``indices`` (default all): the ground-truth body pose, interpolated at
    the frame time, times ``T_body_cam0``. A frame outside the ground truth's span raises InputError.

    Shape: indices ``(M,)`` -> ``(M, 4, 4)``.
    """
    gt = sequence.groundtruth
    if gt is None or len(gt) == 0:
        raise InputError(f"{sequence.mav0}: poses='groundtruth' needs {sequence.mav0}/{GROUNDTRUTH_DIR}")
    t_ns = sequence.cam0_t_ns if indices is None else sequence.cam0_t_ns[np.asarray(indices, int)]
    try:
        T_world_body = interpolate_poses(gt.t_ns, gt.poses, t_ns, tolerance_ns)
    except InputError as exc:
        raise InputError(f"{sequence.mav0}: no ground-truth pose for a cam0 frame: {exc}") from None
    return T_world_body @ sequence.cam0.T_body_cam


def stereo_observations(sequence: EurocSequence, config: FrontEndConfig = FrontEndConfig(),
                        poses: Literal["groundtruth"] | None = None, start: int = 0,
                        stop: int | None = None) -> Iterator[FrameObservation]:
    """Run a :class:`StereoFrontEnd` over ``sequence.stereo_frames(start, stop)``.

    ``poses="groundtruth"`` passes the ground-truth cam0 pose of each frame (world positions; every frame
    in the range must lie in the ground truth's span); None runs without poses (static-camera assumption,
    see the module docstring). A frame whose right image is missing is tracked only (NaN depths).
    """
    if sequence.rig is None:
        raise InputError(f"{sequence.mav0}: the stereo front end needs cam0 and cam1")
    if poses not in (None, "groundtruth"):
        raise InputError(f"stereo_observations poses: expected 'groundtruth' or None, got {poses!r}")
    front_end = StereoFrontEnd(sequence.rig, config)
    indices = range(start, len(sequence) if stop is None else min(stop, len(sequence)))
    T_world_cam0 = None
    if poses == "groundtruth" and len(indices):
        T_world_cam0 = groundtruth_cam0_poses(sequence, np.asarray(indices), config.groundtruth_tolerance_ns)
    for frame in sequence.stereo_frames(start, stop, gray=True):
        yield front_end.process(frame, None if T_world_cam0 is None else T_world_cam0[frame.index - start])
