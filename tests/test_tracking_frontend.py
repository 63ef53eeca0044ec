"""The stereo tracking front end: features, map points, and whole runs on real and rendered stereo."""
from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from conftest import PROJECT_ROOT, shared_path
from keyshot_torch.config import load_config
from keyshot_torch.errors import InputError, ShapeError
from keyshot_torch.geometry import so3_exp
from keyshot_torch.sources.euroc import EurocSequence
from keyshot_torch.synth.config import RenderConfig, SynthConfig
from keyshot_torch.synth.generate import generate_world
from keyshot_torch.synth.render import Renderer
from keyshot_torch.synth.world import SyntheticSequence
from keyshot_torch.tracking.corners import FeatureConfig, FeatureTracker, cell_of, detect_features
from keyshot_torch.tracking.frontend import (
    FrontEndConfig,
    StereoFrontEnd,
    groundtruth_cam0_poses,
    interpolate_poses,
    stereo_observations,
)
from keyshot_torch.tracking.mappoints import MapPoints
from keyshot_torch.tracking.stereo import backproject
from keyshot_torch.types import StereoFrame

MH01 = PROJECT_ROOT / "configs/synth/euroc_mh01.yaml"


def texture(height=240, width=320, seed=0) -> np.ndarray:
    noise = np.random.default_rng(seed).uniform(0, 255, (height, width)).astype(np.float32)
    return cv2.normalize(cv2.GaussianBlur(noise, (0, 0), 1.5), None, 20, 235, cv2.NORM_MINMAX).astype(np.uint8)


