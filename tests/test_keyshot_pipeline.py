"""The streaming key-shot pipeline on synthetic hand-held investigations, bad input, and the selector.

Boundaries are scored with evaluation/selection.py: against the ``views`` rule (where the rendered view
changes from one item to the next) with a tolerance of 5 frames, and against the script's item changes with
a tolerance of 10 frames (the camera turns away from an item, and towards the next, 5-10 frames inside a
transit).
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from keyshot_torch.appearance.histogram import grid_similarity
from keyshot_torch.appearance.motion import MotionEstimator
from keyshot_torch.appearance.warp import warp_previous
from keyshot_torch.config import load_config
from keyshot_torch.errors import InputError, ShapeError
from keyshot_torch.evaluation.selection import boundary_scores, item_stretches, keyshot_coverage, true_boundaries
from keyshot_torch.keyshot.config import KeyShotConfig
from keyshot_torch.keyshot.pipeline import KeyShotPipeline, run_keyshot, to_working_gray, warped_cell_similarity
from keyshot_torch.selectors import SELECTORS, make_selector, run_selector
from keyshot_torch.synth.config import HandheldConfig, ImuSynthConfig, RigConfig, SceneConfig, SynthConfig
from keyshot_torch.synth.generate import generate_world
from keyshot_torch.synth.world import SyntheticSequence
from keyshot_torch.types import Frame, FrameObservation

SEEDS = (0, 1, 2)
SCRIPT = ("approach:0:2", "orbit:0:5", "transit:-:5", "approach:1:2", "orbit:1:5", "transit:-:5", "revisit:0:4")
# Rendered at 256 x 192 (4x fewer pixels to ray-cast); the pipeline works at its 512 x 384 working size.
RIG = RigConfig(width=256, height=192, fx=200.0, fy=200.0, cx=127.5, cy=95.5)


# ------------------------------------------------------------------------------------------- scoring helpers
def revisit_hits(result, labels: dict) -> tuple[int, int]:
    """``(labelled revisits found, false revisits)``: a closure is right when its frame is in a labelled revisit
    and its matched frame in that item's first_seen range or earlier segments."""
    found, false = set(), 0
    for closure in result.loop_closures:
        right = False
        for k, revisit in enumerate(labels["revisits"]):
            earlier = [(s["start"], s["end"]) for s in labels["segments"]
                       if s["item"] == revisit["item"] and s["end"] < revisit["start"]]
            earlier.append(tuple(revisit["first_seen"]))
            if revisit["start"] <= closure.frame <= revisit["end"] and any(
                    a <= closure.matched_frame <= b for a, b in earlier):
                right = True
                found.add(k)
        false += not right
    return len(found), false


