"""`keyshot video`'s run folder: keyshots.json/frames.csv round trip, plots, report.html, key-shot images from
the single pass, atomic output, and bad input."""
from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from keyshot_torch.keyshot.frame_store import EncodedFrame, FrameKeeper, encode_frame
from keyshot_torch.commands.video import video_command
from keyshot_torch.keyshot.video_run import write_video_run
from keyshot_torch.keyshot.spill import RECORDS_DIR
from keyshot_torch.errors import FormatError, InputError
from keyshot_torch.keyshot.pipeline import run_keyshot
from keyshot_torch.keyshot.plots import plot_consistency, plot_scene_similarity, plot_similarity_matrix
from keyshot_torch.keyshot.report import render_report
from keyshot_torch.keyshot.result import KeyShotEvent, KeyShotResult, LoopClosure, Segment
from keyshot_torch.keyshot.run_io import FRAME_COLUMNS, read_keyshot_run, write_keyshot_run
from keyshot_torch.sources.open import open_sequence
from keyshot_torch.stream import prefetch
from keyshot_torch.types import Frame

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _hand_made_result(frames=40, seed=0) -> KeyShotResult:
    rng = np.random.default_rng(seed)
    motion = np.column_stack([1 + 0.01 * rng.standard_normal(frames), 0.01 * rng.standard_normal(frames),
                              rng.standard_normal(frames), rng.standard_normal(frames)])
    motion[0] = (1.0, 0.0, 0.0, 0.0)
    scene = rng.random((frames, 3))
    scene[:12, 1] = np.nan
    scene[:25, 2] = np.nan
    return KeyShotResult(
        fps=10.0, t_ns=np.arange(frames, dtype=np.int64) * 100_000_000 + 1_403_715_273_262_142_976,
        motion=motion, motion_confidence=rng.random(frames),
        motion_flags=tuple("blank" if i == 7 else None for i in range(frames)),
        mean_similarity=rng.random(frames), consistency=rng.random(frames),
        segments=(Segment(0, 14, 6), Segment(15, 29, 22), Segment(30, frames - 1, 35)),
        keyframes=(3, 6, 22, 35), loop_closures=(LoopClosure(36, 5, 0.93),),
        similarity_matrix=rng.random((4, frames)), scene_similarity=scene, key_model_frames=np.array([2, 12, 25]),
        parameters={"grid": [32, 24], "delta": 32, "name": "test"})


def _assert_same_result(a: KeyShotResult, b: KeyShotResult) -> None:
    assert a.fps == b.fps
    for name in ("t_ns", "motion", "motion_confidence", "mean_similarity", "consistency", "similarity_matrix",
                 "scene_similarity", "key_model_frames"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert b.t_ns.dtype == np.int64
    for name in ("motion_flags", "segments", "keyframes", "loop_closures", "parameters"):
        assert getattr(a, name) == getattr(b, name), name


# ----------------------------------------------------------------------------------------- run_io

def test_run_folder_round_trip_is_exact(tmp_path):
    result = _hand_made_result()
    write_keyshot_run(result, tmp_path, input_path="clip.mp4", source={"format": "video"},
                      keyshot_images={0: "keyshots/segment_000_frame_00006.jpg"})
    run = read_keyshot_run(tmp_path)
    _assert_same_result(result, run.result)
    assert run.input_path == str(Path("clip.mp4").resolve())
    assert run.source == {"format": "video"}
    assert run.keyshot_images == {0: tmp_path / "keyshots" / "segment_000_frame_00006.jpg"}
    document = json.loads((tmp_path / "keyshots.json").read_text())
    assert document["segments"][1] == {"start": 15, "end": 29, "keyshot": 22, "kind": "view", "cut": False}
    assert document["keyshots"] == [6, 22, 35]
    assert document["loop_closures"] == [{"frame": 36, "matched_frame": 5, "similarity": 0.93}]
    assert len(document["consistency"]) == 40
    header, *rows = (tmp_path / "frames.csv").read_text().splitlines()
    assert tuple(header.split(",")) == FRAME_COLUMNS
    assert rows[22].split(",")[9:12] == ["1", "1", "1"]  # segment 1, key-shot, key-frame
    assert rows[7].endswith(",blank,")  # the motion flag; this hand-made result has no sharpness
    assert not list(tmp_path.glob("*.tmp-*"))


def test_run_folder_read_errors(tmp_path):
    with pytest.raises(InputError, match="not a key-shot run folder"):
        read_keyshot_run(tmp_path / "absent")
    with pytest.raises(FormatError, match="keyshots.json: file not found"):
        read_keyshot_run(tmp_path)
    write_keyshot_run(_hand_made_result(), tmp_path, input_path="x.mp4")
    csv_path = tmp_path / "frames.csv"
    lines = csv_path.read_text().splitlines()
    csv_path.write_text("\n".join(lines[:-1]) + "\n")
    with pytest.raises(FormatError, match="expected 40 frame rows"):
        read_keyshot_run(tmp_path)
    lines[5] = lines[5].replace(lines[5].split(",")[2], "abc", 1)
    csv_path.write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match=r"frames.csv:6: unreadable number"):
        read_keyshot_run(tmp_path)


