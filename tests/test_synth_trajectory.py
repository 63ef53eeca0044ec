"""Continuous trajectories, EuRoC ground-truth playback and the scripted hand-held investigation."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from keyshot_torch.errors import FormatError, InputError
from keyshot_torch.geometry import quat_wxyz_to_matrix, so3_exp, so3_exp_batch, so3_log
from keyshot_torch.synth.config import EurocPlaybackConfig, HandheldConfig
from keyshot_torch.synth.handheld import handheld_investigation
from keyshot_torch.synth.trajectory import ContinuousTrajectory, cut_labels, euroc_playback, room_bounds_enclosing
from conftest import shared_path

MS = 1_000_000


def random_spline(seed=0, n=12, spacing_s=0.2):
    rng = np.random.default_rng(seed)
    rotations = so3_exp_batch(np.cumsum(rng.normal(scale=0.6, size=(n, 3)), axis=0))
    return ContinuousTrajectory(10**9, spacing_s, rng.normal(size=(n, 3)), rotations)


def inside_times(traj, n=40, pad_ns=MS):
    return np.linspace(traj.start_ns + pad_ns, traj.end_ns - pad_ns, n).astype(np.int64)


# ------------------------------------------------------------------------------------------------ spline
def test_batch_so3_matches_scalar_helpers_including_near_pi():
    rng = np.random.default_rng(3)
    vecs = np.concatenate([rng.normal(size=(20, 3)) * 1.2, [[np.pi - 1e-5, 0, 0], [0, 1e-9, 0], [0, 0, 3.0]]])
    R = so3_exp_batch(vecs)
    assert np.allclose(R, [so3_exp(v) for v in vecs], atol=1e-12)
    assert np.allclose(so3_exp_batch(so3_log(R)), R, atol=1e-9)
    assert np.allclose(so3_log(R), [so3_log(m) for m in R], rtol=0, atol=1e-15)


def test_velocity_and_acceleration_are_derivatives_of_position():
    traj = random_spline()
    t = inside_times(traj)
    h = 1000  # 1 us
    v_fd = (traj.position(t + h) - traj.position(t - h)) / (2 * h * 1e-9)
    a_fd = (traj.velocity(t + h) - traj.velocity(t - h)) / (2 * h * 1e-9)
    assert np.abs(traj.velocity(t)).max() > 1.0
    assert np.allclose(traj.velocity(t), v_fd, atol=1e-6)
    assert np.allclose(traj.acceleration(t), a_fd, atol=1e-5)


def test_angular_velocity_is_the_derivative_of_rotation():
    traj = random_spline(seed=1)
    t = inside_times(traj)
    h = 1000
    R0, R1 = traj.rotation(t - h), traj.rotation(t + h)
    omega_fd = np.array([so3_log(a.T @ b) for a, b in zip(R0, R1)]) / (2 * h * 1e-9)
    omega = traj.angular_velocity_body(t)
    assert np.abs(omega).max() > 1.0
    assert np.allclose(omega, omega_fd, atol=1e-6)
    alpha_fd = (traj.angular_velocity_body(t + h) - traj.angular_velocity_body(t - h)) / (2 * h * 1e-9)
    assert np.allclose(traj.angular_acceleration_body(t), alpha_fd, atol=1e-5)


def test_pose_and_sample_agree_and_rotations_are_orthonormal():
    traj = random_spline(seed=2)
    t = inside_times(traj, 7)
    T = traj.pose(t)
    assert np.allclose(T[:, :3, :3] @ T[:, :3, :3].transpose(0, 2, 1), np.eye(3), atol=1e-12)
    sample = traj.sample(t)
    assert np.array_equal(sample.t_ns, t)
    assert np.allclose(quat_wxyz_to_matrix(sample.orientations_quat_wxyz), T[:, :3, :3], atol=1e-12)
    assert np.allclose(sample.positions_xyz, T[:, :3, 3])


def test_times_outside_the_trajectory_raise():
    traj = random_spline()
    with pytest.raises(InputError, match="t_ns"):
        traj.position(np.array([traj.end_ns + 1]))
    with pytest.raises(InputError, match="t_ns"):
        traj.pose(np.array([traj.start_ns - 1]))


def _screw_motion(t_s):
    """Known key poses: a helix with a yaw of 1.2 rad/s (over 360 degrees in 6 s) and a wobble in pitch."""
    yaw, pitch = 1.2 * t_s, 0.3 * np.sin(2.0 * t_s)
    T = np.tile(np.eye(4), (len(t_s), 1, 1))
    T[:, :3, :3] = np.stack([so3_exp(np.array([0.0, 0.0, y])) @ so3_exp(np.array([0.0, p, 0.0]))
                             for y, p in zip(yaw, pitch)])
    T[:, :3, 3] = np.c_[np.cos(yaw), np.sin(yaw), 0.2 * t_s]
    return T


def test_from_samples_passes_through_its_key_poses():
    t_s = np.arange(0.0, 6.01, 0.2)
    t_ns = 5 * 10**9 + np.round(t_s * 1e9).astype(np.int64)
    keys = _screw_motion(t_s)
    traj = ContinuousTrajectory.from_samples(t_ns, keys)
    assert (traj.start_ns, traj.end_ns) == (t_ns[0], t_ns[-1])
    fitted = traj.pose(t_ns)
    assert np.abs(fitted[:, :3, 3] - keys[:, :3, 3]).max() < 1e-6
    angles = np.linalg.norm(so3_log(fitted[:, :3, :3].transpose(0, 2, 1) @ keys[:, :3, :3]), axis=1)
    assert angles.max() < 1e-6
    # between the keys it follows the true motion: 1e-5 m inside; in the end intervals, where the spline
    # has no data beyond the last key, about 2 mm
    mid = t_ns[:-1] + 100 * MS
    error = np.abs(traj.position(mid) - _screw_motion((mid - t_ns[0]) * 1e-9)[:, :3, 3]).max(1)
    assert error[3:-3].max() < 5e-5 and error.max() < 3e-3


def test_wide_knots_smooth_jitter():
    rng = np.random.default_rng(0)
    t_s = np.arange(0.0, 4.0, 0.005)
    truth = _screw_motion(t_s)
    noisy = truth.copy()
    noisy[:, :3, 3] += rng.normal(scale=1e-3, size=(len(t_s), 3))
    t_ns = np.round(t_s * 1e9).astype(np.int64)
    smooth = ContinuousTrajectory.from_samples(t_ns, noisy, knot_spacing_s=0.1)
    error = np.linalg.norm(smooth.position(t_ns) - truth[:, :3, 3], axis=1)[40:-40]
    assert np.sqrt((error**2).mean()) < 0.5e-3  # below the 1.7 mm rms of the jitter itself


def test_room_bounds_enclose_the_trajectory_with_margin():
    t_ns = np.array([0, 10**9, 2 * 10**9], np.int64)
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, :3, 3] = [[0, 0, 1], [1, 2, 1], [2, 4, 1]]  # a straight line at constant speed
    traj = ContinuousTrajectory.from_samples(t_ns, T)
    lo, hi = room_bounds_enclosing(traj, 2.5)
    assert np.allclose(lo, [-2.5, -2.5, -1.5], atol=1e-6) and np.allclose(hi, [4.5, 6.5, 3.5], atol=1e-6)
    with pytest.raises(InputError, match="room_margin_m"):
        room_bounds_enclosing(traj, -1.0)


# ------------------------------------------------------------------------------------------------ EuRoC
def write_tum(path, rows, header="# timestamp tx ty tz qx qy qz qw"):
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    return path


def straight_rows(n=400, rate_hz=200.0):
    return [f"{1403636580.0 + k / rate_hz:.5f} {0.5 * k / rate_hz:.6f} 0.0 1.0 0.0 0.0 0.0 1.0" for k in range(n)]


def test_playback_of_a_known_file_keeps_timestamps_and_motion(tmp_path):
    path = write_tum(tmp_path / "gt.txt", straight_rows())  # 0.5 m/s along x for 2 s
    traj = euroc_playback(EurocPlaybackConfig(start_s=0.5, duration_s=1.0), path)
    assert traj.start_ns == 1403636580_500_000_000 and traj.end_ns == 1403636581_500_000_000
    t = inside_times(traj, 20)
    assert np.allclose(traj.velocity(t), [0.5, 0, 0], atol=1e-6)
    assert np.allclose(traj.rotation(t), np.eye(3), atol=1e-9)


@pytest.mark.parametrize("row, expect", [
    ("1403636580.01000 1.0 2.0 3.0 0 0 0", "expected 8 fields"),
    ("1403636580.01000 1.0 2.0 abc 0 0 0 1", "tz: expected a number"),
    ("1403636580.01000 1.0 2.0 3.0 0 0 0 2", "unit quaternion"),
    ("1403636579.00000 1.0 2.0 3.0 0 0 0 1", "increasing"),
])
def test_malformed_groundtruth_names_file_and_line(tmp_path, row, expect):
    rows = straight_rows(5)
    rows[3] = row
    path = write_tum(tmp_path / "bad.txt", rows)
    with pytest.raises(FormatError, match=expect) as info:
        euroc_playback(EurocPlaybackConfig(duration_s=0.01), path)
    assert info.value.path == path and info.value.line == 5  # header, then rows 1..3 are fine
    assert "bad.txt:5" in str(info.value)


def test_bad_playback_spans_raise(tmp_path):
    path = write_tum(tmp_path / "gt.txt", straight_rows())  # 1.995 s of poses
    with pytest.raises(InputError, match="goes beyond the file"):
        euroc_playback(EurocPlaybackConfig(start_s=1.0, duration_s=1.5), path)
    with pytest.raises(InputError, match="duration_s"):
        euroc_playback(EurocPlaybackConfig(duration_s=0.0), path)
    with pytest.raises(InputError, match="not found"):
        euroc_playback(EurocPlaybackConfig(), tmp_path / "missing.txt")


def test_mh01_playback_follows_the_real_groundtruth():
    path = shared_path("euroc_gt", "MH_01_easy.txt")
    config = EurocPlaybackConfig(groundtruth="../shared/data/euroc_gt/MH_01_easy.txt", start_s=30.0, duration_s=10.0)
    traj = euroc_playback(config, path)
    raw = np.loadtxt(path)
    t_ns = np.array([int(line.split()[0].replace(".", "")) * 10**4 for line in path.read_text().splitlines()
                     if not line.startswith("#")], np.int64)  # 5 decimals of seconds
    keep = (t_ns >= traj.start_ns) & (t_ns <= traj.end_ns)
    assert traj.start_ns == t_ns[np.argmax(t_ns >= t_ns[0] + 30 * 10**9)]
    assert abs((traj.end_ns - traj.start_ns) * 1e-9 - 10.0) < 0.006
    error = np.linalg.norm(traj.position(t_ns[keep]) - raw[keep, 1:4], axis=1)
    assert np.sqrt((error**2).mean()) < 3e-3  # smoothing removes jitter, not motion
    R_raw = quat_wxyz_to_matrix(raw[keep][:, [7, 4, 5, 6]])
    angles = np.linalg.norm(so3_log(traj.rotation(t_ns[keep]).transpose(0, 2, 1) @ R_raw), axis=1)
    assert np.degrees(angles).max() < 0.5


# ------------------------------------------------------------------------------------------------ hand-held
@dataclass(frozen=True)
class Box:
    id: int
    center_xyz: np.ndarray
    size_xyz: np.ndarray


ROOM_MIN, ROOM_MAX = np.array([-4.5, -3.5, 0.0]), np.array([4.5, 3.5, 3.0])
ITEMS = (Box(7, np.array([-3.2, -2.2, 0.3]), np.array([0.5, 0.5, 0.6])),
         Box(3, np.array([3.3, -2.4, 0.25]), np.array([0.6, 0.4, 0.5])),
         Box(5, np.array([0.2, 2.6, 0.4]), np.array([0.6, 0.5, 0.8])))
FX, W, H = 400.0, 512, 384


def frame_times(traj, labels):
    return traj.start_ns + np.round(np.arange(labels["frames"]) * 1e9 / labels["fps"]).astype(np.int64)


def project(traj, labels, point_xyz):
    """Pixel coordinates and depth of a world point in every frame (pinhole fx = fy = 400, 512 x 384)."""
    T_cam_world = np.linalg.inv(traj.pose(frame_times(traj, labels)))
    p = T_cam_world[:, :3, :3] @ point_xyz + T_cam_world[:, :3, 3]
    return FX * p[:, 0] / p[:, 2] + (W - 1) / 2, FX * p[:, 1] / p[:, 2] + (H - 1) / 2, p[:, 2]


@pytest.fixture(scope="module")
def investigation():
    return handheld_investigation(ITEMS, ROOM_MIN, ROOM_MAX, HandheldConfig(), 10.0, np.random.default_rng(4))


def test_default_script_labels_cover_every_frame_in_order(investigation):
    traj, labels = investigation
    segments = labels["segments"]
    assert labels["fps"] == 10.0
    assert segments[0]["start"] == 0 and segments[-1]["end"] == labels["frames"] - 1
    assert all(b["start"] == a["end"] + 1 for a, b in zip(segments, segments[1:]))
    assert all(s["end"] >= s["start"] for s in segments)
    kinds = [(s["kind"], s["item"]) for s in segments]
    assert kinds == [("approach", 7), ("orbit", 7), ("transit", None), ("approach", 3), ("orbit", 3),
                     ("transit", None), ("approach", 5), ("orbit", 5), ("transit", None), ("revisit", 7)]
    # frame count is round(total seconds * fps) and the trajectory spans it
    total_s = (traj.end_ns - traj.start_ns) * 1e-9
    assert labels["frames"] == round(total_s * 10.0)
    assert [s["end"] - s["start"] + 1 for s in segments[:2]] == [30, 80]  # 3 s approach, 8 s orbit
    assert labels["revisits"] == [{"start": segments[-1]["start"], "end": segments[-1]["end"], "item": 7,
                                   "first_seen": [segments[0]["start"], segments[0]["end"]]}]


def test_orbits_look_at_their_item_and_transits_look_away(investigation):
    traj, labels = investigation
    in_image, central = {}, {}
    for item in ITEMS:
        u, v, z = project(traj, labels, item.center_xyz)
        in_image[item.id] = (z > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        central[item.id] = (z > 0) & (np.abs(u - (W - 1) / 2) < W / 4) & (np.abs(v - (H - 1) / 2) < H / 4)
    transit_frames = []
    for seg in labels["segments"]:
        frames = np.arange(seg["start"], seg["end"] + 1)
        if seg["kind"] in ("orbit", "revisit"):
            assert in_image[seg["item"]][frames].mean() > 0.9, seg
        if seg["kind"] == "transit":
            transit_frames.append(frames)
    transit_frames = np.concatenate(transit_frames)
    any_central = np.any([central[i][transit_frames] for i in central], axis=0)
    assert any_central.mean() < 0.4  # measured 0.15 (the turns away from and towards items)


def test_camera_stays_in_the_room_and_off_the_items(investigation):
    traj, _ = investigation
    positions = traj.position(np.arange(traj.start_ns, traj.end_ns, 10 * MS))
    assert np.all(positions >= ROOM_MIN + 0.3) and np.all(positions <= ROOM_MAX - 0.3)
    for item in ITEMS:
        outside = np.maximum(np.abs(positions[:, :2] - item.center_xyz[:2]) - item.size_xyz[:2] / 2, 0.0)
        assert np.linalg.norm(outside, axis=1).min() >= 0.5
    assert np.allclose(positions[:, 2], 1.4, atol=0.05)  # camera_height_m above the floor, plus shake


def test_motion_is_hand_held_not_acrobatic(investigation):
    traj, _ = investigation
    t = np.arange(traj.start_ns, traj.end_ns, 5 * MS)
    speed = np.linalg.norm(traj.velocity(t), axis=1)
    rate = np.linalg.norm(traj.angular_velocity_body(t), axis=1)
    assert speed.max() < 2.0 and rate.max() < 5.0
    # the shake is there: angular rate never settles to zero even when the walk pauses
    assert np.percentile(rate, 5) > 0.01


def test_same_seed_same_trajectory_other_seed_differs():
    run = lambda seed: handheld_investigation(ITEMS, ROOM_MIN, ROOM_MAX, HandheldConfig(), 10.0,  # noqa: E731
                                              np.random.default_rng(seed))
    (a, la), (b, lb), (c, _) = run(11), run(11), run(12)
    t = np.arange(a.start_ns, a.end_ns, 50 * MS)
    assert np.array_equal(a.pose(t), b.pose(t)) and la == lb
    assert np.abs(a.pose(t) - c.pose(t)).max() > 0.01


def test_custom_script_kinds_and_frame_count():
    config = HandheldConfig(script=("pan:-:2.35", "orbit:3:4", "transit:-:3", "pan:5:2", "approach:5:2",
                                    "transit:-:3", "orbit:3:3"))
    traj, labels = handheld_investigation(ITEMS, ROOM_MIN, ROOM_MAX, config, 7.0, np.random.default_rng(0))
    assert labels["frames"] == round(19.35 * 7.0)
    assert [(s["kind"], s["item"]) for s in labels["segments"]] == [
        ("pan", None), ("orbit", 3), ("transit", None), ("pan", 5), ("approach", 5), ("transit", None), ("orbit", 3)]
    first, pan_item, last = labels["segments"][0], labels["segments"][3], labels["segments"][-1]
    assert first["end"] == 16  # frames 0..16 are before 2.35 s at 7 fps
    # an orbit of an item seen earlier is a revisit even without the kind; the item run pan->approach is one
    assert labels["revisits"] == [{"start": last["start"], "end": last["end"], "item": 3,
                                   "first_seen": [labels["segments"][1]["start"], labels["segments"][1]["end"]]}]
    u, v, z = project(traj, labels, ITEMS[2].center_xyz)
    frames = slice(pan_item["start"], pan_item["end"] + 1)
    assert np.all((z[frames] > 0) & (u[frames] >= 0) & (u[frames] < W))


@pytest.mark.parametrize("step, expect", [
    ("hover:3:2", "unknown kind 'hover'"),
    ("orbit:9:2", "unknown item id 9"),
    ("orbit:-:2", "orbit needs an item"),
    ("transit:3:2", "transit looks at no item"),
    ("orbit:3:0", "seconds > 0"),
    ("orbit:3", "expected 'kind:item:seconds'"),
    ("revisit:5:2", "item 5 was not seen"),
])
def test_bad_script_steps_name_the_step(step, expect):
    config = HandheldConfig(script=("orbit:3:4", step))
    with pytest.raises(InputError, match=expect) as info:
        handheld_investigation(ITEMS, ROOM_MIN, ROOM_MAX, config, 10.0, np.random.default_rng(0))
    assert f"handheld.script[1] {step!r}" in str(info.value)


def test_default_script_needs_items():
    with pytest.raises(InputError, match="at least one item"):
        handheld_investigation((), ROOM_MIN, ROOM_MAX, HandheldConfig(), 10.0, np.random.default_rng(0))


def test_cut_labels_keeps_the_first_frames_consistently(investigation):
    _, labels = investigation
    revisit = labels["revisits"][0]
    cut = cut_labels(labels, revisit["start"] + 5)
    assert cut["frames"] == revisit["start"] + 5 and cut["fps"] == labels["fps"]
    assert cut["segments"][:-1] == labels["segments"][:-1]
    assert cut["segments"][-1] == {**labels["segments"][-1], "end": revisit["start"] + 4}
    assert cut["revisits"] == [{**revisit, "end": revisit["start"] + 4}]
    before = cut_labels(labels, revisit["start"])
    assert before["revisits"] == [] and before["segments"] == labels["segments"][:-1]
    assert cut_labels(labels, 1)["segments"] == [{**labels["segments"][0], "end": 0}]
    assert cut_labels(labels, 10**6) == labels  # cannot grow
    assert labels["revisits"][0] == revisit  # the input is not changed
    with pytest.raises(InputError, match="frames"):
        cut_labels(labels, 0)
    in_view = [k % 3 or None for k in range(labels["frames"])]
    rendered = cut_labels(dict(labels, item_in_view=in_view), 40)
    assert rendered["item_in_view"] == in_view[:40] and rendered["frames"] == 40
