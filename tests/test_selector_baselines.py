"""ORB-SLAM3, VINS-Mono and interval baselines: each rule fires in a constructed case."""
from __future__ import annotations

import numpy as np
import pytest

from keyshot_torch.errors import InputError
from keyshot_torch.selectors import make_selector, run_selector

from selector_worlds import (ImuModel, id_frame, make_sequence, prism_world, still_path, translate_path,
                             wall_world)

FAR, CLOSE = 10.0, 1.0  # metres; close = below 35 x 0.11 m


def keyframes(decisions):
    return [(d.index, d.reason) for d in decisions if d.is_keyframe]


def frames_of(id_lists, depth=FAR):
    return [id_frame(i, ids, depth=np.full(len(ids), depth)) for i, ids in enumerate(id_lists)]


def orb(sensor="stereo", **params):
    return make_selector("orbslam3", {"sensor": sensor, **params})


BUSY = {"mapping_frames_per_keyframe": 1000}  # local mapping never idle again after the first key-frame
BASE = np.arange(200)


# ---- ORB-SLAM3 ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("sensor", ["monocular", "stereo"])
def test_orb_still_camera_inserts_nothing(sensor):
    decisions, stats = run_selector(orb(sensor), frames_of([BASE] * 60))
    assert keyframes(decisions) == [(0, "first")]
    assert stats[30]["c1a"] and stats[30]["c1b"] and not stats[30]["c2"]


@pytest.mark.parametrize("sensor", ["imu_monocular", "imu_stereo"])
def test_orb_inertial_modes_insert_every_half_second(sensor):
    decisions, _ = run_selector(orb(sensor), frames_of([np.arange(400)] * 45))
    assert keyframes(decisions) == [(0, "first"), (10, "orb_c3"), (20, "orb_c3"), (30, "orb_c3"), (40, "orb_c3")]


def test_orb_c1b_with_idle_mapping_and_the_few_keyframe_ratio():
    half, third = BASE[:100], BASE[:70]  # 0.5 and 0.35 of the reference's 200 points
    decisions, stats = run_selector(orb(), frames_of([BASE, half, half, third, third]))
    assert keyframes(decisions) == [(0, "first"), (3, "orb_c1b")]  # thRefRatio 0.4 with one key-frame
    assert stats[1]["ref_matches"] == 200 and stats[1]["inliers"] == 100
    decisions, _ = run_selector(orb(), frames_of([BASE, BASE[:70], BASE[:70], BASE[:50]]))
    assert keyframes(decisions) == [(0, "first"), (1, "orb_c1b"), (3, "orb_c1b")]  # then 0.75: 50 < 52.5


def test_orb_c1a_fires_after_max_frames_when_mapping_is_busy():
    decisions, stats = run_selector(orb(**BUSY), frames_of([BASE] + [BASE[:70]] * 25))
    assert keyframes(decisions) == [(0, "first"), (20, "orb_c1a")]  # mMaxFrames = fps = 20
    assert stats[5]["c2"] and not stats[5]["c1b"] and not stats[5]["c1c"]
    decisions, _ = run_selector(orb(fps=10, **BUSY), frames_of([BASE] + [BASE[:70]] * 25))
    assert keyframes(decisions) == [(0, "first"), (10, "orb_c1a")]


def test_orb_sweep_parameters_replace_thratio_and_max_frames():
    # after the key-frame of 70 points: 60 and 50 tracked; thRefRatio 0.75 inserts at 50 (< 52.5), 0.6 never
    # (< 42), 0.9 at 60 (< 63) and again at 50 (< 0.9 * 60)
    frames = frames_of([BASE, BASE[:70], BASE[:70], BASE[:60], BASE[:50]])
    assert keyframes(run_selector(orb(), frames)[0]) == [(0, "first"), (1, "orb_c1b"), (4, "orb_c1b")]
    assert keyframes(run_selector(orb(ref_ratio=0.6), frames)[0]) == [(0, "first"), (1, "orb_c1b")]
    assert keyframes(run_selector(orb(ref_ratio=0.9), frames)[0]) == [(0, "first"), (1, "orb_c1b"), (3, "orb_c1b"),
                                                                    (4, "orb_c1b")]
    decisions, _ = run_selector(orb(max_frames=7, **BUSY), frames_of([BASE] + [BASE[:70]] * 25))
    assert keyframes(decisions) == [(0, "first"), (7, "orb_c1a")]  # mMaxFrames 7 instead of 20
    with pytest.raises(InputError, match="ref_ratio"):
        orb(ref_ratio=0.0)
    with pytest.raises(InputError, match="max_frames"):
        orb(max_frames=0)


