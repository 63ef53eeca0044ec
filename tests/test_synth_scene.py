"""Known answers for the synthetic room: geometry, placement, textures, landmarks, save/load."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from keyshot_torch.errors import FormatError, InputError, ShapeError
from keyshot_torch.synth.config import SceneConfig
from keyshot_torch.synth.scene import (ORBIT_CLEARANCE_M, Item, Landmarks, Quad, Scene, build_room_scene,
                                       sample_landmarks)

SMALL = SceneConfig(room_size_m=(9.0, 7.0, 3.0), n_items=3, n_boxes=4, texture_px=32)


@pytest.fixture(scope="module")
def scene() -> Scene:
    return build_room_scene(SMALL, np.random.default_rng(7))


def _object_centre(scene: Scene, quad: Quad) -> np.ndarray:
    if quad.kind == "item":
        return scene.items[quad.item].center_xyz
    return (scene.room_min_xyz + scene.room_max_xyz) / 2


def test_room_structure_and_normals(scene):
    assert len(scene.quads) == 6 + 5 * SMALL.n_boxes + 5 * SMALL.n_items
    assert [q.kind for q in scene.quads[:6]].count("wall") == 4
    assert {q.kind for q in scene.quads[:6]} == {"wall", "floor", "ceiling"}
    assert scene.textures.shape == (len(scene.quads), 32, 32, 3) and scene.textures.dtype == np.uint8
    assert sorted(q.texture_id for q in scene.quads) == list(range(len(scene.quads)))
    np.testing.assert_allclose(scene.room_min_xyz, [-4.5, -3.5, 0.0])
    np.testing.assert_allclose(scene.room_max_xyz, [4.5, 3.5, 3.0])
    room_centre = (scene.room_min_xyz + scene.room_max_xyz) / 2
    for quad in scene.quads[:6]:
        assert np.dot(quad.normal, room_centre - quad.center) > 0, "room surfaces face inward"
    floor = next(q for q in scene.quads if q.kind == "floor")
    np.testing.assert_allclose(floor.normal, [0, 0, 1], atol=1e-12)
    assert floor.area == pytest.approx(9.0 * 7.0)
    for quad in scene.quads[6:]:
        if quad.kind == "item":
            assert np.dot(quad.normal, quad.center - _object_centre(scene, quad)) > 0, "item faces face outward"
        assert (quad.kind == "item") == (quad.item is not None)
    assert all(q.kind == "box" for q in scene.quads[6:6 + 5 * SMALL.n_boxes])


def test_items_spread_out_on_the_floor_and_away_from_walls(scene):
    radius = 1.6
    centres = np.array([it.center_xyz for it in scene.items])
    assert [it.id for it in scene.items] == [0, 1, 2]
    for item in scene.items:
        assert item.center_xyz[2] - item.size_xyz[2] / 2 == pytest.approx(0.0), "stands on the floor"
        wall_gap = np.min(np.concatenate([item.center_xyz[:2] - scene.room_min_xyz[:2],
                                          scene.room_max_xyz[:2] - item.center_xyz[:2]]))
        assert wall_gap >= radius + ORBIT_CLEARANCE_M - 1e-9
    pairwise = np.linalg.norm(centres[:, None, :2] - centres[None, :, :2], axis=2)
    assert pairwise[np.triu_indices(3, 1)].min() > 2.0
    # The five faces of each item enclose its box.
    for item in scene.items:
        faces = [q for q in scene.quads if q.item == item.id]
        assert len(faces) == 5
        corners = np.array([q.origin + s * q.edge_u + t * q.edge_v for q in faces for s in (0, 1) for t in (0, 1)])
        np.testing.assert_allclose(corners.min(0), item.center_xyz - item.size_xyz / 2)
        np.testing.assert_allclose(corners.max(0), item.center_xyz + item.size_xyz / 2)


def test_boxes_stand_by_the_walls_outside_the_orbits(scene):
    boxes = [scene.quads[6 + 5 * b: 11 + 5 * b] for b in range(SMALL.n_boxes)]
    centres = np.array([it.center_xyz[:2] for it in scene.items])
    for faces in boxes:
        corners = np.array([q.origin + s * q.edge_u + t * q.edge_v for q in faces for s in (0, 1) for t in (0, 1)])
        lo, hi = corners.min(0), corners.max(0)
        assert lo[2] == pytest.approx(0.0)
        for quad in faces:
            assert np.dot(quad.normal, quad.center - (lo + hi) / 2) > 0, "box faces face outward"
        gaps = np.concatenate([lo[:2] - scene.room_min_xyz[:2], scene.room_max_xyz[:2] - hi[:2]])
        assert 0 < gaps.min() <= 0.2 + 1e-9, "against a wall"
        nearest = np.clip(centres, lo[:2], hi[:2])
        assert np.linalg.norm(nearest - centres, axis=1).min() >= 1.6 + 0.3 - 1e-9


def test_explicit_bounds_and_keep_clear_points():
    lo, hi = np.array([-1.0, -2.0, 0.5]), np.array([11.0, 6.0, 4.0])
    path = np.stack([np.linspace(0.0, 10.0, 60), np.full(60, 2.0), np.full(60, 1.5)], axis=1)
    scene = build_room_scene(SMALL, np.random.default_rng(7), lo, hi, keep_clear_xyz=path)
    free = build_room_scene(SMALL, np.random.default_rng(7), lo, hi)
    np.testing.assert_allclose(scene.room_min_xyz, lo)
    floor = next(q for q in scene.quads if q.kind == "floor")
    assert floor.origin[2] == pytest.approx(0.5) and floor.area == pytest.approx(12.0 * 8.0)
    for quad in scene.quads[6:]:
        corners = np.array([quad.origin + s * quad.edge_u + t * quad.edge_v for s in (0, 1) for t in (0, 1)])
        assert corners[:, 2].min() >= 0.5 - 1e-9 and np.all(corners <= hi + 1e-9) and np.all(corners >= lo - 1e-9)

    def path_gap(item):
        gap = np.maximum(np.abs(path[:, :2] - item.center_xyz[:2]) - item.size_xyz[:2] / 2, 0.0)
        return np.hypot(gap[:, 0], gap[:, 1]).min()

    assert min(path_gap(it) for it in free.items) < 0.5, "without keep-clear points this seed blocks the path"
    assert min(path_gap(it) for it in scene.items) >= 0.5, "items keep clear of the path"
    with pytest.raises(InputError):
        build_room_scene(SMALL, np.random.default_rng(0), lo, None)


def test_determinism_and_seed_dependence():
    a = build_room_scene(SMALL, np.random.default_rng(11))
    b = build_room_scene(SMALL, np.random.default_rng(11))
    c = build_room_scene(SMALL, np.random.default_rng(12))
    assert a.textures.tobytes() == b.textures.tobytes()
    assert a.to_json_dict() == b.to_json_dict()
    assert a.textures.tobytes() != c.textures.tobytes()
    assert a.to_json_dict() != c.to_json_dict()


def test_textures_have_corners_everywhere_and_items_distinct_hues():
    scene = build_room_scene(SceneConfig(), np.random.default_rng(0))
    fast = cv2.FastFeatureDetector_create(20)
    size = scene.textures.shape[1]
    for k, texture in enumerate(scene.textures):
        cells = np.zeros((4, 4), int)
        for keypoint in fast.detect(cv2.cvtColor(texture, cv2.COLOR_RGB2GRAY)):
            x, y = keypoint.pt
            cells[int(y * 4 // size), int(x * 4 // size)] += 1
        assert cells.min() >= 2, f"texture {k} ({scene.quads[k].kind}) has a corner-free cell: {cells}"
    hues = []
    for item in scene.items:
        texture = scene.textures[next(q.texture_id for q in scene.quads if q.item == item.id)]
        hsv = cv2.cvtColor(texture, cv2.COLOR_RGB2HSV).reshape(-1, 3).astype(float)
        strong = hsv[hsv[:, 1] > 100]
        angle = strong[:, 0] * np.pi / 90.0  # OpenCV hue is 0..180
        hues.append(np.degrees(np.arctan2(np.sin(angle).mean(), np.cos(angle).mean())) % 360)
        assert len(strong) > 0.6 * len(hsv), "an item is dominated by one saturated colour"
    for i in range(len(hues)):
        for j in range(i):
            diff = abs((hues[i] - hues[j] + 180) % 360 - 180)
            assert diff > 60, f"items {i} and {j} hues {hues[i]:.0f}, {hues[j]:.0f} too close"


def test_sample_landmarks_on_surfaces_area_proportional(scene):
    areas = np.array([q.area for q in scene.quads])
    marks = sample_landmarks(scene, 20.0, 10**6, np.random.default_rng(1))
    assert len(marks) == round(areas.sum() * 20.0)
    np.testing.assert_array_equal(marks.ids, np.arange(len(marks)))
    for q in np.unique(marks.quad_index):
        quad = scene.quads[q]
        mine = marks.quad_index == q
        rel = marks.positions_xyz[mine] - quad.origin
        st = np.linalg.lstsq(np.stack([quad.edge_u, quad.edge_v], 1), rel.T, rcond=None)[0].T
        np.testing.assert_allclose(st @ np.stack([quad.edge_u, quad.edge_v]), rel, atol=1e-9)  # on the plane
        assert st.min() >= 0 and st.max() <= 1
        np.testing.assert_allclose(marks.normals_xyz[mine], np.tile(quad.normal, (mine.sum(), 1)))
    floor = next(i for i, q in enumerate(scene.quads) if q.kind == "floor")
    p = areas[floor] / areas.sum()
    n = len(marks)
    share = np.mean(marks.quad_index == floor)
    assert abs(share - p) < 4 * np.sqrt(p * (1 - p) / n)
    capped = sample_landmarks(scene, 20.0, 500, np.random.default_rng(1))
    assert len(capped) == 500
    again = sample_landmarks(scene, 20.0, 500, np.random.default_rng(1))
    np.testing.assert_array_equal(capped.positions_xyz, again.positions_xyz)


def test_save_load_round_trip_exact(scene, tmp_path):
    scene.save(tmp_path / "world")
    loaded = Scene.load(tmp_path / "world")
    assert loaded.to_json_dict() == scene.to_json_dict()
    np.testing.assert_array_equal(loaded.textures, scene.textures)
    for a, b in zip(loaded.quads, scene.quads):
        assert a.origin.tobytes() == b.origin.tobytes() and a.edge_v.tobytes() == b.edge_v.tobytes()
    again = Scene.from_json_dict(json.loads(json.dumps(scene.to_json_dict())), scene.textures)
    assert again.to_json_dict() == scene.to_json_dict()
    assert sorted(p.name for p in (tmp_path / "world").iterdir()) == ["scene.json", "textures.npz"]


def test_bad_scene_input(scene, tmp_path):
    d = scene.to_json_dict()
    del d["quads"][2]["edge_u"]
    with pytest.raises(InputError, match=r"quads\[2\].*edge_u"):
        Scene.from_json_dict(d, scene.textures)
    with pytest.raises(ShapeError):
        Scene.from_json_dict(scene.to_json_dict(), scene.textures[:, :16])
    scene.save(tmp_path)
    (tmp_path / "scene.json").write_text("{ not json")
    with pytest.raises(FormatError, match="scene.json:1"):
        Scene.load(tmp_path)
    with pytest.raises(InputError, match="not found"):
        Scene.load(tmp_path / "missing")
    scene.save(tmp_path)
    (tmp_path / "textures.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(FormatError, match="textures.npz"):
        Scene.load(tmp_path)
    with pytest.raises(InputError, match="kind"):
        Quad(np.zeros(3), np.eye(3)[0], np.eye(3)[1], 0, "door")
    with pytest.raises(ShapeError):
        Quad(np.zeros(2), np.eye(3)[0], np.eye(3)[1], 0, "wall")
    with pytest.raises(InputError, match="non-parallel"):
        Quad(np.zeros(3), np.eye(3)[0], 2 * np.eye(3)[0], 0, "wall")
    with pytest.raises(InputError, match="texture_id"):
        Scene((Quad(np.zeros(3), np.eye(3)[0], np.eye(3)[1], 5, "wall"),), scene.textures[:2], (),
              np.zeros(3), np.ones(3))
    with pytest.raises(ShapeError):
        Landmarks(np.arange(3), np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3))
    assert Item(0, [0, 0, 0.5], [1, 1, 1]).center_xyz.dtype == float
