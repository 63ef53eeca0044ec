"""The key-frame odometry loop: exact answers on a known scene, failures, real static EuRoC, synthetic MH_01."""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from conftest import PROJECT_ROOT, shared_path
from keyshot_torch.commands.odometry import odometry_command
from keyshot_torch.config import load_config
from keyshot_torch.errors import InputError
from keyshot_torch.evaluation.ate import ate
from keyshot_torch.evaluation.odometry_run import run_odometry
from keyshot_torch.geometry import so3_exp
from keyshot_torch.odometry import OdometryConfig, StereoOdometry
from keyshot_torch.selectors import make_selector
from keyshot_torch.selectors.base import Selector, keyframe, non_key
from keyshot_torch.sources.euroc import EurocSequence
from keyshot_torch.sources.trajectory_io import read_tum
from keyshot_torch.types import Camera, FrameObservation, StereoFrame, StereoRig

# EuRoC's cam0 mounting, so the body <-> camera conversions are exercised.
T_BODY_CAM0 = np.array([[0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975],
                        [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768],
                        [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949],
                        [0.0, 0.0, 0.0, 1.0]])
BASELINE = 0.11
DT_NS = 50_000_000


def _rig() -> StereoRig:
    left = Camera(752, 480, 458.0, 457.0, 367.0, 248.0, T_body_cam=T_BODY_CAM0)
    T_cam0_cam1 = np.eye(4)
    T_cam0_cam1[0, 3] = BASELINE
    return StereoRig(left, replace(left, T_body_cam=T_BODY_CAM0 @ T_cam0_cam1))


def _true_body_pose(index: int) -> np.ndarray:
    """Constant velocity and turn rate, starting at the identity (the odometry's stereo world frame)."""
    T = np.eye(4)
    T[:3, :3] = so3_exp(np.array([0.0, 0.0, 0.01 * index]))
    T[:3, 3] = [0.04 * index, 0.01 * index, 0.005 * index]
    return T


class ExactFrontEnd:
    """Exact observations of a fixed point cloud from the true poses (ignores the pose it is given).

    ``no_depth``: frames whose stereo depths are missing; ``lost_at``: from this frame on, the points have new
    ids (every track was lost there); ``normals``: False gives observations without normals.
    """

    def __init__(self, no_depth=(), lost_at=None, normals=True):
        rig = _rig()
        self.camera, self.baseline_m, self.T_cam0_rect = rig.left, BASELINE, np.eye(4)
        self.no_depth, self.lost_at, self.normals = set(no_depth), lost_at, normals
        rng = np.random.default_rng(0)
        z = rng.uniform(3.0, 9.0, 600)
        points_cam = np.column_stack([rng.uniform(-0.7, 0.7, 600) * z, rng.uniform(-0.45, 0.45, 600) * z, z])
        T = _true_body_pose(0) @ T_BODY_CAM0
        self.points_world = points_cam @ T[:3, :3].T + T[:3, 3]
        self.given_poses: list[np.ndarray] = []

    def process(self, frame: StereoFrame, T_world_cam: np.ndarray) -> FrameObservation:
        self.given_poses.append(T_world_cam)
        seen, uv, depth_m = project_visible(self.points_world, _true_body_pose(frame.index) @ T_BODY_CAM0,
                                            self.camera)
        lost = self.lost_at is not None and frame.index >= self.lost_at
        ids = seen.astype(np.int64) + (10_000 if lost else 0)
        depth = np.full(len(seen), np.nan) if frame.index in self.no_depth else depth_m
        normals = np.tile([0.0, 0.0, -1.0], (len(seen), 1)) if self.normals else None
        size = (self.camera.width, self.camera.height)
        return FrameObservation(frame.index, frame.t_ns, size, ids, uv, self.points_world[seen], normals, depth, None,
                                frame.imu, BASELINE)


