"""Two identical runs write byte-identical results files; wall-clock timings live only in ``timing.json``.

Each command runs twice on the same small synthetic world (made by ``keyshot synth``), into two folders, through
the console script's ``main``; every file of the two folders is compared byte for byte, except the listed timing
files, which must be there.
"""
from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from keyshot_torch.cli import main
from keyshot_torch.files import TIMING_JSON

# A short stereo investigation: item 0, a walk, item 1, back to item 0; small frames to keep rendering quick.
WORLD_YAML = """\
seed: 3
frames: 50
rig: {stereo: true, width: 256, height: 192, fx: 200.0, fy: 200.0, cx: 127.5, cy: 95.5}
scene: {landmarks_per_m2: 10.0}
handheld:
  script: ["approach:0:1", "orbit:0:1.5", "transit:-:1", "approach:1:1", "revisit:0:0.5"]
"""

TIMING_FILES = {"video": {TIMING_JSON}, "odometry": {TIMING_JSON}}


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("identical")
    (folder / "world.yaml").write_text(WORLD_YAML)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the ray-caster's small batches run faster on one thread
    try:
        assert main(["synth", str(folder / "world"), "--config", str(folder / "world.yaml"), "--quiet"]) == 0
    finally:
        torch.set_num_threads(threads)
    return folder / "world"


def files_of(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def assert_identical_but_timing(first: Path, second: Path, timing_files: set[str]) -> None:
    a, b = files_of(first), files_of(second)
    assert sorted(a) == sorted(b)
    different = sorted(name for name in a if a[name] != b[name] and name not in timing_files)
    assert not different, f"results files that differ between two identical runs: {different}"
    assert timing_files <= set(a), f"timing files missing: {timing_files - set(a)}"


def test_keyshot_video_twice_gives_identical_results_files(world, tmp_path, capsys):
    for name in ("a", "b"):
        assert main(["video", str(world), "--out", str(tmp_path / name), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "seconds" in printed  # the command still tells the time, on stdout
    assert_identical_but_timing(tmp_path / "a", tmp_path / "b", TIMING_FILES["video"])
    timing = json.loads((tmp_path / "a" / TIMING_JSON).read_text())
    assert set(timing) == {"seconds", "frames_per_second"} and timing["seconds"] > 0
    report = (tmp_path / "a" / "report.html").read_text()
    assert "frames_per_second" not in report and f'href="{TIMING_JSON}"' in report


def test_keyshot_odometry_twice_gives_identical_results_files(world, tmp_path):
    for name in ("a", "b"):
        assert main(["odometry", str(world), "--selector", "geometric", "--out", str(tmp_path / name),
                     "--quiet"]) == 0
    assert_identical_but_timing(tmp_path / "a", tmp_path / "b", TIMING_FILES["odometry"])
    metrics = json.loads((tmp_path / "a" / "metrics.json").read_text())
    assert metrics["frames"] == 50 and "time_per_frame_ms" not in metrics
    timing = json.loads((tmp_path / "a" / TIMING_JSON).read_text())
    assert set(timing["time_per_frame_ms"]) == {"front_end", "tracking", "selector", "local_mapping"}
