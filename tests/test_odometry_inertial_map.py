"""Stereo-inertial local mapping on the map: the inertial covisibility bundle adjustment, its outlier pass,
the IMU chain through key-frame culling, and the IMU gaps."""
from __future__ import annotations

import numpy as np
import pytest

from test_odometry import DT_NS, ExactFrontEnd, _position_errors, _rig, _true_body_pose
from test_odometry_local_mapping import _build, _points
from test_odometry_map import AtFrames, _pose
from keyshot_torch.odometry import OdometryConfig, StereoOdometry
from keyshot_torch.odometry.backend import ImuModel
from keyshot_torch.odometry.covisibility_ba import CovisibilityBundleAdjustment
from keyshot_torch.odometry.inertial_covisibility_ba import InertialCovisibilityBundleAdjustment
from keyshot_torch.odometry.keyframe_culling import cull_keyframes
from keyshot_torch.types import ImuSamples, StereoFrame

T0_NS = 1_000_000_000
IMU_DT_NS = 5_000_000  # 200 Hz
NOISE = {"gyroscope_noise_density": 1.7e-4, "accelerometer_noise_density": 2.0e-3,
         "gyroscope_random_walk": 1.9e-5, "accelerometer_random_walk": 3.0e-3}
TRUE_VELOCITY = np.array([0.04, 0.01, 0.005]) / (DT_NS * 1e-9)  # _true_body_pose's, in the world frame


def _imu_model() -> ImuModel:
    return ImuModel(np.eye(4), NOISE)


def _imu_frames(n: int, gap: tuple[int, int] | None = None) -> list[StereoFrame]:
    """Frames of ``_true_body_pose`` with its exact IMU (body = IMU frame, z up: yaw rate 0.2 rad/s, constant
    world velocity, so the specific force is gravity's); ``gap=(a, b)``: no sample between frames a and b."""
    t = np.arange(T0_NS - 200_000_000, T0_NS + n * DT_NS + 1, IMU_DT_NS, dtype=np.int64)
    if gap is not None:
        t = t[(t <= T0_NS + gap[0] * DT_NS) | (t > T0_NS + gap[1] * DT_NS)]
    samples = ImuSamples(t, np.tile([0.0, 0.0, 0.01 / (DT_NS * 1e-9)], (len(t), 1)), np.tile([0.0, 0.0, 9.81], (len(t), 1)))
    blank = np.zeros((2, 2), np.uint8)
    frames = []
    for i in range(n):
        start = t[0] - 1 if i == 0 else T0_NS + (i - 1) * DT_NS
        frames.append(StereoFrame(i, T0_NS + i * DT_NS, blank, blank, samples.between(start, T0_NS + i * DT_NS)))
    return frames


def _inertial_config(**changes) -> OdometryConfig:
    return OdometryConfig(mode="stereo-inertial", tracking="local-map", **changes)


def _assert_imu_chain(window, frames) -> None:
    """Each window key-frame carries exactly the IMU samples since the window key-frame before it."""
    every = np.concatenate([f.imu.t_ns for f in frames])
    for previous, kf in zip(window[:-1], window[1:]):
        expected = every[(every > previous.t_ns) & (every <= kf.t_ns)]
        assert kf.imu.t_ns.tolist() == expected.tolist()


def test_the_inertial_covisibility_ba_recovers_pose_velocity_and_bias():
    n = 40
    odometry = StereoOdometry(_rig(), AtFrames(set(range(3, n, 3))), _inertial_config(), imu=_imu_model(),
                              front_end=ExactFrontEnd())
    assert isinstance(odometry.back_end, InertialCovisibilityBundleAdjustment)
    frames = _imu_frames(n)
    result = odometry.run(frames)
    assert not result.failures and len(result.keyframes) == 14
    assert _position_errors(result).max() < 2e-3
    window = odometry.back_end.keyframes
    # No culling in a map of at most 21 key-frames (ORB-SLAM3's inertial rule): the window is the last 8.
    assert result.map_stats["keyframes_culled"] == 0
    assert [kf.index for kf in window] == sorted(odometry.map.keyframes)[-8:]
    _assert_imu_chain(window, frames)
    for kf in window:  # R_world_body v_body: the world velocity
        assert np.abs(kf.velocity - TRUE_VELOCITY).max() < 0.02
        assert np.abs(kf.bias).max() < 0.02
    # The IMU predicts the next frame: after the run it is the constant-velocity truth one frame ahead.
    predicted = odometry.back_end.predict(_imu_frames(n + 1)[-1].imu, T0_NS + n * DT_NS)
    assert predicted is not None and np.linalg.norm(predicted[:3, 3] - _true_body_pose(n)[:3, 3]) < 5e-3


