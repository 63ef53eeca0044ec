"""Key-frame poses and the integration of every key-frame's dense points into one voxel map.

Pose rules (``keyshot reconstruct``): a key-frame takes the pose within ``pose_tolerance_ns`` of its time, else the
interpolation (linear position, geodesic rotation) of the two poses around it when they are at most
``max_pose_gap_ns`` apart; key-frames without either are an error that names them.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Literal

import numpy as np

from ..errors import InputError
from ..geometry import interpolate_pose
from ..sources.calibration import StereoRectifier
from ..sources.euroc import EurocSequence
from ..sources.trajectory_io import read_trajectory
from ..stream import drive
from ..types import Trajectory
from .config import ReconstructionConfig
from .dense import compute_disparity, points_from_disparity
from .voxel import VoxelMap

TumFrame = Literal["body", "cam0"]
TUM_FRAMES = ("body", "cam0")
"""The frames a TUM pose file may describe: the body (``T_world_body``) or cam0 (``T_world_cam0``)."""
DEFAULT_TUM_FRAME: TumFrame = "body"


def poses_at(trajectory: Trajectory, t_ns: np.ndarray, tolerance_ns: int,
             max_gap_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Poses of ``trajectory`` at times ``t_ns`` (rules of the module docstring) and which were found.

    Shape: ``t_ns`` ``(K,)`` -> poses ``(K, 4, 4)`` (identity where not found), found ``(K,)`` bool.
    """
    t_ns = np.asarray(t_ns, np.int64)
    poses = np.tile(np.eye(4), (len(t_ns), 1, 1))
    found = np.zeros(len(t_ns), bool)
    if len(trajectory) == 0:
        return poses, found
    all_poses = trajectory.poses
    times = trajectory.t_ns
    for k, t in enumerate(t_ns.tolist()):
        j = int(np.searchsorted(times, t))
        near = [i for i in (j - 1, j) if 0 <= i < len(times)]
        best = min(near, key=lambda i: abs(int(times[i]) - t))
        if abs(int(times[best]) - t) <= tolerance_ns:
            poses[k], found[k] = all_poses[best], True
        elif 0 < j < len(times) and int(times[j]) - int(times[j - 1]) <= max_gap_ns:
            f = (t - int(times[j - 1])) / (int(times[j]) - int(times[j - 1]))
            poses[k], found[k] = interpolate_pose(all_poses[j - 1], all_poses[j], f), True
    return poses, found


def keyframe_poses(sequence: EurocSequence, keyframes: list[tuple[int, int]], poses_tum, ground_truth: bool,
                    tum_frame: TumFrame, config: ReconstructionConfig, T_body_rect: np.ndarray
                    ) -> tuple[np.ndarray, str]:
    """``T_world_rect`` ``(K, 4, 4)`` of the key-frames and a description of where the poses came from."""
    if poses_tum is not None and ground_truth:
        raise InputError("poses: give either a TUM pose file or ground_truth, not both")
    if poses_tum is not None:
        if tum_frame not in TUM_FRAMES:
            raise InputError(f"tum_frame: expected {' or '.join(map(repr, TUM_FRAMES))}, got {tum_frame!r}")
        source, trajectory = Path(poses_tum), read_trajectory(poses_tum, format="tum")
        T_cam0_rect = np.linalg.inv(sequence.cam0.T_body_cam) @ T_body_rect
        T_frame_rect = T_body_rect if tum_frame == "body" else T_cam0_rect
        description = f"tum ({tum_frame}): {source}"
    else:
        if sequence.groundtruth is None:
            raise InputError(f"{sequence.mav0}: no ground truth (state_groundtruth_estimate0); give the "
                             "key-frame poses as a TUM file")
        source, trajectory = sequence.mav0 / "state_groundtruth_estimate0", sequence.groundtruth
        T_frame_rect, description = T_body_rect, "groundtruth"
    t_ns = np.array([t for _, t in keyframes], np.int64)
    poses, found = poses_at(trajectory, t_ns, config.pose_tolerance_ns, config.max_pose_gap_ns)
    if not found.all():
        missing = [keyframes[k] for k in np.flatnonzero(~found)]
        listed = ", ".join(f"frame {i} (t_ns {t})" for i, t in missing[:5]) + (" ..." if len(missing) > 5 else "")
        span = f"{int(trajectory.t_ns[0])}..{int(trajectory.t_ns[-1])}" if len(trajectory) else "nothing"
        raise InputError(f"{source}: no pose for {len(missing)} of {len(keyframes)} key-frames (none within "
                         f"{config.pose_tolerance_ns} ns, nor two around at most {config.max_pose_gap_ns} ns "
                         f"apart; the poses span t_ns {span}): {listed}")
    return poses @ T_frame_rect, description


