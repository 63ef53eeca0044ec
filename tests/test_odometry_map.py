"""The odometry's map and tracking against the local map: covisibility, reference key-frame, a frame that left
its last key-frame's view, and the counts ORB-SLAM3's rules read from the map."""
from __future__ import annotations

import numpy as np
import pytest

from test_odometry import BASELINE, DT_NS, T_BODY_CAM0, _rig, project_visible
from keyshot_torch.geometry import so3_exp
from keyshot_torch.odometry import OdometryConfig, StereoOdometry
from keyshot_torch.odometry.map import KeyframeMap
from keyshot_torch.selectors.base import FIRST, Selector, keyframe, non_key
from keyshot_torch.selectors.orbslam3 import OrbSlam3Selector
from keyshot_torch.types import Camera, FrameObservation, StereoFrame

PAN_FRAMES = 21


def _pan_pose(index: int) -> np.ndarray:
    """The camera pans 90 degrees (body x is cam0's -y) over frames 0..10 and back over 10..20, drifting a little."""
    angle = np.deg2rad(9.0) * (index if index <= 10 else 20 - index)
    T = np.eye(4)
    T[:3, :3] = so3_exp(np.array([angle, 0.0, 0.0]))
    T[:3, 3] = [0.01 * index, 0.005 * index, 0.002 * index]
    return T


class PanFrontEnd:
    """Exact stereo observations of points all around the pan axis; a point keeps its id whenever it is seen
    (the front end re-finds it), as if the tracker never lost it."""

    def __init__(self):
        rig = _rig()
        self.camera, self.baseline_m, self.T_cam0_rect = rig.left, BASELINE, np.eye(4)
        rng = np.random.default_rng(3)
        n = 3000
        phi = rng.uniform(-np.pi, np.pi, n)
        r = rng.uniform(3.0, 8.0, n)
        directions = np.column_stack([np.zeros(n), -np.sin(phi), np.cos(phi)])  # around the body x axis
        axis_offset = rng.uniform(-0.6, 0.6, n) * r
        self.points_world = directions * r[:, None] + axis_offset[:, None] * np.array([1.0, 0.0, 0.0])

    def process(self, frame: StereoFrame, T_world_cam: np.ndarray) -> FrameObservation:
        seen, uv, depth_m = project_visible(self.points_world, _pan_pose(frame.index) @ T_BODY_CAM0, self.camera)
        c = self.camera
        return FrameObservation(frame.index, frame.t_ns, (c.width, c.height), seen.astype(np.int64), uv,
                                depth_m=depth_m, imu=frame.imu, baseline_m=BASELINE)


def _frames(n: int):
    blank = np.zeros((2, 2), np.uint8)
    return [StereoFrame(i, 1_000_000_000 + i * DT_NS, blank, blank) for i in range(n)]


class AtFrames(Selector):
    """Key-frames exactly at the given frames (latency 0)."""

    name = "at-frames"

    def __init__(self, frames):
        super().__init__()
        self.frames = set(frames)

    def reset(self):
        pass

    def process(self, obs):
        if obs.index == 0:
            return [keyframe(obs, FIRST)]
        return [keyframe(obs, "at") if obs.index in self.frames else non_key(obs)]


def _errors(result) -> np.ndarray:
    truth = np.array([_pan_pose(i)[:3, 3] for i in range(result.frames)])
    return np.linalg.norm(result.T_world_body[:, :3, 3] - truth, axis=1)


def test_pan_world_views_do_not_overlap_at_the_ends():
    front_end = PanFrontEnd()
    ids = [set(front_end.process(f, None).point_ids.tolist()) for f in _frames(PAN_FRAMES)]
    assert len(ids[10] & ids[20]) == 0 and len(ids[0] & ids[20]) > 300


@pytest.mark.parametrize("back_end", ["closed-form", "local-ba"])
def test_a_frame_out_of_its_last_keyframe_view_is_tracked_on_older_keyframes(back_end):
    config = OdometryConfig(back_end=back_end, tracking="local-map")
    odometry = StereoOdometry(_rig(), AtFrames({5, 10}), config, front_end=PanFrontEnd())
    result = odometry.run(_frames(PAN_FRAMES))
    assert not result.failures
    assert [d.index for d in result.keyframes] == [0, 5, 10]
    assert _errors(result).max() < 1e-4
    truth = np.array([_pan_pose(i) for i in range(PAN_FRAMES)])
    assert np.abs(result.T_world_body[:, :3, :3] - truth[:, :3, :3]).max() < 1e-5
    culled = odometry.map.points_culled  # key-frame 0's points that key-frame 5 did not see, at key-frame 10
    assert result.map_stats == {"keyframes_inserted": 3, "keyframes_culled": 0, "keyframes_alive": 3,
                                "map_points": len(odometry.map), "map_points_culled": culled,
                                "observations_erased": 0, "map_points_refound": 0, "relocalisations": 0} and culled > 0
    # Frame 20 sees nothing of key-frame 10: its reference is an older key-frame, reached through the map.
    record = odometry._recent[20]
    assert record.reference in (0, 5) and record.tracked.sum() > 150


