"""Local mapping on the local-map path: the bundle adjustment over the covisibility graph and key-frame
culling (ORB-SLAM3's ``LocalBundleAdjustment`` and ``KeyFrameCulling``), on constructed maps and a run."""
from __future__ import annotations

import numpy as np

from test_odometry import DT_NS, _rig
from test_odometry_map import PAN_FRAMES, AtFrames, PanFrontEnd, _errors, _frames, _map, _pose, _stereo_view
from keyshot_torch.geometry import so3_exp
from keyshot_torch.odometry import OdometryConfig, StereoOdometry
from keyshot_torch.odometry.backend import ImuModel, KeyframeData, LocalBundleAdjustment
from keyshot_torch.odometry.covisibility_ba import CovisibilityBundleAdjustment
from keyshot_torch.odometry.keyframe_culling import cull_keyframes, is_redundant
from keyshot_torch.types import ImuSamples


def _points(n: int, seed: int, near: float = 2.0, far: float = 3.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-0.8, 0.8, n), rng.uniform(-0.6, 0.6, n), rng.uniform(near, far, n)])


def _build(views, points):
    """A map of key-frames ``k: (x, ids)`` at ``_pose(x)`` with exact stereo observations."""
    world_map = _map()
    for k, (x, ids) in views.items():
        uv, disparity = _stereo_view(world_map, _pose(x), points[ids])
        world_map.add_keyframe(k, k * DT_NS, _pose(x), ids, uv, disparity)
    return world_map


def test_culling_removes_the_keyframe_between_two_near_duplicates():
    points = _points(120, 0)
    P, Q1, Q2 = np.arange(60), np.arange(60, 90), np.arange(90, 120)
    # First key-frame F sees everything; N1 and N2 each add points only F shares; M, between them, sees P only.
    views = {0: (0.0, np.r_[P, Q1, Q2]), 1: (0.01, np.r_[P, Q1]), 2: (0.015, P), 3: (0.02, np.r_[P, Q2])}
    world_map = _build(views, points)
    close = 35 * world_map.baseline_m
    assert is_redundant(world_map, 2, 0.9, 3, close)  # every point of M: 3 other key-frames
    assert not is_redundant(world_map, 1, 0.9, 3, close)  # Q1 (1/3 of N1's points): only F besides N1
    culled = cull_keyframes(world_map, 3, {0, 3}, 0.9, 3, close)
    assert [c.index for c in culled] == [2] and culled[0].neighbour in (0, 1, 3)
    assert sorted(world_map.keyframes) == [0, 1, 3] and world_map.culled == 1
    assert world_map.covisibility(3) == {0: 90, 1: 60}
    assert not is_redundant(world_map, 1, 0.9, 3, close)  # with M gone, P is seen by 2 others only
    # Points beyond the close depth do not count: the same world 10 m away culls nothing.
    far = _build(views, _points(120, 0, 9.0, 10.0))
    assert cull_keyframes(far, 3, {0, 3}, 0.9, 3, close) == []


def test_culling_never_removes_the_first_keyframe():
    points = _points(60, 1)
    ids = np.arange(60)
    world_map = _build({k: (0.001 * k, ids) for k in range(4)}, points)
    assert all(is_redundant(world_map, k, 0.9, 3, 3.5) for k in range(4))
    culled = cull_keyframes(world_map, 3, {0, 3}, 0.9, 3, 3.5)
    # Candidates by shared points (all 60), newest first: 2 goes; then 1 and 0 have 2 other observers left.
    assert [c.index for c in culled] == [2] and sorted(world_map.keyframes) == [0, 1, 3]


def test_covisibility_ba_corrects_a_perturbed_keyframe_and_holds_the_others():
    points = _points(200, 2)
    ids = np.arange(200)
    views = {0: (0.0, ids[:150]), 1: (0.1, ids[:150]), 2: (0.2, ids[20:170]), 3: (0.3, ids[30:180]),
             4: (0.6, ids[160:200])}  # 4 shares 10 points with 2 (and 3): it is no covisible key-frame of 2
    world_map = _build(views, points)
    assert 4 not in world_map.covisibility(2) and world_map.covisibility(2).keys() == {0, 1, 3}
    truth = {k: _pose(x) for k, (x, _) in views.items()}
    # Key-frame 2 is 3 cm and 1 degree off, and its new points were placed from that wrong pose.
    T_wrong = _pose(0.2)
    T_wrong[:3, :3] = so3_exp(np.array([0.0, np.deg2rad(1.0), 0.0]))
    T_wrong[:3, 3] += [0.02, -0.015, 0.015]
    world_map.set_pose(2, T_wrong)
    before = np.linalg.norm(world_map.keyframes[2].T_world_rect[:3, 3] - truth[2][:3, 3])
    ba = CovisibilityBundleAdjustment(world_map, np.eye(4), OdometryConfig(ba_iterations=20))
    updated = ba.optimise(2)
    assert sorted(ba.last_local) == [1, 2, 3] and sorted(ba.last_fixed) == [0, 4]
    assert sorted(updated) == [1, 2, 3]
    after = world_map.keyframes[2].T_world_rect
    assert before > 0.029 and np.linalg.norm(after[:3, 3] - truth[2][:3, 3]) < 1e-3
    assert np.abs(after[:3, :3] - truth[2][:3, :3]).max() < 1e-3
    for k in (0, 4):  # the fixed key-frames stay where they were
        assert np.allclose(world_map.keyframes[k].T_world_rect, truth[k], atol=1e-6)
    assert np.allclose(world_map.positions(ids[:150]), points[:150], atol=5e-3)