def test_orb_c1c_weak_tracking_in_stereo_only():
    frames = frames_of([BASE] + [BASE[:40]] * 12)  # 40 < 0.25 * 200
    decisions, _ = run_selector(orb(**BUSY), frames)
    assert keyframes(decisions)[:2] == [(0, "first"), (1, "orb_c1c")]
    decisions, _ = run_selector(orb("imu_stereo", **BUSY), frames)  # ORB-SLAM3 has no c1c with an IMU
    assert keyframes(decisions) == [(0, "first"), (10, "orb_c3")]


def test_orb_c2_needs_lost_matches_and_more_than_15_inliers():
    decisions, stats = run_selector(orb(), frames_of([BASE] + [BASE[:100]] * 30))  # 0.5 > 0.4
    assert keyframes(decisions) == [(0, "first")]
    assert stats[25]["c1a"] and not stats[25]["c2"]
    decisions, stats = run_selector(orb(), frames_of([BASE] + [BASE[:15]] * 30))
    assert keyframes(decisions) == [(0, "first")]
    assert stats[5]["c1c"] and not stats[5]["c2"]


def test_orb_close_points_rule():
    frames = [id_frame(0, BASE, depth=np.full(200, FAR))]
    for k in range(1, 4):
        ids = np.concatenate([BASE, 1000 + 100 * k + np.arange(80)])  # 80 new close points each frame
        frames.append(id_frame(k, ids, depth=np.concatenate([np.full(200, FAR), np.full(80, CLOSE)])))
    decisions, stats = run_selector(orb(**BUSY), frames)
    assert stats[1]["tracked_close"] == 0 and stats[1]["non_tracked_close"] == 80
    assert keyframes(decisions)[:2] == [(0, "first"), (1, "orb_c1c")]  # all 200 inliers kept: only the close rule
    decisions, _ = run_selector(orb("monocular"), frames)
    assert keyframes(decisions) == [(0, "first")]  # monocular has no close-point rule


def test_orb_local_mapping_queue_limits_stereo_insertions():
    frames = []
    for k in range(12):
        ids = np.concatenate([BASE, 1000 + 100 * k + np.arange(80)])
        frames.append(id_frame(k, ids, depth=np.concatenate([np.full(200, FAR), np.full(80, CLOSE)])))
    decisions, stats = run_selector(orb(mapping_frames_per_keyframe=5), frames)
    assert [i for i, _ in keyframes(decisions)] == [0, 1, 2, 8]  # busy: insert while fewer than 3 queued
    assert not stats[1]["mapping_idle"]


def test_orb_observation_counts_and_min_observations():
    """Monocular: the first key-frame counts two observations (two-view initialisation); nMinObs is 3 from the
    third key-frame on."""
    f0 = np.arange(100)
    f1 = np.concatenate([np.arange(80), 100 + np.arange(20)])
    f3 = np.concatenate([np.arange(50), 100 + np.arange(20), 200 + np.arange(30)])
    decisions, stats = run_selector(orb("monocular"), frames_of([f0, f1, f1, f3, f3]))
    assert keyframes(decisions) == [(0, "first"), (1, "orb_c1b"), (3, "orb_c1b")]
    assert stats[2]["ref_matches"] == 80  # key-frame 1's points seen twice or more
    assert stats[4]["ref_matches"] == 50  # only the points seen by all three key-frames


def test_orb_imu_monocular_few_inliers_rule():
    decisions, stats = run_selector(orb("imu_monocular"), frames_of([np.arange(60)] * 3))
    assert keyframes(decisions) == [(0, "first"), (1, "orb_c4"), (2, "orb_c4")]


def test_orb_stereo_needs_depth_and_baseline():
    with pytest.raises(InputError, match="orbslam3.*depth_m"):
        run_selector(orb(), [id_frame(0, BASE)])
    with pytest.raises(InputError, match="baseline"):
        run_selector(orb(), [id_frame(0, BASE, depth=np.full(200, FAR), baseline_m=0.0)])
    decisions, _ = run_selector(orb("monocular"), [id_frame(i, BASE) for i in range(3)])
    assert keyframes(decisions) == [(0, "first")]