def open_stereo(sequence_path) -> EurocSequence:
    sequence = EurocSequence(sequence_path)
    if sequence.rig is None:
        raise InputError(f"{sequence.mav0}: no cam1 (right camera); dense reconstruction needs a stereo sequence")
    return sequence


class KeyframeIntegration:
    """A stage of the frame loop over key-frames: each ``((frame_index, t_ns), T_world_rect)`` read, rectified,
    matched and merged into :attr:`voxel_map` (outputs none); :meth:`summary` after the stream."""

    latency = 0

    def __init__(self, seq: EurocSequence, rectifier: StereoRectifier, config: ReconstructionConfig):
        self.seq, self.rectifier, self.config = seq, rectifier, config
        self.voxel_map = VoxelMap(rectifier.rectified.left, config.voxel)
        self.timings = dict.fromkeys(("read_rectify", "disparity", "points", "merge"), 0.0)
        self.used: list[dict] = []
        self.skipped: list[dict] = []
        self.camera_xyz: list[np.ndarray] = []
        self.number = 0

    def _timed(self, step, function, *args):
        clock = time.perf_counter()
        result = function(*args)
        self.timings[step] += time.perf_counter() - clock
        return result

    def process(self, keyframe: tuple[tuple[int, int], np.ndarray]) -> list:
        (index, t_ns), pose = keyframe
        seq, config, camera = self.seq, self.config, self.rectifier.rectified.left
        partner = seq.stereo_partner(index)
        if partner is None:
            self.skipped.append({"frame_index": index, "t_ns": t_ns, "reason": "no right image"})
        else:
            left, right = self._timed("read_rectify", lambda: self.rectifier.rectify(
                seq.image("cam0", index, gray=False), seq.image("cam1", partner, gray=False)))
            disparity = self._timed("disparity", compute_disparity, left, right, config.dense)
            points = self._timed("points", points_from_disparity, disparity, camera, self.rectifier.baseline_m,
                                 left, config.dense)
            stats = self._timed("merge", self.voxel_map.integrate, points, pose, self.number)
            self.used.append({"frame_index": index, "t_ns": t_ns,
                              "disparity_valid_fraction": float(np.isfinite(disparity).mean()), **stats.to_dict()})
            self.camera_xyz.append(pose[:3, 3])
        self.number += 1
        return []

    def finish(self) -> list:
        return []

    def summary(self) -> dict:
        return {"voxel_map": self.voxel_map, "keyframes": self.used, "skipped": self.skipped,
                "camera_xyz": np.array(self.camera_xyz).reshape(-1, 3), "timings_s": self.timings}


def integrate_keyframes(seq: EurocSequence, rectifier: StereoRectifier, keyframes: list[tuple[int, int]],
                        T_world_rect: np.ndarray, config: ReconstructionConfig, progress: bool = True) -> dict:
    """Dense points of every key-frame merged into one :class:`VoxelMap`, through the frame loop.

    Returns:
        ``voxel_map``, ``keyframes`` (per used key-frame: its frame, the share of pixels with a disparity
        and the :class:`IntegrationStats`), ``skipped`` (key-frames without a right image),
        ``camera_xyz`` ``(K, 3)`` and ``timings_s``.
    """
    integration = KeyframeIntegration(seq, rectifier, config)
    drive(list(zip(keyframes, T_world_rect)), integration, progress=progress, desc="reconstruct", unit="key-frame")
    return integration.summary()