def shifted(image: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """Content moved by ``(dx, dy)`` pixels."""
    M = np.array([[1.0, 0.0, dx], [0.0, 1.0, dy]])
    return cv2.warpAffine(image, M, image.shape[::-1], flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)


# ----------------------------------------------------------------------------------------- features

def test_detection_fills_every_cell_up_to_its_share():
    image = texture()
    config = FeatureConfig(max_features=96, grid_cols=4, grid_rows=3)  # a share of 8 per cell
    uv = detect_features(image, config)
    counts = np.bincount(cell_of(uv, (320, 240), (4, 3)), minlength=12)
    assert counts.tolist() == [8] * 12
    existing = uv[cell_of(uv, (320, 240), (4, 3)) == 0][:5]  # five points of cell 0 already tracked
    more = detect_features(image, config, existing)
    assert np.bincount(cell_of(more, (320, 240), (4, 3)), minlength=12)[0] == 3
    assert len(more) == 96 - 5
    assert np.min(np.linalg.norm(more[:, None] - existing[None], axis=2)) >= config.min_distance_px - 1


def test_blank_image_has_no_features():
    assert detect_features(np.full((240, 320), 77, np.uint8), FeatureConfig()).shape == (0, 2)


def test_tracker_follows_a_known_shift_and_keeps_ids():
    image = texture()
    tracker = FeatureTracker(FeatureConfig(max_features=150))
    ids0, uv0 = (a.copy() for a in tracker.track(image))
    ids1, uv1 = tracker.track(shifted(image, 2.3, -1.7))
    kept = np.isin(ids0, ids1)
    assert kept.mean() > 0.9
    assert np.all(np.diff(ids1) > 0) and ids1.dtype == np.int64
    motion = uv1[np.isin(ids1, ids0)] - uv0[kept]
    assert np.median(np.abs(motion - [2.3, -1.7]), axis=0).max() < 0.05
    # points carried out of the image are dropped, new ones get new ids
    ids2, _ = tracker.track(shifted(image, 2.3 + 150, -1.7))
    fresh = ids2[~np.isin(ids2, ids1)]
    assert len(fresh) > 0 and fresh.min() > ids1.max()


def test_tracker_rejects_a_size_change():
    tracker = FeatureTracker()
    tracker.track(texture())
    with pytest.raises(ShapeError, match="earlier frames"):
        tracker.track(texture(120, 160))


# ----------------------------------------------------------------------------------------- map points

def test_map_points_running_mean_counts_and_cull():
    store = MapPoints(max_unseen_frames=2)
    nan = np.full(3, np.nan)
    store.update(0, np.array([3, 7]), np.array([[1.0, 0, 0], [0, 2.0, 0]]), np.array([[0, 0, 1.0], nan]))
    store.update(1, np.array([3, 5]), np.array([[3.0, 0, 0], [0, 0, 5.0]]), np.array([[0, 1.0, 0], [1.0, 0, 0]]))
    store.update(2, np.array([3]), np.array([nan]), np.array([nan]))
    assert store.ids.tolist() == [3, 5, 7]
    assert store.observations.tolist() == [3, 1, 1]
    assert store.positions(np.array([3, 5, 7])) == pytest.approx(np.array([[2.0, 0, 0], [0, 0, 5.0], [0, 2.0, 0]]))
    normals = store.normals(np.array([3, 7]))
    assert normals[0] == pytest.approx([0, np.sqrt(0.5), np.sqrt(0.5)])
    assert np.isnan(normals[1]).all()
    assert store.cull(3) == 1 and store.ids.tolist() == [3, 5]  # 7 was last seen 3 frames ago
    with pytest.raises(ShapeError, match="not in the map"):
        store.positions(np.array([7]))


# ----------------------------------------------------------------------------------------- real EuRoC

@pytest.fixture(scope="module")
def euroc():
    return EurocSequence(shared_path("euroc_micro_V1_01"))


@pytest.fixture(scope="module")
def static_run(euroc):
    front_end = StereoFrontEnd(euroc.rig)
    return front_end, [front_end.process(frame) for frame in euroc.stereo_frames(stop=41)]


def test_static_window_keeps_its_tracks(static_run):
    _, observations = static_run
    first, later = observations[0], observations[40]
    assert len(observations) == 41
    assert 600 <= first.num_points <= FeatureConfig().max_features
    assert np.isin(first.point_ids, later.point_ids).mean() > 0.7
    common, i0, i1 = np.intersect1d(first.point_ids, later.point_ids, return_indices=True)
    assert np.median(np.linalg.norm(first.uv[i0] - later.uv[i1], axis=1)) < 0.5
    for obs in observations:
        assert obs.point_ids.dtype == np.int64 and np.all(np.diff(obs.point_ids) > 0)
        assert obs.T_world_cam is None and obs.image is None and obs.image_size == (752, 480)


def test_static_window_depths_and_points_stay_still(static_run):
    front_end, observations = static_run
    first, later = observations[0], observations[40]
    depth = first.depth_m[np.isfinite(first.depth_m)]
    assert len(depth) > 0.6 * first.num_points
    assert np.all(depth > 0) and 1.0 < np.median(depth) < 10.0
    common, i0, i1 = np.intersect1d(first.point_ids, later.point_ids, return_indices=True)
    # this frame's own triangulations, and the fused map positions, barely move
    p0 = backproject(first.uv, first.depth_m, front_end.camera)[i0]
    p1 = backproject(later.uv, later.depth_m, front_end.camera)[i1]
    assert np.nanmedian(np.linalg.norm(p0 - p1, axis=1)) < 0.02
    moved = np.linalg.norm(first.positions_xyz[i0] - later.positions_xyz[i1], axis=1)
    assert np.isfinite(moved).mean() > 0.6 and np.nanmedian(moved) < 0.02
    normals = later.normals_xyz[np.isfinite(later.normals_xyz[:, 0])]
    assert len(normals) > 0.4 * later.num_points
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)


