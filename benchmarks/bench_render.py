"""Ray-caster throughput over a short orbit of an item in the default room.

Prints stereo frames per second (two gray renders per frame, 752x480, EuRoC cam0 intrinsics without
distortion, no blur) and mono colour frames per second (512x384, the default rig), each with noise.

The machine is shared, so each figure is the best of ``--repeat`` runs (the median is printed too).

Usage: .venv/bin/python benchmarks/bench_render.py [--frames 60] [--batch 4] [--repeat 3] [--threads N]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from keyshot_torch.geometry import look_at
from keyshot_torch.synth.config import RenderConfig, RigConfig, SceneConfig
from keyshot_torch.synth.render import Renderer
from keyshot_torch.synth.scene import build_room_scene
from keyshot_torch.types import Camera


def orbit(center_xyz: np.ndarray, frames: int, radius_m: float = 1.6, height_m: float = 1.4) -> np.ndarray:
    """``(frames, 4, 4)`` T_world_cam on one circle around an item, looking at it."""
    poses = []
    for angle in np.linspace(0.0, 2 * np.pi, frames, endpoint=False):
        eye = center_xyz + radius_m * np.array([np.cos(angle), np.sin(angle), 0.0])
        eye[2] = height_m
        poses.append(look_at(eye, center_xyz))
    return np.array(poses)


def frames_per_second(renderer: Renderer, poses: np.ndarray, batch: int, repeat: int, views: int = 1,
                      baseline_m: float = 0.11) -> tuple[float, float]:
    """Best and median frames per second over ``repeat`` runs; a frame is ``views`` renders (the second
    one ``baseline_m`` to the right)."""
    right = np.eye(4)
    right[0, 3] = baseline_m
    rng = np.random.default_rng(0)
    renderer.render(poses[:1], rng=rng)  # warm-up
    rates = []
    for _ in range(repeat):
        start = time.perf_counter()
        for i in range(0, len(poses), batch):
            chunk = poses[i:i + batch]
            renderer.render(np.concatenate([chunk, chunk @ right]) if views == 2 else chunk, rng=rng)
        rates.append(len(poses) / (time.perf_counter() - start))
    return max(rates), float(np.median(rates))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's own)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    scene = build_room_scene(SceneConfig(), np.random.default_rng(0))
    poses = orbit(scene.items[0].center_xyz, args.frames)
    print(f"scene: {len(scene.quads)} quads, {len(scene.textures)} textures of {scene.textures.shape[1]} px; "
          f"torch threads {torch.get_num_threads()}")

    euroc = Camera(752, 480, 458.654, 457.296, 367.215, 248.375)
    stereo = Renderer(scene, euroc, RenderConfig(), color=False)
    best, median = frames_per_second(stereo, poses, args.batch, args.repeat, views=2)
    print(f"stereo gray 752x480: {best:.1f} frames/s best ({2 * best:.1f} renders/s), {median:.1f} median")

    rig = RigConfig()
    mono_camera = Camera(rig.width, rig.height, rig.fx, rig.fy, rig.cx, rig.cy)
    mono = Renderer(scene, mono_camera, RenderConfig(), color=True)
    best, median = frames_per_second(mono, poses, args.batch, args.repeat)
    print(f"mono colour {rig.width}x{rig.height}: {best:.1f} frames/s best, {median:.1f} median")


if __name__ == "__main__":
    main()