def test_the_outlier_pass_erases_the_wrong_observations_and_keeps_the_pose():
    points = _points(200, 2)
    ids = np.arange(200)
    views = {0: (0.0, ids[:150]), 1: (0.1, ids[:150]), 2: (0.2, ids[20:170]), 3: (0.3, ids[30:180])}
    truth = {k: _pose(x) for k, (x, _) in views.items()}
    wrong = ids[40:52]  # 12 of key-frame 2's observations 8 px off in u (and u_right: the same disparity)
    results = {}
    for outlier_pass in (True, False):
        world_map = _build(views, points)
        for pid in wrong.tolist():
            u, v, d = world_map.points[pid].observations[2]
            world_map.points[pid].observations[2] = (u + 8.0, v, d)
        ba = CovisibilityBundleAdjustment(world_map, np.eye(4), OdometryConfig(ba_outlier_pass=outlier_pass))
        ba.optimise(2)
        erased = [pid for pid in ids[20:170].tolist() if 2 not in world_map.points[pid].observations]
        error = np.linalg.norm(world_map.keyframes[2].T_world_rect[:3, 3] - truth[2][:3, 3])
        results[outlier_pass] = (erased, error, ba.outliers_erased, world_map.observations_erased, world_map)
    erased, error, count, map_count, world_map = results[True]
    assert erased == wrong.tolist() and count == map_count == len(wrong)
    assert error < 1e-3
    assert results[False][0] == [] and results[False][2] == 0
    # The erased observations are gone from the covisibility weights too: 2 and 1 shared 130 points, now 118.
    assert world_map.covisibility(2)[1] == 130 - len(wrong) and results[False][4].covisibility(2)[1] == 130
    assert all(len(world_map.points[pid].observations) == 3 for pid in wrong.tolist())


@pytest.mark.slow  # about 14 s: a map needs more than 21 key-frames before inertial culling starts
def test_culling_in_a_stereo_inertial_run_keeps_the_imu_chain_consistent():
    n = 48
    odometry = StereoOdometry(_rig(), AtFrames(set(range(2, n, 2))), _inertial_config(), imu=_imu_model(),
                              front_end=ExactFrontEnd())
    frames = _imu_frames(n)
    result = odometry.run(frames)
    stats = result.map_stats
    assert not result.failures and stats["keyframes_inserted"] == 24
    assert stats["keyframes_culled"] >= 1 and stats["keyframes_alive"] == 24 - stats["keyframes_culled"]
    assert stats["keyframes_alive"] >= 21  # nothing is culled from a map of 21 or fewer
    window = odometry.back_end.keyframes
    assert [kf.index for kf in window] == sorted(odometry.map.keyframes)[-len(window):]
    _assert_imu_chain(window, frames)
    alive = sorted(odometry.map.keyframes)
    gaps_s = np.diff([odometry.map.keyframes[k].t_ns for k in alive]) * 1e-9
    assert gaps_s.max() < 0.5 + 1e-9  # neighbours of a culled key-frame were < 0.5 s apart
    assert _position_errors(result).max() < 2e-3


def _timed_map(times_s: list[float], n_points: int = 60):
    """A map whose key-frames all see the same points, key-frame k at ``times_s[k]``."""
    world_map = _build({k: (0.001 * k, np.arange(n_points)) for k in range(len(times_s))}, _points(n_points, 1))
    for k, t in enumerate(times_s):
        world_map.keyframes[k].t_ns = int(round(t * 1e9))
    return world_map