def test_the_last_keyframe_tracking_loses_the_same_frames():
    config = OdometryConfig(back_end="closed-form", tracking="last-keyframe")
    result = StereoOdometry(_rig(), AtFrames({5, 10}), config, front_end=PanFrontEnd()).run(_frames(PAN_FRAMES))
    assert [f.stage for f in result.failures] and all(f.frame_index > 10 for f in result.failures)


class CheckedOrbSlam3(OrbSlam3Selector):
    """ORB-SLAM3's rules that also recompute, from the odometry's map, the counts they should see."""

    odometry: StereoOdometry | None = None

    def reset(self):
        super().reset()
        self.checked: list[tuple] = []

    def process(self, obs):
        decisions = super().process(obs)
        if obs.map_counts is not None:
            world_map = self.odometry.map
            tracked_ids = obs.point_ids[obs.map_counts.tracked]
            reference = world_map.reference_keyframe(tracked_ids)
            ref_ids = sorted(world_map.keyframes[reference].point_ids)
            # Every observation in this world is a stereo one (two counts); key-frames seeing each point:
            seen_by = np.array([sum(p in kf.point_ids for kf in world_map.keyframes.values()) for p in ref_ids])
            n_min = 3 if len(world_map.keyframes) > 2 else 2
            expected = (len(world_map.keyframes), len(set(tracked_ids.tolist())), int((2 * seen_by >= n_min).sum()),
                        reference)
            got = (self.last_stats["keyframes_in_map"], self.last_stats["inliers"], self.last_stats["ref_matches"],
                   obs.map_counts.reference_index)
            self.checked.append((expected, got))
        return decisions


def test_orbslam3_reads_its_counts_from_the_map():
    selector = CheckedOrbSlam3()
    odometry = StereoOdometry(_rig(), selector, OdometryConfig(back_end="closed-form", tracking="local-map"),
                              front_end=PanFrontEnd())
    selector.odometry = odometry
    result = odometry.run(_frames(PAN_FRAMES))
    assert not result.failures and len(result.keyframes) >= 3
    assert len(selector.checked) == PAN_FRAMES - 1
    for expected, got in selector.checked:
        assert got == expected
    # The panning camera's way back re-uses older key-frames' points: the reference is not always the last one.
    keyframes = [d.index for d in result.keyframes]
    late = [exp[3] for exp, _ in selector.checked[-3:]]
    assert any(r != max(k for k in keyframes if k < 20) for r in late)


# ---------------------------------------------------------------------------------------- the map itself

def _map() -> KeyframeMap:
    camera = Camera(640, 480, 500.0, 500.0, 320.0, 240.0)
    return KeyframeMap(camera, 0.1, 0.2, 20.0, min_covisible=15, distance_range_ratio=2.0)


def _stereo_view(world_map: KeyframeMap, T_world_rect: np.ndarray, points_world: np.ndarray):
    c = world_map.camera
    T = np.linalg.inv(T_world_rect)
    p = points_world @ T[:3, :3].T + T[:3, 3]
    uv = np.column_stack([c.fx * p[:, 0] / p[:, 2] + c.cx, c.fy * p[:, 1] / p[:, 2] + c.cy])
    return uv, c.fx * world_map.baseline_m / p[:, 2]


