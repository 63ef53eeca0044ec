"""Settings of the key-frame stereo(-inertial) odometry (:mod:`.stereo_vo`, :mod:`.backend`, :mod:`.motion`).

The defaults live only here. Distances are metres, image quantities pixels of the rectified left camera.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from ..config import Seed
from ..errors import InputError

Mode = Literal["stereo", "stereo-inertial", "mono-inertial"]
BackEnd = Literal["closed-form", "local-ba"]
Tracking = Literal["last-keyframe", "local-map"]
MODES = ("stereo", "stereo-inertial", "mono-inertial")
BACK_ENDS = ("closed-form", "local-ba")
TRACKINGS = ("last-keyframe", "local-map")


@dataclass(frozen=True)
class OdometryConfig:
    """Every setting of :class:`~keyshot_torch.odometry.stereo_vo.StereoOdometry`.

    Mode and back end: ``mode`` "stereo" (vision only) or "stereo-inertial" (IMU preintegration between
    key-frames; needs ``back_end="local-ba"``); ``back_end`` "closed-form" (key-frame poses chained from the
    3D-3D rigid motions) or "local-ba" (those motions refined by a sliding-window bundle adjustment in gtsam).

    Points: only stereo points with ``min_depth_m <= z <= max_depth_m`` give 3D positions;
    ``disparity_sigma_px`` is the stereo matching noise that sets each point's depth uncertainty
    ``sigma_z = z^2 / (fx b) * disparity_sigma_px``.

    Tracking with ``tracking="last-keyframe"`` (non-key frames, PnP against the last key-frame): a frame needs ``min_track_matches`` key-frame
    points with a 3D position among its tracked points and ``min_track_inliers`` PnP inliers within
    ``pnp_reprojection_px``; ``pnp_iterations`` and ``ransac_confidence`` drive cv2.solvePnPRansac.

    Tracking against the local map (``tracking="local-map"``, the default, :mod:`.local_tracking`; it was as
    accurate or better than "last-keyframe" on held-out synthetic EuRoC-like flights, see the architecture
    notes; "last-keyframe" is the PnP against the last key-frame above, with the selector's own count model;
    the thresholds above apply to both): the local key-frames are those
    sharing map points with the frame plus ``local_neighbours`` best covisible ones each, at most
    ``max_local_keyframes``; key-frames sharing ``min_covisible`` points are covisible; a map point is in view
    within ``[d_min / distance_range_ratio, d_max * distance_range_ratio]`` of the observing distances and
    ``acos(min_view_cos)`` of its viewing direction. The pose refinement runs ``refine_rounds`` rounds of
    ``refine_iterations`` Gauss-Newton steps at ``pixel_sigma``, with the prediction as a prior of
    ``prior_sigma_rad`` and ``prior_sigma_m``; ``refind_by_projection`` re-finds local map points whose track
    was lost by projection (the only unassociated point within ``refind_radius_px``, stereo depth within
    ``refind_depth_ratio``; after every track was lost, only when at least ``refind_lost_min_share`` of the
    points in view are re-found); ``relocalise`` (:mod:`.relocalisation`) tries, on a tracking loss, the stored
    key-frames' ORB descriptors (ratio ``reloc_ratio``, Hamming at most ``reloc_max_hamming``, the best
    ``reloc_max_candidates`` key-frames) and PnP with ``reloc_min_inliers`` inliers before a recovery
    key-frame; ``keyframe_pose`` chooses a new key-frame's pose guess:
    "motion" (the key-frame to key-frame motion below) or "tracked" (its tracked pose). ``cull_map_points``
    runs ORB-SLAM3's recent map-point culling after each key-frame (found ratio below
    ``min_found_ratio``, or at most ``max_cull_observations`` observations two key-frames after creation).
    With local-map tracking in stereo mode and ``back_end="local-ba"``, ``local_ba`` chooses the bundle
    adjustment: "covisibility" (:mod:`.covisibility_ba`, ORB-SLAM3's ``LocalBundleAdjustment``: the new
    key-frame and its ``covisibility_ba_keyframes`` best covisible key-frames with their map points, the other
    key-frames seeing those points held fixed) or "window" (the last ``window_keyframes`` key-frames below).
    In stereo-inertial mode "covisibility" is :mod:`.inertial_covisibility_ba` (ORB-SLAM3's ``LocalInertialBA``:
    the last ``window_keyframes`` key-frames tied by IMU factors, the other key-frames seeing their points held
    fixed). Both covisibility bundle adjustments run an outlier pass (``ba_outlier_pass``): observations above
    chi-square ``ba_outlier_chi2`` after a first optimisation are left out of a second one and erased from the
    map.
    ``cull_keyframes`` (local-map tracking) runs ORB-SLAM3's ``KeyFrameCulling`` after each key-frame
    (:mod:`.keyframe_culling`): a covisible key-frame of the new one, not the first, is removed when at least
    ``cull_redundant_ratio`` of its close map points (depth at most ``cull_close_baselines`` baselines) are seen
    by at least ``cull_min_observers`` other key-frames; in stereo-inertial mode (as ORB-SLAM3) only once the map
    holds more than ``cull_recent_keyframes`` key-frames, never the two newest, and only while its neighbours
    are less than ``cull_inertial_gap_s`` apart, or ``cull_old_gap_s`` for a key-frame older than the newest
    ``cull_recent_keyframes`` once the IMU counts as initialised (ORB-SLAM3's stereo-inertial initialisation
    point: ``imu_init_keyframes`` key-frames and ``imu_init_s`` since the first); its IMU samples are merged
    into the next key-frame's.

    Key-frame to key-frame motion: the points seen with depth in both key-frames (at least
    ``min_keyframe_matches``), filtered by an essential-matrix RANSAC (``essential_threshold_px``), then a
    rigid-motion RANSAC (``rigid_iterations``, seeded by ``seed``) whose inlier tolerance per point is
    ``max(rigid_min_tolerance_m, rigid_sigmas * sigma)`` with ``sigma`` the two depths' uncertainties
    combined; at least ``min_keyframe_inliers`` inliers are needed.

    Local bundle adjustment: the last ``window_keyframes`` key-frames, the oldest of them held by a prior
    (``anchor_sigma_rad``, ``anchor_sigma_m``), the ``max_landmarks`` landmarks seen with stereo by the most of
    them (at least ``min_landmark_keyframes``), stereo reprojection noise ``pixel_sigma`` with a Huber kernel at
    ``huber_k`` sigmas, ``ba_iterations`` Levenberg-Marquardt iterations.

    Stereo-inertial: gravity is initialised from the mean specific force of the first ``gravity_init_s``
    seconds of IMU samples (``gravity_m_s2`` in magnitude); the first key-frame's tilt has a prior of
    ``tilt_sigma_rad`` (its yaw and position are the gauge), its velocity ``velocity_sigma_m_s``, the biases
    start at zero with ``accel_bias_sigma`` and ``gyro_bias_sigma``. IMU noise densities come from the
    sequence (imu0/sensor.yaml), times ``imu_noise_scale``. A stretch of more than ``imu_max_gap_s`` without
    an IMU sample is a gap: vision only (constant-velocity prediction, no IMU factor across it) until the
    samples return, recorded in the result (``OdometryResult.imu``).

    Mono-inertial (``mode="mono-inertial"``, :mod:`.mono_vo`; the left camera and the IMU, always tracked on
    the local map, ``tracking`` is not read): the two-view initialisation (:mod:`.mono_init`) needs
    ``init_min_matches`` points tracked from its reference frame, a median image motion of
    ``init_min_flow_px``, and ``init_min_points`` points within ``init_reprojection_px`` whose parallax is at
    least ``init_min_parallax_deg`` (also the median's minimum) and a rotation within
    ``init_max_gyro_error_deg`` of the gyroscope's; it retries on every later frame and takes a
    new reference frame once fewer than ``init_min_matches`` points remain tracked from the old one. The
    visual-inertial initialisation (:mod:`.vi_init`) runs once the map spans ``vi_init_s`` seconds and
    ``vi_init_keyframes`` key-frames (scipy least_squares, at most ``vi_init_iterations`` evaluations, the key-frame
    poses' errors ``vi_init_rotation_sigma_rad`` and ``vi_init_position_sigma_m`` added to the IMU's) with the
    accelerometer bias held at zero, as ORB-SLAM3's first one; it is run again over every key-frame of the map,
    the accelerometer bias estimated (prior ``accel_bias_sigma``), each of ``vi_refine_s`` seconds after the
    first (ORB-SLAM3's VIBA 1 and 2 at 5 and 15 s).
    Monocular map points are triangulated from every key-frame of the last ``mono_triangulation_keyframes``
    that tracked them (parallax at least ``mono_min_parallax_deg``, reprojection within
    ``init_reprojection_px``); the local bundle adjustment (:mod:`.inertial_ba`) spans the last
    ``window_keyframes`` key-frames and at most ``mono_max_landmarks`` of their map points, the other
    key-frames observing them held fixed.
    """

    mode: Mode = "stereo"
    back_end: BackEnd = "local-ba"
    tracking: Tracking = "local-map"
    seed: Seed = 0
    min_depth_m: float = 0.2
    max_depth_m: float = 20.0
    disparity_sigma_px: float = 0.3
    min_track_matches: int = 20
    min_track_inliers: int = 15
    pnp_reprojection_px: float = 2.0
    pnp_iterations: int = 100
    ransac_confidence: float = 0.999
    local_neighbours: int = 10
    max_local_keyframes: int = 80
    min_covisible: int = 15
    distance_range_ratio: float = 2.0
    min_view_cos: float = 0.5
    refine_rounds: int = 4
    refine_iterations: int = 5
    prior_sigma_rad: float = 0.05
    prior_sigma_m: float = 0.05
    keyframe_pose: Literal["motion", "tracked"] = "tracked"
    refind_by_projection: bool = True
    refind_radius_px: float = 3.0
    refind_depth_ratio: float = 0.1
    refind_lost_min_share: float = 0.5
    relocalise: bool = True
    reloc_min_inliers: int = 30
    reloc_ratio: float = 0.8
    reloc_max_hamming: int = 50
    reloc_max_candidates: int = 10
    cull_map_points: bool = True
    min_found_ratio: float = 0.25
    max_cull_observations: int = 3
    local_ba: Literal["window", "covisibility"] = "covisibility"
    covisibility_ba_keyframes: int = 20
    cull_keyframes: bool = True
    cull_redundant_ratio: float = 0.9
    cull_min_observers: int = 3
    cull_close_baselines: float = 35.0
    cull_inertial_gap_s: float = 0.5
    cull_old_gap_s: float = 3.0
    cull_recent_keyframes: int = 21
    imu_init_keyframes: int = 10
    imu_init_s: float = 1.0
    min_keyframe_matches: int = 20
    min_keyframe_inliers: int = 12
    essential_threshold_px: float = 1.0
    rigid_iterations: int = 200
    rigid_sigmas: float = 3.0
    rigid_min_tolerance_m: float = 0.01
    window_keyframes: int = 8
    min_landmark_keyframes: int = 2
    max_landmarks: int = 1000
    pixel_sigma: float = 1.0
    huber_k: float = 1.345
    ba_iterations: int = 10
    ba_outlier_pass: bool = True
    ba_outlier_chi2: float = 7.815
    anchor_sigma_rad: float = 1e-4
    anchor_sigma_m: float = 1e-4
    gravity_m_s2: float = 9.81
    gravity_init_s: float = 0.2
    tilt_sigma_rad: float = 0.05
    velocity_sigma_m_s: float = 1.0
    accel_bias_sigma: float = 0.1
    gyro_bias_sigma: float = 0.01
    imu_noise_scale: float = 1.0
    imu_max_gap_s: float = 0.5
    init_min_matches: int = 100
    init_min_flow_px: float = 10.0
    init_min_points: int = 60
    init_min_parallax_deg: float = 1.0
    init_reprojection_px: float = 2.0
    init_max_gyro_error_deg: float = 2.0
    vi_init_s: float = 2.0
    vi_init_keyframes: int = 10
    vi_init_iterations: int = 200
    vi_init_rotation_sigma_rad: float = 0.002
    vi_init_position_sigma_m: float = 0.002
    mono_triangulation_keyframes: int = 10
    mono_min_parallax_deg: float = 1.0
    mono_max_landmarks: int = 300
    vi_refine_s: tuple[float, ...] = (5.0, 15.0)

    def __post_init__(self):
        if self.mode not in MODES:
            raise InputError(f"OdometryConfig.mode: expected one of {', '.join(MODES)}, got {self.mode!r}")
        if self.back_end not in BACK_ENDS:
            raise InputError(f"OdometryConfig.back_end: expected one of {', '.join(BACK_ENDS)}, "
                             f"got {self.back_end!r}")
        if self.tracking not in TRACKINGS:
            raise InputError(f"OdometryConfig.tracking: expected one of {', '.join(TRACKINGS)}, "
                             f"got {self.tracking!r}")
        if self.keyframe_pose not in ("motion", "tracked"):
            raise InputError(f"OdometryConfig.keyframe_pose: expected motion or tracked, got {self.keyframe_pose!r}")
        if self.local_ba not in ("window", "covisibility"):
            raise InputError(f"OdometryConfig.local_ba: expected window or covisibility, got {self.local_ba!r}")
        if self.inertial and self.back_end != "local-ba":
            raise InputError(f"OdometryConfig: mode {self.mode!r} needs back_end 'local-ba' (the IMU factors "
                             "live in the bundle adjustment)")
        checks = [("min_depth_m", 0 < self.min_depth_m < self.max_depth_m),
                  ("disparity_sigma_px", self.disparity_sigma_px > 0),
                  ("min_track_matches", self.min_track_matches >= 6),
                  ("min_track_inliers", 4 <= self.min_track_inliers <= self.min_track_matches),
                  ("pnp_reprojection_px", self.pnp_reprojection_px > 0), ("pnp_iterations", self.pnp_iterations >= 1),
                  ("ransac_confidence", 0 < self.ransac_confidence < 1),
                  ("local_neighbours", self.local_neighbours >= 0),
                  ("max_local_keyframes", self.max_local_keyframes >= 1), ("min_covisible", self.min_covisible >= 1),
                  ("distance_range_ratio", self.distance_range_ratio >= 1), ("min_view_cos", -1 <= self.min_view_cos <= 1),
                  ("refine_rounds", self.refine_rounds >= 1), ("refine_iterations", self.refine_iterations >= 1),
                  ("min_found_ratio", 0 <= self.min_found_ratio <= 1),
                  ("max_cull_observations", self.max_cull_observations >= 0),
                  ("covisibility_ba_keyframes", self.covisibility_ba_keyframes >= 1),
                  ("cull_redundant_ratio", 0 < self.cull_redundant_ratio <= 1),
                  ("cull_min_observers", self.cull_min_observers >= 1),
                  ("cull_close_baselines", self.cull_close_baselines > 0),
                  ("cull_inertial_gap_s", self.cull_inertial_gap_s > 0),
                  ("cull_old_gap_s", self.cull_old_gap_s > 0), ("cull_recent_keyframes", self.cull_recent_keyframes >= 2),
                  ("imu_init_keyframes", self.imu_init_keyframes >= 1), ("imu_init_s", self.imu_init_s >= 0),
                  ("reloc_min_inliers", self.reloc_min_inliers >= 6), ("reloc_ratio", 0 < self.reloc_ratio <= 1),
                  ("reloc_max_hamming", 0 < self.reloc_max_hamming <= 256),
                  ("reloc_max_candidates", self.reloc_max_candidates >= 1),
                  ("refind_radius_px", self.refind_radius_px > 0), ("refind_depth_ratio", self.refind_depth_ratio > 0),
                  ("refind_lost_min_share", 0 <= self.refind_lost_min_share <= 1),
                  ("prior_sigma_rad", self.prior_sigma_rad > 0), ("prior_sigma_m", self.prior_sigma_m > 0),
                  ("min_keyframe_matches", self.min_keyframe_matches >= 5),
                  ("min_keyframe_inliers", 3 <= self.min_keyframe_inliers <= self.min_keyframe_matches),
                  ("essential_threshold_px", self.essential_threshold_px > 0),
                  ("rigid_iterations", self.rigid_iterations >= 1), ("rigid_sigmas", self.rigid_sigmas > 0),
                  ("rigid_min_tolerance_m", self.rigid_min_tolerance_m > 0),
                  ("window_keyframes", self.window_keyframes >= 2),
                  ("min_landmark_keyframes", self.min_landmark_keyframes >= 2),
                  ("max_landmarks", self.max_landmarks >= 3),
                  ("pixel_sigma", self.pixel_sigma > 0), ("huber_k", self.huber_k > 0),
                  ("ba_iterations", self.ba_iterations >= 1), ("ba_outlier_chi2", self.ba_outlier_chi2 > 0),
                  ("anchor_sigma_rad", self.anchor_sigma_rad > 0), ("anchor_sigma_m", self.anchor_sigma_m > 0),
                  ("gravity_m_s2", self.gravity_m_s2 > 0), ("gravity_init_s", self.gravity_init_s > 0),
                  ("tilt_sigma_rad", self.tilt_sigma_rad > 0), ("velocity_sigma_m_s", self.velocity_sigma_m_s > 0),
                  ("accel_bias_sigma", self.accel_bias_sigma > 0), ("gyro_bias_sigma", self.gyro_bias_sigma > 0),
                  ("imu_noise_scale", self.imu_noise_scale > 0), ("imu_max_gap_s", self.imu_max_gap_s > 0),
                  ("init_min_matches", self.init_min_matches >= 8), ("init_min_flow_px", self.init_min_flow_px >= 0),
                  ("init_min_points", 8 <= self.init_min_points <= self.init_min_matches),
                  ("init_min_parallax_deg", self.init_min_parallax_deg > 0),
                  ("init_reprojection_px", self.init_reprojection_px > 0),
                  ("init_max_gyro_error_deg", self.init_max_gyro_error_deg > 0), ("vi_init_s", self.vi_init_s > 0),
                  ("vi_init_keyframes", self.vi_init_keyframes >= 3),
                  ("vi_init_iterations", self.vi_init_iterations >= 1),
                  ("vi_init_rotation_sigma_rad", self.vi_init_rotation_sigma_rad > 0),
                  ("vi_init_position_sigma_m", self.vi_init_position_sigma_m > 0),
                  ("mono_triangulation_keyframes", self.mono_triangulation_keyframes >= 2),
                  ("mono_min_parallax_deg", self.mono_min_parallax_deg > 0),
                  ("mono_max_landmarks", self.mono_max_landmarks >= 3),
                  ("vi_refine_s", all(t > 0 for t in self.vi_refine_s))]
        bad = [name for name, ok in checks if not ok]
        if bad:
            raise InputError(f"OdometryConfig: out-of-range value for {', '.join(bad)}")

    @property
    def inertial(self) -> bool:
        return self.mode in ("stereo-inertial", "mono-inertial")

    @property
    def monocular(self) -> bool:
        return self.mode == "mono-inertial"
