"""``keyshot demo``: the whole mission on an embedded default, no download, linked from one ``index.html``.

Steps (each writes one folder of ``out``; the page shows their pictures and tables):

1. ``handheld/``: a synthetic hand-held investigation (stereo, 512x384, 10 fps): three items visited in
   turn, then the first revisited.
2. ``keyshot/``: the key-shot method on its cam0 (``keyshot video``: segments, key-shots, key-frames,
   revisits, ``report.html``) and ``score.txt``, its scores against the labels beside PySceneDetect and
   uniform sampling (``keyshot score``); ``room_walk/``: the key-shot report of the first 14 s of a real walk
   around a living room (``../shared/data/video``; skipped with a printed reason when absent).
3. ``euroc/`` and ``odometry/``: a EuRoC-like stereo-inertial world flying 15 s of the real V1_01 trajectory, and the
   key-frame stereo odometry with the geometric selector and with ORB-SLAM3's rules (ATE, key-frames, time).
4. ``policy/``: a short training of the learned policy with the geometric teacher
   (``configs/train/demo.yaml``), its ONNX export with the parity check, and ``capture/``: a live-capture replay
   of the hand-held world with it beside an analytic selector (JSON-line events).
5. ``reconstruction/``: dense stereo, voxel merging and the Poisson surface of the key-frames of the
   key-shot method's longest segment (ground-truth poses), with accuracy against the true geometry.
6. ``frames/``: frames for reconstruction from the hand-held world's cam0 (``keyshot frames --budget
   FRAMES_BUDGET --sfm``): the kept images, the COLMAP model, ``transforms.json`` and the registered camera path
   against the truth (when pycolmap, the ``sfm`` extra, is installed; else the step says so and is skipped).
7. ``ablation/``: a small ablation grid (``configs/ablation/demo_small.yaml``).

The wall-clock times (per step, the odometry's milliseconds per frame, the capture latencies, the
reconstruction's seconds) go to ``timing.json`` beside ``index.html``, not into the page, so two identical demo
runs give the same page.

The repository's ``configs/`` are read from the project root (an editable install or a source checkout); the
EuRoC-like worlds (steps 3, 4 and 6) fly the real EuRoC ground-truth trajectories of ``../shared/data/euroc_gt``
(see ``../shared/data/SOURCES.md``), which the demo checks for before it starts.
"""
from __future__ import annotations

import contextlib
import html
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

from .config import PROJECT_ROOT
from .errors import InputError
from .files import TIMING_JSON, StagedFile, check_output, write_text_atomic, write_timing
from .keyshot.report import href, summary_table

TRAIN_CONFIG = Path("configs/train/demo.yaml")
ABLATION_CONFIG = Path("configs/ablation/demo_small.yaml")
EUROC_CONFIG = Path("configs/synth/euroc_v101.yaml")
EUROC_FRAMES = 300
EUROC_START_S = 5.0  # V1_01's drone hovers for its first seconds
SELECTORS = ("geometric", "orbslam3")
EUROC_TRAJECTORIES = ("MH_01_easy.txt", "V1_01_easy_original.txt")
FRAMES_BUDGET = 24  # frames for reconstruction: SfM of 24 512x384 images takes about 30 s on 2 cores
ROOM_WALK = PROJECT_ROOT / ".." / "shared" / "data" / "video" / "ridgesfm_room_walk_first_14s.mp4"
"""The real walk whose key-shot report the demo adds (skipped with a note when ../shared/data is absent)."""


class _Steps:
    """Numbered progress lines on stderr and the seconds each step took."""

    def __init__(self, total: int, progress: bool):
        self.total, self.progress, self.seconds, self._number = total, progress, {}, 0

    @contextlib.contextmanager
    def __call__(self, name: str):
        self._number += 1
        if self.progress:
            print(f"[{self._number}/{self.total}] {name}", file=sys.stderr, flush=True)
        start = time.perf_counter()
        yield
        self.seconds[name] = time.perf_counter() - start


@contextlib.contextmanager
def _in_project():
    """Run with the project root as working directory (its configs name files relative to it)."""
    previous = os.getcwd()
    os.chdir(PROJECT_ROOT)
    try:
        yield
    finally:
        os.chdir(previous)


