"""End-to-end checks of `keyshot synth`: the written folder is self-consistent ground truth."""
from __future__ import annotations

import csv
import hashlib
import json

import numpy as np
import pytest

from conftest import PROJECT_ROOT, shared_path
from keyshot_torch.config import load_config
from keyshot_torch.synth.config import RenderConfig, SynthConfig
from keyshot_torch.synth.generate import generate_world
from keyshot_torch.synth.world import SyntheticSequence

pytestmark = pytest.mark.slow  # end-to-end runs over whole sequences

QUIET = RenderConfig(noise_std=0.0)


def digest(folder) -> dict:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def handheld(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "handheld"
    config = load_config(SynthConfig, frames=40)
    summary = generate_world(config, out, progress=False)
    return out, summary


@pytest.fixture(scope="module")
def stereo(tmp_path_factory):
    shared_path("euroc_gt", "MH_01_easy.txt")
    out = tmp_path_factory.mktemp("synth") / "mh01"
    config = load_config(SynthConfig, PROJECT_ROOT / "configs/synth/euroc_mh01.yaml", frames=6, render=QUIET)
    generate_world(config, out, config_path=PROJECT_ROOT / "configs/synth/euroc_mh01.yaml", progress=False)
    return out


def test_handheld_folder_layout_and_labels(handheld):
    out, summary = handheld
    seq = SyntheticSequence(out)
    assert summary["frames"] == 40 == len(seq.euroc) == seq.labels["frames"]
    assert seq.labels["fps"] == 10.0
    assert len(seq.labels["item_in_view"]) == 40
    # the EuRoC csv, parsed independently, lists every frame at 10 fps
    with open(out / "mav0/cam0/data.csv") as f:
        rows = [r for r in csv.reader(f) if not r[0].startswith("#")]
    t_ns = np.array([int(r[0]) for r in rows])
    assert len(rows) == 40 and np.all(np.diff(t_ns) == 100_000_000)
    assert all((out / "mav0/cam0/data" / r[1]).is_file() for r in rows)
    image = seq.euroc.image("cam0", 0, gray=False)
    assert image.shape == (384, 512, 3) and image.std() > 10


def test_landmarks_project_to_their_observed_pixels(handheld):
    out, _ = handheld
    seq = SyntheticSequence(out)
    gt = seq.euroc.groundtruth
    cam = seq.euroc.cam0
    landmarks = seq.landmarks
    checked = 0
    for frame in (0, 17, 39):
        obs = seq.observations(frame)
        assert len(obs.ids) > 50
        t_ns = seq.euroc.cam0_t_ns[frame]
        k = int(np.searchsorted(gt.t_ns, t_ns))
        assert gt.t_ns[k] == t_ns
        T_world_cam = gt.poses[k] @ cam.T_body_cam
        p_cam = (np.linalg.inv(T_world_cam) @ np.c_[landmarks.positions_xyz[obs.ids], np.ones(len(obs.ids))].T)[:3].T
        uv = np.c_[cam.fx * p_cam[:, 0] / p_cam[:, 2] + cam.cx, cam.fy * p_cam[:, 1] / p_cam[:, 2] + cam.cy]
        # positions go through the 9-decimal csv: sub-millipixel agreement
        assert np.abs(uv - obs.uv).max() < 1e-3
        assert np.allclose(p_cam[:, 2], obs.depth, rtol=1e-6)
        checked += len(obs.ids)
    assert checked > 150


def test_same_seed_same_bytes_other_seed_differs(tmp_path):
    config = load_config(SynthConfig, frames=3)
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    generate_world(config, a, progress=False)
    generate_world(config, b, progress=False)
    generate_world(load_config(SynthConfig, frames=3, seed=1), c, progress=False)
    assert digest(a) == digest(b)
    assert digest(a)["mav0/cam0/data/" + sorted((a / "mav0/cam0/data").iterdir())[0].name] != \
        digest(c).get("mav0/cam0/data/" + sorted((c / "mav0/cam0/data").iterdir())[0].name)


def test_stereo_disparity_equals_f_b_over_depth(stereo):
    import cv2

    seq = SyntheticSequence(stereo)
    rig = seq.euroc.rig
    assert rig is not None and abs(rig.baseline_m - 0.11) < 1e-9
    pair = next(seq.euroc.stereo_frames())
    obs = seq.observations(0)
    disparity = rig.left.fx * rig.baseline_m / obs.depth
    # the right image at (u - d, v) shows what the left shows at (u, v): compare 7x7 patches
    left = pair.left.astype(np.float32)
    right = pair.right.astype(np.float32)
    errors, flat = [], []
    for (u, v), d in zip(obs.uv, disparity):
        ul, vl, ur = int(round(u)), int(round(v)), u - d
        if not (4 <= ul < left.shape[1] - 4 and 4 <= vl < left.shape[0] - 4 and 4 <= ur < left.shape[1] - 4):
            continue
        patch_l = cv2.getRectSubPix(left, (7, 7), (float(u), float(v)))
        patch_r = cv2.getRectSubPix(right, (7, 7), (float(ur), float(v)))
        patch_wrong = cv2.getRectSubPix(right, (7, 7), (float(ur - 3), float(v)))
        errors.append(np.abs(patch_l - patch_r).mean())
        flat.append(np.abs(patch_l - patch_wrong).mean())
    assert len(errors) > 50
    assert np.median(errors) < 0.25 * np.median(flat)


def test_stereo_imu_and_groundtruth_written(stereo):
    seq = SyntheticSequence(stereo)
    e = seq.euroc
    assert len(e.imu) >= 5 * 10  # 6 frames at 20 Hz = 0.25 s of 200 Hz IMU
    assert np.allclose(np.diff(e.imu.t_ns), 5_000_000)
    assert e.groundtruth is not None and e.groundtruth.t_ns[0] == e.cam0_t_ns[0]
    summary = json.loads((stereo / "summary.json").read_text())
    assert summary["stereo"] is True and summary["resolution"] == [752, 480]


def test_written_world_reads_back_as_generated(handheld):
    """Ground truth and IMU read back from the EuRoC folder equal the generator's own world."""
    from keyshot_torch.synth.config import ImuSynthConfig
    from keyshot_torch.synth.generate import build_world
    from keyshot_torch.synth.imu import synthesize_imu

    out, _ = handheld
    seq = SyntheticSequence(out)
    config = load_config(SynthConfig, out / "synth_config.yaml")
    world = build_world(config)
    gt = seq.euroc.groundtruth
    assert np.array_equal(seq.euroc.cam0_t_ns, world.frame_t_ns)
    assert np.allclose(gt.poses, world.trajectory.pose(gt.t_ns), atol=1e-12)
    assert np.allclose(seq.euroc.groundtruth_velocities, world.trajectory.velocity(gt.t_ns), atol=1e-12)
    noise_free, _ = synthesize_imu(world.trajectory, np.eye(4), 200.0, None, None,
                                   start_ns=int(world.frame_t_ns[0]), end_ns=int(world.frame_t_ns[-1]))
    imu = seq.euroc.imu
    assert np.array_equal(imu.t_ns, noise_free.t_ns)
    # the written IMU is the noise-free signal plus noise of EuRoC's density (discrete std = density * sqrt(rate))
    expected_std = ImuSynthConfig().accelerometer_noise_density * np.sqrt(200.0)
    residual = imu.accel_m_s2 - noise_free.accel_m_s2
    assert 0.5 * expected_std < residual.std() < 3 * expected_std
    assert seq.euroc.imu_noise["accelerometer_noise_density"] == ImuSynthConfig().accelerometer_noise_density


def test_every_shipped_config_builds_its_world():
    """Both EuRoC playbacks (their 1.4e18 ns stamps) and the hand-held default build without rendering."""
    from keyshot_torch.synth.generate import build_world

    shared_path("euroc_gt")
    for name in ("handheld.yaml", "euroc_mh01.yaml", "euroc_v101.yaml"):
        path = PROJECT_ROOT / "configs/synth" / name
        world = build_world(load_config(SynthConfig, path), path)
        assert len(world.frame_t_ns) >= 500 and np.all(np.diff(world.frame_t_ns) > 0)
        assert np.all(world.frame_t_ns <= world.trajectory.end_ns)
