"""Scoring of a key-shot selection: tolerance matching, boundaries, revisits, baselines, `keyshot score`."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from keyshot_torch.commands.score import score_command, score_many_command, score_run
from keyshot_torch.errors import FormatError, InputError
from keyshot_torch.evaluation.selection import (
    boundary_scores,
    item_stretches,
    keyframe_tolerance_match,
    keyshot_coverage,
    precision_recall_f1,
    revisit_scores,
    rules_of,
    true_boundaries,
    uniform_boundaries,
)
from keyshot_torch.keyshot.result import KeyShotResult, LoopClosure, Segment
from keyshot_torch.keyshot.run_io import read_keyshot_run, write_keyshot_run
from keyshot_torch.sources.labels import read_labels

LABELS = {
    "frames": 100, "fps": 10.0,
    "segments": [
        {"start": 0, "end": 19, "kind": "approach", "item": 0},
        {"start": 20, "end": 39, "kind": "orbit", "item": 0},
        {"start": 40, "end": 54, "kind": "transit", "item": None},
        {"start": 55, "end": 74, "kind": "orbit", "item": 1},
        {"start": 75, "end": 84, "kind": "transit", "item": None},
        {"start": 85, "end": 99, "kind": "revisit", "item": 0},
    ],
    "revisits": [{"start": 85, "end": 99, "item": 0, "first_seen": [0, 19]}],
}


# ----------------------------------------------------------------------------------------- matching

def test_tolerance_is_inclusive():
    assert keyframe_tolerance_match([15], [10], 5).f1 == 1.0
    score = keyframe_tolerance_match([16], [10], 5)
    assert (score.precision, score.recall, score.f1) == (0.0, 0.0, 0.0)
    assert keyframe_tolerance_match([10], [10], 0).f1 == 1.0
    assert keyframe_tolerance_match([11], [10], 0).f1 == 0.0


def test_matching_is_one_to_one():
    # Two predictions near one true boundary: only one may match it.
    score = keyframe_tolerance_match([9, 11], [10], 5)
    assert score.pairs in (((9, 10),), ((11, 10),))
    assert (score.precision, score.recall) == (0.5, 1.0)
    assert score.f1 == pytest.approx(2 / 3)
    # One prediction between two true boundaries matches only one of them.
    score = keyframe_tolerance_match([10], [8, 12], 5)
    assert (score.precision, score.recall) == (1.0, 0.5)


def test_matching_maximises_pairs_where_greedy_would_not():
    # Greedy nearest-first pairs 2<->3 (distance 1) and then cannot pair 4 or 0: one pair. The optimum is two.
    score = keyframe_tolerance_match([2, 4], [0, 3], 2)
    assert score.pairs == ((2, 0), (4, 3))
    assert score.f1 == 1.0


def test_matching_prefers_least_distance_among_maximal():
    score = keyframe_tolerance_match([10, 20], [11, 21], 5)
    assert score.pairs == ((10, 11), (20, 21))


def test_empty_sets_and_duplicates():
    assert keyframe_tolerance_match([], [], 5).f1 == 1.0
    none_found = keyframe_tolerance_match([], [10], 5)
    assert (none_found.precision, none_found.recall, none_found.f1) == (1.0, 0.0, 0.0)
    spurious = keyframe_tolerance_match([10], [], 5)
    assert (spurious.precision, spurious.recall, spurious.f1) == (0.0, 1.0, 0.0)
    assert keyframe_tolerance_match([10, 10], [10], 5).predicted == 1


def test_bad_tolerance_and_frames():
    with pytest.raises(InputError, match="tolerance"):
        keyframe_tolerance_match([1], [1], -1)
    with pytest.raises(InputError, match="predicted"):
        keyframe_tolerance_match([-3], [1], 2)


def test_boundary_scores_ignore_frame_zero():
    precision, recall, f1 = boundary_scores([0, 20, 57, 90], [20, 55], tolerance=5)
    assert (precision, recall) == (pytest.approx(2 / 3), 1.0)
    assert f1 == pytest.approx(0.8)


# ----------------------------------------------------------------------------------------- labels

def test_true_boundaries_rules():
    assert true_boundaries(LABELS, "segments") == [20, 40, 55, 75, 85]
    # approach -> orbit of the same item is not an appearance boundary.
    assert true_boundaries(LABELS, "items") == [40, 55, 75, 85]
    with pytest.raises(InputError, match="rule"):
        true_boundaries(LABELS, "kinds")


def test_views_rule_moves_boundaries_to_the_view_changes():
    # Item 0 leaves the view 6 frames into the first transit, item 1 appears 4 frames before its orbit, item 1
    # leaves at once (frame 75) and item 0 appears 3 frames before its revisit.
    in_view = [0] * 46 + [None] * 5 + [1] * 24 + [None] * 7 + [0] * 18
    labels = dict(LABELS, item_in_view=in_view)
    assert true_boundaries(labels, "views") == [46, 51, 75, 82]
    assert rules_of(labels) == ("views", "items", "segments")
    assert rules_of(LABELS) == ("items", "segments")
    with pytest.raises(InputError, match="item_in_view"):
        true_boundaries(LABELS, "views")


def test_item_stretches_and_keyshot_coverage():
    assert item_stretches(LABELS) == [(0, 39, 0), (55, 74, 1), (85, 99, 0)]
    assert keyshot_coverage([10, 47, 90], LABELS) == (2, 3)
    assert keyshot_coverage([], LABELS) == (0, 3)


def test_load_labels_checks_coverage(tmp_path):
    path = tmp_path / "labels.json"
    path.write_text(json.dumps(LABELS))
    assert read_labels(path)["frames"] == 100
    broken = dict(LABELS, segments=LABELS["segments"][:-1])
    path.write_text(json.dumps(broken))
    with pytest.raises(FormatError, match=r"cover frames 0\.\.84, expected 0\.\.99"):
        read_labels(path)
    path.write_text("{not json")
    with pytest.raises(FormatError, match="not valid JSON"):
        read_labels(path)
    with pytest.raises(InputError, match="not found"):
        read_labels(tmp_path / "absent.json")


def test_uniform_boundaries():
    assert uniform_boundaries(100, 4) == [25, 50, 75]
    assert uniform_boundaries(10, 3) == [3, 7]
    assert uniform_boundaries(100, 1) == []


# ----------------------------------------------------------------------------------------- revisits

def test_revisit_correct_closure():
    assert revisit_scores([LoopClosure(90, 10, 0.9)], LABELS) == (1.0, 1.0)
    # matched frame in the orbit of the same item (not only the first_seen span) is correct too.
    assert revisit_scores([LoopClosure(90, 30, 0.9)], LABELS) == (1.0, 1.0)


def test_revisit_duplicates_count_once():
    closures = [LoopClosure(f, 10, 0.9) for f in range(86, 96)]
    assert revisit_scores(closures, LABELS) == (1.0, 1.0)


def test_revisit_wrong_item_wrong_time_and_runs():
    # matched frame shows item 1, not item 0.
    assert revisit_scores([LoopClosure(90, 60, 0.9)], LABELS) == (0.0, 0.0)
    # closure outside any revisit: false; transit frame matched: false.
    assert revisit_scores([LoopClosure(60, 10, 0.9)], LABELS) == (0.0, 0.0)
    assert revisit_scores([LoopClosure(90, 45, 0.9)], LABELS) == (0.0, 0.0)
    # one correct plus two runs of false closures (frames 60-62 and 80): precision 1/3.
    closures = [LoopClosure(90, 10, 0.9), LoopClosure(60, 5, 0.8), LoopClosure(62, 5, 0.8),
                LoopClosure(80, 5, 0.8)]
    precision, recall = revisit_scores(closures, LABELS, merge_gap=5)
    assert (precision, recall) == (pytest.approx(1 / 3), 1.0)


def test_revisit_empty():
    assert revisit_scores([], LABELS) == (1.0, 0.0)
    assert revisit_scores([], dict(LABELS, revisits=[])) == (1.0, 1.0)


# ----------------------------------------------------------------------------------------- PySceneDetect

def _two_cut_video(path, frames=60, cuts=(20, 40), size=(96, 64)):
    rng = np.random.default_rng(0)
    scenes = [rng.integers(0, 256, (size[1] // 8, size[0] // 8, 3), dtype=np.uint8) for _ in range(len(cuts) + 1)]
    scenes = [cv2.resize(s, size, interpolation=cv2.INTER_NEAREST) for s in scenes]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, size)
    assert writer.isOpened()
    for i in range(frames):
        scene = int(np.searchsorted(cuts, i, side="right"))
        noise = rng.integers(-3, 4, scenes[scene].shape)
        writer.write(np.clip(scenes[scene].astype(int) + noise, 0, 255).astype(np.uint8))
    writer.release()
    return path


@pytest.mark.parametrize("detector", ["adaptive", "content"])
def test_scenedetect_finds_two_hard_cuts(tmp_path, detector):
    pytest.importorskip("scenedetect", reason="PySceneDetect (dev dependency) is not installed")
    from keyshot_torch.evaluation.scenedetect_baseline import scenedetect_boundaries

    boundaries, frames = scenedetect_boundaries(_two_cut_video(tmp_path / "cuts.avi"), detector)
    assert frames == 60
    assert boundaries == [20, 40]


def test_scenedetect_on_image_folder(tmp_path):
    pytest.importorskip("scenedetect", reason="PySceneDetect (dev dependency) is not installed")
    from keyshot_torch.evaluation.scenedetect_baseline import scenedetect_runs

    video = _two_cut_video(tmp_path / "cuts.avi", frames=50, cuts=(25,))
    folder = tmp_path / "images"
    folder.mkdir()
    capture = cv2.VideoCapture(str(video))
    i = 0
    while True:
        ok, bgr = capture.read()
        if not ok:
            break
        cv2.imwrite(str(folder / f"frame_{i:04d}.png"), bgr)
        i += 1
    capture.release()
    runs = scenedetect_runs(folder)
    assert runs["adaptive"] == ([25], 50)
    assert runs["content"] == ([25], 50)


def test_scenedetect_bad_detector_and_path(tmp_path):
    pytest.importorskip("scenedetect", reason="PySceneDetect (dev dependency) is not installed")
    from keyshot_torch.evaluation.scenedetect_baseline import describe_detector, scenedetect_boundaries

    with pytest.raises(InputError, match="detector"):
        scenedetect_boundaries(tmp_path, "histogramm")
    with pytest.raises(InputError, match="no such file"):
        scenedetect_boundaries(tmp_path / "absent.mp4")
    assert "min_scene_len=15" in describe_detector("adaptive")


def test_scenedetect_missing_package_is_a_clear_error(monkeypatch):
    import builtins

    from keyshot_torch.evaluation import scenedetect_baseline

    real_import = builtins.__import__

    def no_scenedetect(name, *args, **kwargs):
        if name == "scenedetect" or name.startswith("scenedetect."):
            raise ImportError("No module named 'scenedetect'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_scenedetect)
    with pytest.raises(InputError, match="baselines need the 'scenedetect' package"):
        scenedetect_baseline.scenedetect_boundaries("video.mp4")


# ----------------------------------------------------------------------------------------- keyshot score

def _run_result(segment_starts, keyframes, closures, frames=100) -> KeyShotResult:
    ends = [s - 1 for s in segment_starts[1:]] + [frames - 1]
    segments = tuple(Segment(s, e, (s + e) // 2) for s, e in zip(segment_starts, ends))
    return KeyShotResult(
        fps=10.0, t_ns=np.arange(frames, dtype=np.int64) * 100_000_000, motion=np.tile([1.0, 0, 0, 0], (frames, 1)),
        motion_confidence=np.ones(frames), motion_flags=(None,) * frames, mean_similarity=np.ones(frames),
        consistency=np.ones(frames), segments=segments, keyframes=tuple(keyframes), loop_closures=tuple(closures),
        similarity_matrix=np.ones((len(keyframes), frames)), scene_similarity=np.ones((frames, 1)),
        key_model_frames=np.array([10]))


def test_score_table_known_answers(tmp_path):
    labels_path = tmp_path / "labels.json"
    labels_path.write_text(json.dumps(LABELS))
    result = _run_result([0, 22, 41, 56, 76, 86], keyframes=[10, 30, 47, 65, 80, 92],
                         closures=[LoopClosure(90, 12, 0.9)])
    write_keyshot_run(result, tmp_path / "run", input_path=tmp_path / "absent_input")
    rows = score_run(read_keyshot_run(tmp_path / "run"), read_labels(labels_path), baselines=False)
    ours = rows[0]
    assert ours.boundaries["segments"] == (1.0, 1.0, 1.0)
    # 22 has no item boundary within 5 frames under the "items" rule.
    assert ours.boundaries["items"] == pytest.approx((0.8, 1.0, 8 / 9))
    assert ours.revisits == (1.0, 1.0)
    assert [r.method for r in rows] == ["key-shot (ours)", "uniform (6 key-frames)", "uniform (6 segments)"]
    # uniform, 6 segments over 100 frames: 17, 33, 50, 67, 83; within 5 of a label: 17~20, 50~55, 83~85.
    assert rows[2].boundaries["segments"][:2] == pytest.approx((3 / 5, 3 / 5))
    text = score_command(tmp_path / "run", labels_path, baselines=False)
    assert "key-shot (ours)" in text and "1.000" in text and "tolerance 5 frames" in text
    many = score_many_command([(tmp_path / "run", labels_path)] * 2, baselines=False)
    assert "mean over 2 sequences" in many


def test_score_rejects_labels_of_another_sequence(tmp_path):
    labels_path = tmp_path / "labels.json"
    labels_path.write_text(json.dumps(LABELS))
    write_keyshot_run(_run_result([0], [5], [], frames=50), tmp_path / "run", input_path=tmp_path)
    with pytest.raises(InputError, match="describe 100 frames but the run has 50"):
        score_command(tmp_path / "run", labels_path, baselines=False)


def test_score_with_baselines_needs_the_input(tmp_path):
    pytest.importorskip("scenedetect", reason="PySceneDetect (dev dependency) is not installed")
    labels_path = tmp_path / "labels.json"
    labels_path.write_text(json.dumps(LABELS))
    write_keyshot_run(_run_result([0], [5], []), tmp_path / "run", input_path=tmp_path / "gone.mp4")
    with pytest.raises(InputError, match="input is gone"):
        score_command(tmp_path / "run", labels_path)


def test_score_with_baselines_on_a_video(tmp_path):
    pytest.importorskip("scenedetect", reason="PySceneDetect (dev dependency) is not installed")
    video = _two_cut_video(tmp_path / "cuts.avi", frames=60, cuts=(20, 40))
    labels = {"frames": 60, "fps": 10.0, "revisits": [],
              "segments": [{"start": 0, "end": 19, "kind": "orbit", "item": 0},
                           {"start": 20, "end": 39, "kind": "orbit", "item": 1},
                           {"start": 40, "end": 59, "kind": "orbit", "item": 2}]}
    labels_path = tmp_path / "labels.json"
    labels_path.write_text(json.dumps(labels))
    write_keyshot_run(_run_result([0, 30], [10, 45], [], frames=60), tmp_path / "run", input_path=video)
    rows = score_run(read_keyshot_run(tmp_path / "run"), labels)
    by_method = {r.method: r for r in rows}
    assert by_method["PySceneDetect adaptive"].boundaries["segments"] == (1.0, 1.0, 1.0)
    assert by_method["PySceneDetect content"].keyframes == 3
    assert by_method["key-shot (ours)"].boundaries["segments"] == (0.0, 0.0, 0.0)
    assert by_method["key-shot (ours)"].revisits == (1.0, 1.0)


def test_precision_recall_f1_and_its_empty_sets():
    assert precision_recall_f1(3, 4, 6) == pytest.approx((0.75, 0.5, 0.6))
    assert precision_recall_f1(0, 0, 0) == (1.0, 1.0, 1.0)  # nothing claimed, nothing to find
    assert precision_recall_f1(0, 0, 5) == (1.0, 0.0, 0.0)
    assert precision_recall_f1(0, 5, 0) == (0.0, 1.0, 0.0)
    assert precision_recall_f1(0, 2, 2) == (0.0, 0.0, 0.0)
    assert precision_recall_f1(2.0, 2.0, 4.0) == pytest.approx((1.0, 0.5, 2 / 3))  # counts as floats (training)