def _project_file(relative: Path) -> Path:
    path = PROJECT_ROOT / relative
    if not path.is_file():
        raise InputError(f"{path}: the demo needs the repository's {relative} (run it from a source checkout)")
    return path


def _check_inputs() -> None:
    for relative in (TRAIN_CONFIG, ABLATION_CONFIG, EUROC_CONFIG):
        _project_file(relative)
    folder = PROJECT_ROOT / ".." / "shared" / "data" / "euroc_gt"
    missing = [name for name in EUROC_TRAJECTORIES if not (folder / name).is_file()]
    if missing:
        raise InputError(f"{folder.resolve()}: missing {', '.join(missing)}: the demo's EuRoC-like worlds fly the "
                         "real EuRoC ground-truth trajectories (see ../shared/data/SOURCES.md)")


def _worlds(out: Path, progress: bool) -> tuple[Path, Path]:
    from .config import load_config
    from .synth.config import SynthConfig
    from .synth.generate import generate_world

    handheld = load_config(SynthConfig)
    handheld = replace(handheld, rig=replace(handheld.rig, stereo=True))
    generate_world(handheld, out / "handheld", overwrite=True, progress=progress)
    with _in_project():  # the EuRoC config names its ground truth relative to the project
        euroc = load_config(SynthConfig, _project_file(EUROC_CONFIG), frames=EUROC_FRAMES)
        euroc = replace(euroc, euroc=replace(euroc.euroc, start_s=EUROC_START_S))
        generate_world(euroc, out / "euroc", overwrite=True, progress=progress)
    return out / "handheld", out / "euroc"


def _longest_segment_keyframes(run_dir: Path, world: Path, out_csv: Path) -> dict:
    """Write the key-frames of the run's longest segment as ``keyframes.csv``; return the segment."""
    from .sources.euroc import EurocSequence
    from .sources.keyframes_csv import write_keyframes_csv
    from .types import Decision

    run = json.loads((run_dir / "keyshots.json").read_text())
    segment = max(run["segments"], key=lambda s: s["end"] - s["start"])
    frames = [k for k in run["keyframes"] if segment["start"] <= k <= segment["end"]]
    t_ns = EurocSequence(world).cam0_t_ns
    write_keyframes_csv(out_csv, [Decision(k, int(t_ns[k]), True, "keyshot") for k in frames])
    return {**segment, "keyframes": frames}


def _policy(out: Path, progress: bool) -> tuple[dict, str]:
    from export.onnx import export_command
    from training.run import train_command

    with _in_project():  # the training config names its synth configs relative to the project
        metrics = train_command(_project_file(TRAIN_CONFIG), out / "policy", progress=progress,
                                overrides={"data.cache_dir": str(out / "policy_cache")})
    exported = export_command(out / "policy" / "policy.pt", out / "policy" / "policy.onnx")
    return metrics, exported


def _frames(frames_command, world: Path, out: Path, progress: bool) -> dict:
    """``keyshot frames --sfm`` on the world, or a note when pycolmap is missing."""
    from .frames.sfm import INSTALL_HINT

    try:
        import pycolmap  # noqa: F401  (only whether the sfm extra is installed)
    except ImportError:
        return {"skipped": INSTALL_HINT}
    return frames_command(world, out, budget=FRAMES_BUDGET, sfm=True, overwrite=True, progress=progress)


