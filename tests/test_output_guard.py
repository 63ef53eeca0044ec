"""No command writes over, or deletes, its own input (files.check_output and the staging helpers), errors name the
user's paths and never the temporaries, and a truncated video says so."""
from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil

import cv2
import numpy as np
import pytest

from keyshot_torch.cli import main
from keyshot_torch.errors import InputError
from keyshot_torch.files import check_output, staged_directory, staged_files, write_atomic
from conftest import shared_path


def tree_digest(root) -> str:
    """sha256 over every path below ``root`` (names, kinds and file bytes)."""
    digest = hashlib.sha256()
    for folder, dirs, files in sorted(os.walk(root)):
        dirs.sort()
        digest.update(f"D {os.path.relpath(folder, root)}\n".encode())
        for name in sorted(files):
            path = os.path.join(folder, name)
            digest.update(f"F {os.path.relpath(path, root)}\n".encode())
            with open(path, "rb") as f:
                digest.update(f.read())
    return digest.hexdigest()


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def leftovers(folder) -> list[str]:
    return sorted(p.name for p in folder.rglob("*") if ".tmp-" in p.name or ".old-" in p.name)


def write_images(folder, n=12, size=(64, 48)):
    folder.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i in range(n):
        assert cv2.imwrite(str(folder / f"{i:04d}.png"), rng.integers(0, 256, (size[1], size[0], 3), np.uint8))
    return folder


# ------------------------------------------------------------------------------------------ check_output

def test_check_output_refuses_every_way_of_destroying_an_input(tmp_path):
    data = tmp_path / "data"
    (data / "sub").mkdir(parents=True)
    (data / "sub" / "a.csv").write_text("1\n")
    config = tmp_path / "c.yaml"
    config.write_text("{}\n")
    cases = [
        (data, "folder", (), "also an input"),                          # output == input
        (tmp_path, "folder", (), "contains the input"),                 # output contains input
        (tmp_path, "into", (), "contains the input"),
        (data / "sub", "folder", (), "inside the input folder"),        # existing part of the input
        (data / "sub" / "a.csv", "file", (), "inside the input folder"),
        (data / "sub", "into", ("a.csv",), "inside the input folder"),
        (config, "file", (), "also an input"),
        (tmp_path / "out", "into", (), None),                           # fine: a sibling
        (data / "new_run", "folder", (), None),                         # fine: created, replaces nothing
        (data / "sub", "into", ("new.csv",), None),                     # fine: adds a file
    ]
    for path, kind, names, message in cases:
        if message is None:
            assert check_output(path, (data, config), kind=kind, names=names) == path
        else:
            with pytest.raises(InputError, match=message) as error:
                check_output(path, (data, config), kind=kind, names=names)
            assert str(path) in str(error.value)
    link = tmp_path / "link"
    link.symlink_to(data)
    with pytest.raises(InputError, match="also an input"):
        check_output(link, (data,), kind="folder")


def test_check_output_refuses_the_wrong_kind_of_path(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="not a folder"):
        check_output(tmp_path / "file", kind="folder")
    with pytest.raises(InputError, match="is a folder"):
        check_output(tmp_path, kind="file")
    with pytest.raises(InputError, match="is a file, not a folder"):
        check_output(tmp_path / "file" / "deeper" / "out", kind="into")
    with pytest.raises(InputError, match="root folder"):
        check_output("/", kind="folder")


