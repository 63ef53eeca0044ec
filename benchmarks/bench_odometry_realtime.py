"""Per-frame cost of the key-frame odometry on one core, split by stage, and its real-time factor.

Runs :class:`~keyshot_torch.odometry.StereoOdometry` over a stereo EuRoC or synthetic world folder (752 x 480
for the EuRoC-like worlds of ``configs/synth/euroc_*.yaml``) with OpenCV, torch and BLAS held to one thread,
timing every stage with the calling thread's CPU clock (``time.thread_time``): on a shared machine that clock
is not inflated by other processes, so the figures stand for one core of this machine. Image decoding (the
source) is timed apart. Reported: the median, mean and 95th percentile of the per-frame total (front end +
tracking + selector + local mapping), each stage's mean, and the real-time factor ``frame period / mean per-frame
cost`` (above 1: faster than real time; EuRoC's 20 Hz gives a 50 ms budget). The absolute figures still move
with the machine's load (hyper-threads and caches are shared); ``--baseline KEY=VALUE`` runs a second
configuration in lock-step, frame by frame in the same process, and reports the per-stage ratios, which do
not. ``--profile FILE`` also writes a cProfile of the run in CPU time (``python -m pstats FILE``).

Run: ``.venv/bin/python benchmarks/bench_odometry_realtime.py [WORLD] [--frames 400] [--mode stereo-inertial]
[--selector orbslam3] [--set tracking=local-map ...] [--baseline tracking=last-keyframe] [--json]``
"""
from __future__ import annotations

import os

for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import argparse  # noqa: E402
import cProfile  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from keyshot_torch.config import apply_overrides, from_dict, parse_overrides  # noqa: E402
from keyshot_torch.evaluation.ate import ate  # noqa: E402
from keyshot_torch.evaluation.odometry_run import selector_params_for_mode  # noqa: E402
from keyshot_torch.odometry import OdometryConfig, StereoOdometry  # noqa: E402
from keyshot_torch.odometry.backend import ImuModel  # noqa: E402
from keyshot_torch.selectors import make_selector  # noqa: E402
from keyshot_torch.sources.euroc import EurocSequence  # noqa: E402
from keyshot_torch.stream import drive  # noqa: E402

STAGES = ("front_end", "tracking", "selector", "local_mapping")


def _odometry(sequence: EurocSequence, mode: str, selector_name: str, overrides: list[str]) -> StereoOdometry:
    config = from_dict(OdometryConfig, apply_overrides({"mode": mode}, parse_overrides(overrides)))
    imu = gravity = None
    if sequence.T_body_imu is not None and len(sequence.imu):
        imu = ImuModel(sequence.T_body_imu, sequence.imu_noise, config.gravity_m_s2)
        t0 = int(sequence.cam0_t_ns[0])
        gravity = sequence.imu.between(t0 - 1, t0 + int(config.gravity_init_s * 1e9))
    selector = make_selector(selector_name, selector_params_for_mode(selector_name, None, config.mode))
    return StereoOdometry(sequence.rig, selector, config, imu=imu, gravity_samples=gravity, clock=time.thread_time)


class LockStep:
    """A stage feeding every frame to each odometry in turn, recording each one's per-frame stage times, so
    that configurations compared in one run meet the same machine load frame by frame."""

    latency = 0

    def __init__(self, odometries: list[StereoOdometry]):
        self.odometries = odometries
        self.per_frame: list[list[dict]] = [[] for _ in odometries]

    def process(self, frame) -> list:
        for odometry, times in zip(self.odometries, self.per_frame):
            before = dict(odometry.seconds)
            odometry.process(frame)
            times.append({key: odometry.seconds[key] - before[key] for key in STAGES})
        return []

    def finish(self) -> list:
        for odometry in self.odometries:
            odometry.finish()
        return []


