"""Cuts, blank stretches, fades and blurred frames (issue 17), on edited material with known labels.

The material is :mod:`keyshot_torch.synth.edits`: slow pans over random textures (each texture a place), spliced,
blacked out, faded and blurred. Each case runs the default (adaptive) pipeline and the ``published`` profile,
which has none of these rules, so each test fails without the change it checks.
"""
from __future__ import annotations

import numpy as np
import pytest

from keyshot_torch.errors import InputError, ShapeError
from keyshot_torch.evaluation.selection import boundary_scores, revisit_scores, true_boundaries
from keyshot_torch.keyshot.config import KeyShotConfig
from keyshot_torch.keyshot.pipeline import KeyShotPipeline
from keyshot_torch.keyshot.segment import SegmentParams, segment_consistency
from keyshot_torch.keyshot.transitions import TransitionLabeller, TransitionParams
from keyshot_torch.synth.edits import Piece, assemble, black, covered_lens, fade, motion_blur, pan_frames
from keyshot_torch.types import Frame

FPS = 10.0
SHAPE = (120, 160, 3)


def run(clip, **config):
    pipeline = KeyShotPipeline(KeyShotConfig(fps=FPS, **config))
    for i, image in enumerate(clip.frames):
        pipeline.process(Frame(i, int(i * 1e8), image))
    return pipeline.result()


def boundaries(result) -> list[int]:
    return [s.start for s in result.segments[1:]]


def shot(item: int, seconds: float, seed: int | None = None) -> Piece:
    return Piece(pan_frames(int(seconds * FPS), seed if seed is not None else 100 + item), "shot", item)


def test_cuts_end_segments_there_even_a_short_shot_apart():
    """Two cuts 0.8 s apart (a short shot between two places): both are boundaries, exactly; the consistency
    rule alone keeps boundaries at least a second apart."""
    clip = assemble([shot(0, 6), shot(1, 0.8), shot(2, 6)], FPS)
    result = run(clip)
    assert boundaries(result) == [60, 68]
    assert result.cuts == (60, 68) and [s.cut for s in result.segments] == [False, True, True]
    published = run(clip, profile="published")
    assert not {60, 68} <= set(boundaries(published)) and not published.cuts


def test_black_and_a_covered_lens_are_blank_stretches_without_keyshots():
    clip = assemble([shot(0, 5), Piece(black(12, SHAPE), "blank"), shot(1, 5),
                     Piece(covered_lens(15, SHAPE, seed=3), "blank"), shot(2, 5)], FPS)
    result = run(clip)
    assert result.blank_stretches == ((50, 61), (112, 126))
    assert [s.kind for s in result.segments] == ["view", "blank", "view", "blank", "view"]
    blank_frames = set(range(50, 62)) | set(range(112, 127))
    assert not blank_frames & (set(result.keyframes) | set(result.keyshots))
    assert len(result.keyshots) == 3
    score = boundary_scores(boundaries(result), true_boundaries(clip.labels, "segments"), tolerance=1)
    assert score[2] == 1.0
    published = run(clip, profile="published")
    assert not published.blank_stretches
    assert blank_frames & (set(published.keyframes) | set(published.keyshots))  # black frames chosen


def test_a_fade_belongs_to_the_blank_stretch_not_to_the_view():
    first, second = pan_frames(70, 11), pan_frames(70, 12)
    clip = assemble([Piece(first[:50], "shot", 0), Piece(fade(first[50:60], to_black=True), "fade"),
                     Piece(black(10, SHAPE), "blank"), Piece(fade(second[:10], to_black=False), "fade"),
                     Piece(second[10:], "shot", 1)], FPS)
    assert clip.labels["segments"][1] == {"start": 50, "end": 79, "kind": "transit", "item": None}
    result = run(clip)
    (start, end), = result.blank_stretches
    # the fade's first frames (90 % and 80 % of the picture) may still count as the view, the rest not
    assert 50 <= start <= 53 and 77 <= end <= 79
    assert all(k < start or k > end for k in result.keyframes)
    without_fades = run(clip, fade_s=0.0)
    (start_nf, end_nf), = without_fades.blank_stretches
    assert start_nf >= 55 and end_nf <= 74  # only the near-black fade ends are blank without the fade rule