def test_the_three_second_rule_culls_only_old_keyframes_once_the_imu_is_initialised():
    close = 3.5
    times = [2.0 * k for k in range(25)]  # key-frames 2 s apart: every pair of neighbours 4 s apart
    times[1:4] = [1.0, 2.0, 3.0]  # but 1 s apart among the oldest (0..4: 0, 1, 2, 3, 8)
    times = times[:4] + [4.0 + 2.0 * k for k in range(21)]
    inertial = dict(max_gap_ns=500_000_000, recent=21, min_keyframes=21)
    # Before the IMU is initialised, only the 0.5 s rule applies: no pair of neighbours is that close.
    assert cull_keyframes(_timed_map(times), 24, {0, 24}, 0.9, 3, close, **inertial) == []
    # Once initialised, key-frames older than the newest 21 (1, 2, 3) go while their neighbours are < 3 s apart:
    # 3 (neighbours 2 and 4: 2 s), then not 2 (1 and 4: 3 s), then 1 (0 and 2: 2 s).
    world_map = _timed_map(times)
    culled = cull_keyframes(world_map, 24, {0, 24}, 0.9, 3, close, old_gap_ns=3_000_000_000, **inertial)
    assert [c.index for c in culled] == [3, 1] and 2 in world_map.keyframes
    # A map of 21 key-frames culls nothing in inertial mode, whatever the gaps.
    small = _timed_map([0.01 * k for k in range(21)])
    assert cull_keyframes(small, 20, {0, 20}, 0.9, 3, close, max_gap_ns=500_000_000, old_gap_ns=3_000_000_000,
                          recent=21, min_keyframes=21) == []
    # In stereo mode (no gap limit) the same small map loses a key-frame.
    assert cull_keyframes(_timed_map([0.01 * k for k in range(21)]), 20, {0, 20}, 0.9, 3, close) != []


@pytest.mark.parametrize("local_ba", ["covisibility", "window"])
def test_an_imu_gap_mid_run_is_flown_on_vision_and_recorded(local_ba):
    n, gap = 40, (14, 27)  # no sample for 0.65 s, between frames 14 and 27
    odometry = StereoOdometry(_rig(), AtFrames(set(range(3, n, 3))), _inertial_config(local_ba=local_ba),
                              imu=_imu_model(), front_end=ExactFrontEnd())
    frames = _imu_frames(n, gap)
    result = odometry.run(frames)
    assert not result.failures and _position_errors(result).max() < 2e-3
    first_back = int(frames[gap[1] + 1].imu.t_ns[0])  # frame 27's own samples end exactly at its time
    assert result.imu["gaps"] == [{"start_ns": T0_NS + gap[0] * DT_NS, "end_ns": first_back,
                                   "seconds": pytest.approx(0.655)}]
    # Frames 16..27 have no sample since their last key-frame (15, 18, ...): constant velocity. Frame 15 is still
    # predicted from key-frame 12 by the samples up to frame 14. The key-frame pairs 15-18 .. 24-27 hold no
    # sample: no IMU factor.
    assert result.imu["frames_without_imu"] == 12
    assert result.imu["keyframe_pairs_without_imu_factor"] == 4
    # After the gap the IMU predicts again.
    window = odometry.back_end.window if local_ba == "covisibility" else odometry.back_end
    assert window.predict(_imu_frames(n + 1)[-1].imu, T0_NS + n * DT_NS) is not None
    assert all(np.abs(kf.velocity - TRUE_VELOCITY).max() < 0.05 for kf in window.keyframes)


def test_without_a_gap_nothing_is_recorded():
    odometry = StereoOdometry(_rig(), AtFrames({3, 6}), _inertial_config(), imu=_imu_model(),
                              front_end=ExactFrontEnd())
    result = odometry.run(_imu_frames(9))
    assert result.imu == {"gaps": [], "frames_without_imu": 0, "keyframe_pairs_without_imu_factor": 0}
    stereo = StereoOdometry(_rig(), AtFrames({3}), OdometryConfig(tracking="local-map"), front_end=ExactFrontEnd())
    assert stereo.run(_imu_frames(5)).imu == {}


def test_metrics_json_carries_the_imu_gaps_of_a_stereo_inertial_run():
    from pathlib import Path
    from types import SimpleNamespace

    from keyshot_torch.evaluation.odometry_run import odometry_metrics

    odometry = StereoOdometry(_rig(), AtFrames({3, 6, 9}), _inertial_config(), imu=_imu_model(),
                              front_end=ExactFrontEnd())
    result = odometry.run(_imu_frames(20, (4, 17)))
    metrics, _ = odometry_metrics(SimpleNamespace(groundtruth=None, mav0=Path("world/mav0")), result)
    assert metrics["imu"] == result.imu and len(metrics["imu"]["gaps"]) == 1
    assert metrics["imu"]["gaps"][0]["seconds"] == pytest.approx(0.655)
    stereo = StereoOdometry(_rig(), AtFrames({3}), OdometryConfig(), front_end=ExactFrontEnd()).run(_imu_frames(5))
    assert "imu" not in odometry_metrics(SimpleNamespace(groundtruth=None, mav0=Path("w/mav0")), stereo)[0]