def _figures(sequence: EurocSequence, odometry: StereoOdometry, per_frame: list[dict]) -> dict:
    result = odometry.result()
    totals_ms = np.array([1e3 * sum(f.values()) for f in per_frame])
    period_ms = 1e3 * float(np.median(np.diff(result.t_ns))) * 1e-9 if result.frames > 1 else float("nan")
    config = odometry.config
    figures = {
        "frames": result.frames, "mode": config.mode, "selector": odometry.selector.name,
        "tracking": config.tracking, "local_ba": config.local_ba,
        "ms_per_frame_median": float(np.median(totals_ms)), "ms_per_frame_mean": float(totals_ms.mean()),
        "ms_per_frame_p95": float(np.percentile(totals_ms, 95)),
        "stage_ms_mean": {key: 1e3 * sum(f[key] for f in per_frame) / len(per_frame) for key in STAGES},
        "frame_period_ms": period_ms, "real_time_factor": period_ms / float(totals_ms.mean()),
        "keyframes": len(result.keyframes), "failures": len(result.failures), "map": result.map_stats,
    }
    if sequence.groundtruth is not None:
        figures["ate_se3_m"] = ate(sequence.groundtruth, result.trajectory, "se3").rmse
        figures["ate_sim3_m"] = ate(sequence.groundtruth, result.trajectory, "sim3").rmse
    return figures


def run(world: Path, frames: int | None, mode: str, selector_name: str, overrides: list[str],
        profile: Path | None = None, baseline: list[str] | None = None) -> dict:
    """One timed run (and, with ``baseline`` overrides, a second configuration in lock-step with it); returns
    the figures of the module docstring, the baseline's under ``baseline`` with the per-stage ratios."""
    cv2.setNumThreads(1)
    try:
        import torch
        torch.set_num_threads(1)
    except ImportError:
        pass
    sequence = EurocSequence(world)
    odometries = [_odometry(sequence, mode, selector_name, overrides)]
    if baseline is not None:
        odometries.append(_odometry(sequence, mode, selector_name, baseline))
    stage = LockStep(odometries)
    profiler = cProfile.Profile(time.thread_time) if profile is not None else None
    if profiler is not None:
        profiler.enable()
    stream = drive(sequence.stereo_frames(0, frames, gray=True), stage)
    if profiler is not None:
        profiler.disable()
        profiler.dump_stats(str(profile))
    figures = {"world": str(world), **_figures(sequence, odometries[0], stage.per_frame[0]),
               "reading_ms_mean_wall": 1e3 * stream.read_s / max(stream.items, 1)}
    if baseline is not None:
        other = _figures(sequence, odometries[1], stage.per_frame[1])
        figures["baseline"] = other
        figures["ratio_to_baseline"] = {
            key: figures["stage_ms_mean"][key] / max(other["stage_ms_mean"][key], 1e-9) for key in STAGES}
        figures["ratio_to_baseline"]["median"] = figures["ms_per_frame_median"] / other["ms_per_frame_median"]
        figures["ratio_to_baseline"]["mean"] = figures["ms_per_frame_mean"] / other["ms_per_frame_mean"]
    return figures


def default_world(frames: int) -> Path:
    """The MH_01-like synthetic world (seed 0, ``frames`` frames), rendered on first use."""
    import tempfile

    from keyshot_torch.config import load_config
    from keyshot_torch.synth.config import SynthConfig
    from keyshot_torch.synth.generate import generate_world

    path = Path(tempfile.gettempdir()) / f"keyshot_bench_odometry_mh01_s0_f{frames}"
    if not (path / "mav0").is_dir():
        config_path = ROOT / "configs" / "synth" / "euroc_mh01.yaml"
        generate_world(load_config(SynthConfig, config_path, frames=frames), path, config_path=config_path,
                       progress=True)
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("world", type=Path, nargs="?", default=None,
                        help="a stereo EuRoC or synthetic world folder (default: the MH_01-like world of "
                             "configs/synth/euroc_mh01.yaml, seed 0, rendered once into the temp folder)")
    parser.add_argument("--frames", type=int, default=None, help="frames to run (default: all; 200 for the "
                                                                   "default world)")
    parser.add_argument("--mode", default="stereo-inertial", choices=("stereo", "stereo-inertial"))
    parser.add_argument("--selector", default="orbslam3")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="an OdometryConfig field (repeatable)")
    parser.add_argument("--baseline", action="append", default=None, metavar="KEY=VALUE",
                        help="also run this configuration (OdometryConfig overrides, repeatable) in lock-step and "
                             "report the ratios")
    parser.add_argument("--profile", type=Path, default=None, help="write a cProfile of the run here")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if args.world is None:
        args.frames = args.frames or 200
        args.world = default_world(args.frames)
    figures = run(args.world, args.frames, args.mode, args.selector, args.overrides, args.profile, args.baseline)
    if args.json:
        print(json.dumps(figures, indent=1))
    else:
        for key, value in figures.items():
            print(f"{key:24s} {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
