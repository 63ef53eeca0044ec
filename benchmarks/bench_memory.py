"""Memory over a long stream: the streaming key-shot pipeline and the reconstruction's voxel map.

(a) ``KeyShotPipeline`` fed ``--frames`` synthetic 512x384 frames (a large random texture panned, zoomed and
    cut to a new texture every 300 frames, so segments open and close): resident memory (RSS) every
    ``--every`` frames, and its growth per 1000 frames after frame 600 (a least-squares slope), with its
    per-frame records in memory (the default: motion, consistency, 6x6 scene histograms, about 1.4 KB a frame
    measured with ``tracemalloc``) and spilled to files (``spill_to``, as ``keyshot video`` runs it). The
    whole ``keyshot video`` run over an hour of frames: ``bench_long_recording.py``.
(b) ``VoxelMap`` with a point budget fed ``--keyframes`` dense views of a long textured wall (the camera moving
    along it): the point count and RSS per key-frame, with and without the budget.

Both print a table, in one run.

    .venv/bin/python benchmarks/bench_memory.py [--frames 3000] [--keyframes 120]
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE / 2**20


def synthetic_frames(n: int, seed: int = 0):
    """Frames of a panned and slowly zoomed random texture, a new texture every 300 frames."""
    import cv2

    from keyshot_torch.types import Frame

    rng = np.random.default_rng(seed)
    texture = None
    for k in range(n):
        if k % 300 == 0:
            texture = cv2.GaussianBlur(rng.integers(0, 256, (1200, 1600), dtype=np.uint8), (0, 0), 2.0)
        phase = k % 300
        x, y = 100 + 2 * phase, 200 + int(40 * np.sin(phase / 30))
        scale = 1.0 + 0.3 * phase / 300
        w, h = int(512 * scale), int(384 * scale)
        crop = texture[y:y + h, x:x + w]
        yield Frame(k, k * 100_000_000, cv2.resize(crop, (512, 384), interpolation=cv2.INTER_AREA))


def bench_pipeline(frames: int, every: int, spill: bool) -> None:
    import tempfile

    from keyshot_torch.keyshot.pipeline import KeyShotPipeline

    pipeline = KeyShotPipeline(fps=10.0)
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        if spill:
            pipeline.spill_to(folder)
        for frame in synthetic_frames(frames):
            pipeline.process(frame)
            if (frame.index + 1) % every == 0:
                rows.append((frame.index + 1, rss_mb()))
        pipeline.finish()
        pipeline.close()
    print(f"(a) KeyShotPipeline, 512x384 at 10 fps, records {'spilled to files' if spill else 'in memory'}")
    print("frames  RSS MB")
    for n, mb in rows:
        print(f"{n:6d}  {mb:7.1f}")
    start = next((r for r in rows if r[0] >= 600), rows[0])
    tail = np.array([r for r in rows if r[0] >= start[0]], float)
    growth = float(np.polyfit(tail[:, 0], tail[:, 1], 1)[0] * 1000) if len(tail) > 1 else 0.0
    print(f"growth after frame {start[0]} (least-squares slope): {growth:.2f} MB per 1000 frames "
          f"({growth / start[1] * 100:.2f} % of the RSS at frame {start[0]} per 1000 frames; "
          f"one hour at 10 fps would add {growth * 36:.0f} MB)")


def bench_voxels(keyframes: int) -> None:
    from keyshot_torch.reconstruction.config import VoxelConfig
    from keyshot_torch.reconstruction.dense import PointCloud
    from keyshot_torch.reconstruction.voxel import VoxelMap
    from keyshot_torch.types import Camera

    camera = Camera(width=752, height=480, fx=458.0, fy=458.0, cx=375.5, cy=239.5)
    print("\n(b) VoxelMap, 60k points per key-frame, camera moving 0.2 m per key-frame along a wall")
    print("key-frames  raw points  cloud (budget 250k)  RSS MB  cloud (no budget)  RSS MB")
    results = {}
    for budget in (250_000, 10**9):
        rng = np.random.default_rng(1)
        voxels = VoxelMap(camera, VoxelConfig(max_points=budget))
        series = []
        for k in range(keyframes):
            xy = rng.uniform(-1.5, 1.5, (60_000, 2))
            z = 2.0 + 0.05 * np.sin(3 * xy[:, 0])
            gray = rng.integers(0, 256, (60_000, 1), dtype=np.uint8)
            cloud = PointCloud(np.c_[xy, z], np.tile(np.float32([0, 0, -1]), (60_000, 1)), np.repeat(gray, 3, 1))
            T_world_cam = np.eye(4)
            T_world_cam[0, 3] = 0.2 * k
            voxels.integrate(cloud, T_world_cam, k)
            series.append((len(voxels), rss_mb()))
        results[budget] = series
    for k in range(0, keyframes, max(1, keyframes // 12)):
        (a, ra), (b, rb) = results[250_000][k], results[10**9][k]
        print(f"{k + 1:10d}  {60_000 * (k + 1):10d}  {a:19d}  {ra:6.0f}  {b:17d}  {rb:6.0f}")
    last_a, last_b = results[250_000][-1][0], results[10**9][-1][0]
    print(f"after {keyframes} key-frames: budget cloud {last_a} points, unbounded cloud {last_b} "
          f"({last_b / max(last_a, 1):.1f}x)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=3000)
    parser.add_argument("--every", type=int, default=300)
    parser.add_argument("--keyframes", type=int, default=120)
    args = parser.parse_args(argv)
    bench_pipeline(args.frames, args.every, spill=False)
    bench_pipeline(args.frames, args.every, spill=True)
    bench_voxels(args.keyframes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