def test_culled_keyframes_keep_every_frame_pose_in_a_run():
    config = OdometryConfig(tracking="local-map")
    odometry = StereoOdometry(_rig(), AtFrames(set(range(1, PAN_FRAMES))), config, front_end=PanFrontEnd())
    checked = []
    original = odometry._cull_keyframes

    def checking(current):
        before = np.array([odometry._world_pose(i) for i in range(len(odometry._t_ns))])
        culled = original(current)
        after = np.array([odometry._world_pose(i) for i in range(len(odometry._t_ns))])
        checked.append((len(culled), np.abs(after - before).max()))
        assert all(c.index not in odometry.map.keyframes for c in culled)
        return culled

    odometry._cull_keyframes = checking
    result = odometry.run(_frames(PAN_FRAMES))
    assert not result.failures and len(checked) == PAN_FRAMES  # the first key-frame too
    culls = sum(n for n, _ in checked)
    assert culls >= 1 and max(d for _, d in checked) < 1e-9
    assert 0 in odometry.map.keyframes
    stats = result.map_stats
    assert stats["keyframes_inserted"] == PAN_FRAMES and stats["keyframes_culled"] == culls
    assert stats["keyframes_alive"] == PAN_FRAMES - culls == len(odometry.map.keyframes)
    assert set(odometry._anchor_of) <= set(odometry.map.keyframes)
    assert _errors(result).max() < 1e-4


def test_without_culling_the_keyframes_stay():
    config = OdometryConfig(tracking="local-map", cull_keyframes=False, local_ba="window")
    result = StereoOdometry(_rig(), AtFrames(set(range(1, PAN_FRAMES))), config,
                            front_end=PanFrontEnd()).run(_frames(PAN_FRAMES))
    assert result.map_stats["keyframes_culled"] == 0 and result.map_stats["keyframes_alive"] == PAN_FRAMES


def test_inertial_culling_needs_close_neighbours_and_merges_the_imu_samples():
    points = _points(120, 0)
    P, Q1, Q2 = np.arange(60), np.arange(60, 90), np.arange(90, 120)
    # A later key-frame 4 (the two newest are never culled in inertial mode).
    views = {0: (0.0, np.r_[P, Q1, Q2]), 1: (0.01, np.r_[P, Q1]), 2: (0.015, P), 3: (0.02, np.r_[P, Q2]),
             4: (0.025, np.r_[P, Q2])}
    close = 35 * 0.1
    # Key-frames are 50 ms apart: M's neighbours (1 and 3) are 100 ms apart.
    assert cull_keyframes(_build(views, points), 4, {0, 4}, 0.9, 3, close, max_gap_ns=100_000_000) == []
    culled = cull_keyframes(_build(views, points), 4, {0, 4}, 0.9, 3, close, max_gap_ns=500_000_000)
    assert [c.index for c in culled] == [2]
    # The same map with 4 as the current key-frame and no 4: 2 is then one of the two newest.
    del views[4]
    assert cull_keyframes(_build(views, points), 3, {0, 3}, 0.9, 3, close, max_gap_ns=500_000_000) == []
    # The newest key-frame has no later one: never culled in inertial mode, even when redundant and unprotected.
    world_map = _build({k: (0.001 * k, np.arange(60)) for k in range(5)}, _points(60, 1))
    assert 4 not in [c.index for c in cull_keyframes(world_map, 3, {0, 3}, 0.9, 3, close, 500_000_000)]
    # The window keeps the merged samples: key-frame 3's IMU factor then spans 1 -> 3 with every sample.
    noise = {"gyroscope_noise_density": 1e-4, "accelerometer_noise_density": 1e-3,
             "gyroscope_random_walk": 1e-5, "accelerometer_random_walk": 1e-4}
    ba = LocalBundleAdjustment(_map().camera, 0.1, np.eye(4), OdometryConfig(mode="stereo-inertial"),
                               ImuModel(np.eye(4), noise))
    t = 1_000_000_000 + np.arange(0, 16) * 10_000_000  # 100 Hz, 150 ms
    samples = ImuSamples(t, np.zeros((16, 3)), np.tile([0.0, 0.0, 9.81], (16, 1)))
    for k in range(4):
        start = 1_000_000_000 + (k - 1) * DT_NS
        ba.keyframes.append(KeyframeData(k, 1_000_000_000 + k * DT_NS, np.eye(4), np.zeros(0, np.int64),
                                         np.zeros((0, 2)), np.zeros(0), imu=samples.between(start, start + DT_NS)))
    ba.remove_keyframe(2)
    assert [kf.index for kf in ba.keyframes] == [0, 1, 3]
    assert ba.keyframes[2].imu.t_ns.tolist() == samples.between(1_050_000_000, 1_150_000_000).t_ns.tolist()
    ba.remove_keyframe(7)  # not in the window: nothing changes
    assert [kf.index for kf in ba.keyframes] == [0, 1, 3]