def test_a_blurred_frame_never_wins_over_a_sharp_one_next_to_it():
    """The consistency peaks at frame 50, where three frames are blurred: the key-frame and key-shot move to the
    sharpest frame within the window; without the window they stay on the blurred peak."""
    n = 100
    consistency = 0.9 - 0.4 * ((np.arange(n) - 50) / 50.0) ** 2
    sharpness = np.full(n, 100.0)
    sharpness[49:52] = [30.0, 20.0, 30.0]
    sharpness[47] = 90.0
    params = dict(boundary_window=10, boundary_depth=0.25, boundary_sigma=0.0, peak_window=15, peak_sigma=0.0,
                  max_gap=None, seed=0)
    segments, keyframes = segment_consistency(consistency, SegmentParams(**params, sharp_window=3,
                                                                         keyshot_sharpness=0.5), sharpness=sharpness)
    assert keyframes == [48] and segments[0].keyshot == 48  # the first of the sharpest within 3 frames
    segments, keyframes = segment_consistency(consistency, SegmentParams(**params), sharpness=sharpness)
    assert keyframes == [50] and segments[0].keyshot == 50


def test_motion_blurred_frames_measure_less_sharp():
    frames = list(pan_frames(40, 21, speed_px=0.5, texture_scale=1.0))
    for k in (20, 21, 22):
        frames[k] = motion_blur(frames[k], 9, 30.0)
    result = run(assemble([Piece(tuple(frames), "shot", 0)], FPS))
    assert max(result.sharpness[20:23]) < 0.7 * min(result.sharpness[list(range(10, 18)) + list(range(25, 33))])


def test_a_return_after_a_cut_and_a_blank_stretch_is_a_revisit():
    place_a = pan_frames(100, 31, speed_px=0.3)
    clip = assemble([Piece(place_a, "shot", 0), shot(1, 10), Piece(black(10, SHAPE), "blank"),
                     shot(2, 8), Piece(place_a[::-1], "shot", 0)], FPS)  # the way back over place A
    assert clip.labels["revisits"][0]["start"] == 290
    result = run(clip)
    precision, recall = revisit_scores(result.loop_closures, clip.labels)
    assert (precision, recall) == (1.0, 1.0)
    assert result.cuts and result.blank_stretches


def test_the_labeller_rejects_bad_input():
    with pytest.raises(InputError, match="blank_contrast"):
        TransitionParams(blank_contrast=1.5)
    labeller = TransitionLabeller(TransitionParams(blank_contrast=0.03, fade=3, cut_similarity=0.5))
    with pytest.raises(ShapeError, match="finite"):
        labeller.push(float("nan"), 1.0)
    labeller.finish()
    with pytest.raises(InputError, match="finished"):
        labeller.push(0.1, 1.0)
    with pytest.raises(InputError, match="profile"):
        KeyShotConfig(profile="fast")
    with pytest.raises(InputError, match="item"):
        Piece(black(2, SHAPE), "shot")
    with pytest.raises(ShapeError, match="uint8"):
        Piece((np.zeros(SHAPE, np.float32),), "blank")


def test_a_single_shaky_frame_inside_a_view_is_no_cut():
    """One badly registered frame (its similarity collapses, its coarse look does not) stays inside the view."""
    frames = list(pan_frames(80, 41))
    frames[40] = motion_blur(np.roll(frames[40], 7, axis=1), 5)
    result = run(assemble([Piece(tuple(frames), "shot", 0)], FPS))
    assert not result.cuts and len(result.segments) == 1