def test_groundtruth_poses_put_points_in_the_world(euroc):
    observations = list(stereo_observations(euroc, poses="groundtruth", stop=3))
    front_end = StereoFrontEnd(euroc.rig)
    gt = euroc.groundtruth
    assert gt.t_ns[0] == euroc.cam0_t_ns[0]
    expected = gt.poses[0] @ euroc.cam0.T_body_cam @ front_end.T_cam0_rect
    first = observations[0]
    assert np.allclose(first.T_world_cam, expected)
    # on the first frame the map position is that frame's triangulation, moved into the world
    local = backproject(first.uv, first.depth_m, front_end.camera)
    world = local @ expected[:3, :3].T + expected[:3, 3]
    assert np.isfinite(world[:, 0]).sum() > 500
    assert np.allclose(first.positions_xyz, world, equal_nan=True)
    # frames at a ground-truth time get that pose exactly (the others are interpolated)
    poses = groundtruth_cam0_poses(euroc)
    exact = np.isin(euroc.cam0_t_ns, gt.t_ns)
    assert exact.mean() > 0.5
    rows = np.searchsorted(gt.t_ns, euroc.cam0_t_ns[exact])
    assert np.allclose(poses[exact], gt.poses[rows] @ euroc.cam0.T_body_cam)
    later = next(stereo_observations(euroc, poses="groundtruth", start=7))
    assert later.index == 7 and np.allclose(later.T_world_cam, poses[7] @ front_end.T_cam0_rect)
    with pytest.raises(InputError, match="groundtruth"):
        next(stereo_observations(euroc, poses="estimate"))


def test_same_input_same_observations(euroc):
    runs = [list(stereo_observations(euroc, stop=6)) for _ in range(2)]
    for a, b in zip(*runs):
        for name in ("point_ids", "uv", "depth_m", "positions_xyz", "normals_xyz"):
            assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name


def test_blank_frames_and_missing_right_images(euroc):
    front_end = StereoFrontEnd(euroc.rig, FrontEndConfig(keep_image=True))
    frames = list(euroc.stereo_frames(stop=3))
    blank = np.full((480, 752), 128, np.uint8)
    empty = front_end.process(StereoFrame(0, frames[0].t_ns, blank, blank))
    assert empty.num_points == 0 and empty.uv.shape == (0, 2) and empty.positions_xyz.shape == (0, 3)
    stereo = front_end.process(frames[1])
    assert stereo.num_points > 500 and stereo.image.shape == (480, 752)
    mono = front_end.process(replace(frames[2], right=None))
    assert mono.num_points > 500 and np.isnan(mono.depth_m).all()
    kept = np.isin(stereo.point_ids, mono.point_ids)
    assert kept.mean() > 0.9
    # points triangulated in the stereo frame keep their map positions
    before = stereo.positions_xyz[kept]
    after = mono.positions_xyz[np.isin(mono.point_ids, stereo.point_ids)]
    assert np.array_equal(before, after, equal_nan=True) and np.isfinite(before[:, 0]).mean() > 0.6
    fresh = StereoFrontEnd(euroc.rig).process(replace(frames[0], right=None))
    assert fresh.num_points > 500 and np.isnan(fresh.depth_m).all() and np.isnan(fresh.positions_xyz).all()


def test_bad_input_raises(euroc):
    front_end = StereoFrontEnd(euroc.rig)
    frame = next(euroc.stereo_frames())
    with pytest.raises(ShapeError, match="480x752"):
        front_end.process(replace(frame, left=frame.left[:100]))
    with pytest.raises(ShapeError, match="T_world_cam"):
        front_end.process(frame, T_world_cam=np.eye(3))
    with pytest.raises(InputError, match="StereoRig"):
        StereoFrontEnd(euroc.cam0)


def test_pose_interpolation_known_answer():
    T0, T1 = np.eye(4), np.eye(4)
    T1[:3, :3] = so3_exp(np.array([0.0, 0.0, np.pi / 2]))
    T1[:3, 3] = [2.0, 0.0, 0.0]
    poses = interpolate_poses(np.array([0, 100]), np.stack([T0, T1]), np.array([0, 50, 100]), tolerance_ns=0)
    assert np.allclose(poses[1][:3, :3], so3_exp(np.array([0.0, 0.0, np.pi / 4])))
    assert np.allclose(poses[1][:3, 3], [1.0, 0.0, 0.0])
    assert np.allclose(poses[[0, 2]], [T0, T1])
    with pytest.raises(InputError, match="outside"):
        interpolate_poses(np.array([0, 100]), np.stack([T0, T1]), np.array([120]), tolerance_ns=10)


