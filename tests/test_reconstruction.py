"""Dense reconstruction: SGBM on Tsukuba, points and normals, voxel merging, Poisson, PLY, the command."""
from __future__ import annotations

import json
import shutil
from dataclasses import replace

import cv2
import numpy as np
import pytest

from conftest import shared_path
from keyshot_torch.commands.reconstruct import reconstruct_command
from keyshot_torch.config import load_config
from keyshot_torch.errors import FormatError, InputError
from keyshot_torch.evaluation.reconstruction_accuracy import distance_to_quads
from keyshot_torch.reconstruction.config import DenseConfig, ReconstructionConfig, SurfaceConfig, VoxelConfig
from keyshot_torch.reconstruction.dense import (
    PointCloud,
    compute_disparity,
    left_right_check,
    point_map,
    points_from_disparity,
)
from keyshot_torch.reconstruction.io import read_mesh_ply, read_points_ply, write_mesh_ply, write_points_ply
from keyshot_torch.reconstruction.run import keyframe_poses, poses_at
from keyshot_torch.reconstruction.surface import TriangleMesh, reconstruct_surface
from keyshot_torch.reconstruction.voxel import VoxelMap, view_cuboid
from keyshot_torch.types import Camera

CAMERA = Camera(width=160, height=120, fx=100.0, fy=100.0, cx=79.5, cy=59.5)


# ----------------------------------------------------------------------------------------- helpers

def plane_cloud(n: int, rng: np.random.Generator, z: float = 2.0, color=None) -> PointCloud:
    """Points on the plane ``z`` in a camera frame, facing the camera, random gray levels (or ``color``)."""
    xy = rng.uniform(-0.5, 0.5, (n, 2)) * z
    colors = (np.full((n, 3), color, np.uint8) if color is not None
              else np.repeat(rng.integers(0, 256, (n, 1), dtype=np.uint8), 3, axis=1))
    return PointCloud(np.c_[xy, np.full(n, z)], np.tile(np.float32([0, 0, -1]), (n, 1)), colors)


