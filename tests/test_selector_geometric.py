"""The geometric IND / balance / IMU selector and its parts, with known answers."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from keyshot_torch.errors import InputError
from keyshot_torch.selectors import GeometricConfig, GeometricSelector, make_selector, run_selector
from keyshot_torch.selectors.geometric import change_threshold
from keyshot_torch.geometry import balance_distance, grid_cells
from keyshot_torch.selectors.zones import ind_zones, tangent_basis
from keyshot_torch.types import FrameObservation, ImuSamples

from selector_worlds import (ImuModel, id_frame, jolt_offset, make_sequence, orbit_path, prism_world,
                             rotate_about, still_path, sway_offset, with_offset)

FPS = 20.0
ZONES = {"zone_width_deg": 10.0, "zone_count": 4, "azimuth_quadrants": False}  # the published zones


def keyframes(decisions):
    return [(d.index, d.reason) for d in decisions if d.is_keyframe]


def camera_at(angle_deg, azimuth_deg=0.0, distance=2.0):
    """Camera centre seen from a point at the origin with normal +z, at a polar and azimuth angle."""
    a, b = np.radians(angle_deg), np.radians(azimuth_deg)
    return distance * np.array([np.sin(a) * np.cos(b), np.sin(a) * np.sin(b), np.cos(a)])


# ---- zones -------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("angle, zone", [(0, 0), (9.9, 0), (10.1, 1), (25, 2), (39.9, 3), (40.1, 4), (89, 4),
                                         (120, 4)])
def test_zone_of_a_viewing_angle(angle, zone):
    zones = ind_zones(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), camera_at(angle), **ZONES)
    assert zones.tolist() == [zone]


def test_zone_width_and_count_are_parameters():
    centre = camera_at(25)
    normal = np.array([[0.0, 0.0, 3.0]])  # not unit: normalised inside
    assert ind_zones(np.zeros((1, 3)), normal, centre, zone_width_deg=15, zone_count=2,
                     azimuth_quadrants=False).tolist() == [1]
    assert ind_zones(np.zeros((1, 3)), normal, centre, zone_width_deg=5, zone_count=3,
                     azimuth_quadrants=False).tolist() == [3]


@pytest.mark.parametrize("quadrants", [False, True])
def test_unusable_points_get_zone_minus_one(quadrants):
    positions = np.array([[0, 0, 0], [np.nan, 0, 0], [0, 0, 0], [0, 0, 2.0], [0, 0, 0]])
    normals = np.array([[0, 0, 1], [0, 0, 1], [0, 0, 0], [0, 0, 1.0], [np.inf, 0, 1]])
    zones = ind_zones(positions, normals, np.array([0, 0, 2.0]), **{**ZONES, "azimuth_quadrants": quadrants})
    assert zones[1:].tolist() == [-1, -1, -1, -1] and zones[0] >= 0


def test_tangent_basis_is_right_handed_and_orthonormal():
    rng = np.random.default_rng(0)
    n = rng.normal(size=(50, 3))
    n[0] = [1, 0, 0]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    e1, e2 = tangent_basis(n)
    for a, b in ((e1, e2), (e1, n), (e2, n)):
        assert np.allclose(np.sum(a * b, axis=1), 0, atol=1e-12)
    assert np.allclose(np.cross(e1, e2), n)
    assert np.allclose(tangent_basis(n)[0], e1)


def test_azimuth_quadrants_split_a_ring():
    normal = np.array([[0.0, 0.0, 1.0]])  # tangent basis e1 = x, e2 = y
    quadrants = {**ZONES, "azimuth_quadrants": True}
    zones = [ind_zones(np.zeros((1, 3)), normal, camera_at(25, az), **quadrants)[0]
             for az in (10, 100, 190, 280)]
    assert zones == [4 * 2 + 2, 4 * 2 + 3, 4 * 2 + 0, 4 * 2 + 1]
    assert ind_zones(np.zeros((1, 3)), normal, camera_at(60), **quadrants).tolist() == [16]


def test_grid_cells_and_balance_distance():
    uv = np.array([[10, 10], [400, 250], [751, 479], [-5, 900], [np.nan, 3]])
    assert grid_cells(uv, (752, 480)).tolist() == [0, 4, 8, 6, -1]
    counts = np.zeros((3, 3))
    assert np.isnan(balance_distance(counts))
    counts[1, 1] = 5
    assert balance_distance(counts) == 0
    counts = np.zeros((3, 3))
    counts[0, 0] = 2
    assert balance_distance(counts) == pytest.approx(np.sqrt(2))
    counts[2, 2] = 2
    assert balance_distance(counts) == pytest.approx(0)
    counts = np.zeros((3, 3))
    counts[:, :2] = 1
    assert balance_distance(counts) == pytest.approx(0.5)


# ---- threshold ---------------------------------------------------------------------------------------------

def test_threshold_formula_and_its_coefficients():
    cfg = GeometricConfig()
    # reference frame: 200 matched, 20 changed; current: 100 matched, all zoned, 60 changed.
    expected = (0.1 * 100 + 0.9 * 100) * (200 / 100) ** 0.5 * (1 - 0.5 * 0.6)
    assert change_threshold(100, 60, 100, (200, 20), cfg) == pytest.approx(expected)
    stricter = [change_threshold(m, 0, m, (200, 0), cfg) / m for m in (200, 100, 50)]
    assert stricter[0] < stricter[1] < stricter[2]
    easier = [change_threshold(100, c, 100, (100, 0), cfg) for c in (0, 50, 100)]
    assert easier[0] > easier[1] > easier[2]
    fixed = dataclasses.replace(cfg, adaptive_threshold=False)
    assert change_threshold(100, 60, 80, (200, 20), fixed) == pytest.approx(0.6 * 80)
    scaled = dataclasses.replace(cfg, threshold_scale=1.5)  # the budget sweeps' knob: above the floor only
    assert change_threshold(100, 60, 100, (200, 20), scaled) == pytest.approx(1.5 * expected)
    assert change_threshold(100, 60, 80, (200, 20), dataclasses.replace(fixed, threshold_scale=0.5)) == \
        pytest.approx(0.3 * 80)
    assert change_threshold(100, 0, 2, (100, 0), dataclasses.replace(cfg, threshold_scale=0.1)) == 5.0  # the floor


def test_threshold_floor_keeps_a_still_camera_from_passing():
    cfg = GeometricConfig()
    for matched in (0, 1, 10, 1000):
        assert change_threshold(matched, 0, matched, (matched, 0), cfg) >= max(5, 0.05 * matched)
    assert change_threshold(0, 0, 0, None, cfg) == 5


# ---- whole selector: known worlds --------------------------------------------------------------------------

def test_still_camera_gives_only_the_first_keyframe():
    seq = make_sequence(prism_world(), still_path(), 80, pixel_noise_px=0.5)
    decisions, stats = run_selector(GeometricSelector(), seq)
    assert keyframes(decisions) == [(0, "first")]
    assert all(s["changed"] == 0 and not s["passes"] for s in stats[1:])


@pytest.fixture(scope="module")
def orbit_runs():
    world = prism_world()
    runs = {}
    for speed in (10.0, 20.0):
        seq = make_sequence(world, orbit_path(speed), int(360 / speed * FPS), pixel_noise_px=0.5)
        decisions, _ = run_selector(GeometricSelector(), seq)
        runs[speed] = (seq, decisions)
    return runs


def test_orbit_keyframes_are_spaced_by_a_constant_viewing_angle(orbit_runs):
    for speed, (_, decisions) in orbit_runs.items():
        kf = [i for i, _ in keyframes(decisions)]
        spacing_deg = np.diff(kf) * speed / FPS
        assert len(kf) > 20
        assert spacing_deg.std() / spacing_deg.mean() < 0.35
        assert 4 < spacing_deg.mean() < 15
        assert {r for _, r in keyframes(decisions)[1:]} <= {"ind", "ind_balance"}


def test_doubling_the_angular_speed_about_doubles_the_keyframe_rate(orbit_runs):
    rates = {speed: len(keyframes(d)) / (len(seq) / FPS) for speed, (seq, d) in orbit_runs.items()}
    assert 1.6 <= rates[20.0] / rates[10.0] <= 2.5


def test_ablation_switches_change_the_outcome(orbit_runs):
    seq, default = orbit_runs[20.0]
    no_balance, _ = run_selector(make_selector("geometric", {"balance": False}), seq)
    assert {r for _, r in keyframes(no_balance)[1:]} == {"ind"}
    assert len(keyframes(no_balance)) > len(keyframes(default))
    fixed, _ = run_selector(make_selector("geometric", {"adaptive_threshold": False}), seq)
    assert keyframes(fixed) != keyframes(default)
    no_ind, _ = run_selector(make_selector("geometric", {"ind": False}), seq)
    assert keyframes(no_ind) == [(0, "first")]


def test_azimuth_quadrants_see_a_turn_around_the_normal():
    """The camera circles a wall's normal at a constant 25 degree tilt: the ring never changes, the quadrant does."""
    rng = np.random.default_rng(1)
    positions = np.column_stack([rng.uniform(-0.3, 0.3, (300, 2)), np.zeros(300)])
    normals = np.tile([0.0, 0.0, 1.0], (300, 1))
    frames = []
    for i in range(80):
        centre = camera_at(25, 4.5 * i, distance=20.0)
        T = np.eye(4)
        z = -centre / np.linalg.norm(centre)
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
        T[:3, 3] = centre
        frames.append(FrameObservation(i, int(i * 5e7), (752, 480), np.arange(300, dtype=np.int64),
                                       rng.uniform(0, [752, 480], (300, 2)), positions, normals,
                                       T_world_cam=T))
    rings, _ = run_selector(make_selector("geometric"), frames)
    quadrants, _ = run_selector(make_selector("geometric", {"azimuth_quadrants": True}), frames)
    assert keyframes(rings) == [(0, "first")]
    assert len(keyframes(quadrants)) >= 4


