"""The atomic-write helpers of keyshot_torch.files beyond the basics tested with the EuRoC writer."""
import numpy as np
import pytest

from keyshot_torch.errors import InputError
from keyshot_torch.files import StagedDirectory, StagedFile, staged_directory, write_atomic


def test_staged_file_streams_then_commits_or_discards(tmp_path):
    target = tmp_path / "events.jsonl"
    target.write_text("old\n")
    staged = StagedFile(target)
    staged.file.write("a\n")
    staged.file.flush()
    assert target.read_text() == "old\n" and staged.tmp.read_text() == "a\n"
    assert staged.tmp.name == f"events.jsonl.tmp-{staged.tmp.name.rsplit('-', 1)[1]}"
    assert staged.commit() == target and target.read_text() == "a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["events.jsonl"]

    staged = StagedFile(target)
    staged.file.write("half")
    staged.discard()
    assert target.read_text() == "a\n" and sorted(p.name for p in tmp_path.iterdir()) == ["events.jsonl"]


def test_staged_file_as_a_block(tmp_path):
    target = tmp_path / "out.txt"
    with StagedFile(target) as f:
        print("done", file=f)
    assert target.read_text() == "done\n"
    with pytest.raises(RuntimeError):
        with StagedFile(target) as f:
            f.write("half")
            raise RuntimeError("boom")
    assert target.read_text() == "done\n" and [p.name for p in tmp_path.iterdir()] == ["out.txt"]
    with pytest.raises(InputError, match="parent folder"):
        StagedFile(tmp_path / "missing" / "x.txt")


def test_staged_directory_replaces_a_folder_or_a_file_and_discards(tmp_path):
    out = tmp_path / "out"
    out.write_text("a file in the way")
    staged = StagedDirectory(out)
    (staged.path / "new.txt").write_text("new")
    assert staged.commit() == out and [p.name for p in out.iterdir()] == ["new.txt"]
    assert [p.name for p in tmp_path.iterdir()] == ["out"]

    staged = StagedDirectory(out)
    (staged.path / "other.txt").write_text("x")
    staged.discard()
    assert [p.name for p in out.iterdir()] == ["new.txt"] and [p.name for p in tmp_path.iterdir()] == ["out"]


def test_staged_directory_puts_the_old_folder_back_when_the_rename_fails(tmp_path, monkeypatch):
    import keyshot_torch.files as files

    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("old")
    real_replace = files.os.replace

    def fail_on_staging(src, dst):
        if str(src).endswith(f".tmp-{files.os.getpid()}"):
            raise OSError("disk full")
        return real_replace(src, dst)

    monkeypatch.setattr(files.os, "replace", fail_on_staging)
    with pytest.raises(OSError, match="disk full"):
        with staged_directory(out) as staging:
            (staging / "new.txt").write_text("new")
    assert [p.name for p in out.iterdir()] == ["old.txt"] and [p.name for p in tmp_path.iterdir()] == ["out"]


def test_write_atomic_can_keep_the_suffix_for_format_sniffing_writers(tmp_path):
    seen = []

    def write(tmp):
        seen.append(tmp.name)
        tmp.write_bytes(b"x")

    write_atomic(tmp_path / "policy.onnx", write, keep_suffix=True)
    write_atomic(tmp_path / "plain.onnx", write)
    assert seen[0].startswith("policy.tmp-") and seen[0].endswith(".onnx")
    assert seen[1].startswith("plain.onnx.tmp-")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plain.onnx", "policy.onnx"]


def test_scene_save_writes_whole_files_only(tmp_path):
    from keyshot_torch.synth.config import SceneConfig
    from keyshot_torch.synth.scene import build_room_scene

    scene = build_room_scene(SceneConfig(), np.random.default_rng(0))
    scene.save(tmp_path / "world")
    assert sorted(p.name for p in (tmp_path / "world").iterdir()) == ["scene.json", "textures.npz"]