# ----------------------------------------------------------------------------------------- rendered world

CHECKED_FRAMES = (0, 3, 5)


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """A rendered MH_01 flight (6 noise-free frames) run with ground-truth poses, and the true depth and
    normals of :data:`CHECKED_FRAMES` ray-cast for the rectified left camera."""
    shared_path("euroc_gt", "MH_01_easy.txt")
    out = tmp_path_factory.mktemp("synth") / "mh01"
    config = load_config(SynthConfig, MH01, frames=6, render=RenderConfig(noise_std=0.0))
    generate_world(config, out, config_path=MH01, progress=False)
    sequence = SyntheticSequence(out)
    observations = list(stereo_observations(sequence.euroc, poses="groundtruth"))
    checked = [observations[k] for k in CHECKED_FRAMES]
    front_end = StereoFrontEnd(sequence.euroc.rig)
    truth = Renderer(sequence.scene(), front_end.camera, color=False).render(
        np.stack([obs.T_world_cam for obs in checked]))
    return front_end, checked, truth.depth.numpy(), truth.normals.numpy()


@pytest.mark.slow
def test_rendered_world_depths_and_positions_are_right(synthetic):
    front_end, observations, depth, _ = synthetic
    camera = front_end.camera
    depth_errors, position_errors = [], []
    for k, obs in enumerate(observations):
        pixel = np.round(obs.uv).astype(int)
        true = depth[k][pixel[:, 1], pixel[:, 0]]
        ok = np.isfinite(obs.depth_m) & np.isfinite(true)
        assert ok.mean() > 0.8
        depth_errors.append(np.abs(obs.depth_m[ok] - true[ok]) / true[ok])
        # the fused world position, seen from this frame's true pose, lies on the rendered surface
        T_cam_world = np.linalg.inv(obs.T_world_cam)
        local = obs.positions_xyz @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
        u = np.round(camera.fx * local[:, 0] / local[:, 2] + camera.cx)
        v = np.round(camera.fy * local[:, 1] / local[:, 2] + camera.cy)
        seen = np.isfinite(u) & (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
        surface = depth[k][v[seen].astype(int), u[seen].astype(int)]
        position_errors.append(np.abs(local[seen, 2] - surface) / surface)
    assert np.median(np.concatenate(depth_errors)) < 0.02
    assert np.median(np.concatenate(position_errors)) < 0.02


@pytest.mark.slow
def test_rendered_world_normals_are_right(synthetic):
    _, observations, _, normals = synthetic
    angles = []
    for k, obs in enumerate(observations):
        pixel = np.round(obs.uv).astype(int)
        true = normals[k][pixel[:, 1], pixel[:, 0]]
        ok = np.isfinite(obs.normals_xyz[:, 0]) & (np.linalg.norm(true, axis=1) > 0.5)
        assert ok.mean() > 0.6
        cos = np.clip((obs.normals_xyz[ok] * true[ok]).sum(axis=1), -1.0, 1.0)
        angles.append(np.degrees(np.arccos(cos)))
    assert np.median(np.concatenate(angles)) < 10.0


@pytest.mark.slow
def test_rendered_world_ground_truth_pose_matches_the_rig(synthetic):
    front_end, observations, _, _ = synthetic
    assert front_end.baseline_m == pytest.approx(0.11, abs=1e-6)
    assert observations[0].baseline_m == pytest.approx(0.11, abs=1e-6)
    assert np.allclose(front_end.T_cam0_rect[:3, :3], np.eye(3), atol=1e-9)  # an ideal rig needs no rotation
