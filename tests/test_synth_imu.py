"""IMU synthesis from a continuous trajectory, checked by integrating it back and against a real EuRoC IMU."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from keyshot_torch.errors import InputError, ShapeError
from keyshot_torch.geometry import so3_exp
from keyshot_torch.synth.config import EurocPlaybackConfig, HandheldConfig, ImuSynthConfig
from keyshot_torch.synth.handheld import handheld_investigation
from keyshot_torch.synth.imu import integrate_imu, synthesize_imu
from keyshot_torch.synth.trajectory import ContinuousTrajectory, euroc_playback
from conftest import shared_path

S = 1_000_000_000
G = 9.81


@dataclass(frozen=True)
class Box:
    id: int
    center_xyz: np.ndarray
    size_xyz: np.ndarray


ITEMS = (Box(0, np.array([-3.0, -2.0, 0.3]), np.array([0.5, 0.5, 0.6])),
         Box(1, np.array([3.2, -2.2, 0.25]), np.array([0.6, 0.4, 0.5])),
         Box(2, np.array([0.0, 2.4, 0.4]), np.array([0.6, 0.5, 0.8])))


@pytest.fixture(scope="module")
def handheld():
    traj, _ = handheld_investigation(ITEMS, np.array([-4.5, -3.5, 0.0]), np.array([4.5, 3.5, 3.0]), HandheldConfig(),
                                     10.0, np.random.default_rng(1))
    return traj


def T_body_imu_offset():
    """A sensor 10 cm from the body origin, rotated: exercises the lever-arm and frame terms."""
    T = np.eye(4)
    T[:3, :3] = so3_exp(np.array([0.3, -1.0, 2.0]))
    T[:3, 3] = [0.10, -0.04, 0.06]
    return T


def integrate_back(traj, T_body_imu, imu, **biases):
    """Integrate from the true initial state; returns the integrated and the true IMU positions."""
    t0 = imu.t_ns[:1]
    T_world_imu = traj.pose(imu.t_ns) @ T_body_imu
    r = T_body_imu[:3, 3]
    R0 = traj.rotation(t0)[0]
    v0 = traj.velocity(t0)[0] + R0 @ np.cross(traj.angular_velocity_body(t0)[0], r)
    est = integrate_imu(imu, T_world_imu[0], v0, (0.0, 0.0, -G), **biases)
    return est, T_world_imu


def test_standing_still_measures_gravity_only():
    R = so3_exp(np.array([0.4, -0.7, 1.9]))
    T = np.tile(np.eye(4), (5, 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = [1.0, 2.0, 1.5]
    traj = ContinuousTrajectory.from_samples(np.arange(5, dtype=np.int64) * S, T)
    imu, biases = synthesize_imu(traj, np.eye(4), 200.0, None, np.random.default_rng(0))
    assert len(imu) == 4 * 200 + 1 and np.all(np.diff(imu.t_ns) == 5_000_000)
    assert np.allclose(np.linalg.norm(imu.accel_m_s2, axis=1), G, atol=1e-9)
    assert np.allclose(imu.accel_m_s2, R.T @ [0.0, 0.0, G], atol=1e-9)  # specific force: +g up
    assert np.abs(imu.gyro_rad_s).max() < 1e-9
    assert not biases.gyro_rad_s.any() and not biases.accel_m_s2.any()


def test_noise_free_handheld_integrates_back_within_1cm(handheld):
    for T_body_imu in (np.eye(4), T_body_imu_offset()):
        imu, _ = synthesize_imu(handheld, T_body_imu, 200.0, None, None, end_ns=handheld.start_ns + 10 * S)
        est, truth = integrate_back(handheld, T_body_imu, imu)
        error = np.linalg.norm(est.positions_xyz - truth[:, :3, 3], axis=1)
        assert error[-1] < 0.01 and error.max() < 0.01  # measured 0.6 mm (0.3 m without the lever arm)
        travelled = np.linalg.norm(np.diff(truth[:, :3, 3], axis=0), axis=1).sum()
        assert travelled > 2.0  # the clip really moves


def test_noise_free_euroc_playback_integrates_back_within_1cm():
    shared_path("euroc_gt", "MH_01_easy.txt")
    config = EurocPlaybackConfig(groundtruth="../shared/data/euroc_gt/MH_01_easy.txt", start_s=40.0, duration_s=10.0)
    traj = euroc_playback(config, shared_path("euroc_gt", "MH_01_easy.txt"))
    imu, _ = synthesize_imu(traj, np.eye(4), 200.0, None, None)
    assert len(imu) == 2001
    est, truth = integrate_back(traj, np.eye(4), imu)
    assert np.linalg.norm(est.positions_xyz[-1] - truth[-1, :3, 3]) < 0.01


def test_noise_has_the_configured_densities(handheld):
    config = ImuSynthConfig()
    span = dict(end_ns=handheld.start_ns + 20 * S)
    clean, _ = synthesize_imu(handheld, np.eye(4), 200.0, None, None, **span)
    noisy, biases = synthesize_imu(handheld, np.eye(4), 200.0, config, np.random.default_rng(5), **span)
    assert np.array_equal(noisy.t_ns, clean.t_ns) and np.array_equal(biases.t_ns, clean.t_ns)
    white_gyro = noisy.gyro_rad_s - clean.gyro_rad_s - biases.gyro_rad_s
    white_accel = noisy.accel_m_s2 - clean.accel_m_s2 - biases.accel_m_s2
    # discrete std = density * sqrt(rate); 12000 draws give the std to about 1 %
    assert white_gyro.std() == pytest.approx(config.gyroscope_noise_density * np.sqrt(200.0), rel=0.03)
    assert white_accel.std() == pytest.approx(config.accelerometer_noise_density * np.sqrt(200.0), rel=0.03)
    # bias random walk: steps of std random_walk / sqrt(rate), starting from zero
    assert not biases.gyro_rad_s[0].any() and not biases.accel_m_s2[0].any()
    assert np.diff(biases.gyro_rad_s, axis=0).std() == pytest.approx(config.gyroscope_random_walk / np.sqrt(200.0),
                                                                     rel=0.03)
    assert np.diff(biases.accel_m_s2, axis=0).std() == pytest.approx(
        config.accelerometer_random_walk / np.sqrt(200.0), rel=0.03)
    assert biases.gyro is biases.gyro_rad_s and biases.accel is biases.accel_m_s2


def test_noisy_drift_matches_the_noise_model(handheld):
    """Drift over T = 10 s of EuRoC noise against its prediction.

    Per axis, white accel noise (density s_a) gives a position std s_a T^1.5 / sqrt(3) (0.037 m); white gyro
    noise (s_g) tilts the IMU by a random walk, and gravity through the tilt gives g s_g T^2.5 / sqrt(20) on the
    two horizontal axes (0.118 m). Subtracting the true biases leaves only these: an expected 3D rms of
    sqrt(3 * 0.037^2 + 2 * 0.118^2) = 0.178 m. Keeping the biases adds the accel bias walk (density b_a),
    b_a T^2.5 / sqrt(20) = 0.212 m per axis, and the gyro bias walk, g b_g T^3.5 / sqrt(252) = 0.038 m per
    horizontal axis: 0.412 m in all. Over 12 seeds the measured rms must lie within a factor 2 of each
    (the estimate's own spread is about 10 %), so a missing, doubled or mis-scaled term fails. Measured
    over 40 seeds: 0.200 m and 0.395 m.
    """
    config = ImuSynthConfig()
    T = 10.0
    span = dict(end_ns=handheld.start_ns + int(T * S))
    predicted = np.sqrt(3 * (config.accelerometer_noise_density * T**1.5 / np.sqrt(3)) ** 2
                        + 2 * (G * config.gyroscope_noise_density * T**2.5 / np.sqrt(20)) ** 2)
    predicted_with_biases = np.sqrt(predicted**2 + 3 * (config.accelerometer_random_walk * T**2.5 / np.sqrt(20)) ** 2
                                    + 2 * (G * config.gyroscope_random_walk * T**3.5 / np.sqrt(252)) ** 2)
    white, all_terms = [], []
    for seed in range(12):
        imu, biases = synthesize_imu(handheld, np.eye(4), 200.0, config, np.random.default_rng(seed), **span)
        est, truth = integrate_back(handheld, np.eye(4), imu, gyro_bias=biases.gyro_rad_s,
                                    accel_bias=biases.accel_m_s2)
        white.append(np.linalg.norm(est.positions_xyz[-1] - truth[-1, :3, 3]))
        est, truth = integrate_back(handheld, np.eye(4), imu)
        all_terms.append(np.linalg.norm(est.positions_xyz[-1] - truth[-1, :3, 3]))
    for errors, expected in ((white, predicted), (all_terms, predicted_with_biases)):
        rms = np.sqrt(np.mean(np.square(errors)))
        assert 0.5 * expected < rms < 2.0 * expected, (rms, expected)


def test_same_seed_same_samples_other_seed_differs(handheld):
    span = dict(end_ns=handheld.start_ns + S)
    a, ba = synthesize_imu(handheld, np.eye(4), 200.0, ImuSynthConfig(), np.random.default_rng(3), **span)
    b, bb = synthesize_imu(handheld, np.eye(4), 200.0, ImuSynthConfig(), np.random.default_rng(3), **span)
    c, _ = synthesize_imu(handheld, np.eye(4), 200.0, ImuSynthConfig(), np.random.default_rng(4), **span)
    assert np.array_equal(a.accel_m_s2, b.accel_m_s2) and np.array_equal(ba.accel_m_s2, bb.accel_m_s2)
    assert not np.array_equal(a.gyro_rad_s, c.gyro_rad_s)


def test_derived_imu_matches_the_real_v101_imu():
    """EuRoC's own IMU (T_BS = I) against the IMU derived from its ground truth, below 4 Hz.

    Above that the real accelerometer carries the rotors' vibration, which no ground truth holds. Measured
    over this window: gyro rms difference 0.002-0.008 rad/s against signals of 0.1-0.3 rad/s rms, accel
    0.04-0.07 m/s^2 (bias included, less its median).
    """
    from scipy.signal import butter, filtfilt

    imu_csv = shared_path("euroc_micro_V1_01", "mav0", "imu0", "data.csv")
    config = EurocPlaybackConfig(start_s=40.0, duration_s=20.0)
    traj = euroc_playback(config, shared_path("euroc_gt", "V1_01_easy_original.txt"))
    t_ns = np.loadtxt(imu_csv, delimiter=",", usecols=0, dtype=np.int64)
    real = np.loadtxt(imu_csv, delimiter=",", usecols=range(1, 7))
    keep = (t_ns >= traj.start_ns) & (t_ns <= traj.end_ns)
    t_ns, real = t_ns[keep], real[keep]
    R = traj.rotation(t_ns)
    gyro = traj.angular_velocity_body(t_ns)
    accel = np.einsum("nji,nj->ni", R, traj.acceleration(t_ns) - [0.0, 0.0, -G])
    b, a = butter(4, 4.0 / 100.0)
    for derived, measured, limit in ((gyro, real[:, :3], 0.015), (accel, real[:, 3:], 0.12)):
        diff = measured - derived
        diff = filtfilt(b, a, diff - np.median(diff, axis=0), axis=0)[200:-200]
        assert np.sqrt((diff**2).mean(0)).max() < limit
    assert np.sqrt((real[:, :3] ** 2).mean(0)).min() > 0.1  # the comparison is not between two still signals


def test_bad_inputs_raise(handheld):
    with pytest.raises(ShapeError, match="T_body_imu"):
        synthesize_imu(handheld, np.eye(3), 200.0, None, None)
    with pytest.raises(InputError, match="inside the trajectory"):
        synthesize_imu(handheld, np.eye(4), 200.0, None, None, end_ns=handheld.end_ns + 1)
    with pytest.raises(InputError, match="rate_hz"):
        synthesize_imu(handheld, np.eye(4), 0.0, None, None)
    imu, _ = synthesize_imu(handheld, np.eye(4), 200.0, None, None, end_ns=handheld.start_ns + S)
    with pytest.raises(ShapeError, match="gyro_bias"):
        integrate_imu(imu, np.eye(4), np.zeros(3), gyro_bias=np.zeros(2))
