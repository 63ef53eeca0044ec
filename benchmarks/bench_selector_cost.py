"""Per-frame decision cost of the geometric selector, as a share of a representative front end's per-frame cost.

Selector: the default GeometricSelector (IND zones, adaptive threshold, balance window, IMU trigger) on an orbit
around a textured pillar with about 1000 tracked points per frame, timed over ``process`` calls only (the
observations are built beforehand). Front end (stand-in): OpenCV ORB detection of 1000 features plus pyramidal
Lucas-Kanade tracking of them into the next image, on a 752 x 480 textured image pair. Both are timed in the same
run, on one thread each by default (the machine is shared: only the ratio is meaningful); the goal is a ratio
below 1 %.

Run: ``.venv/bin/python benchmarks/bench_selector_cost.py [--frames 400] [--repeats 5] [--threads 1] [--json]``
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from keyshot_torch.stream import discard, drive
from keyshot_torch.selectors import GeometricSelector  # noqa: E402
from selector_worlds import ImuModel, make_sequence, orbit_path, prism_world  # noqa: E402


def textured_pair(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A 752 x 480 blob texture and the same shifted by (2, 1) px."""
    rng = np.random.default_rng(seed)
    noise = rng.integers(0, 256, (480, 752)).astype(np.uint8)
    image = cv2.normalize(cv2.GaussianBlur(noise, (0, 0), 2.0), None, 0, 255, cv2.NORM_MINMAX)
    shifted = cv2.warpAffine(image, np.float32([[1, 0, 2.0], [0, 1, 1.0]]), (752, 480))
    return image, shifted


def front_end_ms(repeats: int, per_repeat: int = 10) -> float:
    image, shifted = textured_pair()
    orb = cv2.ORB_create(nfeatures=1000)
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(per_repeat):
            points = cv2.KeyPoint_convert(orb.detect(image, None)).reshape(-1, 1, 2)
            cv2.calcOpticalFlowPyrLK(image, shifted, points, None, winSize=(21, 21), maxLevel=3)
        samples.append((time.perf_counter() - start) / per_repeat * 1e3)
    return statistics.median(samples)


def selector_ms(frames: int, repeats: int) -> tuple[float, float]:
    """Median per-frame ``process`` time and the mean number of tracked points."""
    observations = make_sequence(prism_world(points_per_side=200), orbit_path(20.0), frames, pixel_noise_px=0.5,
                                 imu=ImuModel())
    selector = GeometricSelector()
    samples = []
    for _ in range(repeats):
        selector.reset()
        start = time.perf_counter()
        drive(observations, selector, each=discard)
        samples.append((time.perf_counter() - start) / frames * 1e3)
    return statistics.median(samples), float(np.mean([o.num_points for o in observations]))


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=400)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1,
                        help="OpenCV threads for the front end (the selector runs on one)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    args = parser.parse_args(argv)
    cv2.setNumThreads(args.threads)
    front = front_end_ms(args.repeats)
    sel, points = selector_ms(args.frames, args.repeats)
    result = {"tracked_points": round(points), "front_end_threads": args.threads, "selector_ms_per_frame": round(sel, 4),
              "front_end_ms_per_frame": round(front, 3), "ratio_percent": round(100 * sel / front, 3),
              "goal_percent": 1.0}
    if args.json:
        print(json.dumps(result))
    else:
        print(f"geometric selector: {sel * 1e3:.0f} us/frame with {points:.0f} tracked points")
        print(f"front end (ORB 1000 + pyramidal LK, 752x480): {front:.2f} ms/frame")
        print(f"ratio: {result['ratio_percent']:.2f} % (goal < 1 %)")
    return result


if __name__ == "__main__":
    main()
