"""The sensor effects of the euroc difficulty: blur from the true motion over the exposure, auto-exposure gain,
read and shot noise, lamp light falloff, photo textures, a noise seed of one world, and EuRoC's IMU noise."""
from __future__ import annotations

import numpy as np
import pytest

from keyshot_torch.appearance.sharpness import laplacian_variance
from keyshot_torch.config import from_dict
from keyshot_torch.errors import InputError
from keyshot_torch.synth.config import ImuSynthConfig, RenderConfig, RigConfig, SceneConfig, SynthConfig
from keyshot_torch.synth.exposure import drifting_gains, shutter_times
from keyshot_torch.synth.imu import synthesize_imu
from keyshot_torch.synth.photo_textures import PhotoLibrary, paint_plain, photo_files
from keyshot_torch.synth.render import Renderer, lamp_positions
from keyshot_torch.synth.rig import build_rig
from keyshot_torch.synth.scene import build_room_scene
from keyshot_torch.synth.trajectory import ContinuousTrajectory

from conftest import PROJECT_ROOT

SHARED = PROJECT_ROOT.parent / "shared" / "data"
EUROC_FRAMES = SHARED / "euroc_micro_V1_01" / "mav0" / "cam0" / "data"


@pytest.fixture(scope="module")
def scene():
    return build_room_scene(SceneConfig(room_size_m=(6.0, 5.0, 3.0), n_items=1, n_boxes=0, texture_px=64),
                            np.random.default_rng(3))


@pytest.fixture(scope="module")
def camera():
    return build_rig(RigConfig(width=160, height=120, fx=120.0, fy=120.0, cx=79.5, cy=59.5))[0]