def translation(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = x, y, z
    return T


# ----------------------------------------------------------------------------------------- dense stereo

@pytest.fixture(scope="module")
def tsukuba():
    folder = shared_path("stereo_tsukuba")
    left = cv2.imread(str(folder / "imL2l.bmp"), cv2.IMREAD_GRAYSCALE)
    right = cv2.imread(str(folder / "imL2.bmp"), cv2.IMREAD_GRAYSCALE)
    truth = cv2.imread(str(folder / "groundtruth.bmp"), cv2.IMREAD_GRAYSCALE).astype(np.float32) / 16.0
    return left, right, truth


def test_tsukuba_bad1_and_mean_error(tsukuba):
    """Measured: with the left-right check 95.9 % of the known pixels keep a disparity, bad-1 3.8 % of
    them (7.7 % when pixels without a disparity count as bad), mean error 0.245 px; without it 5.1 %."""
    left, right, truth = tsukuba
    known = truth > 0  # 0 marks the unknown border
    assert truth[known].min() == 5 and truth[known].max() == 14  # x16 scale: disparities 5..14 px
    config = DenseConfig(num_disparities=16)
    disparity = compute_disparity(left, right, config)
    found = known & np.isfinite(disparity)
    error = np.abs(disparity - truth)
    bad1 = float((error[found] > 1).mean())
    assert found.sum() / known.sum() > 0.93
    assert bad1 < 0.05
    assert float(np.mean(~(error[known] <= 1))) < 0.09  # missing pixels counted as bad
    assert error[found].mean() < 0.3
    unchecked = compute_disparity(left, right, replace(config, lr_check=False))
    assert (np.abs(unchecked - truth)[known & np.isfinite(unchecked)] > 1).mean() > bad1 + 0.01
    # swapping the images gives nonsense: the files are the left and the right view as named
    swapped = compute_disparity(right, left, config)
    assert np.mean(np.abs(swapped - truth)[known & np.isfinite(swapped)] > 1) > 0.5


def test_left_right_check_keeps_consistent_pixels():
    left = np.full((3, 10), 2.0, np.float32)
    right = np.full((3, 10), 2.0, np.float32)
    right[1, 3] = 5.0  # the match of left pixel (1, 5)
    mask = left_right_check(left, right, 1.0)
    assert not mask[1, 5] and mask[1, 6] and mask[0, 5]
    assert not mask[:, :2].any()  # matches left of the right image's first column


def test_points_of_a_fronto_parallel_and_a_tilted_plane():
    config = DenseConfig(pixel_stride=1, border_px=0, min_depth_m=0.1)
    baseline = 0.1
    flat = np.full((CAMERA.height, CAMERA.width), 5.0, np.float32)  # z = fx b / d = 2 m
    cloud = points_from_disparity(flat, CAMERA, baseline, np.zeros(flat.shape, np.uint8), config)
    assert np.allclose(cloud.positions_xyz[:, 2], 2.0)
    assert np.allclose(cloud.normals_xyz, [0, 0, -1], atol=1e-5)
    u, v = 100.0, 20.0
    expected = [(u - CAMERA.cx) * 0.02, (v - CAMERA.cy) * 0.02, 2.0]  # x = (u - cx) z / fx
    assert np.any(np.all(np.isclose(cloud.positions_xyz, expected), axis=1))

    normal = np.array([0.5, -0.3, -1.0]) / np.linalg.norm([0.5, -0.3, -1.0])  # plane n . X = n . (0, 0, 3)
    uu, vv = np.meshgrid(np.arange(CAMERA.width), np.arange(CAMERA.height))
    rays = np.dstack([(uu - CAMERA.cx) / CAMERA.fx, (vv - CAMERA.cy) / CAMERA.fy, np.ones(uu.shape)])
    depth = (normal @ [0, 0, 3.0]) / (rays @ normal)
    tilted = (CAMERA.fx * baseline / depth).astype(np.float32)
    cloud = points_from_disparity(tilted, CAMERA, baseline, np.zeros(tilted.shape, np.uint8), config)
    assert len(cloud) > 0.8 * tilted.size
    angle = np.degrees(np.arccos(np.clip(cloud.normals_xyz @ normal, -1, 1)))
    assert angle.max() < 0.5
    assert np.allclose(cloud.positions_xyz @ normal, normal @ [0, 0, 3.0], atol=1e-4)


def test_depth_edges_and_invalid_pixels_give_no_points():
    config = DenseConfig(pixel_stride=1, border_px=0, normal_radius_px=2, min_depth_m=0.1)
    disparity = np.full((CAMERA.height, CAMERA.width), 5.0, np.float32)
    disparity[:, 80:] = 10.0  # a step from 2 m to 1 m at column 80
    disparity[10:20, 10:20] = np.nan
    points = point_map(disparity, CAMERA, 0.1)
    assert np.isnan(points[15, 15]).all() and np.isclose(points[0, 0, 2], 2.0)
    cloud = points_from_disparity(disparity, CAMERA, 0.1, np.zeros(disparity.shape, np.uint8), config)
    column = np.round(cloud.positions_xyz[:, 0] / cloud.positions_xyz[:, 2] * CAMERA.fx + CAMERA.cx)
    assert not np.any((column >= 79) & (column <= 80))  # both sides of the step
    assert np.allclose(cloud.normals_xyz, [0, 0, -1], atol=1e-5)
    assert len(cloud) < disparity.size - 100
    far = points_from_disparity(disparity, CAMERA, 0.1, np.zeros(disparity.shape, np.uint8),
                                replace(config, max_depth_m=1.5))
    assert np.allclose(far.positions_xyz[:, 2], 1.0)


# ----------------------------------------------------------------------------------------- voxel map

def test_cuboid_spans_the_main_depth_range_and_field_of_view():
    depths = np.linspace(1.0, 5.0, 1001)
    cuboid = view_cuboid(CAMERA, depths, VoxelConfig(depth_quantiles=(0.1, 0.9), fov_fraction=0.5))
    assert np.allclose(cuboid.min_xyz[2], 1.4) and np.allclose(cuboid.max_xyz[2], 4.6)
    assert np.isclose(cuboid.max_xyz[0], 0.5 * 4.6 * 80 / 100) and np.isclose(cuboid.min_xyz[1], -0.5 * 4.6 * 0.6)
    assert view_cuboid(CAMERA, np.zeros(0)) is None


def test_same_view_twice_merges_into_the_same_points():
    rng = np.random.default_rng(0)
    cloud = plane_cloud(3000, rng, color=(200, 100, 50))
    voxels = VoxelMap(CAMERA, VoxelConfig(voxel_size_m=0.1))
    first = voxels.integrate(cloud, np.eye(4), 0)
    positions = voxels.positions_xyz.copy()
    second = voxels.integrate(cloud, np.eye(4), 1)
    assert first.merged_points == second.merged_points == len(voxels) < len(cloud) / 3
    assert second.old_in_cuboid == len(positions)
    assert np.allclose(np.sort(voxels.positions_xyz, 0), np.sort(positions, 0))
    assert voxels.weights.sum() == 2 * first.new_in_cuboid and np.all(voxels.last_seen == 1)
    # every merged point lies on the plane, with the plane's colour and normal
    assert np.allclose(voxels.positions_xyz[:, 2], 2.0) and np.allclose(voxels.normals_xyz, [0, 0, -1])
    assert np.all(voxels.cloud().colors_rgb == [200, 100, 50])


def test_voxel_keeps_disagreeing_colours_and_normals_apart():
    config = VoxelConfig(voxel_size_m=0.1, depth_quantiles=(0.0, 1.0), color_threshold=30,
                         normal_threshold_deg=30, max_points_per_voxel=4)
    center = np.array([0.05, 0.05, 2.05])
    positions = np.tile(center, (8, 1)) + np.linspace(-0.01, 0.01, 8)[:, None]
    facing = np.float32([0, 0, -1])
    side = np.float32([-1, 0, 0])
    normals = np.array([facing, facing, facing, side, facing, facing, facing, facing], np.float32)
    gray = [10, 20, 30, 10, 200, 210, 120, 120]  # three colour groups; one point of group 1 faces sideways
    colors = np.repeat(np.array(gray, np.uint8)[:, None], 3, axis=1)
    # a second point far away makes the cuboid deep enough to hold the voxel
    cloud = PointCloud(np.r_[positions, [[0, 0, 3.0]]], np.r_[normals, [facing]],
                       np.r_[colors, np.zeros((1, 3), np.uint8)])
    voxels = VoxelMap(CAMERA, config)
    stats = voxels.integrate(cloud, np.eye(4), 0)
    near = np.linalg.norm(voxels.positions_xyz - center, axis=1) < 0.05
    merged = sorted(zip(voxels.weights[near].tolist(), voxels.cloud().colors_rgb[near, 0].tolist()))
    # groups {10, 20, 30} (3 points, mean 20), {200, 210}, {120, 120}, and the side-facing 10 alone
    assert merged == [(1.0, 10), (2.0, 120), (2.0, 205), (3.0, 20)]
    assert stats.dropped_by_voxel_cap == 0
    capped = VoxelMap(CAMERA, replace(config, max_points_per_voxel=2))
    stats = capped.integrate(cloud, np.eye(4), 0)
    assert stats.dropped_by_voxel_cap == 4 and int(capped.weights.sum()) == 9 - 4  # 3 + 1 kept, and the far point


def test_cloud_follows_the_key_frame_motion():
    """A wall seen from two poses: the second view's points merge with the first's in the world frame."""
    rng = np.random.default_rng(1)
    config = VoxelConfig(voxel_size_m=0.05)
    wall_world = plane_cloud(4000, rng, z=3.0, color=(90, 90, 90))  # the plane z = 3 in the world
    voxels = VoxelMap(CAMERA, config)
    voxels.integrate(wall_world, np.eye(4), 0)
    T_world_cam = translation(x=0.2, z=0.5)  # moved right and forward: the wall is 2.5 m away
    second = voxels.integrate(wall_world.transformed(np.linalg.inv(T_world_cam)), T_world_cam, 1)
    assert second.old_in_cuboid > 0.5 * len(voxels)
    assert np.allclose(voxels.positions_xyz[:, 2], 3.0)
    assert second.merged_points < second.old_in_cuboid + 0.5 * second.new_in_cuboid
    assert voxels.weights.max() >= 2


def test_point_budget_holds_on_a_long_sequence():
    """60 key-frames flying along a textured wall: the cloud never exceeds the budget and the newest view
    is kept whole, while the raw points grow without bound."""
    rng = np.random.default_rng(2)
    budget = 8000
    voxels = VoxelMap(CAMERA, VoxelConfig(voxel_size_m=0.05, max_points=budget))
    sizes, raw = [], 0
    for k in range(60):
        T_world_cam = translation(x=0.3 * k)
        cloud = plane_cloud(1500, rng, z=2.0)
        stats = voxels.integrate(cloud, T_world_cam, k)
        raw += len(cloud)
        sizes.append(len(voxels))
        assert len(voxels) <= budget and stats.cloud_points == len(voxels)
        cuboid = view_cuboid(CAMERA, cloud.positions_xyz[:, 2], voxels.config)
        in_view = cuboid.contains(voxels.positions_xyz - T_world_cam[:3, 3])
        assert in_view.sum() == stats.merged_points  # the current view is never evicted
    assert max(sizes) == budget and raw > 10 * budget
    assert voxels.positions_xyz.shape == (budget, 3) and np.sum(voxels.last_seen < 50) > 1000


def test_eviction_order():
    """Outside the current view first, then the least observed, then the longest unseen."""
    voxels = VoxelMap(CAMERA, VoxelConfig(max_points=3))
    voxels.positions_xyz = np.arange(15.0).reshape(5, 3)
    voxels.normals_xyz = np.zeros((5, 3), np.float32)
    voxels.colors_rgb = np.zeros((5, 3), np.float32)
    voxels.weights = np.float32([1, 5, 1, 2, 1])
    voxels.last_seen = np.array([3, 1, 2, 4, 9])
    in_view = np.array([False, False, False, False, True])
    assert voxels._enforce_budget(in_view) == 2
    assert voxels.positions_xyz[:, 0].tolist() == [3.0, 9.0, 12.0]  # points 2 (older) and 0 went


# ----------------------------------------------------------------------------------------- surface and PLY

def sphere_cloud(n: int, rng: np.random.Generator, radius: float = 0.5) -> PointCloud:
    directions = rng.normal(size=(n, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    colors = np.tile(np.uint8([200, 50, 50]), (n, 1))
    return PointCloud(radius * directions, directions.astype(np.float32), colors)


def test_poisson_of_a_sphere_and_outlier_removal():
    rng = np.random.default_rng(3)
    sphere = sphere_cloud(4000, rng)
    outliers = PointCloud(rng.uniform(-3, 3, (40, 3)) + [0, 0, 6], np.tile(np.float32([0, 0, 1]), (40, 1)),
                          np.zeros((40, 3), np.uint8))
    cleaned, mesh = reconstruct_surface(PointCloud.concatenate([sphere, outliers]),
                                        SurfaceConfig(poisson_depth=5, density_quantile=0.0))
    assert len(cleaned) < 4000 + 40 - 30 and np.linalg.norm(cleaned.positions_xyz, axis=1).max() < 0.6
    radii = np.linalg.norm(mesh.vertices_xyz, axis=1)
    assert len(mesh.triangles) > 500 and np.abs(radii - 0.5).max() < 0.03
    assert abs(mesh.area_m2 - 4 * np.pi * 0.25) < 0.1 * 4 * np.pi * 0.25
    assert np.abs(mesh.vertex_colors_rgb.astype(int) - [200, 50, 50]).max() <= 2
    again = reconstruct_surface(PointCloud.concatenate([sphere, outliers]),
                                SurfaceConfig(poisson_depth=5, density_quantile=0.0))[1]
    assert np.array_equal(again.vertices_xyz, mesh.vertices_xyz)  # deterministic (one Poisson thread)


@pytest.mark.parametrize("ascii", [False, True])
def test_ply_round_trip(tmp_path, ascii):
    rng = np.random.default_rng(4)
    cloud = sphere_cloud(50, rng)
    cloud = PointCloud(cloud.positions_xyz + [1000.0, 0, 0], cloud.normals_xyz,
                       rng.integers(0, 256, (50, 3), dtype=np.uint8))
    write_points_ply(tmp_path / "points.ply", cloud, ascii=ascii)
    back = read_points_ply(tmp_path / "points.ply")
    assert np.allclose(back.positions_xyz, cloud.positions_xyz, atol=1e-4)  # float32 at 1 km
    assert np.allclose(back.normals_xyz, cloud.normals_xyz, atol=1e-6)
    assert np.array_equal(back.colors_rgb, cloud.colors_rgb)
    mesh = TriangleMesh(cloud.positions_xyz, np.array([[0, 1, 2], [2, 3, 4]]), cloud.colors_rgb)
    write_mesh_ply(tmp_path / "mesh.ply", mesh, ascii=ascii, double=True)
    read = read_mesh_ply(tmp_path / "mesh.ply")
    assert np.array_equal(read.vertices_xyz, mesh.vertices_xyz) and np.array_equal(read.triangles, mesh.triangles)
    assert read.vertex_normals_xyz is None and np.array_equal(read.vertex_colors_rgb, mesh.vertex_colors_rgb)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mesh.ply", "points.ply"]  # no temporary left


def test_ply_files_read_by_open3d_and_bad_files(tmp_path):
    from keyshot_torch.reconstruction.surface import import_open3d

    o3d = import_open3d()
    cloud = sphere_cloud(30, np.random.default_rng(5))
    write_points_ply(tmp_path / "points.ply", cloud)
    theirs = o3d.io.read_point_cloud(str(tmp_path / "points.ply"))
    assert np.allclose(np.asarray(theirs.points), cloud.positions_xyz, atol=1e-6)
    assert np.allclose(np.asarray(theirs.colors), cloud.colors_rgb / 255.0)
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 5\n"
                                       b"property float x\nproperty float y\nproperty float z\nend_header\n\0\0")
    with pytest.raises(FormatError, match="bad.ply.*ends before"):
        read_points_ply(tmp_path / "bad.ply")
    (tmp_path / "text.ply").write_text("hello\n")
    with pytest.raises(FormatError, match="not a PLY file"):
        read_points_ply(tmp_path / "text.ply")


def test_render_writes_a_picture_without_pyplot(tmp_path):
    from keyshot_torch.reconstruction.render import save_reconstruction_png

    rng = np.random.default_rng(6)
    cloud = sphere_cloud(2000, rng)
    mesh = TriangleMesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]]), np.array([[0, 1, 2]]),
                        np.full((3, 3), 255, np.uint8))
    path = save_reconstruction_png(tmp_path / "r.png", cloud, mesh, np.array([[0, -2, 0.0], [0.5, -2, 0.0]]))
    image = cv2.imread(str(path))
    assert image.shape[0] > 500 and image.std() > 10
    from keyshot_torch.reconstruction.render import _cuts, _visible

    cuts = _cuts(cloud, np.array([[0, -0.2, 0.1]]), 0.3)  # cut-aways through the camera: z <= 0.4, y >= -0.5
    shown_top = _visible(cloud.positions_xyz, "top", cuts)
    assert np.array_equal(shown_top, cloud.positions_xyz[:, 2] <= 0.4) and 0 < shown_top.mean() < 1
    assert np.array_equal(_visible(cloud.positions_xyz, "side", cuts), cloud.positions_xyz[:, 1] >= -0.5)
    # (that no library module pulls in pyplot is checked in a fresh interpreter by tests/test_imports.py)