# ---- VINS-Mono ---------------------------------------------------------------------------------------------

def test_vins_still_camera_inserts_nothing():
    seq = make_sequence(prism_world(), still_path(), 60, pixel_noise_px=0.5)
    decisions, stats = run_selector(make_selector("vins"), seq)
    assert keyframes(decisions) == [(0, "first")]
    assert all(s["parallax_px"] < 2 for s in stats[1:])


def test_vins_parallax_threshold_scales_with_the_focal_length():
    """Translating at 0.5 m/s in front of a wall 3 m away: 460 * 0.025 / 3 = 3.8 px per frame."""
    seq = make_sequence(wall_world(), translate_path(velocity=(0.5, 0.0, 0.0)), 40)
    decisions, stats = run_selector(make_selector("vins"), seq)
    assert [i for i, _ in keyframes(decisions)] == list(range(0, 40, 3))
    assert stats[1]["parallax_px"] == pytest.approx(460 * 0.025 / 3, rel=1e-6)
    decisions, _ = run_selector(make_selector("vins", {"focal_px": 920}), seq)  # threshold 20 px
    assert [i for i, _ in keyframes(decisions)] == list(range(0, 40, 6))


def test_vins_rotation_compensation():
    """Yawing in place in front of a wall: pure rotation, no parallax once compensated."""
    def yaw(t):
        T = np.eye(4)
        a = np.radians(8.0 * t)
        T[:3, :3] = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        return still_path((0, 0, 0), (0, 1, 0))(0) @ T
    quiet = ImuModel(accel_noise=0, gyro_noise=0, accel_walk=0, gyro_walk=0, accel_bias=(0, 0, 0),
                     gyro_bias=(0, 0, 0))
    seq = make_sequence(wall_world(), yaw, 60, imu=quiet)
    for rotation in ("pose", "gyro", "auto"):
        decisions, stats = run_selector(make_selector("vins", {"rotation": rotation}), seq)
        assert keyframes(decisions) == [(0, "first")], rotation
        assert max(s["parallax_px"] for s in stats[1:]) < 0.5
    decisions, _ = run_selector(make_selector("vins", {"rotation": "none"}), seq)
    assert len(keyframes(decisions)) > 5


def test_vins_tracking_rules():
    frames = [id_frame(0, np.arange(100)), id_frame(1, np.arange(200)), id_frame(2, 100 + np.arange(100)),
              id_frame(3, 100 + np.arange(15))]
    decisions, stats = run_selector(make_selector("vins", {"rotation": "none"}), frames)
    assert keyframes(decisions) == [(0, "first"), (2, "vins_no_common"), (3, "vins_tracking")]
    assert stats[2]["tracked"] == 100 and stats[2]["common"] == 0


def test_vins_explicit_rotation_source_must_exist():
    with pytest.raises(InputError, match="vins.*T_world_cam"):
        run_selector(make_selector("vins", {"rotation": "pose"}), [id_frame(i, np.arange(50)) for i in range(2)])


# ---- interval ----------------------------------------------------------------------------------------------

def test_interval_by_frames_and_by_seconds():
    frames = [id_frame(i, [1]) for i in range(25)]
    decisions, _ = run_selector(make_selector("interval", {"every_frames": 5}), frames)
    assert [i for i, _ in keyframes(decisions)] == [0, 5, 10, 15, 20]
    decisions, _ = run_selector(make_selector("interval", {"every_frames": None, "every_seconds": 0.5}), frames)
    assert keyframes(decisions) == [(0, "first"), (10, "interval"), (20, "interval")]
    decisions, _ = run_selector(make_selector("interval", {"every_frames": 7, "every_seconds": 0.5}), frames)
    assert [i for i, _ in keyframes(decisions)] == [0, 7, 14, 21]
    with pytest.raises(InputError, match="every_frames, every_seconds"):
        make_selector("interval", {"every_frames": None})


def test_interval_fires_on_a_still_camera():
    decisions, _ = run_selector(make_selector("interval"), make_sequence(prism_world(), still_path(), 30))
    assert [i for i, _ in keyframes(decisions)] == [0, 10, 20]
