"""`keyshot video` staging: the two threads ahead of the pipeline, decoded or encoded recent frames, the sparse
thumbnail archive, and a clean stop when the pass fails."""
from __future__ import annotations

import subprocess
import sys
import threading
import time
from contextlib import closing
from itertools import count
from pathlib import Path

import cv2
import numpy as np
import pytest
from tqdm import tqdm

from keyshot_torch.keyshot import frame_store
from keyshot_torch.keyshot import video_run as video
from keyshot_torch.keyshot.frame_store import DecodedFrame, FrameKeeper, encode_jpeg
from keyshot_torch.keyshot.video_run import run_pass, write_video_run
from keyshot_torch.errors import InputError
from keyshot_torch.keyshot.result import KeyShotEvent, KeyShotResult, LoopClosure, Segment
from keyshot_torch.stream import opencv_threads, staged_frames
from keyshot_torch.types import Frame

WIDTH, HEIGHT = 64, 48
FRAME_BYTES = WIDTH * HEIGHT * 3


def level(index: int) -> int:
    return 10 + 4 * index


class LevelSource:
    """Frames of one gray level each, which tells their index; endless when ``frames`` is None.

    ``open`` counts the iterators not yet closed.
    """

    def __init__(self, frames: int | None = None):
        self.frames = frames
        self.open = 0

    def __len__(self) -> int:
        return self.frames or 0

    def __iter__(self):
        self.open += 1
        try:
            for i in count() if self.frames is None else range(self.frames):
                yield Frame(i, i * 100_000_000, np.full((HEIGHT, WIDTH, 3), level(i) % 256, np.uint8))
        finally:
            self.open -= 1

    def summary(self) -> dict:
        return {"format": "levels", "resolution": [WIDTH, HEIGHT]}


class FakePipeline:
    """Segments of 10 frames, each with key-frames at its frames 3 and 5 and its key-shot at 5; loop closures
    from frame 45 back to frame 2 and from 50 back to 21. Events come ``latency`` frames late.

    ``key_models``: report ``key_model_frames`` (frame 2, once processed); ``fail_at``: ``process`` raises there.
    """

    latency = 4
    closures = (LoopClosure(45, 2, 0.9), LoopClosure(50, 21, 0.9))

    def __init__(self, key_models: bool = False, fail_at: int | None = None):
        if key_models:
            self.key_model_frames: list[int] = []
        self.fail_at = fail_at
        self.t_ns: list[int] = []
        self.segments: list[Segment] = []

    def _events(self, t: int) -> list[KeyShotEvent]:
        events = [KeyShotEvent("keyframe", t)] if t % 10 in (3, 5) else []
        if t % 10 == 9:
            self.segments.append(Segment(t - 9, t, t - 4))
            events.append(KeyShotEvent("segment", t, segment=self.segments[-1]))
        return events + [KeyShotEvent("revisit", t, loop_closure=c) for c in self.closures if c.frame == t]

    def process(self, frame: Frame) -> list[KeyShotEvent]:
        if frame.index == self.fail_at:
            raise InputError("fake failure")
        self.t_ns.append(frame.t_ns)
        if frame.index == 2 and hasattr(self, "key_model_frames"):
            self.key_model_frames.append(2)
        t = frame.index - self.latency
        return self._events(t) if t >= 0 else []

    def finish(self) -> list[KeyShotEvent]:
        n = len(self.t_ns)
        return [event for t in range(max(0, n - self.latency), n) for event in self._events(t)]

    def result(self) -> KeyShotResult:
        n = len(self.t_ns)
        keyframes = tuple(t for t in range(n) if t % 10 in (3, 5))
        return KeyShotResult(
            fps=10.0, t_ns=np.asarray(self.t_ns, np.int64), motion=np.tile([1.0, 0, 0, 0], (n, 1)),
            motion_confidence=np.ones(n), motion_flags=(None,) * n, mean_similarity=np.ones(n),
            consistency=np.linspace(0.5, 1.0, n), segments=tuple(self.segments), keyframes=keyframes,
            loop_closures=tuple(c for c in self.closures if c.frame < n),
            similarity_matrix=np.zeros((len(keyframes), n)), scene_similarity=np.full((n, 1), 0.8),
            key_model_frames=np.array([2]))


def wait_for(condition, seconds: float = 1.0) -> bool:
    deadline = time.monotonic() + seconds
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def mean_level(data: bytes) -> float:
    return float(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR).mean())


# ----------------------------------------------------------------------------------------- the threads

def test_staged_frames_keep_order_with_keep_and_prepare_in_two_threads():
    threads = {"keep": set(), "prepare": set()}

    def keep(frame):
        threads["keep"].add(threading.get_ident())
        return 10 * frame.index

    def prepare(frame):
        threads["prepare"].add(threading.get_ident())
        return frame.index

    source = LevelSource(30)
    assert list(staged_frames(source, keep, prepare)) == [(10 * i, i) for i in range(30)]
    assert len(threads["keep"]) == len(threads["prepare"]) == 1
    assert len(threads["keep"] | threads["prepare"] | {threading.get_ident()}) == 3
    # without keep: None; without prepare: the frame itself
    assert [(kept, frame.index) for kept, frame in staged_frames(source)] == [(None, i) for i in range(30)]
    assert source.open == 0


def test_leaving_early_stops_both_threads_and_closes_the_source():
    before = threading.active_count()
    source = LevelSource()  # endless: only a stop ends the threads
    with closing(staged_frames(source, keep=lambda frame: None, prepare=lambda frame: frame)) as frames:
        assert next(frames)[1].index == 0
        assert threading.active_count() == before + 2
    assert source.open == 0  # closed by the time close() returned
    assert threading.active_count() == before


