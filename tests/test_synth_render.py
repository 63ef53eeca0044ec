"""Known answers for the torch ray-caster and the landmark visibility test."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from keyshot_torch.errors import InputError, ShapeError
from keyshot_torch.geometry import look_at
from keyshot_torch.synth.config import RenderConfig, SceneConfig
from keyshot_torch.synth.render import Renderer, to_uint8, visible_landmarks
from keyshot_torch.synth.scene import Landmarks, Quad, Scene, build_room_scene, sample_landmarks
from keyshot_torch.types import Camera

CLEAN = RenderConfig(shading=False, noise_std=0.0)
CAMERA = Camera(96, 64, 60.0, 62.0, 47.3, 31.6)


def _room(n_items=0, n_boxes=0, size=(6.0, 6.0, 3.0), seed=0) -> Scene:
    config = SceneConfig(room_size_m=size, n_items=n_items, n_boxes=n_boxes, texture_px=64)
    return build_room_scene(config, np.random.default_rng(seed))


def _wall(scene: Scene, normal) -> int:
    return next(i for i, q in enumerate(scene.quads) if q.kind == "wall" and np.allclose(q.normal, normal))


def _rays_world(T: np.ndarray, camera: Camera) -> np.ndarray:
    """``(H, W, 3)`` world directions of the pixel rays, scaled so their camera z is 1."""
    v, u = np.mgrid[0:camera.height, 0:camera.width].astype(float)
    rays = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], -1)
    return rays @ T[:3, :3].T


def _translate_x(T: np.ndarray, metres: float) -> np.ndarray:
    shift = np.eye(4)
    shift[0, 3] = metres
    return T @ shift


def test_wall_depth_normals_and_index_are_analytic():
    scene = _room()
    wall = _wall(scene, [-1, 0, 0])  # the +x wall at x = 3
    eye = np.array([1.5, 0.3, 1.5])
    yaw, pitch = np.radians(12.0), np.radians(2.0)
    T = look_at(eye, eye + [np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)])
    out = Renderer(scene, CAMERA, CLEAN).render(T[None])
    rays = _rays_world(T, CAMERA)
    depth = (3.0 - eye[0]) / rays[..., 0]
    hits = eye + depth[..., None] * rays
    assert np.all(np.abs(hits[..., 1]) < 3) and np.all((hits[..., 2] > 0) & (hits[..., 2] < 3))
    np.testing.assert_allclose(out.depth[0].numpy(), depth, rtol=1e-4)
    assert torch.all(out.quad_index == wall)
    np.testing.assert_allclose(out.normals[0].numpy().reshape(-1, 3), np.tile([-1.0, 0, 0], (96 * 64, 1)))
    assert out.image.shape == (1, 3, 64, 96) and out.image.dtype == torch.float32


def test_texture_lookup_is_bilinear_at_the_ray_hit_and_misses_are_empty():
    size = 256
    texture = np.zeros((1, size, size, 3), np.uint8)
    texture[0, :, :, 0] = np.arange(size)[None, :]  # red = texture column
    texture[0, :, :, 1] = np.arange(size)[:, None]  # green = texture row
    quad = Quad([2.0, 1.0, 0.0], [0.0, -2.0, 0.0], [0.0, 0.0, 1.5], 0, "wall")  # faces -x, towards the camera
    scene = Scene((quad,), texture, (), [-5, -5, -5], [5, 5, 5])
    eye = np.array([0.0, 0.2, 0.6])
    T = look_at(eye, [2.0, -0.1, 0.8])
    out = Renderer(scene, CAMERA, CLEAN).render(T[None])
    rays = _rays_world(T, CAMERA)
    depth = (2.0 - eye[0]) / rays[..., 0]
    hit = eye + depth[..., None] * rays
    s, t = (1.0 - hit[..., 1]) / 2.0, hit[..., 2] / 1.5
    inside = (s > 0) & (s < 1) & (t > 0) & (t < 1)
    interior = (s * size < size - 1.5) & (t * size < size - 1.5) & (s > 0.01) & (t > 0.01)
    assert 0.2 < inside.mean() < 0.9, "the quad covers part of the view"
    hit_mask = out.quad_index[0].numpy() == 0
    edge = np.abs(hit_mask.astype(int) - inside.astype(int))
    assert edge.sum() <= 3, "coverage matches the analytic quad up to boundary pixels"
    image = out.image[0].numpy() * 255.0
    np.testing.assert_allclose(image[0][interior], (s * size)[interior], atol=2e-3)
    np.testing.assert_allclose(image[1][interior], (t * size)[interior], atol=2e-3)
    miss = ~hit_mask
    assert torch.all(torch.isinf(out.depth[0][torch.from_numpy(miss)]))
    assert np.all(out.quad_index[0].numpy()[miss] == -1)
    assert np.all(image[:, miss] == 0) and np.all(out.normals[0].numpy()[miss] == 0)


def test_pixel_centre_convention_matches_landmark_projection():
    scene = _room(n_items=2, n_boxes=2, size=(7.0, 6.0, 3.0))
    T = look_at([-2.0, -1.5, 1.5], scene.items[0].center_xyz)
    out = Renderer(scene, CAMERA, CLEAN).render(T[None])
    pixels = np.array([[0, 0], [95, 63], [47, 31], [10, 50], [80, 5], [33, 44]])
    depth = out.depth[0].numpy()[pixels[:, 1], pixels[:, 0]]
    rays = _rays_world(T, CAMERA)[pixels[:, 1], pixels[:, 0]]
    points = T[:3, 3] + depth[:, None] * rays
    normals = out.normals[0].numpy()[pixels[:, 1], pixels[:, 0]].astype(float)
    quads = out.quad_index[0].numpy()[pixels[:, 1], pixels[:, 0]]
    marks = Landmarks(np.arange(6), points, normals, quads.astype(np.int64))
    index, uv, z = visible_landmarks(marks, T, CAMERA, out.depth[0])
    np.testing.assert_array_equal(index, np.arange(6))
    np.testing.assert_allclose(uv, pixels, atol=2e-3)
    np.testing.assert_allclose(z, depth, rtol=1e-5)


def test_visible_landmarks_agree_with_the_rendered_surfaces():
    scene = _room(n_items=3, n_boxes=3, size=(9.0, 7.0, 3.0), seed=4)
    marks = sample_landmarks(scene, 30.0, 100000, np.random.default_rng(0))
    renderer = Renderer(scene, CAMERA, CLEAN)
    for item in scene.items:
        eye = item.center_xyz + [1.6, 0.4, 0.0]
        eye[2] = 1.4
        T = look_at(eye, item.center_xyz)
        out = renderer.render(T[None])
        index, uv, z = visible_landmarks(marks, T, CAMERA, out.depth[0])
        assert len(index) > 300
        pixel = np.floor(uv + 0.5).astype(int)
        shown = out.quad_index[0].numpy()[pixel[:, 1], pixel[:, 0]]
        assert np.mean(shown == marks.quad_index[index]) > 0.97  # the rest lie within a pixel of an edge
        exact, uv_exact, z_exact = visible_landmarks(marks, T, CAMERA, out.depth[0], quad_index_map=out.quad_index[0])
        pixel = np.floor(uv_exact + 0.5).astype(int)
        np.testing.assert_array_equal(out.quad_index[0].numpy()[pixel[:, 1], pixel[:, 0]], marks.quad_index[exact])
        assert np.all(np.isin(exact, index)) and len(exact) > 0.97 * len(index)
        # Sub-pixel consistency: on a plane the inverse depth is affine in (u, v), so its bilinear
        # interpolation at the landmark's uv must give the landmark's own z wherever the four
        # neighbouring pixels show the landmark's quad.
        inverse = 1.0 / out.depth[0].numpy().astype(float)
        quads = out.quad_index[0].numpy()
        x0, y0 = np.floor(uv_exact).astype(int).T
        fx, fy = (uv_exact - np.floor(uv_exact)).T
        inner = (x0 >= 0) & (y0 >= 0) & (x0 < CAMERA.width - 1) & (y0 < CAMERA.height - 1)
        x0, y0, fx, fy, own = x0[inner], y0[inner], fx[inner], fy[inner], marks.quad_index[exact][inner]
        same = np.all([quads[y0 + dy, x0 + dx] == own for dy in (0, 1) for dx in (0, 1)], axis=0)
        assert same.sum() > 200
        x0, y0, fx, fy = x0[same], y0[same], fx[same], fy[same]
        interpolated = ((1 - fy) * ((1 - fx) * inverse[y0, x0] + fx * inverse[y0, x0 + 1])
                        + fy * ((1 - fx) * inverse[y0 + 1, x0] + fx * inverse[y0 + 1, x0 + 1]))
        np.testing.assert_allclose(1.0 / interpolated, z_exact[inner][same], rtol=1e-4)
        # Every landmark whose own quad is drawn at its pixel (away from silhouettes) counts as visible.
        points = (marks.positions_xyz - T[:3, 3]) @ T[:3, :3]
        front = points[:, 2] > 0.1
        proj = np.floor(points[front, :2] / points[front, 2:] * [CAMERA.fx, CAMERA.fy] + [CAMERA.cx, CAMERA.cy]
                        + 0.5).astype(int)
        ids = np.flatnonzero(front)
        ok = (proj[:, 0] >= 0) & (proj[:, 0] < 96) & (proj[:, 1] >= 0) & (proj[:, 1] < 64)
        ids, proj = ids[ok], proj[ok]
        drawn = out.quad_index[0].numpy()[proj[:, 1], proj[:, 0]] == marks.quad_index[ids]
        assert np.isin(ids[drawn], exact).mean() > 0.99


def test_occluded_backfacing_and_behind_landmarks_are_not_visible():
    scene = _room(n_items=1, size=(9.0, 7.0, 3.0), seed=2)
    item = scene.items[0]
    c = item.center_xyz
    eye = c - [1.6, 0.0, 0.0]
    T = look_at(eye, c + [1.0, 0.0, 0.0])
    out = Renderer(scene, CAMERA, CLEAN).render(T[None])
    wall_x = scene.room_max_xyz[0]
    front = c - [item.size_xyz[0] / 2, 0.0, 0.0]
    points = np.array([
        [wall_x, c[1], c[2]],                  # on the wall, right behind the item
        [wall_x, c[1] + 2.0, c[2] + 0.6],      # on the wall, beside the item
        front,                                 # the item's face towards the camera
        [wall_x, c[1] + 2.0, c[2] + 0.6],      # beside the item but facing away
        [scene.room_min_xyz[0], c[1], c[2]],   # behind the camera
    ])
    normals = np.array([[-1.0, 0, 0], [-1, 0, 0], [-1, 0, 0], [1, 0, 0], [1, 0, 0]])
    marks = Landmarks(np.arange(5), points, normals, np.zeros(5, np.int64))
    index, _, z = visible_landmarks(marks, T, CAMERA, out.depth[0])
    np.testing.assert_array_equal(index, [1, 2])
    np.testing.assert_allclose(z, [wall_x - eye[0], 1.6 - item.size_xyz[0] / 2], rtol=1e-9)


def test_stereo_images_differ_by_the_disparity_on_a_frontal_wall():
    scene = _room()
    baseline, distance = 0.2, 2.5
    eye = np.array([3.0 - distance, -0.4, 1.5])
    left = look_at(eye, eye + [1.0, 0.0, 0.0])
    right = _translate_x(left, baseline)
    camera = Camera(96, 64, 100.0, 100.0, 47.5, 31.5)
    out = Renderer(scene, camera, RenderConfig(noise_std=0.0), color=False).render(np.stack([left, right]))
    disparity = camera.fx * baseline / distance
    assert disparity == pytest.approx(8.0)
    d = int(disparity)
    image_l, image_r = out.image[0, 0].numpy(), out.image[1, 0].numpy()
    shifted = np.abs(image_l[:, d:] - image_r[:, :-d]).mean()
    unshifted = np.abs(image_l - image_r).mean()
    assert shifted < 1e-4 and unshifted > 0.03
    np.testing.assert_allclose(out.depth.numpy(), distance, rtol=1e-5)


def test_noise_is_seeded_and_sized():
    scene = _room()
    T = look_at([0.0, 0.0, 1.5], [3.0, 0.5, 1.4])[None]
    renderer = Renderer(scene, CAMERA, RenderConfig(noise_std=0.05, shading=True))
    a = to_uint8(renderer.render(T, rng=np.random.default_rng(5)).image)
    b = to_uint8(renderer.render(T, rng=np.random.default_rng(5)).image)
    c = to_uint8(renderer.render(T, rng=np.random.default_rng(6)).image)
    assert a.tobytes() == b.tobytes() and a.tobytes() != c.tobytes()
    clean = renderer.render(T).image
    assert torch.equal(clean, renderer.render(T).image), "without rng there is no noise"
    noisy = renderer.render(T, rng=np.random.default_rng(5)).image
    mid = (clean > 0.2) & (clean < 0.8)
    assert (noisy - clean)[mid].std().item() == pytest.approx(0.05, rel=0.1)


def test_exposure_blur_and_colour_modes():
    scene = _room(n_items=1, seed=1)
    T0 = look_at([0.0, -1.0, 1.4], scene.items[0].center_xyz)
    T1 = _translate_x(T0, 0.08)
    mid = _translate_x(T0, 0.04)
    renderer = Renderer(scene, CAMERA, RenderConfig(noise_std=0.0, motion_blur_samples=3))
    plain = renderer.render(np.stack([T0, T1, mid]))
    half = renderer.render(T0[None], exposure=0.5)
    torch.testing.assert_close(half.image, plain.image[:1] * 0.5)
    same = renderer.render(np.stack([T0, T0, T0])[None])
    torch.testing.assert_close(same.image, plain.image[:1])
    blurred = renderer.render_blurred(T0[None], T1[None])
    torch.testing.assert_close(blurred.image[0], plain.image.mean(0), atol=1e-6, rtol=0)
    torch.testing.assert_close(blurred.depth[0], plain.depth[2])  # geometry of the middle sub-pose
    assert not torch.allclose(blurred.image[0], plain.image[0], atol=1e-3)
    jitter = Renderer(scene, CAMERA, RenderConfig(noise_std=0.0, exposure_jitter=0.3))
    gains = jitter.render(np.stack([T0, T0]), rng=np.random.default_rng(3)).image.mean((1, 2, 3))
    assert abs(gains[0] / gains[1] - 1) > 0.01
    gray = Renderer(scene, CAMERA, RenderConfig(noise_std=0.0), color=False).render(T0[None]).image
    luma = (plain.image[:1] * torch.tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1)).sum(1, keepdim=True)
    torch.testing.assert_close(gray, luma, atol=1e-5, rtol=0)
    assert to_uint8(gray).shape == (1, 64, 96) and to_uint8(plain.image).shape == (3, 64, 96, 3)
    assert to_uint8(plain.image).dtype == np.uint8


def test_torch_poses_and_bad_input():
    scene = _room()
    renderer = Renderer(scene, CAMERA, CLEAN)
    T = look_at([0.0, 0.0, 1.5], [3.0, 0.0, 1.5])
    torch.testing.assert_close(renderer.render(torch.tensor(T[None])).depth, renderer.render(T[None]).depth)
    for bad in (T, T[None, :3], np.zeros((0, 4, 4)), np.full((1, 4, 4), np.nan)):
        with pytest.raises(ShapeError, match="T_world_cam"):
            renderer.render(bad)
    with pytest.raises(ShapeError, match=r"\(B, 4, 4\)"):
        renderer.render_blurred(np.stack([T, T])[None], np.stack([T, T])[None])
    with pytest.raises(ShapeError, match="exposure"):
        renderer.render(T[None], exposure=[1.0, 2.0, 3.0])
    with pytest.raises(InputError, match="distortion"):
        Renderer(scene, Camera(96, 64, 60, 60, 48, 32, distortion=(0.1, 0, 0, 0)))
    marks = sample_landmarks(scene, 1.0, 10, np.random.default_rng(0))
    with pytest.raises(ShapeError, match="depth_map"):
        visible_landmarks(marks, T, CAMERA, np.zeros((10, 10)))
    with pytest.raises(ShapeError, match="T_world_cam"):
        visible_landmarks(marks, T[None], CAMERA, np.zeros((64, 96)))
