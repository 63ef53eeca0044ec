"""Memory of `keyshot video` over one hour of frames: resident memory (RSS) per 1000 frames.

Feeds ``--frames`` (default 36000: an hour at the method's 10 fps, every frame analysed) cheap synthetic 160x120
frames through ``write_video_run``, the whole ``keyshot video`` run (decoding and measuring threads, the pipeline,
the frame keeper, key-shot images, then the result, plots and report). The frames are crops of three textures of
different gray levels, panned, with a cut to the next texture every 300 frames, so segments, key-frames, key
models and revisits keep coming. A thread samples the RSS and the pipeline's frame count every ``--every``
seconds. Printed: the RSS per 1000 frames, the least-squares slope of RSS against frames after ``--warmup`` frames
(MB per 1000 frames), and the peak RSS of the final writing phase (result, plots, report).

The pipeline's working size is ``--working-size`` (default 256 x 192, a quarter of the method's 512 x 384, so
an hour runs in a few minutes on a shared 2-core machine): the per-frame records, the thing measured, have
the same size at any working size. The code measured is whichever ``keyshot_torch`` is imported, so the same
script measures a checkout before and after a change:

    PYTHONPATH=. .venv/bin/python benchmarks/bench_long_recording.py [--frames 36000] [--working-size 256 192]

Code from before the similarity matrix's temporaries were bounded would need K x 4096 x 576 x 4 bytes at the end
(about 9 GB for an hour's key-frames): there the script computes the matrix in bounded blocks instead (the same
values; it says so), so that it can run on a shared machine.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

PAGE = os.sysconf("SC_PAGE_SIZE")
CUT_EVERY = 300


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE / 2**20


def textures(seed: int = 0) -> list[np.ndarray]:
    import cv2

    rng = np.random.default_rng(seed)
    out = []
    for lo, hi in ((0, 120), (110, 255), (40, 200)):
        texture = cv2.GaussianBlur(rng.integers(0, 256, (300, 500), dtype=np.uint8), (0, 0), 2.0).astype(float)
        texture = (texture - texture.min()) / (texture.max() - texture.min())
        out.append(np.ascontiguousarray((lo + (hi - lo) * texture).astype(np.uint8)))
    return out


class CheapSource:
    """``frames`` crops (160 x 120 gray) of panned textures at 10 fps, a cut every ``CUT_EVERY`` frames."""

    fps = 10.0
    path = "synthetic pan"

    def __init__(self, frames: int):
        self.count = frames
        self.textures = textures()

    def __len__(self) -> int:
        return self.count

    def __iter__(self):
        from keyshot_torch.types import Frame

        for k in range(self.count):
            texture = self.textures[(k // CUT_EVERY) % len(self.textures)]
            phase = k % CUT_EVERY
            x, y = 20 + phase, 60 + int(20 * np.sin(phase / 20))
            yield Frame(k, k * 100_000_000, np.ascontiguousarray(texture[y:y + 120, x:x + 160]))

    def summary(self) -> dict:
        return {"format": "synthetic", "frames": self.count, "fps": self.fps, "resolution": [160, 120]}


def bound_old_similarity_matrix() -> bool:
    """Replace the pipeline's similarity matrix by a bounded-memory one when it has no ``max_elements``."""
    import inspect

    try:
        from keyshot_torch.keyshot import pipeline, segment
    except ImportError:  # the layout before the key-shot method had its own package
        from keyshot_torch.appearance import pipeline, segment

    if "max_elements" in inspect.signature(segment.appearance_similarity_matrix).parameters:
        return False

    def bounded(key_histograms, histograms, chunk: int = 4096):
        keys = np.asarray(key_histograms, np.float32).reshape(len(key_histograms), 1, -1, histograms.shape[-1])
        out = np.empty((len(keys), len(histograms)), np.float32)
        for lo in range(0, len(histograms), 16):
            block = histograms[lo:lo + 16].astype(np.float32).reshape(1, -1, *keys.shape[2:])
            for k in range(0, len(keys), 256):
                out[k:k + 256, lo:lo + block.shape[1]] = np.minimum(keys[k:k + 256], block).sum(-1).mean(-1)
        return out

    pipeline.appearance_similarity_matrix = bounded
    return True


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=36000)
    parser.add_argument("--working-size", type=int, nargs=2, default=(256, 192), metavar=("WIDTH", "HEIGHT"))
    parser.add_argument("--warmup", type=int, default=3000, help="frames left out of the slope")
    parser.add_argument("--every", type=float, default=1.0, help="seconds between RSS samples")
    args = parser.parse_args(argv)

    import keyshot_torch
    from keyshot_torch.config import from_dict
    try:
        from keyshot_torch.keyshot.config import KeyShotConfig
        from keyshot_torch.keyshot.video_run import keyshot_pipeline_for, write_video_run
    except ImportError:  # the layout before the key-shot method had its own package
        from keyshot_torch.appearance.keyshot_config import KeyShotConfig
        from keyshot_torch.commands.video import keyshot_pipeline_for, write_video_run

    if bound_old_similarity_matrix():
        print("this code's similarity matrix compares 4096 frames with every key-frame at once: computed in "
              "bounded blocks here instead (the same values)")
    config = from_dict(KeyShotConfig, {"appearance": {"working_size": list(args.working_size)}})
    source = CheapSource(args.frames)
    pipeline, prepare = keyshot_pipeline_for(source, config)
    samples: list[tuple[float, int, float]] = []  # (seconds, frames processed, RSS MB)
    done = threading.Event()
    started = time.perf_counter()

    def sample() -> None:
        while not done.wait(args.every):
            samples.append((time.perf_counter() - started, pipeline.frames, rss_mb()))

    thread = threading.Thread(target=sample, daemon=True)
    start_rss = rss_mb()
    thread.start()
    with tempfile.TemporaryDirectory() as folder:
        write_video_run(source, pipeline, Path(folder) / "run", input_path="synthetic", config=config,
                        progress=False, prepare=prepare)
    done.set()
    thread.join()
    seconds = time.perf_counter() - started

    print(f"keyshot video pass over {args.frames} synthetic 160x120 frames at 10 fps, working size "
          f"{args.working_size[0]}x{args.working_size[1]} ({Path(keyshot_torch.__file__).parent}): {seconds:.0f} s")
    passing = [(n, mb) for _, n, mb in samples if n < args.frames]
    writing = [mb for _, n, mb in samples if n >= args.frames]
    print("frames  RSS MB")
    shown = set()
    for n, mb in passing:
        bucket = n // 3000
        if bucket not in shown:
            shown.add(bucket)
            print(f"{n:6d}  {mb:7.1f}")
    tail = np.array([(n, mb) for n, mb in passing if n >= args.warmup], float)
    slope = float(np.polyfit(tail[:, 0], tail[:, 1], 1)[0] * 1000) if len(tail) > 1 else float("nan")
    print(f"RSS before the run {start_rss:.1f} MB; during the pass {min(m for _, m in passing):.1f}-"
          f"{max(m for _, m in passing):.1f} MB")
    print(f"slope after frame {args.warmup} (least squares over {len(tail)} samples): {slope:.3f} MB per 1000 "
          f"frames ({slope * 36:.1f} MB an hour at 10 fps)")
    if writing:
        print(f"final writing phase (result, plots, report): peak RSS {max(writing):.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
