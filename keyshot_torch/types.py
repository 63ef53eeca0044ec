"""Core value types shared by every stage.

Conventions (docs/architecture.md): time is ``t_ns`` int64 nanoseconds; ``T_a_b`` is the 4x4 that maps
coordinates in frame b into frame a; quaternions are named by their order (``quat_wxyz``); images at the
I/O edge are numpy uint8 ``(H, W)`` or ``(H, W, 3)`` (RGB), torch images are ``(B, C, H, W)`` in [0, 1].
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import ShapeError


def _check_array(name: str, value: np.ndarray, shape: tuple, dtype=None) -> None:
    """Raise ShapeError unless ``value`` matches ``shape`` (``-1`` is a free axis)."""
    if not isinstance(value, np.ndarray):
        raise ShapeError(f"{name}: expected a numpy array, got {type(value).__name__}")
    if value.ndim != len(shape) or any(s != -1 and s != v for s, v in zip(shape, value.shape)):
        raise ShapeError(f"{name}: expected shape {shape}, got {value.shape}")
    if dtype is not None and value.dtype != dtype:
        raise ShapeError(f"{name}: expected dtype {np.dtype(dtype)}, got {value.dtype}")


@dataclass(frozen=True)
class Camera:
    """A pinhole camera with optional radial-tangential distortion.

    Attributes:
        width, height: image size in pixels.
        fx, fy, cx, cy: intrinsics in pixels.
        distortion: radial-tangential ``(k1, k2, p1, p2)``; zeros for an ideal pinhole.
        T_body_cam: ``(4, 4)`` camera -> body (EuRoC's ``T_BS`` of the camera).
        rate_hz: nominal frame rate.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    T_body_cam: np.ndarray = field(default_factory=lambda: np.eye(4))
    rate_hz: float = 20.0

    def __post_init__(self):
        _check_array("Camera.T_body_cam", np.asarray(self.T_body_cam), (4, 4))

    @property
    def K(self) -> np.ndarray:
        """``(3, 3)`` intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def is_distorted(self) -> bool:
        return any(abs(c) > 0 for c in self.distortion)


@dataclass(frozen=True)
class StereoRig:
    """Two cameras and their relative pose.

    ``T_left_right`` maps right-camera coordinates into the left camera frame, derived from both
    cameras' ``T_body_cam``.
    """

    left: Camera
    right: Camera

    @property
    def T_left_right(self) -> np.ndarray:
        return np.linalg.inv(self.left.T_body_cam) @ self.right.T_body_cam

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.T_left_right[:3, 3]))


@dataclass(frozen=True)
class ImuSamples:
    """A block of IMU samples in the IMU (sensor) frame.

    Shape:
        t_ns: ``(N,)`` int64; gyro_rad_s: ``(N, 3)`` angular rate; accel_m_s2: ``(N, 3)`` specific force.
    """

    t_ns: np.ndarray
    gyro_rad_s: np.ndarray
    accel_m_s2: np.ndarray

    def __post_init__(self):
        n = len(self.t_ns)
        _check_array("ImuSamples.t_ns", self.t_ns, (n,), np.int64)
        _check_array("ImuSamples.gyro_rad_s", self.gyro_rad_s, (n, 3))
        _check_array("ImuSamples.accel_m_s2", self.accel_m_s2, (n, 3))

    def __len__(self) -> int:
        return len(self.t_ns)

    @staticmethod
    def empty() -> "ImuSamples":
        return ImuSamples(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)))

    def between(self, start_ns: int, end_ns: int) -> "ImuSamples":
        """Samples with ``start_ns < t_ns <= end_ns``."""
        lo, hi = np.searchsorted(self.t_ns, [start_ns, end_ns], side="right")
        return ImuSamples(self.t_ns[lo:hi], self.gyro_rad_s[lo:hi], self.accel_m_s2[lo:hi])


@dataclass(frozen=True)
class Frame:
    """One monocular frame.

    Attributes:
        index: 0-based position in its source.
        t_ns: timestamp.
        image: ``(H, W)`` gray or ``(H, W, 3)`` RGB uint8; None for a frame read without its pixels
            (:func:`~keyshot_torch.sources.open.thinned`).
        imu: IMU samples since the previous frame (empty where the source has none).
    """

    index: int
    t_ns: int
    image: np.ndarray | None
    imu: ImuSamples = field(default_factory=ImuSamples.empty)


@dataclass(frozen=True)
class StereoFrame:
    """A time-matched stereo pair; ``right`` is None where the right image is missing."""

    index: int
    t_ns: int
    left: np.ndarray
    right: np.ndarray | None
    imu: ImuSamples = field(default_factory=ImuSamples.empty)


@dataclass(frozen=True)
class Trajectory:
    """Timestamped poses ``T_world_x`` of some frame x (body or camera).

    Attributes:
        t_s: optional float seconds of the rows as evo reads them from the file they came from (the float of
            a TUM time's text; ``float(ns) / 1e9`` for a EuRoC csv), which trajectory association compares
            so that ties break as in evo; None means ``t_ns / 1e9`` correctly rounded.

    Shape:
        t_ns: ``(N,)`` int64, strictly increasing, except in a trajectory read in file order for evaluation
        (``read_trajectory(order="file")``: repeated and unsorted times, as evo keeps them);
        positions_xyz: ``(N, 3)``; orientations_quat_wxyz: ``(N, 4)`` unit quaternions; t_s: ``(N,)`` float64.
    """

    t_ns: np.ndarray
    positions_xyz: np.ndarray
    orientations_quat_wxyz: np.ndarray
    t_s: np.ndarray | None = None

    def __post_init__(self):
        n = len(self.t_ns)
        _check_array("Trajectory.t_ns", self.t_ns, (n,), np.int64)
        _check_array("Trajectory.positions_xyz", self.positions_xyz, (n, 3))
        _check_array("Trajectory.orientations_quat_wxyz", self.orientations_quat_wxyz, (n, 4))
        if self.t_s is not None:
            _check_array("Trajectory.t_s", self.t_s, (n,), np.float64)

    def __len__(self) -> int:
        return len(self.t_ns)

    @property
    def poses(self) -> np.ndarray:
        """``(N, 4, 4)`` homogeneous poses."""
        from .geometry import poses_from_xyz_quat

        return poses_from_xyz_quat(self.positions_xyz, self.orientations_quat_wxyz)

    @staticmethod
    def from_poses(t_ns: np.ndarray, poses: np.ndarray) -> "Trajectory":
        from .geometry import quat_wxyz_from_matrix

        poses = np.asarray(poses, dtype=float)
        return Trajectory(np.asarray(t_ns, np.int64), poses[:, :3, 3].copy(), quat_wxyz_from_matrix(poses[:, :3, :3]))


@dataclass(frozen=True)
class MapCounts:
    """What a key-frame odometry's map says about one tracked frame (the counts ORB-SLAM3's rules read).

    Attributes:
        keyframes_in_map: key-frames alive in the map.
        reference_index: frame index of the reference key-frame (the one sharing most map points with the
            frame), -1 when there is none.
        tracked: ``(K,)`` bool over the frame's ``point_ids``: the point is a map point and an inlier of the
            frame's pose (ORB-SLAM3's ``mvpMapPoints[i] && !mvbOutlier[i]``).
        reference_observations: ``(R,)`` int64 observation count of each map point of the reference key-frame
            (two per stereo observation, one per monocular one, as ``MapPoint::Observations``).
    """

    keyframes_in_map: int
    reference_index: int
    tracked: np.ndarray
    reference_observations: np.ndarray

    def __post_init__(self):
        _check_array("MapCounts.tracked", self.tracked, (-1,), np.bool_)
        _check_array("MapCounts.reference_observations", self.reference_observations, (-1,), np.int64)

    @property
    def inliers(self) -> int:
        return int(self.tracked.sum())


@dataclass(frozen=True)
class FrameObservation:
    """What a tracking front end saw in one frame: the input of every selector.

    Attributes:
        index, t_ns: the frame.
        image_size: ``(width, height)`` in pixels.
        point_ids: ``(K,)`` int64 persistent ids of the tracked map points.
        uv: ``(K, 2)`` their pixel positions in the observing camera: cam0 for the oracle, the rectified left
            camera for the stereo front end (``T_world_cam``, ``depth_m`` and ``image`` refer to the same camera).
        positions_xyz: ``(K, 3)`` world positions, or None when the front end has no 3D map.
        normals_xyz: ``(K, 3)`` world surface normals (unit), or None when unknown.
        depth_m: ``(K,)`` z-depth in that camera from stereo (NaN where a point has none), or None for mono.
        T_world_cam: ``(4, 4)`` that camera's pose when known (estimate or ground truth), else None.
        imu: IMU samples since the previous frame.
        baseline_m: the stereo baseline (0 for mono), for ORB-SLAM3's close-point rule.
        image: that camera's image when a selector needs appearance (gray or RGB uint8), else None.
        map_counts: the odometry's map counts for this frame (:class:`MapCounts`), None outside an odometry.
    """

    index: int
    t_ns: int
    image_size: tuple[int, int]
    point_ids: np.ndarray
    uv: np.ndarray
    positions_xyz: np.ndarray | None = None
    normals_xyz: np.ndarray | None = None
    depth_m: np.ndarray | None = None
    T_world_cam: np.ndarray | None = None
    imu: ImuSamples = field(default_factory=ImuSamples.empty)
    baseline_m: float = 0.0
    image: np.ndarray | None = None
    map_counts: MapCounts | None = None

    def __post_init__(self):
        k = len(self.point_ids)
        _check_array("FrameObservation.point_ids", self.point_ids, (k,), np.int64)
        _check_array("FrameObservation.uv", self.uv, (k, 2))
        for name, shape in (("positions_xyz", (k, 3)), ("normals_xyz", (k, 3)), ("depth_m", (k,)),
                            ("T_world_cam", (4, 4))):
            value = getattr(self, name)
            if value is not None:
                _check_array(f"FrameObservation.{name}", value, shape)
        if self.map_counts is not None and len(self.map_counts.tracked) != k:
            raise ShapeError(f"FrameObservation.map_counts.tracked: expected shape ({k},), got "
                             f"{self.map_counts.tracked.shape}")

    @property
    def num_points(self) -> int:
        return len(self.point_ids)


@dataclass(frozen=True)
class Decision:
    """A selector's verdict on one frame (possibly emitted later than the frame, see ``Selector.latency``).

    ``reason`` names the criterion that fired (e.g. ``"ind"``, ``"imu"``, ``"orb_c1a"``); None when the frame
    is not a key-frame.
    """

    index: int
    t_ns: int
    is_keyframe: bool
    reason: str | None = None
