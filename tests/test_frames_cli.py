"""``keyshot frames`` and ``keyshot sfm`` end to end on a constructed pan over a texture, and their bad input."""
from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from keyshot_torch.cli import main

SIZE = (160, 120)


def pan_folder(folder: Path, frames: int = 40, still: range = range(0)) -> Path:
    """A camera panning right 4 px a frame over a random texture (standing still during ``still``), as PNGs."""
    rng = np.random.default_rng(5)
    texture = cv2.GaussianBlur(rng.integers(0, 256, (SIZE[1], SIZE[0] + 4 * frames + 8, 3), dtype=np.uint8),
                               (3, 3), 0)
    folder.mkdir(parents=True)
    x = 0
    for i in range(frames):
        if i not in still:
            x += 4
        cv2.imwrite(str(folder / f"{i:04d}.png"), texture[:, x:x + SIZE[0]])
    return folder


def run(capsys, *argv) -> tuple[int, str, str]:
    try:
        code = main([*map(str, argv), "--quiet"])
    except SystemExit as exit_:  # argparse's own errors
        code = exit_.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_frames_writes_the_kept_frames_and_their_table(tmp_path, capsys):
    source = pan_folder(tmp_path / "pan", still=range(12, 28))
    code, out, err = run(capsys, "frames", source, "--out", tmp_path / "run", "--budget", "6")
    assert code == 0, err
    rows = list(csv.DictReader(open(tmp_path / "run" / "frames.csv")))
    assert len(rows) == 6
    frames = [int(r["frame"]) for r in rows]
    assert frames == sorted(frames)
    for row in rows:
        image = cv2.imread(str(tmp_path / "run" / row["file"]))
        assert image.shape == (SIZE[1], SIZE[0], 3)  # full resolution
        assert row["file"].endswith(f"frame_{int(row['frame']):06d}.jpg")
    # the camera stands still over frames 12..27: at most one kept frame inside (where it stops or starts)
    assert sum(13 <= f <= 26 for f in frames) <= 1, frames
    assert (tmp_path / "run" / "report.html").read_text().count("<img") == 6
    selection = json.loads((tmp_path / "run" / "selection.json").read_text())
    assert selection["kept"] == 6 and selection["analysed"] == 40


def test_existing_output_is_refused_unless_overwrite(tmp_path, capsys):
    source = pan_folder(tmp_path / "pan", frames=20)
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "mine.txt").write_text("keep")
    code, _, err = run(capsys, "frames", source, "--out", tmp_path / "run", "--budget", "3")
    assert code == 2 and "exists and is not empty" in err and len(err.strip().splitlines()) == 1
    assert (tmp_path / "run" / "mine.txt").read_text() == "keep"
    code, _, err = run(capsys, "frames", source, "--out", tmp_path / "run", "--budget", "3", "--overwrite")
    assert code == 0, err
    assert not (tmp_path / "run" / "mine.txt").exists()


def test_unreadable_frames_are_skipped_and_counted(tmp_path, capsys):
    source = pan_folder(tmp_path / "pan", frames=24)
    (source / "0010.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    (source / "0014.png").write_bytes(b"")
    code, out, err = run(capsys, "frames", source, "--out", tmp_path / "run", "--budget", "4")
    assert code == 0, err
    assert "2 unreadable frame(s) skipped" in err
    selection = json.loads((tmp_path / "run" / "selection.json").read_text())
    assert selection["unreadable_skipped"] == 2 and selection["skipped_frames"] == [10, 14]
    assert selection["analysed"] == 22


@pytest.mark.parametrize("argv, expect", [
    (["frames", "{empty}", "--out", "{t}/run"], "no image files"),
    (["frames", "{t}/nothing", "--out", "{t}/run"], "no such file"),
    (["frames", "{pan}", "--out", "{t}/run", "--selector", "uniform"], "needs --budget"),
    (["frames", "{pan}", "--out", "{t}/run", "--budget", "99"], "99 frames asked for"),
    (["frames", "{pan}", "--out", "{t}/run", "--budget", "1"], "at least 2"),
    (["frames", "{pan}", "--out", "{t}/run", "--budget", "3", "--auto"], "not allowed with"),
    (["frames", "{pan}", "--out", "{pan}/run", "--budget", "3", "--camera", "1,2,3"], "fx,fy,cx,cy"),
    (["frames", "{pan}", "--out", "{pan}"], "also an input"),
    (["sfm", "{empty}"], "no images"),
    (["sfm", "{t}/nothing"], "not a folder"),
])
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys, argv, expect):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("not a capture")
    pan = pan_folder(tmp_path / "pan", frames=12)
    before = sorted(p.name for p in tmp_path.rglob("*"))
    code, _, err = run(capsys, *[a.format(t=tmp_path, empty=tmp_path / "empty", pan=pan) for a in argv])
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and expect in err, err
    assert sorted(p.name for p in tmp_path.rglob("*")) == before


def test_without_pycolmap_sfm_says_how_to_install_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "pycolmap", None)  # import pycolmap now raises ImportError
    pan = pan_folder(tmp_path / "pan", frames=12)
    code, _, err = run(capsys, "sfm", pan)
    assert code == 2 and "pip install" in err and "pycolmap" in err and len(err.strip().splitlines()) == 1
    code, _, err = run(capsys, "frames", pan, "--out", tmp_path / "run", "--sfm")
    assert code == 2 and "pip install" in err
    assert not (tmp_path / "run").exists()


def test_sfm_on_images_that_cannot_connect_is_a_result_not_a_crash(tmp_path, capsys):
    pytest.importorskip("pycolmap", reason="pycolmap (the sfm extra) is not installed")
    folder = tmp_path / "noise"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(3):  # independent noise: no two images share a feature
        cv2.imwrite(str(folder / f"{i}.png"), rng.integers(0, 256, (96, 128), dtype=np.uint8))
    code, out, err = run(capsys, "sfm", folder, "--json")
    assert code == 0, err
    result = json.loads(out)
    assert result["images"] == 3 and result["registered"] == 0 and result["models"] == 0
    assert {"registered_any", "points3D", "reprojection_error_px", "track_length", "seconds"} <= set(result)
    assert json.loads((folder / "sfm.json").read_text())["registered"] == 0


def test_a_single_frame_is_a_clear_result_with_nothing_registered(tmp_path, capsys):
    pytest.importorskip("pycolmap", reason="pycolmap (the sfm extra) is not installed")
    folder = tmp_path / "one"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), np.random.default_rng(1).integers(0, 256, (96, 128, 3), dtype=np.uint8))
    code, out, err = run(capsys, "frames", folder, "--out", tmp_path / "run", "--sfm")
    assert code == 0, err
    figures = json.loads((tmp_path / "run" / "sfm.json").read_text())
    assert figures["images"] == 1 and figures["registered"] == 0 and figures["models"] == 0
    assert not (tmp_path / "run" / "transforms.json").exists()