# ---- balance window: a constructed case ---------------------------------------------------------------------

def tilted_frames(tilts_per_frame):
    """A camera at the origin looking along +z at 180 points (20 per image cell) at z = 5; each frame gives, per
    cell (row-major), the tilt of those points' normals from the viewing direction (zone = tilt // 10)."""
    cells = np.repeat(np.arange(9), 20)
    uv = np.column_stack([(cells % 3 + 0.5) * 752 / 3, (cells // 3 + 0.5) * 480 / 3])
    positions = np.tile([0.0, 0.0, 5.0], (180, 1))
    frames = []
    for i, tilts in enumerate(tilts_per_frame):
        normals = np.array([rotate_about([1, 0, 0], tilts[c]) @ [0.0, 0.0, -1.0] for c in cells])
        frames.append(FrameObservation(i, int(i * 5e7), (752, 480), np.arange(180, dtype=np.int64), uv,
                                       positions, normals, T_world_cam=np.eye(4)))
    return frames


LEFT_TWO_COLUMNS = [15, 15, 5] * 3
ALL = [15] * 9
NONE = [5] * 9


def test_balance_picks_the_best_centred_passing_frame_of_the_window():
    frames = tilted_frames([NONE, NONE, LEFT_TWO_COLUMNS, ALL, LEFT_TWO_COLUMNS, LEFT_TWO_COLUMNS])
    sel = GeometricSelector()
    emitted = [[d.index for d in sel.process(f)] for f in frames]
    assert emitted == [[0], [1], [], [], [], [2, 3, 4, 5]]  # frame 2 opened the window, closed at 2 + 3
    decisions, stats = run_selector(sel, frames)
    assert keyframes(decisions) == [(0, "first"), (3, "ind_balance")]
    assert [s["passes"] for s in stats] == [False, False, True, True, True, True]
    assert stats[2]["balance_distance"] == pytest.approx(0.5) and stats[3]["balance_distance"] == 0


def test_without_balance_the_first_passing_frame_is_the_keyframe():
    frames = tilted_frames([NONE, NONE, LEFT_TWO_COLUMNS, ALL, LEFT_TWO_COLUMNS, LEFT_TWO_COLUMNS])
    decisions, _ = run_selector(make_selector("geometric", {"balance": False}), frames)
    assert keyframes(decisions) == [(0, "first"), (2, "ind")]


def test_collapsing_matches_close_the_window_early():
    frames = tilted_frames([NONE, NONE, LEFT_TWO_COLUMNS, ALL, ALL, ALL])
    f3 = frames[3]
    frames[3] = dataclasses.replace(f3, point_ids=f3.point_ids[:60], uv=f3.uv[:60],
                                    positions_xyz=f3.positions_xyz[:60], normals_xyz=f3.normals_xyz[:60])
    sel = GeometricSelector()
    emitted = [[d.index for d in sel.process(f)] for f in frames[:4]]
    assert emitted[3][:1] == [2]  # closed at frame 3, not at frame 5
    decisions, _ = run_selector(sel, frames)
    assert keyframes(decisions)[:2] == [(0, "first"), (2, "ind")]


def test_finish_closes_an_open_window():
    frames = tilted_frames([NONE, NONE, LEFT_TWO_COLUMNS, ALL])
    sel = GeometricSelector()
    emitted = [d.index for f in frames for d in sel.process(f)]
    assert emitted == [0, 1]
    assert [(d.index, d.reason) for d in sel.finish()] == [(2, None), (3, "ind_balance")]


def test_an_imu_keyframe_supersedes_the_open_window():
    imu = step_frames(step_s=0.1, frames=6)  # the window mean passes 1 m/s^2 at frame 4 (t = 0.2 s)
    frames = [dataclasses.replace(f, imu=i.imu) for f, i in
              zip(tilted_frames([NONE, NONE, LEFT_TWO_COLUMNS, ALL, ALL, ALL]), imu)]
    decisions, stats = run_selector(GeometricSelector(), frames)
    assert keyframes(decisions) == [(0, "first"), (4, "imu")]
    assert stats[2]["passes"] and stats[3]["passes"]


def test_unsorted_and_repeated_ids_are_matched_by_id():
    frames = tilted_frames([NONE, NONE, ALL])
    order = np.random.default_rng(0).permutation(180)
    shuffled = dataclasses.replace(frames[2], point_ids=frames[2].point_ids[order], uv=frames[2].uv[order],
                                   normals_xyz=frames[2].normals_xyz[order])
    twice = dataclasses.replace(frames[1], point_ids=np.concatenate([frames[1].point_ids] * 2),
                                uv=np.concatenate([frames[1].uv] * 2),
                                positions_xyz=np.concatenate([frames[1].positions_xyz] * 2),
                                normals_xyz=np.concatenate([frames[1].normals_xyz] * 2))
    _, stats = run_selector(GeometricSelector(GeometricConfig(balance=False)), [frames[0], twice, shuffled])
    assert stats[1]["matched"] == 180 and stats[1]["changed"] == 0
    assert stats[2]["matched"] == 180 and stats[2]["changed"] == 180


# ---- bad input ---------------------------------------------------------------------------------------------

def test_nan_points_are_ignored():
    frames = tilted_frames([NONE, NONE, ALL])
    positions = frames[2].positions_xyz.copy()
    positions[:30] = np.nan
    normals = frames[2].normals_xyz.copy()
    normals[30:40] = np.nan
    frames[2] = dataclasses.replace(frames[2], positions_xyz=positions, normals_xyz=normals)
    _, stats = run_selector(GeometricSelector(GeometricConfig(balance=False)), frames)
    assert stats[2]["matched"] == 140 and stats[2]["changed"] == 140


def test_a_frame_without_points_is_not_a_keyframe_and_says_so():
    empty = FrameObservation(2, int(1e8), (752, 480), np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 3)),
                             np.zeros((0, 3)), T_world_cam=np.eye(4))
    frames = tilted_frames([NONE, NONE])
    decisions, stats = run_selector(GeometricSelector(), frames + [empty])
    assert decisions[2].is_keyframe is False and decisions[2].reason is None
    assert stats[2]["no_points"] is True and stats[1]["no_points"] is False


def test_a_frame_sharing_too_few_points_with_the_keyframe_is_a_coverage_keyframe():
    frames = tilted_frames([NONE, NONE, NONE])
    f2 = frames[2]
    frames[2] = dataclasses.replace(f2, point_ids=f2.point_ids + np.where(np.arange(180) < 150, 1000, 0))
    decisions, stats = run_selector(GeometricSelector(), frames)
    assert keyframes(decisions) == [(0, "first"), (2, "coverage")]
    assert stats[2]["matched"] == 30


def test_missing_normals_raise_naming_the_selector():
    frames = make_sequence(prism_world(points_per_side=20), still_path(), 3, normals=False)
    with pytest.raises(InputError, match="geometric.*normals_xyz"):
        run_selector(GeometricSelector(), frames)
    decisions, _ = run_selector(make_selector("geometric", {"ind": False}), frames)
    assert keyframes(decisions) == [(0, "first")]


# ---- IMU trigger -------------------------------------------------------------------------------------------

def step_frames(step_s=1.0, step=(1.5, 0.0, 0.0), gap_s=None, frames=60):
    """IMU-only frames at 20 Hz with a 200 Hz accelerometer that steps by ``step`` at ``step_s``; samples inside
    ``gap_s = (start, end)`` are missing."""
    t = np.arange(-int(2e8), int(frames * 5e7) + 1, 5_000_000, dtype=np.int64)
    accel = np.tile([0.05, -0.02, 9.81], (len(t), 1))
    accel[t > step_s * 1e9] += step
    keep = np.ones(len(t), bool) if gap_s is None else ~((t > gap_s[0] * 1e9) & (t <= gap_s[1] * 1e9))
    samples = ImuSamples(t[keep], np.zeros((int(keep.sum()), 3)), accel[keep])
    out = []
    for i in range(frames):
        frame = id_frame(i, np.arange(30))
        out.append(dataclasses.replace(frame, imu=samples.between(int((i - 1) * 5e7) if i else -int(3e8),
                                                                  int(i * 5e7))))
    return out


def test_imu_change_is_the_difference_of_window_means():
    decisions, stats = run_selector(make_selector("geometric", {"ind": False}), step_frames())
    changes = [s["imu_change"] for s in stats]
    assert changes[19] == pytest.approx(0, abs=1e-9)  # t = 0.95 s
    assert changes[21] == pytest.approx(0.75)          # half of the 0.1 s window after the step
    assert changes[22] == pytest.approx(1.5)
    assert keyframes(decisions) == [(0, "first"), (22, "imu")]  # the step fires once, then re-arms at the new level


def test_a_step_below_the_threshold_does_not_fire():
    decisions, _ = run_selector(make_selector("imu"), step_frames(step=(0.0, 0.6, 0.6)))
    assert keyframes(decisions) == [(0, "first")]


def test_an_imu_gap_reinitialises_instead_of_firing():
    decisions, stats = run_selector(make_selector("imu"), step_frames(gap_s=(0.9, 1.4)))
    assert keyframes(decisions) == [(0, "first")]
    assert max(s["imu_change"] for s in stats if np.isfinite(s["imu_change"])) < 1e-9


def test_a_jolt_gives_exactly_one_imu_keyframe():
    path = with_offset(still_path(), jolt_offset(2.0, 0.1, (3.0, 0.0, 0.0)))
    seq = make_sequence(prism_world(), path, 100, pixel_noise_px=0.5, imu=ImuModel(), seed=5)
    decisions, _ = run_selector(GeometricSelector(), seq)
    assert keyframes(decisions) == [(0, "first"), (41, "imu")]
    weak = with_offset(still_path(), jolt_offset(2.0, 0.1, (0.4, 0.0, 0.0)))
    decisions, _ = run_selector(GeometricSelector(), make_sequence(prism_world(), weak, 100, imu=ImuModel()))
    assert keyframes(decisions) == [(0, "first")]


def test_a_minute_of_hovering_noise_never_fires():
    path = with_offset(still_path(), sway_offset())
    seq = make_sequence(prism_world(points_per_side=40), path, int(60 * FPS), pixel_noise_px=0.5,
                        imu=ImuModel(), seed=7)
    decisions, stats = run_selector(GeometricSelector(), seq)
    assert keyframes(decisions) == [(0, "first")]
    assert np.nanmax([s["imu_change"] for s in stats]) < 0.3
