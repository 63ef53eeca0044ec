"""Throughput of `keyshot video` end to end against decode-only and PySceneDetect's AdaptiveDetector.

On the real hand-held video (``../shared/data/video/cockatoo_handheld.mp4``, 280 frames 1280x720 yuv444p at
20 fps), on that clip played forward and backward four times as H.264 yuv420p (written once beside the synthetic
folder), and on a synthetic investigation (generated with ``keyshot synth`` when absent; its EuRoC cam0 PNGs are
also written once to an MJPG video so PySceneDetect, which reads video files only, sees the same frames):

(a) decode only: OpenCV (native, and resized to 512x384 with area interpolation), our ``VideoSource`` (PyAV,
    RGB), and the pass's own reading (:func:`~keyshot_torch.sources.open.thinned`: every frame decoded, the
    analysed ones converted straight to the working gray);
(b) the key-shot pipeline alone (one thread, frames converted to the working gray size beforehand); the
    pipeline with decoding included (decoding in one background thread, the motion estimation in a second, as
    `keyshot video` runs it), without the report, at the method's 10 fps and with every frame analysed; and
    the whole `keyshot video` command with its report;
(c) PySceneDetect AdaptiveDetector (defaults) end to end, open_video + SceneManager.detect_scenes, with its
    default OpenCV backend and its PyAV one (PyAV's threading on).

All in one run; compare the ratios, not the absolute numbers (shared 2-core machine: the load average is
printed before and after). The CPU time per frame (all threads of the process; PySceneDetect's and the
external decoders' included) says what each costs when the cores are busy anyway.

    .venv/bin/python benchmarks/bench_keyshot_throughput.py [--synthetic DIR] [--repeats 1]
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import torch

PROJECT_ROOT = Path(__file__).resolve().parents[1]
REAL_VIDEO = PROJECT_ROOT / ".." / "shared" / "data" / "video" / "cockatoo_handheld.mp4"
WORKING_SIZE = (512, 384)


def timed(fn, repeats: int) -> tuple[float, float, int]:
    """Median wall and CPU seconds (all threads of this process) of ``fn()`` over ``repeats`` calls, and the frame
    count it returns (a ``(seconds, cpu_seconds, frames)`` result times itself)."""
    seconds, cpu_seconds, frames = [], [], 0
    for _ in range(repeats):
        start, cpu_start = time.perf_counter(), time.process_time()
        out = fn()
        elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu_start
        elapsed, cpu, frames = out if isinstance(out, tuple) else (elapsed, cpu, out)
        seconds.append(elapsed)
        cpu_seconds.append(cpu)
    return statistics.median(seconds), statistics.median(cpu_seconds), frames


def load() -> str:
    return "load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg()) + f" on {os.cpu_count()} cores"


def decode_video(path: Path, resize: tuple[int, int] | None = None) -> int:
    capture = cv2.VideoCapture(str(path))
    frames = 0
    while True:
        ok, bgr = capture.read()
        if not ok:
            break
        if resize is not None:
            cv2.resize(bgr, resize, interpolation=cv2.INTER_AREA)
        frames += 1
    capture.release()
    return frames


def decode_source(path: Path) -> int:
    from keyshot_torch.sources.open import open_sequence

    return sum(1 for _ in open_sequence(path))


def keyshot_pipeline(path: Path, config=None) -> int:
    """The streaming pipeline over the source as `keyshot video` drives it, without writing anything: decoding in
    one thread (thinned to the pipeline's stride, a video's analysed frames straight to the working gray size),
    the motion estimation in a second, the rest here."""
    from keyshot_torch.keyshot.video_run import keyshot_pipeline_for
    from keyshot_torch.sources.open import open_sequence, thinned
    from keyshot_torch.stream import discard, drive, opencv_threads, staged_frames

    source = open_sequence(path)
    pipeline, prepare = keyshot_pipeline_for(source, config)
    with opencv_threads(1):
        pairs = staged_frames(thinned(source, pipeline.stride, pipeline.working_size), prepare=prepare)
        run = drive((frame for _, frame in pairs), pipeline, each=discard)
    pipeline.result()
    return run.items


def decode_thinned(path: Path) -> int:
    """What the pass's decoding thread does: every frame decoded, the analysed ones converted to working gray."""
    from keyshot_torch.keyshot.video_run import keyshot_pipeline_for
    from keyshot_torch.sources.open import open_sequence, thinned

    source = open_sequence(path)
    pipeline, _ = keyshot_pipeline_for(source)
    return sum(1 for _ in thinned(source, pipeline.stride, pipeline.working_size))


def keyshot_analysis(path: Path) -> tuple[float, float, int]:
    """``(seconds, cpu_seconds, frames)`` of the pipeline alone, on one thread, over frames decoded and converted
    to the working gray size beforehand."""
    from keyshot_torch.keyshot.video_run import keyshot_pipeline_for
    from keyshot_torch.keyshot.pipeline import to_working_gray
    from keyshot_torch.sources.open import open_sequence
    from keyshot_torch.stream import discard, drive, opencv_threads
    from keyshot_torch.types import Frame

    source = open_sequence(path)
    pipeline, _ = keyshot_pipeline_for(source)
    size = pipeline.config.appearance.working_size
    frames = [Frame(f.index, f.t_ns, to_working_gray(f.image, size)) for f in source]
    with opencv_threads(1):
        start, cpu_start = time.perf_counter(), time.process_time()
        drive(frames, pipeline, each=discard)
        pipeline.result()
        seconds, cpu_seconds = time.perf_counter() - start, time.process_time() - cpu_start
    return seconds, cpu_seconds, len(frames)