# ----------------------------------------------------------------------------------------- plots

def _assert_png(path: Path, min_bytes=5_000) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert len(data) > min_bytes
    image = cv2.imread(str(path))
    assert image is not None and image.shape[0] > 100 and image.shape[1] > 500
    assert image.std() > 10  # not a blank canvas


def test_plots_are_non_empty_pngs(tmp_path):
    result = _hand_made_result()
    for plot in (plot_consistency, plot_similarity_matrix, plot_scene_similarity):
        path = plot(result, tmp_path / f"{plot.__name__}.png")
        _assert_png(path)


def test_plots_of_a_run_without_keyframes_or_key_models(tmp_path):
    frames = 5
    result = KeyShotResult(fps=10.0, t_ns=np.arange(frames, dtype=np.int64), motion=np.tile([1.0, 0, 0, 0], (frames, 1)),
                           motion_confidence=np.zeros(frames), motion_flags=(None,) * frames,
                           mean_similarity=np.ones(frames), consistency=np.ones(frames),
                           segments=(Segment(0, 4, 2),), keyframes=(), loop_closures=(),
                           similarity_matrix=np.zeros((0, frames)), scene_similarity=np.zeros((frames, 0)),
                           key_model_frames=np.zeros(0, np.int64))
    for plot in (plot_consistency, plot_similarity_matrix, plot_scene_similarity):
        assert plot(result, tmp_path / f"{plot.__name__}.png").read_bytes()[:8] == PNG_SIGNATURE


# ----------------------------------------------------------------------------------------- frame keeping

def test_frame_keeper_is_bounded_and_finds_nearest():
    keeper = FrameKeeper(recent=3, archive_size=4)
    for i in range(20):
        keeper.add(EncodedFrame(i, f"full {i}".encode(), f"thumb {i}".encode()))
    assert [keeper.image(i) for i in (16, 17, 19)] == [None, b"full 17", b"full 19"]
    assert keeper.stride == 8  # 20 frames thinned to at most 4 archived: 0, 8, 16
    assert keeper.thumbnail(17) == (17, b"thumb 17")  # recent: exact
    assert keeper.thumbnail(8) == (8, b"thumb 8")
    assert keeper.thumbnail(5) == (8, b"thumb 8")
    assert keeper.thumbnail(3) == (0, b"thumb 0")
    assert FrameKeeper(recent=1).thumbnail(0) is None


def test_encode_frame_keeps_size_and_makes_a_small_thumbnail():
    image = np.random.default_rng(0).integers(0, 256, (120, 480, 3), dtype=np.uint8)
    encoded = encode_frame(Frame(4, 0, image), thumbnail_width=96)
    full = cv2.imdecode(np.frombuffer(encoded.jpeg, np.uint8), cv2.IMREAD_COLOR)
    thumb = cv2.imdecode(np.frombuffer(encoded.thumbnail, np.uint8), cv2.IMREAD_COLOR)
    assert (encoded.index, full.shape, thumb.shape) == (4, (120, 480, 3), (24, 96, 3))
    # RGB in, so the decoded BGR file has the channels swapped back
    assert np.abs(full[..., ::-1].astype(float) - image).mean() < np.abs(full.astype(float) - image).mean()


