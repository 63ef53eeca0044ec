"""The CLI fault suite: bad input to every command gives exit code 2, exactly one line on stderr and no traceback,
leaves nothing at (or beside) the output path and every input byte for byte as it was.

One table of cases, each a command line over a few small shared inputs (a 12-frame synthetic world, a short video,
an image folder, an untrained policy) and, where needed, a setup that writes the bad file into the case's folder.
Most cases run in-process through :func:`keyshot_torch.cli.main`; a few through the console script.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import pytest

from keyshot_torch.cli import main
from conftest import PROJECT_ROOT

FRAMES = 12
WORLD = """\
trajectory: handheld
seed: 0
rig: {stereo: true, width: 160, height: 120, fx: 125.0, fy: 125.0, cx: 79.5, cy: 59.5, fps: 10.0, color: false}
scene: {texture_px: 32, landmarks_per_m2: 15.0}
"""


def tree_digest(root: Path) -> str:
    """sha256 over every path below ``root``: names, kinds, file bytes (a symlink by its target)."""
    digest = hashlib.sha256()
    for folder, dirs, files in os.walk(root):
        dirs.sort()
        digest.update(f"D {os.path.relpath(folder, root)}\n".encode())
        for name in sorted(files):
            path = os.path.join(folder, name)
            digest.update(f"F {os.path.relpath(path, root)}\n".encode())
            if os.path.islink(path):
                digest.update(os.readlink(path).encode())
            else:
                with open(path, "rb") as f:
                    digest.update(f.read())
    return digest.hexdigest()


@pytest.fixture(scope="module")
def assets(tmp_path_factory) -> dict[str, Path]:
    """The shared valid inputs (never to be changed by any case)."""
    from keyshot_torch.config import load_config
    from keyshot_torch.policy.features import FEATURE_NAMES
    from keyshot_torch.policy.model import KeyframePolicyNet
    from keyshot_torch.policy.runtime import PolicyBundle, save_bundle
    from keyshot_torch.synth.config import SynthConfig
    from keyshot_torch.synth.generate import generate_world

    root = tmp_path_factory.mktemp("assets")
    (root / "world.yaml").write_text(WORLD)
    generate_world(load_config(SynthConfig, root / "world.yaml", frames=FRAMES), root / "world", progress=False)
    video = root / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    rng = np.random.default_rng(0)
    (root / "images").mkdir()
    for i in range(8):
        image = rng.integers(0, 256, (48, 64, 3), np.uint8)
        writer.write(image)
        cv2.imwrite(str(root / "images" / f"{i:03d}.png"), image)
    writer.release()
    bundle = PolicyBundle.from_model(KeyframePolicyNet(len(FEATURE_NAMES), 8, 8), np.zeros(len(FEATURE_NAMES)),
                                     np.ones(len(FEATURE_NAMES)), "faults")
    save_bundle(bundle, root / "policy.pt")
    return {"root": root, "w": root / "world", "v": video, "img": root / "images", "pt": root / "policy.pt",
            "cfg": root / "world.yaml"}


# ------------------------------------------------------------------------------------------------ setups

def write(name: str, text: str | bytes) -> Callable[[Path, dict], None]:
    """A setup writing one file (its folders made) into the case folder."""
    def setup(case: Path, assets: dict) -> None:
        path = case / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(text) if isinstance(text, bytes) else path.write_text(text)
    return setup


def folder(name: str) -> Callable[[Path, dict], None]:
    return lambda case, assets: (case / name).mkdir(parents=True)


def images(name: str, files: list[str]) -> Callable[[Path, dict], None]:
    def setup(case: Path, assets: dict) -> None:
        (case / name).mkdir()
        for file in files:
            cv2.imwrite(str(case / name / file), np.full((24, 32, 3), 128, np.uint8))
    return setup


def both(*setups) -> Callable[[Path, dict], None]:
    def setup(case: Path, assets: dict) -> None:
        for s in setups:
            s(case, assets)
    return setup


def world_copy(edit: Callable[[Path], None]) -> Callable[[Path, dict], None]:
    """The shared world copied to ``{t}/w`` and damaged by ``edit(copy)``."""
    def setup(case: Path, assets: dict) -> None:
        shutil.copytree(assets["w"], case / "w")
        edit(case / "w")
    return setup


def edit_csv(relative: str, line: int, text: str) -> Callable[[Path], None]:
    def edit(root: Path) -> None:
        path = root / relative
        lines = path.read_text().splitlines()
        lines[line] = text
        path.write_text("\n".join(lines) + "\n")
    return edit


def drop_csv_rows(relative: str, start: int, stop: int) -> Callable[[Path], None]:
    """Remove the data rows ``start <= row < stop`` (0: the first after the header)."""
    def edit(root: Path) -> None:
        path = root / relative
        lines = path.read_text().splitlines()
        path.write_text("\n".join(lines[:1 + start] + lines[1 + stop:]) + "\n")
    return edit


def blank_images(relative: str) -> Callable[[Path], None]:
    """Every PNG under ``relative`` replaced by a uniform gray image of its size (nothing to track)."""
    def edit(root: Path) -> None:
        for png in (root / relative).glob("*.png"):
            image = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
            cv2.imwrite(str(png), np.full_like(image, 128))
    return edit


RANDOM = np.random.default_rng(1).bytes(3000)
TUM = "".join(f"{t}.0 {0.1 * t} 0 0 0 0 0 1\n" for t in range(10))


@dataclass(frozen=True)
class Case:
    """``argv`` with ``{t}`` (the case's own folder) and the asset names of :func:`assets`; ``out``: the output
    path that must not appear (or, when the setup made it, must stay as it was); ``expect``: fragments of the
    error line."""

    id: str
    argv: tuple[str, ...]
    expect: tuple[str, ...] = ()
    setup: Callable[[Path, dict], None] | None = None
    out: str | None = None
    subprocess: bool = False


def case(id, *argv, expect=(), setup=None, out=None, subprocess=False) -> Case:
    return Case(id, tuple(argv), (expect,) if isinstance(expect, str) else tuple(expect), setup, out, subprocess)


CASES = [
    # synth
    case("synth-missing-config", "synth", "{t}/o", "--config", "{t}/none.yaml", expect="none.yaml", out="{t}/o"),
    case("synth-malformed-yaml", "synth", "{t}/o", "--config", "{t}/c.yaml", setup=write("c.yaml", "rig: [1, 2\n"),
         expect="c.yaml", out="{t}/o"),
    case("synth-unknown-key", "synth", "{t}/o", "--config", "{t}/c.yaml", setup=write("c.yaml", "rig: {widht: 3}\n"),
         expect="widht", out="{t}/o"),
    case("synth-zero-frames", "synth", "{t}/o", "--frames", "0", expect="frames", out="{t}/o"),
    case("synth-frames-not-a-number", "synth", "{t}/o", "--frames", "ten", expect="--frames", out="{t}/o"),
    case("synth-negative-seed", "synth", "{t}/o", "--seed", "-1", "--frames", "2", expect="seed", out="{t}/o"),
    case("synth-existing-output", "synth", "{t}/o", "--frames", "2", setup=write("o/keep.txt", "keep"),
         expect="--overwrite", out="{t}/o"),
    case("synth-onto-a-file", "synth", "{t}/o", "--frames", "2", "--overwrite", setup=write("o", "notes"),
         expect="not a folder", out="{t}/o"),
    case("synth-under-a-file", "synth", "{t}/f/o", "--frames", "2", setup=write("f", "x"), expect="is a file",
         out="{t}/f"),
    case("synth-output-contains-config", "synth", "{t}/c", "--config", "{t}/c/w.yaml", "--frames", "2",
         "--overwrite", setup=write("c/w.yaml", WORLD), expect="contains the input", out="{t}/c"),
    case("synth-nan-fps", "synth", "{t}/o", "--config", "{t}/c.yaml", "--frames", "2",
         setup=write("c.yaml", "rig: {fps: .nan}\n"), expect="fps", out="{t}/o"),
    # info
    case("info-missing", "info", "{t}/nothing", expect="nothing"),
    case("info-empty-folder", "info", "{t}/e", setup=folder("e"), expect="e"),
    case("info-empty-video", "info", "{t}/e.mp4", setup=write("e.mp4", b""), expect="empty"),
    case("info-text-as-video", "info", "{t}/t.mp4", setup=write("t.mp4", "not a video\n" * 50), expect="t.mp4"),
    case("info-bad-data-csv", "info", "{t}/w", setup=world_copy(edit_csv("mav0/cam0/data.csv", 3, "x,y.png")),
         expect="data.csv:4"),
    # video
    case("video-missing-input", "video", "{t}/none.mp4", "--out", "{t}/o", expect="none.mp4", out="{t}/o"),
    case("video-out-is-input", "video", "{img}", "--out", "{img}", "--overwrite", expect="also an input"),
    case("video-out-contains-input", "video", "{w}", "--out", "{root}", "--overwrite", expect="contains the input"),
    case("video-out-inside-input", "video", "{w}", "--out", "{w}/mav0", "--overwrite", expect="input folder"),
    case("video-existing-output", "video", "{img}", "--out", "{t}/o", setup=write("o/keep.txt", "k"),
         expect="not empty", out="{t}/o"),
    case("video-out-is-a-file", "video", "{img}", "--out", "{t}/o", "--overwrite", setup=write("o", "k"),
         expect="not a folder", out="{t}/o"),
    case("video-empty-video", "video", "{t}/e.mp4", "--out", "{t}/o", setup=write("e.mp4", b""), expect="empty",
         out="{t}/o"),
    case("video-blank-image-folder", "video", "{t}/e", "--out", "{t}/o", setup=folder("e"), out="{t}/o"),
    case("video-malformed-config", "video", "{v}", "--out", "{t}/o", "--config", "{t}/k.yaml",
         setup=write("k.yaml", "appearance: {grid: [16\n"), expect="k.yaml", out="{t}/o"),
    case("video-nan-rate", "video", "{v}", "--out", "{t}/o", "--config", "{t}/k.yaml",
         setup=write("k.yaml", "analysis_rate_hz: .nan\n"), expect="analysis_rate_hz", out="{t}/o"),
    case("video-unknown-config-key", "video", "{v}", "--out", "{t}/o", "--config", "{t}/k.yaml",
         setup=write("k.yaml", "analysis_rate: 5\n"), expect="analysis_rate", out="{t}/o"),
    # score
    case("score-odd-paths", "score", "{t}/run", expect="pairs"),
    case("score-missing-run", "score", "{t}/run", "{w}/labels.json", expect="run"),
    case("score-malformed-run", "score", "{t}/run", "{w}/labels.json", setup=write("run/keyshots.json", "{"),
         expect="keyshots.json"),
    case("score-bad-tolerance", "score", "{t}/run", "{w}/labels.json", "--tolerance", "five", expect="--tolerance"),
    # selectors
    case("selectors-extra-argument", "selectors", "geometric", expect="unrecognized"),
    # select
    case("select-unknown-selector", "select", "{w}", "--selector", "nonsense", expect="nonsense"),
    case("select-malformed-params", "select", "{w}", "--selector", "interval", "--config", "{t}/p.yaml",
         setup=write("p.yaml", "every_frames: [\n"), expect="p.yaml"),
    case("select-unknown-param", "select", "{w}", "--selector", "interval", "--config", "{t}/p.yaml",
         setup=write("p.yaml", "every_frame: 3\n"), expect="every_frame"),
    case("select-damaged-world", "select", "{t}/w", "--selector", "interval",
         setup=world_copy(lambda w: (w / "observations.npz").write_bytes(b"PK\x03\x04 damaged")),
         expect="observations.npz"),
    case("select-oracle-on-images", "select", "{img}", "--selector", "interval", expect="synthetic world"),
    case("select-out-is-input", "select", "{w}", "--selector", "interval", "--out", "{w}", expect="also an input"),
    case("select-out-is-a-file", "select", "{w}", "--selector", "interval", "--out", "{t}/o", setup=write("o", "x"),
         expect="not a folder", out="{t}/o"),
    # odometry
    case("odometry-not-euroc", "odometry", "{img}", "--selector", "interval", "--out", "{t}/o", expect="images",
         out="{t}/o"),
    case("odometry-zero-frames", "odometry", "{w}", "--selector", "interval", "--frames", "0", "--out", "{t}/o",
         expect="frames", out="{t}/o"),
    case("odometry-bad-mode", "odometry", "{w}", "--selector", "interval", "--mode", "mono", "--out", "{t}/o",
         expect="--mode", out="{t}/o"),
    case("odometry-inertial-without-imu", "odometry", "{t}/w", "--selector", "interval", "--mode", "stereo-inertial",
         "--out", "{t}/o", setup=world_copy(lambda w: shutil.rmtree(w / "mav0" / "imu0")), expect=("imu0",),
         out="{t}/o"),
    case("odometry-mono-inertial-without-imu", "odometry", "{t}/w", "--selector", "interval", "--mode",
         "mono-inertial", "--out", "{t}/o", setup=world_copy(lambda root: shutil.rmtree(root / "mav0" / "imu0")),
         expect="mode 'mono-inertial' needs imu0", out="{t}/o"),
    case("odometry-mono-inertial-imu-gap", "odometry", "{t}/w", "--selector", "interval", "--mode",
         "mono-inertial", "--out", "{t}/o", setup=world_copy(drop_csv_rows("mav0/imu0/data.csv", 40, 160)),
         expect="gap of 0.6", out="{t}/o"),
    case("odometry-mono-inertial-never-initialises", "odometry", "{t}/w", "--selector", "interval", "--mode",
         "mono-inertial", "--out", "{t}/o", setup=world_copy(blank_images("mav0/cam0/data")),
         expect="never initialised", out="{t}/o"),
    case("odometry-malformed-config", "odometry", "{w}", "--selector", "interval", "--config", "{t}/o.yaml",
         "--out", "{t}/o", setup=write("o.yaml", ":\n  - ]\n"), expect="o.yaml", out="{t}/o"),
    case("odometry-out-is-input", "odometry", "{w}", "--selector", "interval", "--out", "{w}",
         expect="also an input"),
    case("odometry-over-its-selector-config", "odometry", "{w}", "--selector", "interval", "--selector-config",
         "{t}/o/metrics.json", "--out", "{t}/o", setup=write("o/metrics.json", "{}\n"), expect="metrics.json",
         out="{t}/o"),
    # ate
    case("ate-missing-estimate", "ate", "{t}/ref.txt", "{t}/none.txt", setup=write("ref.txt", TUM),
         expect="none.txt"),
    case("ate-short-row", "ate", "{t}/ref.txt", "{t}/est.txt", setup=both(write("ref.txt", TUM),
                                                                            write("est.txt", "1.0 2 3\n")),
         expect="est.txt:1"),
    case("ate-nan", "ate", "{t}/ref.txt", "{t}/est.txt",
         setup=both(write("ref.txt", TUM), write("est.txt", TUM.replace("0.1 0 0", "nan 0 0", 1))),
         expect="est.txt"),
    case("ate-plot-over-input", "ate", "{t}/ref.txt", "{t}/est.txt", "--plot", "{t}/ref.txt",
         setup=both(write("ref.txt", TUM), write("est.txt", TUM)), expect="also an input"),
    case("ate-bad-max-diff", "ate", "{t}/ref.txt", "{t}/ref.txt", "--max-diff", "soon",
         setup=write("ref.txt", TUM), expect="--max-diff"),
    # reconstruct
    case("reconstruct-out-is-a-file", "reconstruct", "{w}", "--out", "{t}/o", setup=write("o", "x"),
         expect="not a folder", out="{t}/o"),
    case("reconstruct-mono-source", "reconstruct", "{img}", "--out", "{t}/o", expect="images", out="{t}/o"),
    case("reconstruct-malformed-keyframes", "reconstruct", "{w}", "--out", "{t}/o", "--keyframes", "{t}/k.csv",
         setup=write("k.csv", "t_ns,frame_index,reason\nabc,0,first\n"), expect="k.csv:2", out="{t}/o"),
    case("reconstruct-missing-poses", "reconstruct", "{w}", "--out", "{t}/o", "--poses", "{t}/none.tum",
         expect="none.tum", out="{t}/o"),
    case("reconstruct-out-is-input", "reconstruct", "{w}", "--out", "{w}", expect="also an input"),
    # train
    case("train-missing-config", "train", "--config", "{t}/none.yaml", "--out", "{t}/o", expect="none.yaml",
         out="{t}/o"),
    case("train-malformed-config", "train", "--config", "{t}/c.yaml", "--out", "{t}/o",
         setup=write("c.yaml", "data: {train: [\n"), expect="c.yaml", out="{t}/o"),
    case("train-unknown-key", "train", "--config", "{t}/c.yaml", "--out", "{t}/o",
         setup=write("c.yaml", "optim: {learning_rate: 1}\n"), expect="learning_rate", out="{t}/o"),
    case("train-output-contains-config", "train", "--config", "{t}/c/c.yaml", "--out", "{t}/c",
         setup=write("c/c.yaml", "seed: 0\n"), expect="contains the input", out="{t}/c"),
    # export
    case("export-random-bytes", "export", "{t}/junk.pt", "--out", "{t}/p.onnx", setup=write("junk.pt", RANDOM),
         expect="junk.pt", out="{t}/p.onnx"),
    case("export-missing-checkpoint", "export", "{t}/none.pt", "--out", "{t}/p.onnx", expect="none.pt",
         out="{t}/p.onnx"),
    case("export-wrong-suffix", "export", "{pt}", "--out", "{t}/p.txt", expect=".onnx", out="{t}/p.txt"),
    case("export-out-is-a-folder", "export", "{pt}", "--out", "{t}/p.onnx", setup=folder("p.onnx"),
         expect="is a folder", out="{t}/p.onnx"),
    case("export-bad-threshold", "export", "{pt}", "--out", "{t}/p.onnx", "--threshold", "half",
         expect="--threshold", out="{t}/p.onnx"),
    # capture
    case("capture-missing-policy", "capture", "{w}", "--policy", "{t}/none.onnx", expect="none.onnx"),
    case("capture-random-onnx", "capture", "{w}", "--policy", "{t}/r.onnx", setup=write("r.onnx", RANDOM),
         expect="r.onnx"),
    case("capture-missing-source", "capture", "{t}/none", "--policy", "{pt}", expect="none"),
    case("capture-empty-video", "capture", "{t}/e.mp4", "--policy", "{pt}", setup=write("e.mp4", b""),
         expect="empty"),
    case("capture-zero-frames", "capture", "{w}", "--policy", "{pt}", "--frames", "0", expect="frames"),
    case("capture-out-is-a-folder", "capture", "{w}", "--policy", "{pt}", "--out", "{t}/o", setup=folder("o"),
         expect="is a folder", out="{t}/o"),
    case("capture-out-over-policy", "capture", "{w}", "--policy", "{pt}", "--out", "{pt}", expect="also an input"),
    case("capture-unknown-analytic", "capture", "{w}", "--policy", "{pt}", "--analytic", "nonsense",
         "--out", "{t}/e.jsonl", expect="nonsense", out="{t}/e.jsonl"),
    # ablate
    case("ablate-missing-config", "ablate", "--config", "{t}/none.yaml", "--out", "{t}/o", expect="none.yaml",
         out="{t}/o"),
    case("ablate-malformed-config", "ablate", "--config", "{t}/a.yaml", "--out", "{t}/o",
         setup=write("a.yaml", "kind: slam\nsequences: [\n"), expect="a.yaml", out="{t}/o"),
    case("ablate-unknown-key", "ablate", "--config", "{t}/a.yaml", "--out", "{t}/o",
         setup=write("a.yaml", "kind: slam\nsequence: []\n"), expect="sequence", out="{t}/o"),
    case("ablate-output-contains-config", "ablate", "--config", "{t}/a/a.yaml", "--out", "{t}/a",
         setup=write("a/a.yaml", f"kind: slam\nsequences: [{PROJECT_ROOT / 'configs/synth/euroc_mh01.yaml'}]\n"
                                 "selectors: [orbslam3]\n"), expect="contains the input", out="{t}/a"),
    case("ablate-zero-workers", "ablate", "--config", str(PROJECT_ROOT / "configs/ablation/demo_small.yaml"),
         "--out", "{t}/o", "--workers", "0", expect="workers", out="{t}/o"),
    # demo
    case("demo-out-is-a-file", "demo", "--out", "{t}/o", setup=write("o", "x"), expect="not a folder", out="{t}/o"),
    # through the console script
    case("console-info-missing", "info", "{t}/nothing", expect="nothing", subprocess=True),
    case("console-video-out-is-input", "video", "{img}", "--out", "{img}", "--overwrite", expect="also an input",
         subprocess=True),
    case("console-export-random-bytes", "export", "{t}/junk.pt", "--out", "{t}/p.onnx",
         setup=write("junk.pt", RANDOM), expect="junk.pt", out="{t}/p.onnx", subprocess=True),
]


def _console(argv: list[str]) -> tuple[int, str]:
    exe = PROJECT_ROOT / ".venv" / "bin" / "keyshot"
    command = [str(exe)] if exe.exists() else [sys.executable, "-m", "keyshot_torch.cli"]
    env = {**os.environ, "PYTHONPATH": str(PROJECT_ROOT)}
    result = subprocess.run(command + argv, capture_output=True, text=True, env=env, timeout=240)
    return result.returncode, result.stderr


@pytest.mark.parametrize("case", [pytest.param(c, id=c.id) for c in CASES])
def test_bad_input_is_one_line_and_harmless(case: Case, assets, tmp_path, capsys):
    where = tmp_path / "case"
    where.mkdir()
    names = {"t": str(where), **{k: str(v) for k, v in assets.items()}}
    if case.setup is not None:
        case.setup(where, assets)
    argv = [a.format(**names) for a in case.argv] + ["--quiet"]
    out = Path(case.out.format(**names)) if case.out else None
    existed = out is not None and out.exists()
    before = tree_digest(assets["root"]), tree_digest(tmp_path)
    if case.subprocess:
        code, err = _console(argv)
    else:
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse
            code = exc.code
        err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, f"exit {code}, stderr:\n{err}"
    assert lines[0].startswith(f"keyshot {case.argv[0]}: error: "), lines[0]
    for fragment in case.expect:
        assert fragment in lines[0], lines[0]
    assert ".tmp-" not in lines[0] and ".old-" not in lines[0], lines[0]
    if out is not None and not existed:
        assert not out.exists(), f"{out} was left behind"
    assert (tree_digest(assets["root"]), tree_digest(tmp_path)) == before, "an input or output was changed"
    leftovers = [p for p in (*assets["root"].rglob("*"), *tmp_path.rglob("*")) if ".tmp-" in p.name or ".old-" in p.name]
    assert leftovers == []