def project_visible(points_world: np.ndarray, T_world_cam: np.ndarray, camera: Camera
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The points in front of the camera (z > 0.5 m) that land inside its image: their indices ``(K,)``, pixels
    ``(K, 2)`` and z-depths ``(K,)``."""
    T_cam_world = np.linalg.inv(T_world_cam)
    p = points_world @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    c = camera
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.column_stack([c.fx * p[:, 0] / p[:, 2] + c.cx, c.fy * p[:, 1] / p[:, 2] + c.cy])
    seen = np.flatnonzero((p[:, 2] > 0.5) & (uv[:, 0] > 0) & (uv[:, 0] < c.width) & (uv[:, 1] > 0)
                          & (uv[:, 1] < c.height))
    return seen, uv[seen], p[seen, 2]


def _frames(n: int):
    blank = np.zeros((2, 2), np.uint8)
    return [StereoFrame(i, 1_000_000_000 + i * DT_NS, blank, blank) for i in range(n)]


class DelayedEvery(Selector):
    """A key-frame every ``every`` frames, decided ``latency`` frames late (to test re-anchoring)."""

    name = "delayed"

    def __init__(self, every: int, latency: int):
        super().__init__()
        self.every, self.latency = every, latency
        self.reset()

    def reset(self):
        self._held = []

    def process(self, obs):
        self._held.append(obs)
        return self._emit(len(self._held) > self.latency)

    def finish(self):
        out = []
        while self._held:
            out += self._emit(True)
        return out

    def _emit(self, ready):
        if not ready:
            return []
        obs = self._held.pop(0)
        return [keyframe(obs, "first" if obs.index == 0 else "every") if obs.index % self.every == 0
                else non_key(obs)]


def _position_errors(result) -> np.ndarray:
    truth = np.array([_true_body_pose(i)[:3, 3] for i in range(result.frames)])
    return np.linalg.norm(result.T_world_body[:, :3, 3] - truth, axis=1)


@pytest.mark.parametrize("back_end", ["closed-form", "local-ba"])
def test_exact_observations_give_the_true_trajectory(back_end):
    front_end = ExactFrontEnd()
    odometry = StereoOdometry(_rig(), make_selector("interval", {"every_frames": 4}),
                              OdometryConfig(back_end=back_end), front_end=front_end)
    result = odometry.run(_frames(21))
    assert result.frames == 21 and not result.failures
    assert [d.index for d in result.keyframes] == [0, 4, 8, 12, 16, 20]
    assert _position_errors(result).max() < 1e-4
    truth = np.array([_true_body_pose(i) for i in range(21)])
    assert np.abs(result.T_world_body[:, :3, :3] - truth[:, :3, :3]).max() < 1e-5
    # The front end got the odometry's own prediction (constant velocity), never the truth it cannot know.
    assert np.allclose(front_end.given_poses[0], T_BODY_CAM0)
    assert np.abs(front_end.given_poses[5] @ np.linalg.inv(T_BODY_CAM0) - _true_body_pose(5)).max() < 1e-3


def test_a_late_selector_re_anchors_at_the_decided_frame():
    result = StereoOdometry(_rig(), DelayedEvery(every=5, latency=3), OdometryConfig(back_end="closed-form"),
                            front_end=ExactFrontEnd()).run(_frames(23))
    assert [d.index for d in result.keyframes] == [0, 5, 10, 15, 20]
    assert not result.failures
    assert _position_errors(result).max() < 1e-4


def test_missing_depth_and_lost_tracks_are_reported_failures_not_exceptions():
    front_end = ExactFrontEnd(no_depth={3}, lost_at=9)
    result = StereoOdometry(_rig(), make_selector("interval", {"every_frames": 3}),
                            OdometryConfig(back_end="closed-form", tracking="last-keyframe"),
                            front_end=front_end).run(_frames(13))
    got = [(f.frame_index, f.stage, f.recovery) for f in result.failures]
    # Key-frame 3 has no stereo points: no key-frame motion (its PnP pose is used); frame 4 then has no 3D
    # points to track against: a recovery key-frame at the constant-velocity pose. Frame 9 lost every track.
    assert got == [(3, "keyframe", "tracked-pose"), (4, "track", "constant-velocity"),
                   (9, "track", "constant-velocity")]
    assert "0 stereo points shared with key-frame 0" in result.failures[0].detail
    reasons = {d.index: d.reason for d in result.keyframes}
    assert reasons[4] == "recovery" and reasons[9] == "interval"  # 9 is also the selector's key-frame
    assert result.frames == 13
    assert _position_errors(result).max() < 1e-3  # constant velocity is exact on this trajectory
    # On the local map the same frames are tracked: key-frame 3's pose is its tracked one, frame 4 sees the map
    # points of key-frame 0, and frame 9's lost tracks are found again by projection.
    on_map = StereoOdometry(_rig(), make_selector("interval", {"every_frames": 3}),
                            OdometryConfig(back_end="closed-form"), front_end=ExactFrontEnd(no_depth={3}, lost_at=9)
                            ).run(_frames(13))
    assert on_map.failures == [] and on_map.map_stats["map_points_refound"] > 100
    assert _position_errors(on_map).max() < 1e-3


def test_a_selector_needing_normals_with_a_front_end_without_them_is_a_clear_error():
    odometry = StereoOdometry(_rig(), make_selector("geometric", {"imu": False}), OdometryConfig(),
                              front_end=ExactFrontEnd(normals=False))
    with pytest.raises(InputError, match="normals_xyz"):
        odometry.run(_frames(3))


def test_stereo_inertial_without_an_imu_is_an_input_error():
    with pytest.raises(InputError, match="IMU"):
        StereoOdometry(_rig(), make_selector("interval"), OdometryConfig(mode="stereo-inertial"),
                       front_end=ExactFrontEnd())
    with pytest.raises(InputError, match="local-ba"):
        OdometryConfig(mode="stereo-inertial", back_end="closed-form")


# ---------------------------------------------------------------------------------------- real static EuRoC

def _max_drift_m(trajectory) -> float:
    return float(np.linalg.norm(trajectory.positions_xyz - trajectory.positions_xyz[0], axis=1).max())


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["stereo", "stereo-inertial"])
def test_real_static_euroc_stays_still(tmp_path, mode):
    path = shared_path("euroc_micro_V1_01")
    summary = odometry_command(path, "interval", {"every_frames": 10}, mode=mode, out_dir=tmp_path, progress=False)
    assert summary["frames"] == 95 and summary["tracking_failures"] == 0 and summary["keyframes"] == 10
    trajectory = read_tum(tmp_path / "trajectory.tum")
    assert len(trajectory) == 95
    assert _max_drift_m(trajectory) < 0.01
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["groundtruth"] and metrics["ate"]["count"] > 80 and metrics["ate"]["alignment"] == "se3"
    assert "time_per_frame_ms" not in metrics
    timing = json.loads((tmp_path / "timing.json").read_text())
    assert set(timing["time_per_frame_ms"]) == {"front_end", "tracking", "selector", "local_mapping"}
    assert metrics["ate_sim3"]["alignment"] == "sim3" and metrics["ate_sim3"]["rmse"] <= metrics["ate"]["rmse"] + 1e-9
    stats = metrics["map"]
    assert stats["keyframes_inserted"] == 10 and stats["map_points"] > 0
    assert stats["keyframes_alive"] == 10 - stats["keyframes_culled"]
    # A still camera's key-frames see the same points: in stereo mode the redundant ones are culled; in
    # stereo-inertial mode nothing is culled from a map of 21 key-frames or fewer (ORB-SLAM3's inertial rule).
    assert stats["keyframes_culled"] >= 1 if mode == "stereo" else stats["keyframes_culled"] == 0
    assert (tmp_path / "trajectory.png").stat().st_size > 0
    lines = (tmp_path / "keyframes.csv").read_text().splitlines()
    assert lines[0] == "t_ns,frame_index,reason" and len(lines) == 11 and lines[1].endswith(",0,first")
    assert len(read_tum(tmp_path / "keyframes.tum")) == 10


def test_a_sequence_without_ground_truth_writes_outputs_and_says_so(tmp_path):
    source = shared_path("euroc_micro_V1_01") / "mav0"
    mav0 = tmp_path / "seq" / "mav0"
    mav0.mkdir(parents=True)
    for name in ("cam0", "cam1", "imu0"):
        (mav0 / name).symlink_to(source / name, target_is_directory=True)
    sequence = EurocSequence(mav0)
    assert sequence.groundtruth is None
    summary = odometry_command(tmp_path / "seq", "interval", {"every_frames": 5}, out_dir=tmp_path / "out",
                               progress=False, frames=20)
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["groundtruth"] is False and metrics["ate"] is None and metrics["rpe"] is None
    assert "no ground truth" in metrics["note"] and summary["ate_rmse_m"] is None
    assert summary["frames"] == 20 and summary["keyframes"] == 4
    assert len(read_tum(tmp_path / "out" / "trajectory.tum")) == 20
    assert len(read_tum(tmp_path / "out" / "keyframes.tum")) == 4
    assert not (tmp_path / "out" / "trajectory.png").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging folder left behind


# ---------------------------------------------------------------------------------------- synthetic MH_01

SYNTH_FRAMES = 120


@pytest.fixture(scope="module")
def mh01_flight(tmp_path_factory) -> EurocSequence:
    """120 frames (6 s) of MH_01's flight (from 48 s: about 4 m travelled), rendered by the synthetic world."""
    shared_path("euroc_gt", "MH_01_easy.txt")
    from keyshot_torch.synth.config import SynthConfig
    from keyshot_torch.synth.generate import generate_world

    config_path = PROJECT_ROOT / "configs" / "synth" / "euroc_mh01.yaml"
    config = load_config(SynthConfig, config_path, frames=SYNTH_FRAMES)
    config = replace(config, euroc=replace(config.euroc, start_s=48.0, duration_s=7.0))
    out = tmp_path_factory.mktemp("mh01") / "flight"
    generate_world(config, out, config_path=config_path, progress=False)
    return EurocSequence(out)


@pytest.mark.slow
@pytest.mark.parametrize("selector", ["geometric", "orbslam3"])
def test_synthetic_mh01_flight_is_tracked_with_small_ate(mh01_flight, selector):
    result, _ = run_odometry(mh01_flight, selector, None, OdometryConfig(), progress=False)
    assert result.frames == SYNTH_FRAMES and not result.failures
    assert len(result.keyframes) >= 2
    errors = ate(mh01_flight.groundtruth, result.trajectory, "se3")
    assert errors.count == SYNTH_FRAMES
    assert errors.rmse < 0.02  # measured: 0.005 m (geometric, 2 key-frames), 0.002 m (orbslam3, 4)