def _pose(x: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = x
    return T


def test_covisibility_reference_and_point_geometry():
    world_map = _map()
    rng = np.random.default_rng(0)
    points = np.column_stack([rng.uniform(-1, 1, 60), rng.uniform(-1, 1, 60), rng.uniform(4, 6, 60)])
    ids = np.arange(60, dtype=np.int64)
    views = {0: (0.0, ids[:40]), 1: (0.5, ids[10:50]), 2: (1.0, ids[35:60])}  # shares: 0-1 30, 1-2 15, 0-2 5
    for k, (x, seen) in views.items():
        uv, disparity = _stereo_view(world_map, _pose(x), points[seen])
        world_map.add_keyframe(k, k * DT_NS, _pose(x), seen, uv, disparity)
    assert len(world_map) == 60
    assert world_map.covisibility(0) == {1: 30}  # 0-2 share 5 < 15: no edge
    assert world_map.covisibility(1) == {0: 30, 2: 15}
    assert world_map.best_covisible(1, 1) == [0]
    assert world_map.reference_keyframe(ids[30:60]) == 2  # shares 25 with key-frame 2, 20 with 1, 10 with 0
    # 2 shares 15 with these points, 1 shares 5; then the first best neighbour not yet chosen (1's is 0).
    assert world_map.local_keyframes(ids[45:60], neighbours=0) == [2, 1]
    assert world_map.local_keyframes(ids[45:60]) == [2, 1, 0]
    assert np.allclose(world_map.positions(ids), points, atol=1e-9)
    # Point 20 is seen from x = 0 and x = 0.5: its viewing direction is the mean of the two unit rays.
    rays = points[20] - np.array([[0.0, 0, 0], [0.5, 0, 0]])
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    expected = rays.sum(axis=0) / np.linalg.norm(rays.sum(axis=0))
    point = world_map.points[20]
    assert np.allclose(point.viewing_direction, expected, atol=1e-12)
    distances = np.linalg.norm(points[20] - np.array([[0.0, 0, 0], [0.5, 0, 0]]), axis=1)
    assert point.min_distance_m == pytest.approx(distances.min() / 2) and point.max_distance_m == pytest.approx(
        distances.max() * 2)
    assert world_map.observation_counts(np.array([20, 5, 999])).tolist() == [4, 2, 0]
    # In view: a camera 50 m away along the axis sees them out of their distance range; turned away, not at all.
    assert world_map.in_view(ids[:40], _pose(0.0)).all()
    far = np.eye(4)
    far[2, 3] = -50.0
    assert not world_map.in_view(ids[:40], far).any()
    back = np.diag([-1.0, 1.0, -1.0, 1.0])
    assert not world_map.in_view(ids[:40], back).any()
    # Erasing key-frame 1 removes its links and the points only it saw.
    world_map.erase_keyframe(1)
    assert world_map.covisibility(0) == {} and world_map.covisibility(2) == {}
    assert 45 in world_map.points and sorted(world_map.points[20].observations) == [0]
    assert world_map.culled == 1 and np.allclose(world_map.positions(ids[:40]), points[:40], atol=1e-9)


def test_recent_map_points_are_culled_as_in_orbslam3():
    world_map = _map()
    rng = np.random.default_rng(1)
    points = np.column_stack([rng.uniform(-1, 1, 40), rng.uniform(-1, 1, 40), rng.uniform(4, 6, 40)])
    ids = np.arange(40, dtype=np.int64)
    # Key-frame 0 creates 0..29; key-frame 1 sees 0..19 and creates 30..39; key-frames 2, 3 see only 30..39.
    views = [(0.0, ids[:30]), (0.1, ids[:40][np.r_[0:20, 30:40]]), (0.2, ids[30:]), (0.3, ids[30:])]
    dropped = []
    for k, (x, seen) in enumerate(views):
        uv, disparity = _stereo_view(world_map, _pose(x), points[seen])
        world_map.add_keyframe(k, k * DT_NS, _pose(x), seen, uv, disparity)
        if k == 0:
            world_map.points[5].visible = 5  # predicted in view 5 times, found once: ratio 0.2 < 0.25
        dropped.append(world_map.cull_recent_points(0.25, 3))
    # After key-frame 0: point 5 (found ratio); key-frame 1 creates it anew (its id is no map point).
    # After key-frame 2: 20..29, seen by key-frame 0 alone (2 observations <= 3) two key-frames after their
    # creation; 0..19 have 4. After key-frame 3: the new 5 (key-frame 1 alone); 30..39 have 6.
    assert dropped == [1, 0, 10, 1]
    assert sorted(world_map.points) == sorted(set(range(40)) - {5} - set(range(20, 30)))
    assert world_map.points_culled == 12 and 25 not in world_map.keyframes[0].point_ids
    assert world_map.covisibility(0) == {1: 19}


# ---------------------------------------------------------------------------------------- re-finding by projection

@pytest.mark.parametrize("refind", [True, False])
def test_points_whose_tracks_were_lost_are_found_again_by_projection(refind):
    from test_odometry import ExactFrontEnd, _frames as straight_frames, _position_errors

    lost_at = 12  # every track is lost there: the same points come back under new ids (landmark + 10000)
    config = OdometryConfig(tracking="local-map", refind_by_projection=refind)
    odometry = StereoOdometry(_rig(), AtFrames({4, 8, 16, 20}), config, front_end=ExactFrontEnd(lost_at=lost_at))
    observations = [odometry.process(frame)[0] for frame in straight_frames(24)]
    result = odometry.result()
    if not refind:
        assert [(f.frame_index, f.stage) for f in result.failures] == [(lost_at, "track")]
        return
    assert not result.failures and _position_errors(result).max() < 1e-3
    world_map = odometry.map
    refound = result.map_stats["map_points_refound"]
    assert refound > 150 and len(world_map.aliases) == refound
    # The frames after the loss track the old map points through the aliases, as many as before the loss:
    # the counts ORB-SLAM3's rules read follow the map, not the tracker's ids.
    before, after = observations[lost_at - 1], observations[lost_at + 1]
    assert after.map_counts.inliers >= 0.9 * before.map_counts.inliers
    resolved = world_map.resolve(after.point_ids[after.map_counts.tracked])
    assert np.count_nonzero(resolved < 10_000) >= 0.95 * len(resolved)  # old points, not new ones
    # Key-frame 16 observes the old points: a landmark is one map point, but for the few the matching refused
    # (two candidates within the radius).
    landmarks = [pid % 10_000 for pid in world_map.points]
    assert len(landmarks) - len(set(landmarks)) <= 0.03 * len(landmarks)