def run_demo(out: Path, progress: bool = True) -> Path:
    """Run the demo into ``out`` and return the path of its ``index.html``."""
    from .commands.ablate import ablate_command
    from .commands.capture import capture_command
    from .commands.frames import frames_command
    from .commands.odometry import odometry_command
    from .commands.reconstruct import reconstruct_command
    from .commands.score import score_command
    from .commands.video import video_command

    _check_inputs()
    check_output(out, (PROJECT_ROOT / "configs", PROJECT_ROOT / ".." / "shared" / "data" / "euroc_gt"), kind="into")
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    steps = _Steps(9, progress)
    results: dict = {}
    with steps("synthetic worlds"):
        handheld, euroc = _worlds(out, progress)
    with steps("key-shot selection"):
        results["keyshot"] = video_command(handheld, out / "keyshot", progress=progress, overwrite=True)
        score = score_command(out / "keyshot", handheld / "labels.json")
        write_text_atomic(out / "keyshot" / "score.txt", score)
    with steps("key-shots of a real walk"):
        results["room_walk"] = None
        if ROOM_WALK.is_file():
            results["room_walk"] = video_command(ROOM_WALK, out / "room_walk", progress=progress, overwrite=True)
        elif progress:
            print(f"  skipped: {ROOM_WALK.resolve()} is absent (../shared/data, see SOURCES.md)", file=sys.stderr)
    with steps("odometry: geometric vs ORB-SLAM3 rules"):
        results["odometry"] = {
            name: odometry_command(euroc, name, mode="stereo", out_dir=out / "odometry" / name, progress=progress)
            for name in SELECTORS}
    with steps("learned policy: training and ONNX export"):
        results["policy"], results["export"] = _policy(out, progress)
    with steps("capture replay with the policy"):
        with StagedFile(out / "capture_stdout.jsonl") as stdout, contextlib.redirect_stdout(stdout):
            results["capture"] = capture_command(handheld, out / "policy" / "policy.onnx",
                                                 out=out / "capture" / "events.jsonl", progress=False)
    with steps("reconstruction of the longest segment"):
        results["segment"] = _longest_segment_keyframes(out / "keyshot", handheld, out / "segment_keyframes.csv")
        results["reconstruction"] = reconstruct_command(handheld, out / "reconstruction", ground_truth=True,
                                                        keyframes_csv=out / "segment_keyframes.csv",
                                                        progress=progress)
    with steps("frames for reconstruction, judged by SfM"):
        results["frames"] = _frames(frames_command, handheld, out / "frames", progress)
    with steps("small ablation"):
        with _in_project():
            results["ablation"] = ablate_command(_project_file(ABLATION_CONFIG), out / "ablation",
                                                 progress=progress)
    return _write_index(out, results, steps.seconds)


# ------------------------------------------------------------------------------------------------ the page

def _table(rows: list[list], header: list[str]) -> str:
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt(v))}</td>" for v in row) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return "-" if value is None else str(value)


def is_timing_key(key: str) -> bool:
    """Whether a command summary's ``key`` holds a wall-clock time (seconds, milliseconds, a rate)."""
    return (key in ("seconds", "frames_per_second") or key.endswith(("_ms", "_ms_per_frame", "_seconds"))
            or key.startswith("latency_"))


def _timings(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if is_timing_key(k)}


def _summary(summary: dict) -> str:
    return summary_table({k: v for k, v in summary.items()
                          if not isinstance(v, (dict, list)) and not is_timing_key(k)})


def _link(path: str, text: str | None = None) -> str:
    return f'<a href="{href(path)}">{html.escape(text or path)}</a>'


def _img(path: str, width: int = 900) -> str:
    return f'<a href="{href(path)}"><img src="{href(path)}" width="{width}" alt="{html.escape(path, quote=True)}"></a>'


def _frames_section(summary: dict) -> str:
    if "skipped" in summary or not summary:
        return f"<p>Skipped: {html.escape(summary.get('skipped', 'not run'))}</p>"
    shown = {k: v for k, v in summary.items() if k not in ("out", "report", "input")}
    links = [_link("frames/report.html", "The frames report"), _link("frames/frames.csv")]
    if summary.get("sfm_registered"):
        links += [_link("frames/transforms.json"), _link("frames/sfm.json")]
    picture = _img("frames/camera_path.png", 700) if summary.get("sfm_registered", 0) >= 2 else ""
    return (f"<p>{FRAMES_BUDGET} frames of the hand-held world's cam0 chosen by the selection for reconstruction, "
            f"then COLMAP (pycolmap) with the true intrinsics; ATE of the camera centres after Sim(3) against the "
            f"truth. {', '.join(links)}.</p>{picture}{_summary(shown)}")