def test_staging_helpers_refuse_before_anything_is_written(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    (data / "a.txt").write_text("a")
    before = tree_digest(tmp_path)
    for helper in (staged_directory, staged_files):
        for out in (data, tmp_path):
            with pytest.raises(InputError, match="input"):
                with helper(out, inputs=(data,)):
                    pytest.fail("the block must not run")
    with pytest.raises(InputError, match="also an input"):
        write_atomic(data / "a.txt", lambda tmp: tmp.write_text("b"), inputs=(data / "a.txt",))
    assert tree_digest(tmp_path) == before


def test_a_file_written_into_an_existing_input_folder_is_refused_when_the_block_ends(tmp_path):
    data = tmp_path / "data"
    (data / "sub").mkdir(parents=True)
    (data / "sub" / "keyframes.csv").write_text("mine")
    with pytest.raises(InputError, match="keyframes.csv"):
        with staged_files(data / "sub", inputs=(data,)) as staging:
            (staging / "keyframes.csv").write_text("theirs")
    assert (data / "sub" / "keyframes.csv").read_text() == "mine" and leftovers(tmp_path) == []
    with staged_files(data / "sub", inputs=(data,)) as staging:  # a new file beside it is fine
        (staging / "new.csv").write_text("new")
    assert sorted(p.name for p in (data / "sub").iterdir()) == ["keyframes.csv", "new.csv"]


def test_os_errors_about_temporaries_name_the_users_path(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(InputError) as error:
        with staged_directory(out, inputs=()) as staging:
            (staging / "missing" / "x.txt").write_text("x")  # FileNotFoundError on the staging folder
    assert str(out) in str(error.value) and ".tmp-" not in str(error.value)
    with pytest.raises(InputError) as error:
        write_atomic(tmp_path / "a.txt", lambda tmp: open(tmp / "inner", "w"))
    assert str(tmp_path / "a.txt") in str(error.value) and ".tmp-" not in str(error.value)
    assert leftovers(tmp_path) == [] and not out.exists()


# ----------------------------------------------------------------------------------- the commands

@pytest.mark.parametrize("where", ["same", "parent", "inside"])
def test_video_overwrite_never_deletes_its_input(capsys, tmp_path, where):
    images = write_images(tmp_path / "shots" / "images")
    out = {"same": images, "parent": tmp_path / "shots", "inside": images / "sub"}[where]
    if where == "inside":
        out.mkdir()
        (out / "keep.txt").write_text("keep")
    before = tree_digest(tmp_path)
    code, _, err = run(capsys, "video", images, "--out", out, "--overwrite", "--quiet")
    assert code == 2 and len(err.strip().splitlines()) == 1 and str(images) in err, err
    assert tree_digest(tmp_path) == before


def test_synth_overwrite_never_deletes_the_ground_truth_it_plays(capsys, tmp_path):
    gt = shared_path("euroc_gt", "V1_01_easy_original.txt")
    folder = tmp_path / "gt"
    folder.mkdir()
    shutil.copy(gt, folder / gt.name)
    config = tmp_path / "c.yaml"
    config.write_text(f"trajectory: euroc\neuroc: {{groundtruth: {folder / gt.name}}}\n")
    before = tree_digest(tmp_path)
    code, _, err = run(capsys, "synth", folder, "--config", config, "--frames", "2", "--overwrite", "--quiet")
    assert code == 2 and "contains the input" in err and len(err.strip().splitlines()) == 1, err
    assert tree_digest(tmp_path) == before


def test_synth_onto_an_existing_file_is_refused_up_front(capsys, tmp_path):
    target = tmp_path / "world.txt"
    target.write_text("my notes")
    code, _, err = run(capsys, "synth", target, "--frames", "2", "--overwrite", "--quiet")
    assert code == 2 and "not a folder" in err and "NotADirectoryError" not in err, err
    assert target.read_text() == "my notes" and sorted(p.name for p in tmp_path.iterdir()) == ["world.txt"]


def test_reconstruct_checks_its_output_before_any_work(capsys, tmp_path, monkeypatch):
    from keyshot_torch.commands import reconstruct

    def no_work(*args, **kwargs):
        raise AssertionError("the sequence was opened before the output was checked")

    monkeypatch.setattr(reconstruct, "open_stereo", no_work)
    target = tmp_path / "out"
    target.write_text("x")
    code, _, err = run(capsys, "reconstruct", shared_path("euroc_micro_V1_01"), "--out", target, "--quiet")
    assert code == 2 and "not a folder" in err, err


def test_select_checks_its_output_before_any_work(capsys, tmp_path, monkeypatch):
    from keyshot_torch.commands import select

    monkeypatch.setattr(select, "observations_for", lambda *a, **k: pytest.fail("ran before the check"))
    target = tmp_path / "out"
    target.write_text("x")
    code, _, err = run(capsys, "select", shared_path("euroc_micro_V1_01"), "--selector", "interval",
                       "--front-end", "stereo", "--out", target, "--quiet")
    assert code == 2 and "not a folder" in err, err


def test_export_of_random_bytes_is_one_line(capsys, tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(np.random.default_rng(0).bytes(4000))
    code, _, err = run(capsys, "export", junk, "--out", tmp_path / "p.onnx")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "junk.pt" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["junk.pt"]


@pytest.mark.slow
def test_export_prints_no_torchvision_notes(capsys, caplog, tmp_path):
    from keyshot_torch.policy.model import KeyframePolicyNet
    from keyshot_torch.policy.features import FEATURE_NAMES
    from keyshot_torch.policy.runtime import PolicyBundle, save_bundle

    model = KeyframePolicyNet(len(FEATURE_NAMES), 8, 8)
    bundle = PolicyBundle.from_model(model, np.zeros(len(FEATURE_NAMES)), np.ones(len(FEATURE_NAMES)), "test")
    path = save_bundle(bundle, tmp_path / "policy.pt")
    with caplog.at_level(logging.WARNING):
        code, out, err = run(capsys, "export", path, "--out", tmp_path / "policy.onnx")
    assert code == 0, err
    notes = [r.getMessage() for r in caplog.records if "torchvision" in r.getMessage()]
    assert notes == [] and "torchvision" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy.onnx", "policy.pt"]


def test_export_into_a_folder_is_refused_before_reading_the_checkpoint(capsys, tmp_path):
    (tmp_path / "p.onnx").mkdir()
    code, _, err = run(capsys, "export", tmp_path / "missing.pt", "--out", tmp_path / "p.onnx")
    assert code == 2 and "is a folder" in err and ".tmp-" not in err, err


@pytest.mark.slow
def test_a_truncated_video_says_how_many_frames_it_read(capsys, tmp_path):
    import av

    video = shared_path("video", "cockatoo_handheld.mp4")
    # its index (moov) is at the end: remux with the index first, as a recorder that streams does, then cut
    whole, short = tmp_path / "whole.mp4", tmp_path / "short.mp4"
    with av.open(str(video)) as source, av.open(str(whole), "w", options={"movflags": "faststart"}) as target:
        stream = target.add_stream_from_template(source.streams.video[0])
        for packet in source.demux(source.streams.video[0]):
            if packet.dts is not None:
                packet.stream = stream
                target.mux(packet)
    data = whole.read_bytes()
    short.write_bytes(data[: len(data) * 3 // 10])
    out = tmp_path / "run"
    code, stdout, err = run(capsys, "video", short, "--out", out, "--quiet")
    assert code == 0, err
    warnings = [line for line in err.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "short.mp4" in warnings[0] and "of the 280 frames" in warnings[0], err
    run_file = json.loads((out / "keyshots.json").read_text())
    assert run_file["truncated"] is True and run_file["frames_declared"] == 280
    assert 0 < run_file["frames_read"] == run_file["frames"] < 280
    assert "of the 280 frames" in err and f"read {run_file['frames_read']} " in warnings[0]