# ------------------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def worlds(tmp_path_factory):
    """Three short investigations: item 0 (approach, orbit), a walk, item 1, a walk, a revisit of item 0."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the ray-caster's small batches run several times faster on one thread here
    try:
        out = {}
        for seed in SEEDS:
            folder = tmp_path_factory.mktemp("keyshot") / f"seed{seed}"
            config = load_config(SynthConfig, seed=seed, rig=RIG, handheld=HandheldConfig(script=SCRIPT),
                                 scene=SceneConfig(landmarks_per_m2=2.0), imu=ImuSynthConfig(enabled=False))
            generate_world(config, folder, progress=False)
            out[seed] = SyntheticSequence(folder)
    finally:
        torch.set_num_threads(threads)
    return out


@pytest.fixture(scope="module")
def streamed(worlds):
    """Seed 0 streamed frame by frame: (pipeline, [(frame processed, event)], flush events)."""
    pipeline = KeyShotPipeline(fps=worlds[0].labels["fps"])
    events = []
    for k, frame in enumerate(worlds[0].euroc.frames()):
        events += [(k, e) for e in pipeline.process(frame)]
    return pipeline, events, pipeline.finish()


@pytest.fixture(scope="module")
def results(worlds, streamed):
    out = {seed: run_keyshot(seq.euroc, progress=False) for seed, seq in worlds.items() if seed != 0}
    out[0] = streamed[0].result()
    return out


# ------------------------------------------------------------------------------------------- synthetic worlds
@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_boundaries_are_the_appearance_changes(worlds, results, seed):
    labels, result = worlds[seed].labels, results[seed]
    predicted = [s.start for s in result.segments[1:]]
    assert boundary_scores(predicted, true_boundaries(labels, "views"), tolerance=5)[2] >= 0.9
    assert boundary_scores(predicted, true_boundaries(labels, "items"), tolerance=10)[2] >= 0.9


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_every_item_stretch_has_a_keyshot(worlds, results, seed):
    keyshots = results[seed].keyshots
    for start, end, _ in item_stretches(worlds[seed].labels):
        assert any(start <= k <= end for k in keyshots), (start, end, keyshots)
    assert keyshot_coverage(keyshots, worlds[seed].labels) == (3, 3)
    assert set(keyshots) <= set(results[seed].keyframes)


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_the_revisit_is_found_and_nothing_else(worlds, results, seed):
    found, false = revisit_hits(results[seed], worlds[seed].labels)
    assert found == len(worlds[seed].labels["revisits"]) == 1
    assert false == 0


@pytest.mark.slow
def test_result_shapes_and_contents(worlds, results):
    result, n = results[1], worlds[1].labels["frames"]
    assert result.frames == n and result.fps == 10.0
    assert result.t_ns.dtype == np.int64 and np.all(np.diff(result.t_ns) > 0)
    assert result.motion.shape == (n, 4) and np.allclose(result.motion[0], [1, 0, 0, 0])
    assert result.motion_flags[0] == "first" and len(result.motion_flags) == n
    assert result.consistency.shape == result.mean_similarity.shape == (n,)
    assert np.all((result.consistency >= 0) & (result.consistency <= 1))
    k, m = len(result.keyframes), len(result.key_model_frames)
    assert result.similarity_matrix.shape == (k, n)
    assert np.allclose(result.similarity_matrix[np.arange(k), list(result.keyframes)], 1.0, atol=1e-3)
    assert result.scene_similarity.shape == (n, m)
    assert np.isnan(result.scene_similarity[0]).all()
    assert result.key_model_frames[0] == 10  # about 1 s in
    assert np.array_equal(result.segment_of()[[s.start for s in result.segments]], np.arange(len(result.segments)))
    assert result.parameters["delta_frames"] == 32 and result.parameters["latency_frames"] > 32


@pytest.mark.slow
def test_streaming_events_match_the_result_within_the_latency(streamed, results):
    pipeline, events, flushed = streamed
    result = results[0]
    everything = [e for _, e in events] + flushed
    assert [e.index for e in everything if e.kind == "keyframe"] == list(result.keyframes)
    assert [e.segment for e in everything if e.kind == "segment"] == list(result.segments)
    assert [e.loop_closure for e in everything if e.kind == "revisit"] == list(result.loop_closures)
    assert all(processed - e.index <= pipeline.latency for processed, e in events)
    # δ + peak window + sharp-key-frame window (0.3 s) + boundary look-ahead (window and floor)
    assert pipeline.latency == 32 + 15 + 3 + 20


@pytest.mark.slow
def test_same_input_same_result(worlds, results):
    again = run_keyshot(worlds[0].euroc, progress=False)
    first = results[0]
    for f in dataclasses.fields(first):
        a, b = getattr(first, f.name), getattr(again, f.name)
        if isinstance(a, np.ndarray):
            assert np.array_equal(a, b, equal_nan=True), f.name
        else:
            assert a == b, f.name


@pytest.mark.slow
def test_the_opencv_warp_matches_the_kornia_layer(worlds):
    gray = [to_working_gray(f.image, (512, 384)) for f in worlds[0].euroc.cam0_frames(100, 102)]
    estimator = MotionEstimator()
    estimator.update(gray[0])
    motion = estimator.update(gray[1])
    assert motion.ok and np.abs(motion.matrix[:, 2]).max() > 1.0  # a real motion
    previous, current = (torch.from_numpy(g.astype(np.float32) / 255)[None, None] for g in gray)
    with torch.no_grad():
        warped, valid = warp_previous(previous, torch.from_numpy(motion.matrix.copy())[None])
        kornia = grid_similarity(current, warped, valid > 0.5, soft=False)[0].numpy()
    opencv = warped_cell_similarity(previous[0, 0].numpy(), current, motion.matrix, (32, 24), 16)
    assert np.abs(opencv - kornia).mean() < 0.01 and np.abs(opencv - kornia).max() < 0.1


# ------------------------------------------------------------------------------------------- bad input
def textured(seed: int, size=(96, 128)) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size, dtype=np.uint8)


def test_zero_frames_give_an_empty_result():
    result = run_keyshot([], progress=False)
    assert result.frames == 0 and result.segments == () and result.keyframes == ()
    assert result.motion.shape == (0, 4) and result.similarity_matrix.shape == (0, 0)
    assert result.scene_similarity.shape == (0, 0) and result.key_model_frames.shape == (0,)


def test_a_single_frame_is_one_segment_and_its_own_keyshot():
    result = run_keyshot([Frame(0, 5, textured(0))], progress=False)
    assert [(s.start, s.end, s.keyshot) for s in result.segments] == [(0, 0, 0)]
    assert result.keyframes == (0,) and result.consistency.tolist() == [1.0]
    assert result.motion_flags == ("first",) and result.loop_closures == ()


def test_a_blank_wall_never_raises_and_is_one_consistent_segment():
    frames = [Frame(k, k * 100_000_000, np.full((96, 128), 128, np.uint8)) for k in range(60)]
    result = run_keyshot(frames, progress=False)
    assert set(result.motion_flags[1:]) == {"blank"} and np.all(result.motion_confidence == 0)
    assert np.allclose(result.consistency, 1.0) and len(result.segments) == 1
    assert result.loop_closures == ()
    # texture, then a blank wall, then texture again: still no error, and the wall is its own segment
    rng = np.random.default_rng(1)
    pattern = textured(2)
    images = [np.roll(pattern, k, 1) for k in range(40)] + [np.full((96, 128), 90, np.uint8)] * 40 + \
             [np.roll(pattern, k, 1) for k in range(40)]
    frames = [Frame(k, k * 100_000_000, np.clip(im + rng.normal(0, 2, im.shape), 0, 255).astype(np.uint8))
              for k, im in enumerate(images)]
    result = run_keyshot(frames, progress=False)
    assert "blank" in result.motion_flags
    starts = [s.start for s in result.segments]
    assert any(abs(s - 40) <= 5 for s in starts) and any(abs(s - 80) <= 5 for s in starts)


def test_bad_frames_raise_typed_errors():
    pipeline = KeyShotPipeline()
    with pytest.raises(ShapeError, match="frame 3"):
        pipeline.process(Frame(3, 0, np.zeros((10, 10), np.float32)))
    with pytest.raises(ShapeError, match="frame 4"):
        pipeline.process(Frame(4, 0, np.zeros((10, 10, 4), np.uint8)))
    pipeline.process(Frame(0, 100, textured(0)))
    with pytest.raises(InputError, match="does not increase"):
        pipeline.process(Frame(1, 100, textured(1)))
    pipeline.finish()
    with pytest.raises(InputError, match="finished"):
        pipeline.process(Frame(2, 200, textured(2)))
    with pytest.raises(InputError, match="delta_s"):
        KeyShotConfig(delta_s=0)


def test_durations_scale_with_the_frame_rate():
    config = KeyShotConfig()
    assert config.delta_frames(10) == 32 and config.delta_frames(20) == 64 and config.delta_frames(30) == 96
    assert np.isclose(config.alpha_at(10), 0.95) and np.isclose(config.alpha_at(20) ** 2, 0.95)
    assert KeyShotPipeline(fps=20).latency == 2 * KeyShotPipeline(fps=10).latency
    assert KeyShotPipeline(config).fps == 10.0 and KeyShotPipeline(KeyShotConfig(fps=25.0)).fps == 25.0
    every_frame = KeyShotConfig(analysis_rate_hz=None)
    assert KeyShotPipeline(every_frame, fps=20).stride == 1
    assert KeyShotPipeline(every_frame, fps=20).parameters()["delta_frames"] == 64
    assert [config.analysis_stride(f) for f in (5, 10, 12, 15, 20, 25, 29.97, 60)] == [1, 1, 1, 2, 2, 3, 3, 6]
    with pytest.raises(InputError, match="analysis_rate_hz"):
        KeyShotConfig(analysis_rate_hz=0)


@pytest.mark.slow
def test_a_faster_source_is_analysed_at_10_fps(worlds, results):
    """The 10 fps world played at 20 fps, a frame without an image between each pair: the frames in between
    are not looked at, and the result is the 10 fps one at doubled frame numbers."""
    frames = []
    for frame in worlds[1].euroc.frames():
        frames += [Frame(2 * frame.index, frame.t_ns, frame.image),
                   Frame(2 * frame.index + 1, frame.t_ns + 50_000_000, None)]
    pipeline = KeyShotPipeline(fps=20.0)
    assert pipeline.stride == 2 and pipeline.analysis_fps == 10.0
    streamed = [e for f in frames for e in pipeline.process(f)] + pipeline.finish()
    slow, fast = results[1], pipeline.result()
    n = len(frames)
    assert fast.frames == n and fast.fps == 20.0 and fast.keyframes == tuple(2 * k for k in slow.keyframes)
    ends = [2 * s.end + 1 for s in slow.segments[:-1]] + [n - 1]
    assert [(s.start, s.end, s.keyshot) for s in fast.segments] == [
        (2 * s.start, end, 2 * s.keyshot) for s, end in zip(slow.segments, ends)]
    assert [(c.frame, c.matched_frame) for c in fast.loop_closures] == [
        (2 * c.frame, 2 * c.matched_frame) for c in slow.loop_closures]
    assert [e.segment for e in streamed if e.kind == "segment"] == list(fast.segments)
    assert [e.index for e in streamed if e.kind == "keyframe"] == list(fast.keyframes)
    np.testing.assert_array_equal(fast.consistency[::2], slow.consistency)
    np.testing.assert_allclose(fast.consistency[1:-1:2], 0.5 * (slow.consistency[:-1] + slow.consistency[1:]))
    assert fast.motion_flags[1::2] == ("skipped",) * (n // 2) and fast.motion_flags[::2] == slow.motion_flags
    np.testing.assert_array_equal(fast.motion[::2], slow.motion)
    np.testing.assert_array_equal(fast.similarity_matrix[:, ::2], slow.similarity_matrix)
    np.testing.assert_array_equal(fast.scene_similarity[::2], slow.scene_similarity)
    assert fast.key_model_frames.tolist() == [2 * f for f in slow.key_model_frames]
    assert np.array_equal(fast.segment_of()[::2], slow.segment_of())
    assert fast.consistency[-1] == slow.consistency[-1]  # the last frame is skipped: it holds the value
    assert fast.similarity_matrix.dtype == slow.similarity_matrix.dtype == np.float32
    assert fast.scene_similarity.dtype == np.float32
    # an odd count ends on an analysed frame; measured ahead, as `keyshot video` runs it
    ahead = KeyShotPipeline(fps=20.0)
    for measured in [ahead.measure(f) for f in frames[:-1]]:
        ahead.process(measured)
        if ahead.frames % 2 == 0:
            assert ahead.last_frame_stats["motion_flag"] == "skipped"
    odd = ahead.result()
    assert odd.frames == n - 1 and odd.segments[-1].end == n - 2 and odd.keyframes == fast.keyframes
    np.testing.assert_array_equal(odd.consistency, fast.consistency[:-1])
    with pytest.raises(ShapeError, match="frame 2"):  # an analysed frame needs its image
        KeyShotPipeline(fps=20.0).process(Frame(2, 0, None))


# ------------------------------------------------------------------------------------------- the selector
@pytest.mark.slow
def test_keyshot_selector_gives_the_pipeline_keyframes(worlds):
    seq = worlds[1]
    frames = list(seq.euroc.cam0_frames(0, 70))
    observations = [FrameObservation(f.index, f.t_ns, (256, 192), np.zeros(0, np.int64), np.zeros((0, 2)),
                                     image=f.image) for f in frames]
    assert "keyshot" in SELECTORS
    selector = make_selector("keyshot", {"max_gap_s": 3.0})
    decisions, stats = run_selector(selector, observations)
    assert selector.latency == KeyShotPipeline().latency
    reference = run_keyshot(frames, KeyShotConfig(max_gap_s=3.0), progress=False)
    chosen = [d.index for d in decisions if d.is_keyframe]
    assert chosen == sorted(set(reference.keyframes) | {0})
    assert {d.reason for d in decisions if d.is_keyframe} <= {"first", "keyframe", "keyshot"}
    assert set(stats[10]) == set(selector.stats_keys)
    with pytest.raises(InputError, match="image"):
        selector.process(dataclasses.replace(observations[0], image=None))
