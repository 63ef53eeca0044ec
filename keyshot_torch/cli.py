"""The ``keyshot`` console script: one function per sub-command, no logic of its own.

Every command prints a one-line error and exits with code 2 on bad input (any KeyshotError), never a
traceback; long work shows a progress bar on stderr.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import sys
from pathlib import Path

from .errors import InputError, KeyshotError

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


def cmd_synth(args: argparse.Namespace) -> None:
    from .config import load_config
    from .synth.config import SynthConfig
    from .synth.generate import generate_world

    overrides = {}
    if args.frames is not None:
        overrides["frames"] = args.frames
    if args.seed is not None:
        overrides["seed"] = args.seed
    config = load_config(SynthConfig, args.config, **overrides)
    summary = generate_world(config, args.out, config_path=args.config, overwrite=args.overwrite,
                             progress=not args.quiet)
    _print_summary(summary)


def cmd_info(args: argparse.Namespace) -> None:
    from .sources.open import open_sequence

    source = open_sequence(args.path, allow_missing=args.allow_missing)
    summary = source.summary()
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        _print_summary(summary)


def cmd_video(args: argparse.Namespace) -> None:
    from .commands.video import video_command

    summary = video_command(args.input, args.out, config_path=args.config, progress=not args.quiet,
                            overwrite=args.overwrite)
    if summary["truncated"]:
        print(f"keyshot video: warning: {args.input}: read {summary['frames']} of the {summary['frames_declared']} "
              "frames the file declares (truncated or damaged?); the run covers the frames read", file=sys.stderr)
    _print_summary(summary)


def cmd_frames(args: argparse.Namespace) -> None:
    from .commands.frames import frames_command

    summary = frames_command(args.input, args.out, budget=args.budget, selector=args.selector,
                             output_format=args.format, sfm=args.sfm, config_path=args.config, camera=args.camera,
                             overwrite=args.overwrite, progress=not args.quiet)
    if summary["truncated"]:
        print(f"keyshot frames: warning: {args.input}: the video ended before the frames it declares "
              "(truncated or damaged?); the run covers the frames read", file=sys.stderr)
    if summary["unreadable_skipped"]:
        print(f"keyshot frames: warning: {summary['unreadable_skipped']} unreadable frame(s) skipped "
              "(listed in selection.json)", file=sys.stderr)
    _print_summary(summary)


def cmd_sfm(args: argparse.Namespace) -> None:
    from .commands.sfm import sfm_command

    summary = sfm_command(args.folder, truth=args.truth, max_image_size=args.max_image_size)
    if args.json:
        print(json.dumps(summary))
    else:
        _print_summary(summary)


def cmd_score(args: argparse.Namespace) -> None:
    from .commands.score import score_command, score_many_command

    if len(args.pairs) % 2:
        raise InputError("score: expected RUN_DIR LABELS pairs, got an odd number of paths")
    pairs = list(zip(args.pairs[::2], args.pairs[1::2]))
    baselines = not args.no_baselines
    if len(pairs) == 1:
        print(score_command(*pairs[0], tolerance=args.tolerance, baselines=baselines))
    else:
        print(score_many_command(pairs, tolerance=args.tolerance, baselines=baselines))


def cmd_selectors(args: argparse.Namespace) -> None:
    from .selectors import format_selectors

    print(format_selectors(), end="")


def cmd_select(args: argparse.Namespace) -> None:
    from .commands.select import select_command

    summary = select_command(args.sequence, args.selector, args.config, args.front_end, args.out,
                             progress=not args.quiet)
    _print_summary(summary)


def cmd_odometry(args: argparse.Namespace) -> None:
    from .commands.odometry import odometry_command
    from .config import load_yaml

    params = load_yaml(args.selector_config) if args.selector_config is not None else None
    _print_summary(odometry_command(args.sequence, args.selector, params, mode=args.mode, config_path=args.config,
                                    out_dir=args.out, progress=not args.quiet, frames=args.frames,
                                    inputs=(args.selector_config,)))


def cmd_ate(args: argparse.Namespace) -> None:
    from .commands.ate import ate_command

    stats = ate_command(args.ref, args.est, align=args.align, max_diff_s=args.max_diff, plot=args.plot)
    if args.json:
        print(json.dumps(stats))
    else:
        _print_summary(stats)


def cmd_reconstruct(args: argparse.Namespace) -> None:
    from .commands.reconstruct import reconstruct_command

    _print_summary(reconstruct_command(args.sequence, args.out, keyframes_csv=args.keyframes,
                                       poses_tum=args.poses, ground_truth=args.ground_truth,
                                       config_path=args.config, progress=not args.quiet, tum_frame=args.tum_frame))


def cmd_train(args: argparse.Namespace) -> None:
    from training.run import train_command

    metrics = train_command(args.config, args.out, progress=not args.quiet)
    _print_summary({k: v for k, v in metrics.items() if isinstance(v, (int, float, str))})


def cmd_export(args: argparse.Namespace) -> None:
    from export.onnx import export_command

    print(export_command(args.checkpoint, args.out, threshold=args.threshold))


def cmd_capture(args: argparse.Namespace) -> None:
    from .commands.capture import capture_command

    summary = capture_command(args.source, args.policy, analytic=args.analytic, realtime=args.realtime,
                              out=args.out, progress=not args.quiet, max_frames=args.frames)
    _print_summary(summary, file=sys.stderr)
    if summary["end_reason"] == "interrupted":  # the session ended cleanly, but the user stopped it
        print("keyshot capture: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0


def cmd_ablate(args: argparse.Namespace) -> None:
    from .commands.ablate import ablate_command

    _print_summary(ablate_command(args.config, args.out, backend=args.backend, workers=args.workers,
                                  ray_address=args.ray_address, progress=not args.quiet))


def cmd_demo(args: argparse.Namespace) -> None:
    from .demo import run_demo

    index = run_demo(Path(args.out), progress=not args.quiet)
    print(f"demo written: {index}")


def _print_summary(summary: dict, file=None) -> None:
    width = max(len(k) for k in summary)
    for key, value in summary.items():
        if isinstance(value, float):
            value = f"{value:.6g}"
        elif isinstance(value, (list, tuple)):
            value = " x ".join(map(str, value)) if all(isinstance(v, int) for v in value) else ", ".join(map(str, value))
        print(f"{key:<{width}}  {value}", file=file)


class _Parser(argparse.ArgumentParser):
    """argparse with the CLI's error contract: a bad argument is one line on stderr (no usage block), exit 2."""

    def error(self, message: str):
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    from training.config import DEFAULT_CONFIG as TRAIN_CONFIG

    from .evaluation.ablation_backends import DEFAULT_BACKEND, PARALLEL_BACKENDS
    from .evaluation.ate import ALIGNMENTS, DEFAULT_ALIGNMENT, MAX_DIFF_S
    from .evaluation.selection import BOUNDARY_TOLERANCE
    from .odometry.config import MODES, OdometryConfig
    from .reconstruction.run import DEFAULT_TUM_FRAME, TUM_FRAMES
    from .selectors.learned import LearnedConfig
    from .selectors.run import FRONT_ENDS

    parser = _Parser(
        prog="keyshot",
        description="Key-frame selection for hand-held video and visual-inertial SLAM.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    parser.commands = {}

    def add(name: str, func, help_text: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_text, description=help_text,
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
        p.set_defaults(func=func)
        p.add_argument("--quiet", action="store_true", help="no progress bar")
        parser.commands[name] = p
        return p

    p = add("synth", cmd_synth, "Generate a synthetic world as a EuRoC ASL folder with labels.json, "
            "the landmark map and per-frame landmark observations.")
    p.add_argument("out", type=Path, metavar="OUT_DIR", help="output folder (must not exist, see --overwrite)")
    p.add_argument("--config", type=Path, default=None,
                   help="YAML config (see configs/synth/); default: the hand-held investigation")
    p.add_argument("--frames", type=int, default=None, help="cut the sequence to its first N frames")
    p.add_argument("--seed", type=int, default=None, help="override the config's seed")
    p.add_argument("--overwrite", action="store_true", help="replace OUT_DIR if it exists")

    p = add("info", cmd_info, "Summarise a EuRoC folder, a video file or an image folder.")
    p.add_argument("path", type=Path, metavar="PATH")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--allow-missing", action="store_true",
                   help="skip EuRoC cam0 rows whose image file is missing instead of failing")

    p = add("video", cmd_video, "The key-shot method on a video file, image folder or EuRoC folder (cam0): "
            "segments, key-shots, key-frames, revisits; writes keyshots.json, frames.csv, images, plots, report.html. "
            "The method works at its published 10 fps: a faster source is analysed every k-th frame (20 fps: every "
            "2nd); set analysis_rate_hz: null in the config to analyse every frame.")
    p.add_argument("input", type=Path, metavar="INPUT")
    p.add_argument("--out", type=Path, required=True, help="run folder (must not exist or be empty)")
    p.add_argument("--config", type=Path, default=None,
                   help="YAML of KeyShotConfig, e.g. 'analysis_rate_hz: null' or 'appearance: {grid: [16, 12]}' "
                        "(default: the method's published values)")
    p.add_argument("--overwrite", action="store_true", help="replace the run folder if it exists")

    from .frames.run import FORMATS
    from .frames.selection import SELECTORS

    p = add("frames", cmd_frames, "Frames for reconstruction (COLMAP, nerfstudio, Gaussian splatting) from a video, "
            "image folder or EuRoC folder: keeps frames that overlap enough, none while the camera stands still, "
            "the sharpest near each position; writes images/ at full resolution, frames.csv, report.html and, "
            "with --sfm, a COLMAP model (sparse/0) and transforms.json.")
    p.add_argument("input", type=Path, metavar="INPUT")
    p.add_argument("--out", type=Path, required=True, help="run folder (must not exist or be empty)")
    count = p.add_mutually_exclusive_group()
    count.add_argument("--budget", type=int, default=None, metavar="N", help="keep N frames")
    count.add_argument("--auto", action="store_true", help="let the selection choose the count (the default)")
    p.add_argument("--selector", choices=SELECTORS, default="keyshot",
                   help="keyshot: the selection for reconstruction; uniform, sharpest (per window): baselines "
                        "(need --budget); all: every analysed frame")
    p.add_argument("--format", choices=FORMATS, default="images",
                   help="colmap adds sparse/0, nerfstudio also transforms.json (both run SfM)")
    p.add_argument("--sfm", action="store_true", help="run the SfM judge: sparse/0, sfm.json, transforms.json")
    p.add_argument("--camera", default=None, metavar="FX,FY,CX,CY",
                   help="pinhole intrinsics of the full images for SfM (a EuRoC folder's cam0 is used by itself)")
    p.add_argument("--config", type=Path, default=None, help="YAML of FramesConfig (selection:, sfm:, image_format)")
    p.add_argument("--overwrite", action="store_true", help="replace the run folder if it exists")

    p = add("sfm", cmd_sfm, "The SfM judge (pycolmap, SIFT on the CPU, incremental mapping) on a folder of images "
            "or a `keyshot frames` run folder: registered images, models, 3D points, reprojection error, track "
            "length, time; writes DIR/sfm.json and DIR/sparse/.")
    p.add_argument("folder", type=Path, metavar="DIR")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--truth", type=Path, default=None,
                   help="a synthetic world (EuRoC layout with ground truth): also the camera-centre ATE after "
                        "Sim(3) alignment (found by itself for a run folder of such a world)")
    p.add_argument("--max-image-size", type=int, default=None,
                   help="SIFT on images shrunk to this long side (default: SfmConfig.max_image_size)")

    p = add("score", cmd_score, "Score key-shot runs against labels.json (segment boundaries, revisits) beside "
            "PySceneDetect and uniform sampling.")
    p.add_argument("pairs", type=Path, nargs="+", metavar="RUN_DIR LABELS",
                   help="one or more pairs of a run folder and its labels.json (several pairs add a mean table)")
    p.add_argument("--tolerance", type=int, default=BOUNDARY_TOLERANCE, help="boundary tolerance in frames")
    p.add_argument("--no-baselines", action="store_true", help="skip PySceneDetect and uniform sampling")

    p = add("selectors", cmd_selectors, "List the registered key-frame selectors with their parameters and defaults.")

    p = add("select", cmd_select, "Run one key-frame selector over a sequence; writes keyframes.csv "
            "(t_ns,frame_index,reason) and stats.csv (per-frame stats) to --out.")
    p.add_argument("sequence", type=Path, metavar="SEQUENCE", help="a synthetic world folder or a EuRoC folder")
    p.add_argument("--selector", required=True, help="selector name (see `keyshot selectors`)")
    p.add_argument("--config", type=Path, default=None, help="YAML mapping of the selector's parameters")
    p.add_argument("--front-end", choices=FRONT_ENDS, default="oracle",
                   help="oracle: ground truth of a synthetic world; stereo: the real stereo tracker")
    p.add_argument("--out", type=Path, default=None, help="output folder (nothing is written without it)")

    p = add("odometry", cmd_odometry, "Key-frame stereo(-inertial) odometry with a selector deciding the "
            "key-frames; writes trajectory.tum, keyframes.tum, keyframes.csv, metrics.json (ATE) and a plot.")
    p.add_argument("sequence", type=Path, metavar="SEQUENCE", help="a stereo EuRoC or synthetic world folder")
    p.add_argument("--selector", required=True, help="selector name (see `keyshot selectors`)")
    p.add_argument("--selector-config", type=Path, default=None, help="YAML mapping of the selector's parameters")
    p.add_argument("--mode", choices=MODES, default=OdometryConfig.mode)
    p.add_argument("--config", type=Path, default=None, help="YAML of OdometryConfig")
    p.add_argument("--frames", type=int, default=None, help="only the first N frames")
    p.add_argument("--out", type=Path, required=True, help="output folder")

    p = add("ate", cmd_ate, "Absolute trajectory error of EST against REF (TUM, EuRoC csv or KITTI files, "
            "or a EuRoC folder's ground truth), with evo's definitions.")
    p.add_argument("ref", type=Path, metavar="REF", help="reference trajectory")
    p.add_argument("est", type=Path, metavar="EST", help="estimated trajectory")
    p.add_argument("--align", choices=ALIGNMENTS, default=DEFAULT_ALIGNMENT,
                   help="Umeyama alignment of EST onto REF (posyaw: yaw about gravity + translation)")
    p.add_argument("--max-diff", type=float, default=MAX_DIFF_S,
                   help="largest timestamp difference (s) of associated poses; KITTI rows pair by index")
    p.add_argument("--plot", type=Path, default=None, help="write a PNG: top view and error over time")
    p.add_argument("--json", action="store_true", help="print one JSON object")

    p = add("reconstruct", cmd_reconstruct, "Dense stereo reconstruction from key-frames: SGBM disparity, "
            "view-cuboid voxel merging, Poisson surface; writes points.ply, mesh.ply, reconstruction.json and a picture.")
    p.add_argument("sequence", type=Path, metavar="SEQUENCE", help="a stereo EuRoC or synthetic world folder")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--keyframes", type=Path, default=None,
                   help="keyframes.csv (t_ns,frame_index,reason) from `keyshot select`/`odometry`; "
                        "default: every keyframe_every-th frame of the config")
    p.add_argument("--poses", type=Path, default=None, help="TUM trajectory of the key-frame poses")
    p.add_argument("--tum-frame", choices=TUM_FRAMES, default=DEFAULT_TUM_FRAME,
                   help="which frame the --poses file describes")
    p.add_argument("--ground-truth", action="store_true", help="use the sequence's ground-truth poses")
    p.add_argument("--config", type=Path, default=None, help="YAML of ReconstructionConfig")

    p = add("train", cmd_train, "Train the learned key-frame policy (Lightning, CPU by default) with the "
            "geometric selector as teacher; writes a checkpoint, a CSV log and learning curves.")
    p.add_argument("--config", type=Path, default=TRAIN_CONFIG, help="training YAML")
    p.add_argument("--out", type=Path, required=True, help="run folder (replaced if it exists)")

    p = add("export", cmd_export, "Export a trained policy to ONNX with its metadata and check onnxruntime "
            "against torch.")
    p.add_argument("checkpoint", type=Path, metavar="CHECKPOINT", help="the training run's checkpoint")
    p.add_argument("--out", type=Path, required=True, help="the .onnx file to write")
    p.add_argument("--threshold", type=float, default=LearnedConfig.threshold,
                   help="key-frame probability threshold")

    p = add("capture", cmd_capture, "Replay a video, image folder or EuRoC folder as a live capture: the key-shot "
            "pipeline, the learned policy (onnxruntime) and an analytic selector side by side; prints events as "
            "JSON lines on stdout and latency statistics on stderr.")
    p.add_argument("source", type=Path, metavar="SOURCE", help="video file, image folder or EuRoC folder")
    p.add_argument("--policy", type=Path, required=True, help="the exported policy (.onnx from `keyshot export`)")
    p.add_argument("--analytic", default=None,
                   help="analytic selector beside the policy (default: chosen by the source, see the docs)")
    p.add_argument("--realtime", action="store_true", help="pace the replay at the source's frame rate")
    p.add_argument("--frames", type=int, default=None, help="stop after N frames")
    p.add_argument("--out", type=Path, default=None, help="also write the events to this .jsonl file")

    p = add("ablate", cmd_ablate, "Run an ablation grid (selectors x variants x sequences x seeds) through the "
            "odometry or the key-shot scoring; resumable; writes results.csv, results.md and plots.")
    p.add_argument("--config", type=Path, required=True, help="ablation YAML (see configs/ablation/)")
    p.add_argument("--out", type=Path, required=True, help="run folder; finished cells in it are not recomputed")
    p.add_argument("--backend", choices=PARALLEL_BACKENDS, default=DEFAULT_BACKEND,
                   help="local worker processes, or Ray (the optional 'ray' extra)")
    p.add_argument("--workers", type=int, default=None, help="parallel workers (default: min(2, CPU count))")
    p.add_argument("--ray-address", default=None, help="address of a running Ray cluster (default: start a local one)")

    p = add("demo", cmd_demo, "Run the whole mission on an embedded default and write an index of results.")
    p.add_argument("--out", type=Path, default=Path("demo_out"), help="output folder")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # named by the sub-command they were given to
        parser.commands[args.command].error(f"unrecognized arguments: {' '.join(extra)}")
    try:
        code = args.func(args)
    except KeyshotError as exc:
        print(f"keyshot {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:  # the reader of stdout went away (e.g. `| head`): stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except (OSError, MemoryError) as exc:
        print(f"keyshot {args.command}: error: {type(exc).__name__}: {_one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"keyshot {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    return code or 0


def _one_line(exc: BaseException) -> str:
    """The error's text on one line (a message from a library may span several)."""
    return re.sub(r"\s*\n\s*", " ", str(exc).strip())


if __name__ == "__main__":
    sys.exit(main())