def _facing_wall(offset_x: float = 0.0) -> np.ndarray:
    """A camera at 1.5 m height looking along +y at the far wall (x right, y down in the image)."""
    T = np.eye(4)
    T[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    T[:3, 3] = [offset_x, 0.0, 1.5]
    return T


def _sideways_blur(speed_m_s: float, exposure_s: float, samples: int) -> np.ndarray:
    """``(1, S, 4, 4)`` sub-poses of a camera moving along x at ``speed_m_s`` while its shutter is open."""
    times_ns = shutter_times(np.array([0]), exposure_s, samples)[0]
    return np.stack([_facing_wall(speed_m_s * t * 1e-9) for t in times_ns])[None]


def test_blur_lowers_the_laplacian_variance_with_the_motion(scene, camera):
    renderer = Renderer(scene, camera, RenderConfig(noise_std=0.0), color=False)
    sharpness = [laplacian_variance(renderer.render(_sideways_blur(v, 0.02, 9)).image[0, 0].numpy())
                 for v in (0.0, 0.5, 1.0, 2.0)]
    still = laplacian_variance(renderer.render(_facing_wall()[None]).image[0, 0].numpy())
    assert sharpness[0] == pytest.approx(still, rel=1e-4)  # no motion: the sub-poses coincide
    assert sharpness[0] > sharpness[1] > sharpness[2] > sharpness[3]
    assert sharpness[3] < 0.5 * sharpness[0]  # 2 m/s over 20 ms at ~3 m: blur of about 1.6 px


def test_shutter_times_centre_on_the_frame_and_clip_to_the_span():
    times = shutter_times(np.array([1_000_000_000, 2_000_000_000]), 0.01, 5, end_ns=2_000_000_000)
    assert times.shape == (2, 5)
    assert times[0].tolist() == [995_000_000, 997_500_000, 1_000_000_000, 1_002_500_000, 1_005_000_000]
    assert times[1, 2:].tolist() == [2_000_000_000] * 3
    assert np.all(shutter_times(np.array([5]), 0.0, 3) == 5)
    with pytest.raises(InputError, match="samples >= 1"):
        shutter_times(np.array([0]), 0.01, 0)


def test_a_gain_scales_the_mean_brightness_as_configured(scene, camera):
    renderer = Renderer(scene, camera, RenderConfig(noise_std=0.0), color=False)
    pose = _facing_wall()[None]
    base = renderer.render(pose, exposure=1.0).image.mean().item()
    for gain in (0.5, 0.8, 1.2):
        assert renderer.render(pose, exposure=gain).image.mean().item() == pytest.approx(gain * base, rel=0.02)


def test_auto_exposure_drift_is_smooth_with_the_configured_spread():
    t_ns = np.round(np.arange(40000) * 1e9 / 20).astype(np.int64)  # 2000 s at 20 Hz
    log_gain = np.log(drifting_gains(t_ns, 0.15, 3.0, np.random.default_rng(0)))
    assert log_gain.std() == pytest.approx(0.15, rel=0.15)
    lag1 = np.corrcoef(log_gain[:-1], log_gain[1:])[0, 1]
    assert lag1 == pytest.approx(np.exp(-0.05 / 3.0), abs=0.01)  # white noise would give about 0
    assert np.all(drifting_gains(t_ns[:10], 0.0, 3.0, np.random.default_rng(0)) == 1.0)
    with pytest.raises(InputError, match="regular"):
        drifting_gains(np.array([0, 10, 50]), 0.1, 3.0, np.random.default_rng(0))


def test_read_and_shot_noise_variance_grows_with_the_signal(scene, camera):
    config = RenderConfig(noise_std=0.004, shot_noise=0.0004)
    pose = _facing_wall()[None]
    clean = Renderer(scene, camera, RenderConfig(noise_std=0.0), color=False).render(pose).image[0, 0].numpy()
    noisy = Renderer(scene, camera, config, color=False).render(pose, rng=np.random.default_rng(1)).image[0, 0].numpy()
    residual = (noisy - clean)[(clean > 0.05) & (clean < 0.9)]  # away from the clipping
    level = clean[(clean > 0.05) & (clean < 0.9)]
    slope, intercept = np.polyfit(level, residual**2, 1)
    assert slope == pytest.approx(0.0004, rel=0.25)
    assert intercept == pytest.approx(0.004**2, abs=4e-5)


def test_lamps_leave_dark_regions_between_them(scene, camera):
    lamps = lamp_positions(scene.room_min_xyz, scene.room_max_xyz, 2.0)
    assert len(lamps) == 3 * 2 and np.allclose(lamps[:, 2], scene.room_max_xyz[2] - 0.3)
    even = Renderer(scene, camera, RenderConfig(noise_std=0.0), color=False).render(_facing_wall()[None]).image
    lit = Renderer(scene, camera, RenderConfig(noise_std=0.0, lamp_spacing_m=2.0, lamp_radius_m=1.0,
                                               ambient_light=0.2), color=False).render(_facing_wall()[None]).image
    ratio = (lit / even.clamp_min(1e-3))[0, 0]
    assert ratio[even[0, 0] > 0.05].min().item() >= 0.2 - 1e-3 and ratio.max().item() <= 1.0 + 1e-3
    # the centre pixel sees the wall at (0, 2.5, 1.5); the nearest lamp hangs at (0, 1, 2.7): d^2 = 3.69 m^2
    assert ratio[60, 80].item() == pytest.approx(0.2 + 0.8 / (1 + 3.69), abs=0.01)
    assert len(lamp_positions(scene.room_min_xyz, scene.room_max_xyz, 0.0)) == 0


def test_plain_paint_covers_the_share_and_flattens_it():
    rng = np.random.default_rng(0)
    texture = rng.uniform(0.0, 1.0, (128, 128, 3))
    painted = paint_plain(np.random.default_rng(1), texture, 0.4)
    changed = np.any(painted != texture, axis=2)
    assert changed.mean() == pytest.approx(0.4, abs=0.02)
    assert painted[changed].std() < 0.25 * texture.std()
    assert paint_plain(rng, texture, 0.0) is texture
    with pytest.raises(InputError, match="plain_share"):
        paint_plain(rng, texture, 1.0)


def test_photo_textures_wrap_and_keep_natural_contrast(tmp_path):
    if not EUROC_FRAMES.is_dir():
        pytest.skip(f"real EuRoC frames not found at {EUROC_FRAMES} (../shared/data)")
    files = photo_files([str(EUROC_FRAMES)])
    assert len(files) == 95
    library = PhotoLibrary(files[:3])
    crop = library.crop(np.random.default_rng(0), 96)
    assert crop.shape == (96, 96, 3) and 0.0 <= crop.min() and crop.max() <= 1.0
    assert crop.mean() == pytest.approx(0.55, abs=0.08) and crop.mean(axis=2).std() > 0.1
    # periodic: the step across the wrap is no larger than typical neighbour steps inside
    inside = np.abs(np.diff(crop, axis=1)).mean()
    assert np.abs(crop[:, 0] - crop[:, -1]).mean() < 3 * inside
    scene = build_room_scene(SceneConfig(n_items=0, n_boxes=1, texture_px=64, plain_share=0.3),
                             np.random.default_rng(0), photos=library)
    assert scene.textures.shape[1:] == (64, 64, 3)
    with pytest.raises(InputError, match="not found"):
        photo_files([str(tmp_path / "missing")])
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(InputError, match="not an image"):
        photo_files([str(tmp_path / "notes.txt")])
    with pytest.raises(InputError, match="no image"):
        photo_files([str(tmp_path)])


def test_render_config_rejects_bad_effects():
    with pytest.raises(InputError, match="exposure_time_s"):
        RenderConfig(exposure_time_s=-0.01)
    with pytest.raises(InputError, match="ambient_light"):
        RenderConfig(ambient_light=1.5)
    with pytest.raises(InputError, match="plain_share"):
        SceneConfig(plain_share=1.0)
    assert from_dict(SynthConfig, {"noise_seed": 4}).noise_seed == 4


def _allan_deviation(x: np.ndarray, rate_hz: float, tau_s: float) -> np.ndarray:
    """Overlapping Allan deviation per axis of ``(N, 3)`` samples at averaging time ``tau_s``."""
    m = int(round(tau_s * rate_hz))
    theta = np.vstack([np.zeros((1, 3)), np.cumsum(x, axis=0)]) / rate_hz
    d = theta[2 * m:] - 2 * theta[m:-m] + theta[:-2 * m]
    return np.sqrt((d**2).mean(axis=0) / (2 * tau_s**2))


def test_imu_noise_matches_the_euroc_densities_and_random_walks():
    config = ImuSynthConfig()  # EuRoC's imu0/sensor.yaml
    duration_s = 1000.0
    still = ContinuousTrajectory(0, 1.0, np.zeros((int(duration_s) + 4, 3)), np.tile(np.eye(3), (int(duration_s) + 4,
                                                                                                1, 1)))
    samples, _ = synthesize_imu(still, np.eye(4), config.rate_hz, config, np.random.default_rng(5),
                                end_ns=int(duration_s * 1e9))
    gyro = samples.gyro_rad_s
    accel = samples.accel_m_s2 - samples.accel_m_s2.mean(axis=0)
    for x, density, walk in ((gyro, config.gyroscope_noise_density, config.gyroscope_random_walk),
                             (accel, config.accelerometer_noise_density, config.accelerometer_random_walk)):
        # white noise: sigma_A(tau) = N / sqrt(tau) where it dominates (tau = 0.1 s)
        assert np.mean(_allan_deviation(x, config.rate_hz, 0.1)) * np.sqrt(0.1) == pytest.approx(density, rel=0.1)
    # bias random walk: sigma_A(tau) = K sqrt(tau / 3) where it dominates (accelerometer, tau = 10 s)
    adev = np.mean(_allan_deviation(accel, config.rate_hz, 10.0))
    expected = np.sqrt(config.accelerometer_random_walk**2 * 10.0 / 3 + config.accelerometer_noise_density**2 / 10.0)
    assert adev == pytest.approx(expected, rel=0.3)


def test_a_noise_seed_records_the_same_world_with_other_noise(tmp_path):
    from keyshot_torch.config import load_config
    from keyshot_torch.synth.generate import generate_world

    def world(noise_seed, name):
        config = load_config(SynthConfig, frames=3, seed=2, noise_seed=noise_seed,
                             rig={"width": 64, "height": 48, "fx": 50.0, "fy": 50.0, "cx": 31.5, "cy": 23.5},
                             render={"gain_drift_std": 0.2, "shot_noise": 0.001},
                             scene={"texture_px": 32, "max_landmarks": 300, "n_items": 1, "n_boxes": 0})
        out = tmp_path / name
        generate_world(config, out, progress=False)
        return out

    a, b, c = world(1, "a"), world(1, "b"), world(2, "c")
    read = lambda folder, name: (folder / name).read_bytes()
    frame = sorted((a / "mav0" / "cam0" / "data").iterdir())[1].name
    assert read(a, "landmarks.csv") == read(c, "landmarks.csv")  # the same world
    assert read(a, "mav0/cam0/data/" + frame) == read(b, "mav0/cam0/data/" + frame)  # deterministic
    assert read(a, "mav0/cam0/data/" + frame) != read(c, "mav0/cam0/data/" + frame)  # other image noise
    assert read(a, "mav0/imu0/data.csv") != read(c, "mav0/imu0/data.csv")  # other IMU noise