def keyshot_video(path: Path) -> int:
    from keyshot_torch.commands.video import video_command

    with tempfile.TemporaryDirectory(prefix="keyshot-bench-") as tmp:
        return video_command(path, Path(tmp) / "run", progress=False)["frames"]


def scenedetect_adaptive(path: Path, backend: str = "opencv") -> int:
    from keyshot_torch.evaluation.scenedetect_baseline import video_boundaries

    return video_boundaries(path, "adaptive", backend)[1]


def synthetic_inputs(folder: Path) -> tuple[Path, Path]:
    """The synthetic EuRoC folder (generated when absent) and its MJPG copy."""
    if not (folder / "labels.json").is_file():
        print(f"generating a synthetic investigation in {folder} (a few minutes) ...", flush=True)
        subprocess.run([sys.executable, "-m", "keyshot_torch.cli", "synth", str(folder), "--seed", "1", "--quiet"],
                       check=True)
    video = folder.with_name(folder.name + "_cam0.avi")
    if not video.is_file():
        from keyshot_torch.evaluation.scenedetect_baseline import write_temporary_video

        write_temporary_video(folder, video)
    return folder, video


def long_video(path: Path, loops: int = 4) -> Path:
    """The real video played forward and backward ``loops`` times (1120 frames, 56 s at 20 fps), written once as
    H.264 yuv420p (what phones record): a clip long enough that the report's fixed cost stops dominating."""
    if path.is_file():
        return path
    import av

    from keyshot_torch.files import write_atomic
    from keyshot_torch.sources.video import VideoSource

    frames = [f.image for f in VideoSource(REAL_VIDEO)]

    def write(tmp: Path) -> None:
        with av.open(str(tmp), "w", format="mp4") as container:
            stream = container.add_stream("libx264", rate=20, options={"crf": "20", "preset": "fast"})
            stream.width, stream.height, stream.pix_fmt = frames[0].shape[1], frames[0].shape[0], "yuv420p"
            for k in range(loops):
                for image in frames if k % 2 == 0 else frames[::-1]:
                    container.mux(stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")))
            container.mux(stream.encode())

    return write_atomic(path, write)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--synthetic", type=Path, default=Path(tempfile.gettempdir()) / "keyshot-bench-synth-seed1",
                        help="synthetic world folder (generated with `keyshot synth --seed 1` when absent)")
    parser.add_argument("--repeats", type=int, default=1, help="runs per measurement (median)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(load(), flush=True)

    inputs = []
    if REAL_VIDEO.is_file():
        inputs.append(("cockatoo_handheld.mp4", REAL_VIDEO.resolve(), None))
        long = long_video(args.synthetic.with_name("cockatoo_x4_yuv420p.mp4"))
        inputs.append(("cockatoo x4 (H.264 yuv420p)", long, None))
    else:
        print(f"skipping the real video: {REAL_VIDEO} is absent")
    euroc, mjpg = synthetic_inputs(args.synthetic)
    inputs.append(("synthetic (MJPG of cam0)", mjpg, euroc))

    from keyshot_torch.keyshot.config import KeyShotConfig

    every_frame = KeyShotConfig(analysis_rate_hz=None)
    rows = []
    for name, video, folder in inputs:
        measures = {
            "decode (OpenCV, native)": lambda v=video: decode_video(v),
            "decode + resize 512x384": lambda v=video: decode_video(v, WORKING_SIZE),
            "decode (VideoSource, RGB)": lambda v=video: decode_source(v),
            "decode as the pass (thinned, gray)": lambda v=video: decode_thinned(v),
            "keyshot analysis only (1 thread)": lambda v=video: keyshot_analysis(v),
            "keyshot pipeline (decode incl.)": lambda v=video: keyshot_pipeline(v),
            "keyshot pipeline, every frame": lambda v=video: keyshot_pipeline(v, every_frame),
            "keyshot video (with report)": lambda v=video: keyshot_video(v),
            "PySceneDetect AdaptiveDetector": lambda v=video: scenedetect_adaptive(v),
            "PySceneDetect Adaptive, PyAV": lambda v=video: scenedetect_adaptive(v, "pyav"),
        }
        if folder is not None:
            measures["decode (EuRoC PNG folder)"] = lambda f=folder: decode_source(f)
            measures["keyshot pipeline on the PNG folder"] = lambda f=folder: keyshot_pipeline(f)
        results = {}
        for label, fn in measures.items():
            seconds, cpu_seconds, frames = timed(fn, args.repeats)
            results[label] = frames / seconds
            print(f"  {name:26s} {label:36s} {frames:5d} frames {seconds:7.2f} s {frames / seconds:8.1f} frames/s "
                  f"{cpu_seconds / frames * 1e3:7.2f} CPU ms/frame", flush=True)
        rows.append((name, results))

    print(load())
    print("\nratios (frames/s of the key-shot pipeline end to end divided by ...)")
    for name, results in rows:
        ours = results["keyshot pipeline (decode incl.)"]
        every = results["keyshot pipeline, every frame"]
        print(f"  {name}: / decode native {ours / results['decode (OpenCV, native)']:.3f}, "
              f"/ decode+resize {ours / results['decode + resize 512x384']:.3f}, "
              f"/ PySceneDetect adaptive {ours / results['PySceneDetect AdaptiveDetector']:.3f} "
              f"(PyAV backend {ours / results['PySceneDetect Adaptive, PyAV']:.3f}); every frame analysed / "
              f"PySceneDetect {every / results['PySceneDetect AdaptiveDetector']:.3f}; "
              f"with report / PySceneDetect "
              f"{results['keyshot video (with report)'] / results['PySceneDetect AdaptiveDetector']:.3f}")


if __name__ == "__main__":
    main()