@pytest.mark.parametrize("stage", ["process", "prepare"])
def test_a_failing_pass_stops_the_threads_and_leaves_no_output(tmp_path, monkeypatch, stage):
    monkeypatch.setattr(tqdm, "monitor_interval", 0)  # no progress-bar monitor thread (it would outlive the pass)
    before = threading.active_count()
    source = LevelSource()

    def prepare(frame):
        if stage == "prepare" and frame.index == 12:
            raise InputError("fake failure")
        return frame

    pipeline = FakePipeline(fail_at=12 if stage == "process" else None)
    with pytest.raises(InputError, match="fake failure") as caught:
        write_video_run(source, pipeline, tmp_path / "run", input_path="levels", progress=False, prepare=prepare)
    # the traceback (and with it the pass's frame) is still alive here, as in a caller that reports the error
    assert caught.traceback and wait_for(lambda: threading.active_count() == before)
    assert source.open == 0
    assert list(tmp_path.iterdir()) == []  # neither the run folder nor its temporary one


# ----------------------------------------------------------------------------------------- keeping frames

def test_decoded_frame_encodes_once_when_first_asked(monkeypatch):
    image = np.random.default_rng(0).integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8)
    calls = []
    monkeypatch.setattr(frame_store, "encode_jpeg", lambda *args: calls.append(args[1:]) or encode_jpeg(*args))
    frame = DecodedFrame(Frame(3, 0, image), thumbnail_width=32)
    keeper = FrameKeeper(recent=2)
    keeper.add(frame)  # archived (stride 1): the thumbnail is made
    assert calls == [(32,)]
    assert keeper.image(3) == encode_jpeg(image) and keeper.image(3) is frame.jpeg
    assert calls == [(32,), ()]  # the full-size bytes once, then kept
    thumbnail = cv2.imdecode(np.frombuffer(keeper.thumbnail(3)[1], np.uint8), cv2.IMREAD_COLOR)
    assert thumbnail.shape == (24, 32, 3) and len(calls) == 2


def test_opencv_threads_sets_and_restores_even_on_error():
    previous = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        with pytest.raises(RuntimeError):
            with opencv_threads(1):
                assert cv2.getNumThreads() == 1
                raise RuntimeError("inside")
        assert cv2.getNumThreads() == 2
    finally:
        cv2.setNumThreads(previous)


@pytest.mark.parametrize("buffer_bytes, encodes", [(12 * FRAME_BYTES, False), (12 * FRAME_BYTES - 1, True)])
def test_frames_are_encoded_by_the_decoder_only_above_the_raw_buffer(tmp_path, monkeypatch, buffer_bytes, encodes):
    # the fake's latency 4 + a margin of 8: 12 recent frames
    encoded = []
    real = video.encode_frame
    monkeypatch.setattr(video, "encode_frame", lambda frame: encoded.append(frame.index) or real(frame))
    monkeypatch.setattr(video, "RAW_BUFFER_BYTES", buffer_bytes)
    run_pass(LevelSource(20), FakePipeline(), tmp_path, progress=False)
    assert encoded == (list(range(20)) if encodes else [])


def test_encoded_frames_give_the_same_run_as_decoded_ones(tmp_path, monkeypatch):
    write_video_run(LevelSource(60), FakePipeline(key_models=True), tmp_path / "decoded", input_path="levels",
                    progress=False)
    monkeypatch.setattr(video, "RAW_BUFFER_BYTES", 0)
    write_video_run(LevelSource(60), FakePipeline(key_models=True), tmp_path / "encoded", input_path="levels",
                    progress=False)
    decoded, encoded = tmp_path / "decoded", tmp_path / "encoded"
    files = sorted(p.relative_to(decoded) for p in decoded.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(encoded) for p in encoded.rglob("*") if p.is_file())
    keyshots = [p for p in files if p.parts[0] == "keyshots"]
    assert [int(p.stem[-5:]) for p in keyshots] == [5, 15, 25, 35, 45, 55]  # the candidates at 3 were deleted
    for name in [*keyshots, *(p for p in files if p.parts[0] == "thumbnails"), Path("keyshots.json"),
                 Path("frames.csv")]:
        assert (decoded / name).read_bytes() == (encoded / name).read_bytes(), name
    for path in keyshots:
        assert abs(mean_level((decoded / path).read_bytes()) - level(int(path.stem[-5:]))) < 2


@pytest.mark.parametrize("key_models", [True, False])
def test_sparse_archive_when_the_pipeline_reports_its_key_models(tmp_path, monkeypatch, key_models):
    monkeypatch.setattr(video, "SPARSE_ARCHIVE_STRIDE", 8)
    _, collector, _ = run_pass(LevelSource(60), FakePipeline(key_models), tmp_path, progress=False)
    assert collector.keeper.stride == (8 if key_models else 1)
    stored = {frame: kept for frame, (kept, _) in collector.thumbnails.items()}
    # frame 2, a key model, is taken when reported; frame 21 is not one: the nearest archived frame (0, 8, 16,
    # 24, ...) stands in for it, unless every frame is archived
    assert stored == {45: 45, 2: 2, 50: 50, 21: 24 if key_models else 21}
    for kept, path in collector.thumbnails.values():
        assert path.name == f"frame_{kept:05d}.jpg"
        assert abs(mean_level(path.read_bytes()) - level(kept)) < 2


# ----------------------------------------------------------------------------------------- no torch

def test_the_streaming_pass_imports_no_torch():
    code = ("import sys, keyshot_torch.keyshot.pipeline, keyshot_torch.keyshot.video_run; "
            "print(sorted(m for m in ('torch', 'kornia') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"