def _write_index(out: Path, results: dict, seconds: dict) -> Path:
    odometry = results["odometry"]
    odo_rows = [[name, s["frames"], s["keyframes"], s["ate_rmse_m"], s["ate_keyframes_rmse_m"]]
                for name, s in odometry.items()]
    timing = {"steps_s": seconds, "odometry": {name: _timings(s) for name, s in odometry.items()},
              "capture": _timings(results["capture"]), "reconstruction": _timings(results["reconstruction"]),
              "frames": _timings(results.get("frames", {}))}
    geo, orb = (odometry[n]["ate_rmse_m"] for n in SELECTORS)
    change = f"{100 * (geo - orb) / orb:+.1f} %" if geo is not None and orb else "-"
    segment = results["segment"]
    ablation_md = out / "ablation" / "results.md"
    ablation_text = ablation_md.read_text() if ablation_md.is_file() else "(no results.md)"
    sections = [
        "<h2>1. The synthetic hand-held investigation</h2>",
        f"<p>A EuRoC ASL folder with labels: {_link('handheld/labels.json')}, "
        f"{_link('handheld/summary.json')}.</p>",
        "<h2>2. Key-shot selection</h2>",
        f"<p>{_link('keyshot/report.html', 'The key-shot report')} (segments, key-shots, consistency curve, "
        f"similarity matrices, revisits). Scores against the labels ({_link('keyshot/score.txt')}):</p>",
        f"<pre>{html.escape((out / 'keyshot' / 'score.txt').read_text())}</pre>",
        _img("keyshot/consistency.png"),
        "<h3>Key-shots of a real hand-held walk</h3>",
        (f"<p>The first 14 s of a real walk around a living room (beanbag, TV wall, fireplace, sofa; "
         f"../shared/data/video): {_link('room_walk/report.html', 'its key-shot report')}, "
         f"{results['room_walk'].get('segments')} segments.</p>" + _img("room_walk/consistency.png")
         if results.get("room_walk") else "<p>Skipped: the real walk (../shared/data/video) is absent.</p>"),
        "<h2>3. Key-frame odometry: the geometric selector against ORB-SLAM3's rules</h2>",
        f"<p>Stereo, {EUROC_FRAMES} frames of the EuRoC-like world ({_link('euroc/summary.json')}). ATE (SE(3)-"
        f"aligned RMSE) change of the geometric selector against ORB-SLAM3's rules: <b>{change}</b>.</p>",
        _table(odo_rows, ["selector", "frames", "key-frames", "ATE rmse (m)", "key-frame ATE rmse (m)"]),
        "".join(_img(f"odometry/{n}/trajectory.png", 440) for n in SELECTORS),
        "<h2>4. The learned policy</h2>",
        f"<p>Trained with the geometric teacher ({_link('policy/metrics.json')}); exported: "
        f"<code>{html.escape(results['export'])}</code></p>",
        _img("policy/learning_curve.png", 700),
        _summary(results["policy"]),
        f"<h3>Capture replay</h3><p>Events: {_link('capture/events.jsonl')}</p>",
        _summary(results["capture"]),
        "<h2>5. Reconstruction of the longest segment</h2>",
        f"<p>Segment frames {segment['start']}-{segment['end']} (key-shot {segment['keyshot']}), key-frames "
        f"{segment['keyframes']}; {_link('reconstruction/points.ply')}, {_link('reconstruction/mesh.ply')}, "
        f"{_link('reconstruction/reconstruction.json')}.</p>",
        _img("reconstruction/reconstruction.png"),
        _summary(results["reconstruction"]),
        "<h2>6. Frames for reconstruction, judged by SfM</h2>",
        _frames_section(results.get("frames", {})),
        f"<h2>7. A small ablation</h2><p>{_link('ablation/results.csv')}, {_link('ablation/results.md')}</p>",
        f"<pre>{html.escape(ablation_text)}</pre>",
        "".join(_img(f"ablation/{p.name}", 440) for p in sorted((out / "ablation").glob("*.png"))),
        f"<h2>Timings</h2><p>Wall-clock times (per step, ms per frame, latencies) are kept out of this page: "
        f"{_link(TIMING_JSON)}, {_link('ablation/timing.md')}.</p>",
    ]
    page = ("<!doctype html><html><head><meta charset='utf-8'><title>keyshot_torch demo</title><style>"
            "body{font-family:sans-serif;margin:2em;max-width:1000px}table{border-collapse:collapse;margin:.5em 0}"
            "td,th{border:1px solid #ccc;padding:2px 8px;text-align:left}pre{background:#f6f6f6;padding:.5em;"
            "overflow-x:auto;font-size:12px}</style></head><body><h1>keyshot_torch demo</h1>"
            + "\n".join(sections) + "</body></html>\n")
    write_timing(out, timing)
    index = out / "index.html"
    write_text_atomic(index, page)
    return index
