"""transforms.json and the COLMAP model on a synthetic world with known poses.

The convention test needs no SfM: true poses -> transforms.json -> back, and a rendered landmark must project to
where the renderer observed it through the OpenGL-axes camera-to-world matrix. The SfM test (slow) reconstructs
frames of the world with the true intrinsics and compares the registered camera path with the truth.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from keyshot_torch.config import load_config
from keyshot_torch.errors import FormatError
from keyshot_torch.evaluation.sfm_path import frame_of, path_error, truth_camera_poses
from keyshot_torch.frames.nerfstudio import read_transforms, transforms, write_transforms
from keyshot_torch.sources.euroc import EurocSequence
from keyshot_torch.synth.config import SynthConfig
from keyshot_torch.synth.generate import generate_world


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    out = tmp_path_factory.mktemp("frames") / "world"
    generate_world(load_config(SynthConfig, frames=30), out, progress=False)
    return out


def _intrinsics(world) -> dict:
    cam = EurocSequence(world).cam0
    return {"model": "PINHOLE", "width": cam.width, "height": cam.height, "params": [cam.fx, cam.fy, cam.cx, cam.cy]}


def test_opengl_axes_of_a_constructed_camera(tmp_path):
    """A camera at (1, 2, 3) looking along world +x with its image down along world -z: a point 2 m ahead and
    0.5 m above the optical axis appears above the image centre, in front of the OpenGL camera (z < 0)."""
    T_world_cam = np.eye(4)
    T_world_cam[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # columns: x, y, z
    T_world_cam[:3, 3] = [1.0, 2.0, 3.0]
    data = transforms({"frame_000007.jpg": T_world_cam},
                      {"model": "SIMPLE_RADIAL", "width": 640, "height": 480, "params": [500.0, 320.0, 240.0, 0.01]})
    assert (data["fl_x"], data["fl_y"], data["cx"], data["cy"], data["k1"]) == (500.0, 500.0, 320.0, 240.0, 0.01)
    c2w = np.asarray(data["frames"][0]["transform_matrix"])
    np.testing.assert_allclose(c2w[:3, 2], [-1.0, 0.0, 0.0])  # OpenGL z points backwards
    np.testing.assert_allclose(c2w[:3, 1], [0.0, 0.0, 1.0])  # OpenGL y points up
    x, y, z = (np.linalg.inv(c2w) @ np.array([3.0, 2.0, 3.5, 1.0]))[:3]
    assert z == pytest.approx(-2.0) and y == pytest.approx(0.5) and x == pytest.approx(0.0)
    write_transforms(tmp_path / "t.json", {"frame_000007.jpg": T_world_cam}, {"model": "PINHOLE", "width": 640,
                     "height": 480, "params": [500.0, 501.0, 320.0, 240.0]})
    _, back = read_transforms(tmp_path / "t.json")
    np.testing.assert_allclose(back["frame_000007.jpg"], T_world_cam, atol=1e-12)


@pytest.mark.slow
def test_transforms_json_round_trips_the_true_poses(world, tmp_path):
    truth = truth_camera_poses(world)
    assert len(truth) == 30
    poses = {f"frame_{i:06d}.png": T for i, T in truth.items()}
    write_transforms(tmp_path / "transforms.json", poses, _intrinsics(world))
    intrinsics, back = read_transforms(tmp_path / "transforms.json")
    assert intrinsics["camera_model"] == "OPENCV" and intrinsics["w"] == 512 and intrinsics["h"] == 384
    for name, T in poses.items():
        np.testing.assert_allclose(back[name], T, atol=1e-12)
    error = path_error(back, truth)
    assert error["matched"] == 30 and error["ate"] < 1e-6 and abs(error["scale"] - 1) < 1e-6
    # the path error notices a pose that is wrong
    moved = dict(back)
    moved["frame_000010.png"] = back["frame_000010.png"].copy()
    moved["frame_000010.png"][:3, 3] += 0.2
    assert path_error(moved, truth)["ate"] > 0.02


@pytest.mark.slow
def test_transform_matrix_uses_opengl_camera_axes(world):
    """A landmark the renderer saw at (u, v) projects there through nerfstudio's camera: looking along -z, y up."""
    observations = np.load(world / "observations.npz")
    landmarks = np.loadtxt(world / "landmarks.csv", delimiter=",", skiprows=1)
    by_id = {int(row[0]): row[1:4] for row in landmarks}
    cam = EurocSequence(world).cam0
    truth = truth_camera_poses(world)
    data = transforms({f"frame_{i:06d}.png": T for i, T in truth.items()}, _intrinsics(world))
    checked = 0
    for k in np.flatnonzero(observations["frame_index"] == 12)[:50]:
        frame = data["frames"][12]
        assert frame_of(frame["file_path"]) == 12
        c2w = np.asarray(frame["transform_matrix"])
        x, y, z = (np.linalg.inv(c2w) @ np.append(by_id[int(observations["landmark_id"][k])], 1.0))[:3]
        assert z < 0  # in front of an OpenGL camera
        u = data["fl_x"] * x / -z + data["cx"]
        v = -data["fl_y"] * y / -z + data["cy"]
        assert abs(u - observations["u"][k]) < 0.5 and abs(v - observations["v"][k]) < 0.5
        checked += 1
    assert checked >= 20 and cam.fx == data["fl_x"]


def test_a_damaged_transforms_json_is_a_format_error(tmp_path):
    (tmp_path / "t.json").write_text(json.dumps({"frames": [{"file_path": "a.png", "transform_matrix": [[1, 0]]}]}))
    with pytest.raises(FormatError, match="frame 0"):
        read_transforms(tmp_path / "t.json")
    (tmp_path / "u.json").write_text("{")
    with pytest.raises(FormatError, match="JSON"):
        read_transforms(tmp_path / "u.json")


@pytest.mark.slow
def test_sfm_of_a_synthetic_world_recovers_its_camera_path(world, tmp_path):
    pytest.importorskip("pycolmap", reason="pycolmap (the sfm extra) is not installed")
    from keyshot_torch.frames.config import SfmConfig
    from keyshot_torch.frames.sfm import read_model, run_sfm

    import cv2

    seq = EurocSequence(world)
    images = tmp_path / "images"
    images.mkdir()
    for i in range(0, 30, 2):  # 15 frames
        cv2.imwrite(str(images / f"frame_{i:06d}.png"), seq.image("cam0", i))
    result = run_sfm(images, tmp_path / "work", SfmConfig(max_image_size=512), seq.cam0,
                     sparse_dir=tmp_path / "sparse")
    assert result.models >= 1 and result.registered >= 12, result.summary()
    assert result.reprojection_error_px < 2.0
    truth = truth_camera_poses(world)
    error = path_error(result.T_world_cam, truth)
    assert error["matched"] == result.registered and error["ate_relative"] < 0.05, error
    # our COLMAP model loads in pycolmap with the same poses, and transforms.json from it matches the truth too
    back = read_model(tmp_path / "sparse" / "0")
    assert back.registered == result.registered and back.points3D == result.points3D
    for name, T in result.T_world_cam.items():
        np.testing.assert_allclose(back.T_world_cam[name], T, atol=1e-6)
    write_transforms(tmp_path / "transforms.json", back.T_world_cam, back.intrinsics)
    _, poses = read_transforms(tmp_path / "transforms.json")
    assert path_error(poses, truth)["ate"] == pytest.approx(error["ate"], rel=1e-6)