def test_config_from_yaml(tmp_path):
    (tmp_path / "r.yaml").write_text("keyframe_every: 5\nvoxel:\n  voxel_size_m: 0.05\ndense:\n  mode: sgbm\n")
    config = load_config(ReconstructionConfig, tmp_path / "r.yaml")
    assert config.keyframe_every == 5 and config.voxel.voxel_size_m == 0.05 and config.dense.mode == "sgbm"
    assert config.voxel.max_points == VoxelConfig().max_points
    (tmp_path / "bad.yaml").write_text("voxel:\n  voxel_sise_m: 0.05\n")
    with pytest.raises(InputError, match="voxel_sise_m"):
        load_config(ReconstructionConfig, tmp_path / "bad.yaml")
    with pytest.raises(InputError, match="multiple of 16"):
        DenseConfig(num_disparities=50)


# ----------------------------------------------------------------------------------------- the command

@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A synthetic stereo world: the hand-held room (512x384 colour, baseline 0.11 m, noise-free) orbiting
    item 0, 4 frames at 2 Hz (needs no shared data)."""
    from keyshot_torch.synth.config import ImuSynthConfig, RenderConfig, SynthConfig
    from keyshot_torch.synth.generate import generate_world

    base = load_config(SynthConfig)
    config = replace(base, frames=4, render=RenderConfig(noise_std=0.0), imu=ImuSynthConfig(enabled=False),
                     rig=replace(base.rig, stereo=True, fps=2.0),
                     handheld=replace(base.handheld, script=("orbit:0:4",)))
    out = tmp_path_factory.mktemp("recon") / "world"
    generate_world(config, out, progress=False)
    return out


FAST = ReconstructionConfig(keyframe_every=1, surface=SurfaceConfig(poisson_depth=6), render_max_points=20_000,
                            render_max_triangles=20_000)


@pytest.fixture(scope="module")
def reconstruction(world, tmp_path_factory):
    out = tmp_path_factory.mktemp("recon") / "out"
    summary = reconstruct_command(world, out, ground_truth=True, progress=False, config=FAST)
    return out, summary


@pytest.mark.slow
def test_reconstruction_matches_the_true_surfaces(world, reconstruction):
    """Measured on this world: the cloud lies a median 18.5 mm (95th percentile 130 mm) from the true quads;
    of the landmarks the key-frames see up to 3 m away 84 % have a point within 2 cm (96 % within 5 cm),
    44 % of those up to 8 m; merging keeps 70k of the 174k dense points."""
    from scipy.spatial import cKDTree

    from keyshot_torch.synth.world import SyntheticSequence

    out, summary = reconstruction
    assert sorted(p.name for p in out.iterdir()) == ["mesh.ply", "points.ply", "reconstruction.json",
                                                     "reconstruction.png", "timing.json"]
    assert not list(out.parent.glob(".out.tmp-*"))
    report = json.loads((out / "reconstruction.json").read_text())
    seq = SyntheticSequence(world)
    scene = seq.scene()
    cloud = read_points_ply(out / "points.ply")
    distance = distance_to_quads(cloud.positions_xyz, scene.quads)
    print(f"median {np.median(distance) * 1e3:.1f} mm, p95 {np.percentile(distance, 95) * 1e3:.1f} mm")
    assert np.median(distance) < 0.03 and np.percentile(distance, 95) < 0.18
    accuracy = report["accuracy"]
    assert accuracy["median_mm"] == pytest.approx(np.median(distance) * 1e3)
    assert accuracy["p95_mm"] == pytest.approx(np.percentile(distance, 95) * 1e3)

    # the true surface the key-frames see: their visible landmarks, nearest depth per landmark
    views = [seq.observations(k["frame_index"]) for k in report["keyframes"]]
    ids, depths = np.concatenate([o.ids for o in views]), np.concatenate([o.depth for o in views])
    order = np.argsort(depths)
    seen, first = np.unique(ids[order], return_index=True)
    depth = depths[order][first]
    nearest, _ = cKDTree(cloud.positions_xyz).query(seq.landmarks.positions_xyz[seen])
    near = depth <= 3.0
    within = {r: float(np.mean(nearest[near] <= r)) for r in (0.02, 0.05)}
    overall = float(np.mean(nearest[depth <= 8.0] <= 0.02))
    print(f"completeness within 2 cm: {within[0.02]:.3f} of {near.sum()} landmarks up to 3 m, {overall:.3f} up "
          f"to 8 m; within 5 cm {within[0.05]:.3f} up to 3 m")
    assert within[0.02] > 0.7 and within[0.05] > 0.9 and overall > 0.35
    assert accuracy["completeness_2cm"] == pytest.approx(within[0.02])
    assert accuracy["completeness_5cm"] == pytest.approx(within[0.05])
    assert accuracy["surface_samples"] == near.sum()

    assert report["keyframes_used"] == summary["keyframes"] == 4 and report["poses"] == "groundtruth"
    assert report["points_merged"] < 0.6 * report["points_without_merging"]
    assert report["points_without_merging"] == sum(k["new_points"] for k in report["keyframes"])
    assert [k["cloud_points"] for k in report["keyframes"]][-1] == report["points_merged"] >= len(cloud)
    assert report["voxel_size_m"] == FAST.voxel.voxel_size_m and "timings_s" not in report
    assert "merge" in json.loads((out / "timing.json").read_text())["timings_s"]
    mesh = read_mesh_ply(out / "mesh.ply")
    assert len(mesh.triangles) == report["mesh_triangles"] > 1000
    mesh_distance = distance_to_quads(mesh.vertices_xyz, scene.quads)
    print(f"mesh: {len(mesh.triangles)} triangles, vertices a median {np.median(mesh_distance) * 1e3:.1f} mm off")
    assert np.median(mesh_distance) < 0.05


@pytest.mark.slow
def test_an_identical_run_writes_identical_files_but_its_timings(world, reconstruction, tmp_path):
    out, _ = reconstruction
    reconstruct_command(world, tmp_path / "again", ground_truth=True, progress=False, config=FAST)
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(p.name for p in (tmp_path / "again").iterdir())
    different = [n for n in names if (out / n).read_bytes() != (tmp_path / "again" / n).read_bytes()]
    assert different in ([], ["timing.json"])  # timings can be equal only by chance


@pytest.mark.slow
def test_tum_poses_and_keyframe_list_give_the_same_cloud(world, reconstruction, tmp_path):
    """Ground truth written as a TUM file and key-frames as keyframes.csv reproduce the run exactly."""
    from keyshot_torch.sources.euroc import EurocSequence
    from keyshot_torch.sources.trajectory_io import write_tum
    from keyshot_torch.types import Trajectory

    seq = EurocSequence(world)
    write_tum(tmp_path / "gt.tum", seq.groundtruth)
    (tmp_path / "keyframes.csv").write_text("t_ns,frame_index,reason\n" + "".join(
        f"{seq.cam0_t_ns[i]},{i},interval\n" for i in (1, 3)))
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("other outputs stay")
    summary = reconstruct_command(world, out, keyframes_csv=tmp_path / "keyframes.csv",
                                  poses_tum=tmp_path / "gt.tum", progress=False, config=FAST)
    report = json.loads((out / "reconstruction.json").read_text())
    assert [k["frame_index"] for k in report["keyframes"]] == [1, 3] and summary["keyframes"] == 2
    assert report["poses"].startswith("tum (body)") and (out / "keep.txt").is_file()
    # two key-frames cannot be aligned onto the truth: the run finishes, its accuracy only says why
    assert list(report["accuracy"]) == ["note"] and "at least 3 key-frames" in report["accuracy"]["note"]
    assert not any(key.startswith("accuracy_") for key in summary)
    full = json.loads((reconstruction[0] / "reconstruction.json").read_text())
    for key in ("new_points", "disparity_valid_fraction"):
        assert report["keyframes"][0][key] == full["keyframes"][1][key]
    # a TUM file of T_world_cam0 read with tum_frame="cam0" gives the same key-frame poses
    T_world_cam0 = seq.groundtruth.poses @ seq.cam0.T_body_cam
    write_tum(tmp_path / "cam0.tum", Trajectory.from_poses(seq.groundtruth.t_ns, T_world_cam0))
    keyframes = [(i, int(seq.cam0_t_ns[i])) for i in range(4)]
    T_body_rect = seq.cam0.T_body_cam  # an ideal rig needs no rectifying rotation
    from_body, _ = keyframe_poses(seq, keyframes, tmp_path / "gt.tum", False, "body", FAST, T_body_rect)
    from_cam0, _ = keyframe_poses(seq, keyframes, tmp_path / "cam0.tum", False, "cam0", FAST, T_body_rect)
    assert np.allclose(from_body, from_cam0, atol=1e-9)


@pytest.mark.slow
def test_poses_in_another_frame_are_aligned_before_scoring(world, reconstruction, tmp_path):
    """Ground truth moved by a rigid motion (as an odometry's own world frame would be) scores the same."""
    from keyshot_torch.geometry import so3_exp
    from keyshot_torch.sources.euroc import EurocSequence
    from keyshot_torch.sources.trajectory_io import write_tum
    from keyshot_torch.types import Trajectory

    seq = EurocSequence(world)
    T_other_world = np.eye(4)
    T_other_world[:3, :3], T_other_world[:3, 3] = so3_exp(np.array([0.1, -0.3, 0.7])), [2.0, -1.0, 0.5]
    write_tum(tmp_path / "moved.tum", Trajectory.from_poses(seq.groundtruth.t_ns,
                                                           T_other_world @ seq.groundtruth.poses))
    reconstruct_command(world, tmp_path / "out", poses_tum=tmp_path / "moved.tum", progress=False, config=FAST)
    moved = json.loads((tmp_path / "out" / "reconstruction.json").read_text())["accuracy"]
    truth = json.loads((reconstruction[0] / "reconstruction.json").read_text())["accuracy"]
    assert moved["keyframe_ate_rmse_m"] < 1e-6 and "aligned" in moved["note"]
    for key in ("median_mm", "p95_mm", "completeness_2cm"):
        assert moved[key] == pytest.approx(truth[key], rel=0.02, abs=0.5), key
    # Poisson's octree follows the axes of the frame it runs in, so the mesh differs a little.
    assert moved["mesh_median_mm"] == pytest.approx(truth["mesh_median_mm"], rel=0.1)


@pytest.mark.slow
def test_budget_bounds_the_command_cloud(world, tmp_path):
    config = replace(FAST, voxel=replace(FAST.voxel, max_points=30_000), surface=SurfaceConfig(poisson_depth=5))
    summary = reconstruct_command(world, tmp_path / "out", ground_truth=True, progress=False, config=config)
    report = json.loads((tmp_path / "out" / "reconstruction.json").read_text())
    assert all(k["cloud_points"] <= 30_000 for k in report["keyframes"]) and summary["points_merged"] == 30_000
    assert sum(k["evicted"] for k in report["keyframes"]) > 0


def test_poses_interpolated_between_samples():
    from keyshot_torch.geometry import so3_exp
    from keyshot_torch.types import Trajectory

    T0, T1 = np.eye(4), np.eye(4)
    T1[:3, :3], T1[:3, 3] = so3_exp(np.array([0, 0, 0.4])), [1.0, 2.0, 0.0]
    trajectory = Trajectory.from_poses(np.array([0, 50_000_000], np.int64), np.stack([T0, T1]))
    poses, found = poses_at(trajectory, np.array([12_500_000, 50_000_500, 60_000_000, -2_000_000]),
                            1_000_000, 100_000_000)
    assert found.tolist() == [True, True, False, False]
    assert np.allclose(poses[0, :3, 3], [0.25, 0.5, 0.0])
    assert np.allclose(poses[0, :3, :3], so3_exp(np.array([0, 0, 0.1])))
    assert np.allclose(poses[1], T1)
    _, found = poses_at(trajectory, np.array([25_000_000]), 1_000_000, 40_000_000)
    assert not found[0]  # the two poses around are 50 ms apart, more than allowed


@pytest.mark.slow
def test_bad_inputs_name_what_is_wrong(world, tmp_path):
    from keyshot_torch.sources.euroc import EurocSequence
    from keyshot_torch.sources.trajectory_io import write_tum

    seq = EurocSequence(world)
    out = tmp_path / "out"
    listing = tmp_path / "keyframes.csv"
    listing.write_text(f"t_ns,frame_index,reason\n{seq.cam0_t_ns[0]},0,first\n123,9,ind\n")
    with pytest.raises(InputError, match=r"keyframes.csv:3: frame_index 9 is not in the sequence .*0\.\.3"):
        reconstruct_command(world, out, keyframes_csv=listing, progress=False, config=FAST)
    listing.write_text(f"t_ns,frame_index,reason\n{seq.cam0_t_ns[0] + 7},0,first\n")
    with pytest.raises(InputError, match=r"keyframes.csv:2: t_ns \d+ is not the time of frame 0"):
        reconstruct_command(world, out, keyframes_csv=listing, progress=False, config=FAST)

    gt = seq.groundtruth
    keep = gt.t_ns <= seq.cam0_t_ns[1]
    from keyshot_torch.types import Trajectory

    short = Trajectory(gt.t_ns[keep], gt.positions_xyz[keep], gt.orientations_quat_wxyz[keep])
    write_tum(tmp_path / "short.tum", short)
    with pytest.raises(InputError, match=r"short.tum: no pose for 2 of 4 key-frames.*frame 2 \(t_ns"):
        reconstruct_command(world, out, poses_tum=tmp_path / "short.tum", progress=False, config=FAST)
    with pytest.raises(InputError, match="either a TUM pose file or ground_truth"):
        reconstruct_command(world, out, poses_tum=tmp_path / "short.tum", ground_truth=True, progress=False)

    mono = tmp_path / "mono"
    shutil.copytree(world / "mav0", mono / "mav0", ignore=shutil.ignore_patterns("cam1"))
    with pytest.raises(InputError, match="mono/mav0: no cam1 .*needs a stereo sequence"):
        reconstruct_command(mono, out, ground_truth=True, progress=False, config=FAST)
    assert not out.exists() and not list(tmp_path.glob(".out.tmp-*"))


def test_real_euroc_floor_is_level_at_zero():
    """Real EuRoC V1_01 (distorted, rectified here), ground-truth pose: the points that face up lie on the
    Vicon room's floor, the plane z = 0 of its world frame (measured: 43 % of 61k points face up, their
    median z -8 mm, 5th-95th percentile -23..+11 mm)."""
    from keyshot_torch.sources.calibration import StereoRectifier
    from keyshot_torch.sources.euroc import EurocSequence

    seq = EurocSequence(shared_path("euroc_micro_V1_01"))
    rectifier = StereoRectifier(seq.rig)
    camera = rectifier.rectified.left
    left, right = rectifier.rectify(seq.image("cam0", 0), seq.image("cam1", seq.stereo_partner(0)))
    points = points_from_disparity(compute_disparity(left, right), camera, rectifier.baseline_m, left)
    T_world_body, found = poses_at(seq.groundtruth, seq.cam0_t_ns[:1], 1_000_000, 100_000_000)
    assert found[0]
    world = points.transformed(T_world_body[0] @ camera.T_body_cam)
    up = world.normals_xyz[:, 2] > 0.9
    assert up.mean() > 0.15
    floor_z = world.positions_xyz[up, 2]
    assert abs(np.median(floor_z)) < 0.03 and np.percentile(floor_z, 95) - np.percentile(floor_z, 5) < 0.1
