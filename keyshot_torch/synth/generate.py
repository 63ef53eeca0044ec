"""World -> EuRoC ASL folder + ``labels.json`` + landmark map + per-frame landmark observations.

Output layout (``OUT``)::

    mav0/                      the real EuRoC ASL format (cam0, cam1 for stereo, imu0, state_groundtruth_estimate0)
    labels.json                frames, fps, segments, revisits, item_in_view (one entry per frame)
    landmarks.csv              id, position and surface normal (world frame) of every landmark
    observations.npz           cam0 landmark observations: frame_index, landmark_id, u, v, depth (float64)
    world/                     scene.json + textures.npz: the geometry, to re-render depth or normals
    synth_config.yaml          the exact config that produced the folder
    summary.json               what ``keyshot synth`` printed

Everything is written under a temporary name and renamed at the end, so a failed run leaves nothing behind.
The same config (seed included) gives the same bytes. A ``noise_seed`` records the same world (scene,
trajectory, landmarks) with other sensor noise: image noise, exposure gains, IMU noise and biases.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..config import project_path, save_config
from ..errors import InputError
from ..files import check_output, staged_directory
from ..sources.euroc_writer import EurocWriter
from ..types import Camera, Trajectory
from .config import SynthConfig
from .exposure import drifting_gains, shutter_times
from .handheld import handheld_investigation
from .imu import synthesize_imu
from .render import Renderer, to_uint8, visible_landmarks
from .rig import build_rig
from .scene import Scene, build_room_scene, sample_landmarks
from .trajectory import ContinuousTrajectory, cut_labels, euroc_playback, room_bounds_enclosing

RENDER_BATCH = 8
GROUNDTRUTH_RATE_HZ = 200.0
ITEM_IN_VIEW_MIN_SHARE = 0.03


@dataclass(frozen=True)
class World:
    """A synthetic world before it is rendered: geometry, motion and labels."""

    config: SynthConfig
    scene: Scene
    trajectory: ContinuousTrajectory
    labels: dict
    cam0: Camera
    cam1: Camera | None
    frame_t_ns: np.ndarray  # (N,) int64


def resolve_data_path(path: str, config_path: str | Path | None) -> Path:
    """A data path from a config, resolved by :func:`~keyshot_torch.config.project_path`.

    Raises:
        InputError: when it exists nowhere.
    """
    found = project_path(path, config_path)
    if found is None:
        raise InputError(f"data file {path} not found (relative to the working directory or the project root)")
    return found


def synth_inputs(config: SynthConfig, config_path: str | Path | None = None) -> list[Path]:
    """The files a world of ``config`` is made from: the config file and, for EuRoC playback, its ground truth."""
    inputs = [Path(config_path)] if config_path is not None else []
    if config.trajectory != "handheld":
        inputs.append(resolve_data_path(config.euroc.groundtruth, config_path))
    inputs += [resolve_data_path(p, config_path) for p in config.scene.photo_textures]
    return inputs


def photo_library(config: SynthConfig, config_path: str | Path | None = None):
    """The photographs of ``config.scene.photo_textures`` (paths as :func:`resolve_data_path`), or None."""
    if not config.scene.photo_textures:
        return None
    from .photo_textures import PhotoLibrary, photo_files

    return PhotoLibrary(photo_files(config.scene.photo_textures, lambda p: resolve_data_path(p, config_path)))


def build_world(config: SynthConfig, config_path: str | Path | None = None) -> World:
    """Scene, trajectory and labels of ``config``, deterministic in ``config.seed``."""
    rng_scene, rng_traj = (np.random.default_rng(s) for s in np.random.SeedSequence(config.seed).spawn(2))
    photos = photo_library(config, config_path)
    cam0, cam1 = build_rig(config.rig)
    fps = config.rig.fps
    if config.trajectory == "handheld":
        scene = build_room_scene(config.scene, rng_scene, photos=photos)
        trajectory, labels = handheld_investigation(scene.items, scene.room_min_xyz, scene.room_max_xyz,
                                                    config.handheld, fps, rng_traj)
        n_frames = labels["frames"]
    else:
        playback = config.euroc
        gt_path = resolve_data_path(playback.groundtruth, config_path)
        trajectory = euroc_playback(playback, gt_path)
        room_min, room_max = room_bounds_enclosing(trajectory, playback.room_margin_m)
        span_ns = trajectory.end_ns - trajectory.start_ns
        # integer arithmetic: float64 cannot hold EuRoC's 1.4e18 ns stamps exactly
        flight_t_ns = trajectory.start_ns + np.round(np.linspace(0.0, 1.0, 500) * span_ns).astype(np.int64)
        flight_xyz = trajectory.position(flight_t_ns)
        scene = build_room_scene(config.scene, rng_scene, room_min, room_max, keep_clear_xyz=flight_xyz,
                                 photos=photos)
        n_frames = int((trajectory.end_ns - trajectory.start_ns) * fps // 1e9) + 1
        labels = {"frames": n_frames, "fps": fps,
                  "segments": [{"start": 0, "end": n_frames - 1, "kind": "flight", "item": None}],
                  "revisits": []}
    if config.frames is not None:
        if config.frames < 1:
            raise InputError(f"frames: expected a positive frame count, got {config.frames}")
        n_frames = min(n_frames, config.frames)
        labels = cut_labels(labels, n_frames)
    frame_t_ns = trajectory.start_ns + np.round(np.arange(n_frames) * 1e9 / fps).astype(np.int64)
    return World(config, scene, trajectory, labels, cam0, cam1, frame_t_ns)


def _item_in_view(quad_index: np.ndarray, quad_items: np.ndarray) -> int | None:
    """The item covering the largest share of the image, if that share is at least ITEM_IN_VIEW_MIN_SHARE."""
    hit = quad_index[quad_index >= 0]
    items = quad_items[hit]
    items = items[items >= 0]
    if items.size == 0:
        return None
    counts = np.bincount(items)
    best = int(np.argmax(counts))
    return best if counts[best] >= ITEM_IN_VIEW_MIN_SHARE * quad_index.size else None


def _render_cameras(world: World, writer: EurocWriter, landmarks, rng_noise, progress: bool):
    """Render every frame (both cameras), write the images, and collect observations and items in view."""
    config = world.config
    render = config.render
    renderer = Renderer(world.scene, world.cam0, render, color=config.rig.color)
    quad_items = np.array([-1 if q.item is None else q.item for q in world.scene.quads])
    T_world_body = world.trajectory.pose(world.frame_t_ns)
    blurred = render.exposure_time_s > 0 and render.motion_blur_samples > 1
    if blurred:  # (N, S, 4, 4): the true poses while the shutter is open
        shutter = shutter_times(world.frame_t_ns, render.exposure_time_s, render.motion_blur_samples,
                                world.trajectory.start_ns, world.trajectory.end_ns)
        T_world_body = world.trajectory.pose(shutter.ravel()).reshape(shutter.shape + (4, 4))
    gains = (drifting_gains(world.frame_t_ns, render.gain_drift_std, render.gain_drift_time_s, rng_noise)
             if render.gain_drift_std > 0 else None)
    cameras = [("cam0", world.cam0)] + ([("cam1", world.cam1)] if world.cam1 is not None else [])
    observations, item_in_view = [], []
    bar = tqdm(total=len(world.frame_t_ns), desc="rendering", unit="frame", disable=not progress)
    for start in range(0, len(world.frame_t_ns), RENDER_BATCH):
        sl = slice(start, start + RENDER_BATCH)
        exposure = None
        if gains is not None:  # one auto-exposure for both cameras; the white jitter on top
            exposure = gains[sl] * (np.exp(render.exposure_jitter * rng_noise.standard_normal(len(gains[sl])))
                                    if render.exposure_jitter > 0 else 1.0)
        for name, camera in cameras:
            T_world_cam = T_world_body[sl] @ camera.T_body_cam
            out = renderer.render(T_world_cam, rng=rng_noise, exposure=exposure)
            if blurred:  # depth and quad index belong to the middle sub-pose (the frame time for odd counts)
                T_world_cam = T_world_cam[:, render.motion_blur_samples // 2]
            images = to_uint8(out.image)
            for k, t_ns in enumerate(world.frame_t_ns[sl]):
                writer.add_image(name, int(t_ns), images[k])
            if name != "cam0":
                continue
            depth = out.depth.numpy()
            quad_index = out.quad_index.numpy()
            for k in range(len(images)):
                index, uv, z = visible_landmarks(landmarks, T_world_cam[k], camera, depth[k],
                                                 quad_index_map=quad_index[k])
                frame = np.full(len(index), start + k)
                observations.append(np.column_stack([frame, landmarks.ids[index], uv, z]))
                item_in_view.append(_item_in_view(quad_index[k], quad_items))
        bar.update(len(world.frame_t_ns[sl]))
    bar.close()
    observations = np.concatenate(observations) if observations else np.zeros((0, 5))
    return observations, item_in_view


def _write_landmarks(path: Path, landmarks) -> None:
    rows = np.column_stack([landmarks.ids, landmarks.positions_xyz, landmarks.normals_xyz, landmarks.quad_index])
    header = "id,x [m],y [m],z [m],nx,ny,nz,quad_index"
    fmt = ["%d"] + ["%.9f"] * 3 + ["%.9f"] * 3 + ["%d"]
    np.savetxt(path, rows, fmt=fmt, delimiter=",", header=header, comments="#")


def _write_inertial(world: World, writer: EurocWriter, rng_imu) -> int:
    """IMU at the configured rate and the 200 Hz ground-truth state (pose, velocity, IMU biases)."""
    config = world.config
    t0, t1 = int(world.frame_t_ns[0]), int(world.frame_t_ns[-1])
    imu, biases = synthesize_imu(world.trajectory, np.eye(4), config.imu.rate_hz, config.imu, rng_imu,
                                 start_ns=t0, end_ns=t1)
    if config.imu.enabled:
        writer.write_imu(imu, _imu_noise(config))
    step_ns = int(round(1e9 / GROUNDTRUTH_RATE_HZ))
    gt_t_ns = np.arange(t0, t1 + 1, step_ns, dtype=np.int64)
    poses = world.trajectory.pose(gt_t_ns)
    index = np.clip(np.searchsorted(imu.t_ns, gt_t_ns), 0, len(imu) - 1)
    writer.write_groundtruth(Trajectory.from_poses(gt_t_ns, poses), world.trajectory.velocity(gt_t_ns),
                             biases.gyro[index], biases.accel[index])
    return len(imu) if config.imu.enabled else 0


def _imu_noise(config: SynthConfig) -> dict:
    imu = config.imu
    return {"rate_hz": imu.rate_hz, "gyroscope_noise_density": imu.gyroscope_noise_density,
            "gyroscope_random_walk": imu.gyroscope_random_walk,
            "accelerometer_noise_density": imu.accelerometer_noise_density,
            "accelerometer_random_walk": imu.accelerometer_random_walk}


def generate_world(config: SynthConfig, out_dir: str | Path, *, config_path: str | Path | None = None,
                   overwrite: bool = False, progress: bool = True) -> dict:
    """Generate the synthetic world of ``config`` into ``out_dir`` (layout in the module docstring).

    Returns:
        the summary dict (also written as ``summary.json``).
    """
    out_dir = Path(out_dir)
    inputs = synth_inputs(config, config_path)
    check_output(out_dir, inputs, kind="folder")
    if out_dir.exists() and not overwrite:
        raise InputError(f"{out_dir}: output folder exists (use --overwrite to replace it)")
    started = time.perf_counter()
    world = build_world(config, config_path)
    rng_landmarks, rng_noise, rng_imu = (np.random.default_rng(s)
                                         for s in np.random.SeedSequence([config.seed, 1]).spawn(3))
    if config.noise_seed is not None:  # the same world, recorded with other sensor noise
        rng_noise, rng_imu = (np.random.default_rng(s)
                              for s in np.random.SeedSequence([config.noise_seed, 2]).spawn(2))
    landmarks = sample_landmarks(world.scene, config.scene.landmarks_per_m2, config.scene.max_landmarks,
                                 rng_landmarks)
    with staged_directory(out_dir, inputs=inputs) as staging:
        with EurocWriter(staging, staged=False) as writer:
            for name, camera in (("cam0", world.cam0), ("cam1", world.cam1)):
                if camera is not None:
                    writer.write_camera(name, camera)
            render_started = time.perf_counter()
            observations, item_in_view = _render_cameras(world, writer, landmarks, rng_noise, progress)
            render_s = time.perf_counter() - render_started
            imu_samples = _write_inertial(world, writer, rng_imu)
        labels = dict(world.labels, item_in_view=item_in_view)
        (staging / "labels.json").write_text(json.dumps(labels, indent=1))
        _write_landmarks(staging / "landmarks.csv", landmarks)
        np.savez_compressed(staging / "observations.npz", frame_index=observations[:, 0].astype(np.int64),
                            landmark_id=observations[:, 1].astype(np.int64), u=observations[:, 2],
                            v=observations[:, 3], depth=observations[:, 4])
        world.scene.save(staging / "world")
        save_config(config, staging / "synth_config.yaml")
        n = len(world.frame_t_ns)
        summary = {
            "out": str(out_dir),
            "trajectory": config.trajectory,
            "frames": n,
            "fps": config.rig.fps,
            "duration_s": float((world.frame_t_ns[-1] - world.frame_t_ns[0]) / 1e9),
            "resolution": [world.cam0.width, world.cam0.height],
            "stereo": world.cam1 is not None,
            "imu_samples": imu_samples,
            "landmarks": int(len(landmarks.ids)),
            "visible_landmarks_per_frame": float(len(observations) / n),
            "segments": len(labels["segments"]),
            "revisits": len(labels["revisits"]),
            "items": len(world.scene.items),
            "render_fps": float(n / render_s) if render_s > 0 else float("inf"),
            "seconds": float(time.perf_counter() - started),
        }
        deterministic = {k: v for k, v in summary.items() if k not in ("out", "render_fps", "seconds")}
        (staging / "summary.json").write_text(json.dumps(deterministic, indent=1))
    return summary
