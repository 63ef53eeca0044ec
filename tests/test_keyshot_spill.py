"""The key-shot pipeline's per-frame records spilled to files: the same result, flat memory, keyshot video's use."""
from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from keyshot_torch.keyshot import spill
from keyshot_torch.keyshot.pipeline import KeyShotPipeline
from keyshot_torch.keyshot.segment import StreamingSegmenter
from keyshot_torch.keyshot.spill import BLOCK, RECORDS_DIR, Column, FrameRecords, SceneRows
from keyshot_torch.errors import InputError
from keyshot_torch.types import Frame


def panned_frames(n: int, cut_every: int = 60, seed: int = 0):
    """128 x 96 frames of a blurred random texture panned, a cut to another one (of other gray levels) every
    ``cut_every`` frames, the first one again after the third: segments, key models and revisits."""
    rng = np.random.default_rng(seed)
    textures = []
    for lo, hi in ((0, 120), (110, 255), (40, 200)):
        texture = cv2.GaussianBlur(rng.integers(0, 256, (300, 400), dtype=np.uint8), (0, 0), 2.0).astype(float)
        texture = (texture - texture.min()) / (texture.max() - texture.min())
        textures.append((lo + (hi - lo) * texture).astype(np.uint8))
    for k in range(n):
        texture = textures[(k // cut_every) % len(textures)]
        phase = k % cut_every
        x, y = 20 + 2 * phase, 40 + int(10 * np.sin(phase / 15))
        crop = texture[y:y + 120, x:x + 160]
        yield Frame(k, k * 100_000_000, cv2.resize(crop, (128, 96), interpolation=cv2.INTER_AREA))


def run(frames, spill=None, every=100):
    pipeline = KeyShotPipeline(fps=10.0)
    if spill is not None:
        pipeline.spill_to(spill)
    events, held = [], []
    for frame in frames:
        events += pipeline.process(frame)
        if (frame.index + 1) % every == 0:
            held.append(pipeline.held_records)
    events += pipeline.finish()
    result = pipeline.result()
    pipeline.close()
    return pipeline, events, held, result


def assert_same_result(a, b):
    for field in dataclasses.fields(a):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True), field.name
        else:
            assert x == y, field.name


FRAMES = 400
SMALL_BLOCK, SMALL_DROP = 16, 32  # small blocks, so that 400 frames are many of them


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    frames = list(panned_frames(FRAMES))
    folder = tmp_path_factory.mktemp("spill") / RECORDS_DIR
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(spill, "BLOCK", SMALL_BLOCK)
        patch.setattr(StreamingSegmenter, "DROP_EVERY", SMALL_DROP)
        return run(frames, every=50), run(frames, spill=folder, every=50), folder


def test_spilled_records_give_the_same_events_and_result(runs):
    (_, events, _, result), (_, spilled_events, _, spilled), _ = runs
    assert spilled_events == events
    assert len(result.segments) >= 5 and len(result.key_model_frames) >= 5 and result.loop_closures
    assert_same_result(result, spilled)


def test_spilled_pipeline_holds_a_bounded_number_of_records(runs):
    (_, _, held, _), (pipeline, _, spilled_held, _), folder = runs
    assert held[-1] >= 8 * FRAMES  # in memory: every record (7 columns and the scene rows)
    # spilled: at most a block per column and of scene rows, and the segmenter's recent values
    # (10 columns and the scene rows; six segmenter histories and its window of recent values for the range)
    segmenter = pipeline._segmenter
    per_frame_bound = 10 * SMALL_BLOCK + 6 * (SMALL_DROP + 2 * segmenter.latency)
    assert max(spilled_held) <= per_frame_bound + segmenter.params.range_window  # the range: a fixed 60 s
    assert per_frame_bound < held[-1] / 4
    sizes = {p.name: p.stat().st_size for p in folder.iterdir()}
    assert sizes["t_ns.i8"] == 8 * FRAMES and sizes["histograms.f2"] == FRAMES * 6 * 6 * 16 * 2


def test_a_faster_source_spilled_gives_the_same_result(tmp_path):
    frames = [dataclasses.replace(f, index=k, t_ns=k * 50_000_000) for k, f in
              enumerate(f for f in panned_frames(200) for _ in range(2))]  # each frame twice at 20 fps
    memory = KeyShotPipeline(fps=20.0)
    spilled = KeyShotPipeline(fps=20.0)
    spilled.spill_to(tmp_path / "records")
    for frame in frames:
        assert memory.process(frame) == spilled.process(frame)
        assert memory.last_frame_stats == spilled.last_frame_stats
    assert memory.stride == 2
    assert_same_result(memory.result(), spilled.result())


def test_columns_and_scene_rows_read_back_bit_for_bit(tmp_path, monkeypatch):
    rng = np.random.default_rng(3)
    values = rng.standard_normal((3 * BLOCK + 5, 4))
    rows = [rng.random(k // 100).astype(np.float32) for k in range(2 * BLOCK + 7)]
    memory, spilled = Column(np.float64, (4,)), Column(np.float64, (4,))
    memory_rows, spilled_rows = SceneRows(), SceneRows()
    spilled.spill_to(tmp_path / "values.f8")
    spilled_rows.spill_to(tmp_path)
    for value in values:
        memory.append(tuple(value))
        spilled.append(tuple(value))
        assert spilled.held < BLOCK
    for row in rows:
        memory_rows.append(row)
        spilled_rows.append(row)
    monkeypatch.setattr(SceneRows, "CHUNK", 100)  # read back over several chunks
    for column in (memory, spilled):
        assert np.array_equal(column.array(), values) and len(column) == len(values)
    for sequence in (memory_rows, spilled_rows):
        back = list(sequence)
        assert len(sequence) == len(back) == len(rows)
        assert all(a.dtype == np.float32 and np.array_equal(a, b) for a, b in zip(back, rows))
    spilled.close()
    assert np.array_equal(spilled.array(), values)  # readable after closing


def test_records_spill_only_before_the_first_frame(tmp_path):
    records = FrameRecords((6, 6, 16))
    records.add_frame(0)
    with pytest.raises(InputError, match="before its first frame"):
        records.spill_to(tmp_path / "records")
    pipeline = KeyShotPipeline(fps=10.0)
    pipeline.process(next(panned_frames(1)))
    with pytest.raises(InputError, match="before its first frame"):
        pipeline.spill_to(tmp_path / "records")