def test_prefetch_keeps_order_and_raises_source_errors():
    assert [f.index for f in prefetch(Frame(i, i, np.zeros((2, 2), np.uint8)) for i in range(30))] == list(range(30))

    def broken():
        yield Frame(0, 0, np.zeros((2, 2), np.uint8))
        raise FormatError("img.png", "unreadable image")

    with pytest.raises(FormatError, match="unreadable image"):
        list(prefetch(broken()))


# ----------------------------------------------------------------------------------------- video run

def _gray_level(index: int) -> int:
    return 10 + 5 * index


def _level_folder(path: Path, frames: int, size=(64, 48)) -> Path:
    """Frames of uniform colour whose level tells the frame index."""
    path.mkdir()
    for i in range(frames):
        cv2.imwrite(str(path / f"frame_{i:04d}.png"), np.full((size[1], size[0], 3), _gray_level(i), np.uint8))
    return path


class FakePipeline:
    """Segments of ``length`` frames with the key-shot in the middle, reported ``latency`` frames after their
    end; one loop closure from frame ``closure_frame`` to frame 2."""

    def __init__(self, length=10, latency=6, closure_frame=40, fail_at=None):
        self.length, self.latency, self.closure_frame, self.fail_at = length, latency, closure_frame, fail_at
        self.t_ns, self.segments, self.closures = [], [], []

    def _segment_ending(self, end):
        start = end - self.length + 1
        return Segment(start, end, start + self.length // 2)

    def process(self, frame):
        if frame.index == self.fail_at:
            raise InputError("fake failure")
        self.t_ns.append(frame.t_ns)
        events = []
        end = frame.index - self.latency
        if end >= 0 and (end + 1) % self.length == 0:
            self.segments.append(self._segment_ending(end))
            events.append(KeyShotEvent("segment", end, segment=self.segments[-1]))
        if frame.index == self.closure_frame + self.latency:
            self.closures.append(LoopClosure(self.closure_frame, 2, 0.9))
            events.append(KeyShotEvent("revisit", self.closure_frame, loop_closure=self.closures[-1]))
        return events

    def finish(self):
        start = self.segments[-1].end + 1 if self.segments else 0
        if start < len(self.t_ns):
            end = len(self.t_ns) - 1
            self.segments.append(Segment(start, end, (start + end) // 2))
            return [KeyShotEvent("segment", end, segment=self.segments[-1])]
        return []

    def result(self):
        n = len(self.t_ns)
        keyframes = tuple(s.keyshot for s in self.segments)
        return KeyShotResult(
            fps=10.0, t_ns=np.asarray(self.t_ns, np.int64), motion=np.tile([1.0, 0, 0, 0], (n, 1)),
            motion_confidence=np.ones(n), motion_flags=(None,) * n, mean_similarity=np.linspace(0.5, 1, n),
            consistency=np.sin(np.arange(n) / 3) * 0.2 + 0.7, segments=tuple(self.segments), keyframes=keyframes,
            loop_closures=tuple(self.closures), similarity_matrix=np.random.default_rng(0).random((len(keyframes), n)),
            scene_similarity=np.full((n, 1), 0.8), key_model_frames=np.array([2]), parameters={"fake": True})


def _referenced_files(html_text: str) -> list[str]:
    return re.findall(r'(?:src|href)="([^"]+)"', html_text)


def test_video_run_writes_every_output_with_the_right_images(tmp_path):
    folder = _level_folder(tmp_path / "frames", 50)
    out = tmp_path / "run"
    summary = write_video_run(open_sequence(folder), FakePipeline(), out, input_path=folder, progress=False)
    assert summary["frames"] == 50 and summary["segments"] == 5 and summary["loop_closures"] == 1
    assert summary["keyshot_frames"] == "5, 15, 25, 35, 44"
    for name in ("keyshots.json", "frames.csv", "similarity.npz", "consistency.png", "similarity_matrix.png",
                 "scene_similarity.png", "report.html", "timing.json"):
        assert (out / name).is_file(), name
    images = sorted(p.name for p in (out / "keyshots").iterdir())
    assert images == ["segment_000_frame_00005.jpg", "segment_001_frame_00015.jpg", "segment_002_frame_00025.jpg",
                      "segment_003_frame_00035.jpg", "segment_004_frame_00044.jpg"]
    for name in images:
        frame = int(name[-9:-4])
        image = cv2.imread(str(out / "keyshots" / name))
        assert image.shape == (48, 64, 3)
        assert abs(float(image.mean()) - _gray_level(frame)) < 2, name  # the key-shot frame, not a neighbour
    # both frames of the loop closure, the matched one from far back
    for frame in (40, 2):
        thumb = cv2.imread(str(out / "thumbnails" / f"frame_{frame:05d}.jpg"))
        assert abs(float(thumb.mean()) - _gray_level(frame)) < 2
    html_text = (out / "report.html").read_text()
    referenced = _referenced_files(html_text)
    assert len(referenced) == 1 + 3 + 5 + 2  # timing.json, plots, key-shots, closure frames
    for relative in referenced:
        assert (out / relative).is_file(), relative
    assert "not stored" not in html_text
    run = read_keyshot_run(out)
    assert run.result.keyshots == (5, 15, 25, 35, 44)
    assert run.keyshot_images[4] == out / "keyshots" / "segment_004_frame_00044.jpg"
    assert not list(tmp_path.glob("run.*"))  # neither the staging folder nor the replaced one


def test_video_run_failure_leaves_nothing(tmp_path):
    folder = _level_folder(tmp_path / "frames", 20)
    with pytest.raises(InputError, match="fake failure"):
        write_video_run(open_sequence(folder), FakePipeline(fail_at=12), tmp_path / "run", input_path=folder,
                        progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frames"]


def test_video_run_refuses_a_non_empty_folder_unless_overwrite(tmp_path):
    folder = _level_folder(tmp_path / "frames", 12)
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="not empty"):
        write_video_run(open_sequence(folder), FakePipeline(), out, input_path=folder, progress=False)
    assert (out / "notes.txt").read_text() == "mine"
    write_video_run(open_sequence(folder), FakePipeline(), out, input_path=folder, progress=False, overwrite=True)
    assert (out / "keyshots.json").is_file() and not (out / "notes.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frames", "run"]


def test_report_marks_missing_images_and_escapes():
    result = _hand_made_result()
    text = render_report(result, {"input": "<clip>.mp4"}, {"consistency": "consistency.png"}, {0: "keyshots/a b.jpg"})
    assert "&lt;clip&gt;.mp4" in text and "<clip>" not in text
    assert 'src="keyshots/a%20b.jpg"' in text
    assert text.count("image not stored") == 2 + 2 + 2  # segments 1 and 2, two plots, both closure frames


# ----------------------------------------------------------------------------------------- bad input

def test_bad_input_unreadable_and_empty_video(tmp_path):
    garbage = tmp_path / "garbage.mp4"
    garbage.write_bytes(b"this is not a video" * 100)
    with pytest.raises(InputError, match="garbage.mp4"):
        video_command(garbage, tmp_path / "run", progress=False)
    empty = tmp_path / "empty.mp4"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match="empty.mp4"):
        video_command(empty, tmp_path / "run", progress=False)
    with pytest.raises(InputError, match="no such file"):
        video_command(tmp_path / "absent.mp4", tmp_path / "run", progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.mp4", "garbage.mp4"]


def test_bad_input_zero_length_image_folder(tmp_path):
    (tmp_path / "frames").mkdir()
    with pytest.raises(InputError, match="no image files"):
        video_command(tmp_path / "frames", tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()


# ----------------------------------------------------------------------------------------- with the real pipeline

def _pan_video(path: Path, fps: float = 10.0) -> Path:
    """8 s: a hand-held dwell on one part of a wide texture (0-3 s), a fast pan (3-4.5 s), a dwell on another
    part (4.5-8 s); at 10 fps frames 0-29, 30-44 and 45-79. At a multiple of 10 fps every k-th frame is the
    10 fps video's."""
    rng = np.random.default_rng(1)
    base = rng.integers(0, 256, (16, 90, 3), dtype=np.uint8)
    canvas = cv2.GaussianBlur(cv2.resize(base, (900, 160), interpolation=cv2.INTER_NEAREST), (7, 7), 0)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (128, 96))
    for k in range(round(8 * fps)):
        i = k * 10.0 / fps  # the 10 fps frame number
        x = 20 + 3 * np.sin(i / 3) if i < 30 else 20 + (i - 30) / 15 * 700 if i < 45 else 720 + 3 * np.sin(i / 3)
        y = 30 + int(2 * np.cos(i / 5))
        writer.write(np.ascontiguousarray(canvas[y:y + 96, int(x):int(x) + 128]))
    writer.release()
    return path


def _decoded_frames(path: Path) -> list[np.ndarray]:
    capture = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, bgr = capture.read()
        if not ok:
            break
        frames.append(bgr)
    capture.release()
    return frames


@pytest.mark.slow
def test_video_command_end_to_end_on_a_pan(tmp_path):
    video = _pan_video(tmp_path / "pan.avi")
    summary = video_command(video, tmp_path / "run", progress=False)
    assert summary["frames"] == 80 and summary["format"] == "video" and summary["resolution"] == [128, 96]
    run = read_keyshot_run(tmp_path / "run")
    # the single threaded pass gives exactly what the batch helper gives
    _assert_same_result(run_keyshot(video, progress=False), run.result)
    segments = run.result.segments
    assert len(segments) == 2 and 30 <= segments[1].start <= 45
    decoded = _decoded_frames(video)
    for i, segment in enumerate(segments):
        image = cv2.imread(str(run.keyshot_images[i])).astype(float)
        differences = [np.abs(image - frame).mean() for frame in decoded]
        # the image is the key-shot frame (JPEG-compressed): no other frame is closer to it
        assert differences[segment.keyshot] == min(differences) < 8
    html_text = (tmp_path / "run" / "report.html").read_text()
    for relative in _referenced_files(html_text):
        assert (tmp_path / "run" / relative).is_file(), relative
    assert len(list((tmp_path / "run" / "keyshots").iterdir())) == 2  # unchosen candidates removed
    assert not (tmp_path / "run" / RECORDS_DIR).exists()  # the spilled per-frame records are gone


@pytest.mark.slow
def test_video_command_analyses_a_faster_video_at_10_fps(tmp_path):
    slow = read_keyshot_run(Path(video_command(_pan_video(tmp_path / "pan10.avi"), tmp_path / "run10",
                                               progress=False)["out"])).result
    video = _pan_video(tmp_path / "pan20.avi", fps=20.0)
    summary = video_command(video, tmp_path / "run20", progress=False)
    assert summary["frames"] == 160 and summary["analysed_every"] == 2
    run = read_keyshot_run(tmp_path / "run20")
    fast = run.result
    assert fast.keyframes == tuple(2 * k for k in slow.keyframes)  # the analysed frames are the 10 fps video's
    assert [(s.start, s.keyshot) for s in fast.segments] == [(2 * s.start, 2 * s.keyshot) for s in slow.segments]
    assert fast.segments[-1].end == 159 and fast.motion_flags[1::2] == ("skipped",) * 80
    np.testing.assert_array_equal(fast.consistency[::2], slow.consistency)
    _assert_same_result(run_keyshot(video, progress=False), fast)
    decoded = _decoded_frames(video)
    for i, segment in enumerate(fast.segments):  # the colour image converted only when written is the frame's
        image = cv2.imread(str(run.keyshot_images[i])).astype(float)
        differences = [np.abs(image - frame).mean() for frame in decoded]
        assert differences[segment.keyshot] == min(differences) < 8  # (the dwells repeat views exactly)


def test_single_frame_gives_one_segment(tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    cv2.imwrite(str(folder / "only.png"), np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8))
    summary = video_command(folder, tmp_path / "run", progress=False)
    assert (summary["frames"], summary["segments"], summary["keyshot_frames"]) == (1, 1, "0")
    run = read_keyshot_run(tmp_path / "run")
    assert run.result.segments == (Segment(0, 0, 0),)
    assert run.keyshot_images[0].is_file()


def test_blank_wall_gives_one_segment_without_revisits(tmp_path):
    folder = tmp_path / "wall"
    folder.mkdir()
    for i in range(30):
        cv2.imwrite(str(folder / f"{i:03d}.png"), np.full((48, 64, 3), 128, np.uint8))
    summary = video_command(folder, tmp_path / "run", progress=False)
    assert (summary["frames"], summary["segments"], summary["loop_closures"]) == (30, 1, 0)
    run = read_keyshot_run(tmp_path / "run")
    assert "blank" in run.result.motion_flags
    assert (tmp_path / "run" / "report.html").is_file()
