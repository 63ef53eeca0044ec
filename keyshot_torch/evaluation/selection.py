"""Scores of a frame selection against labels: boundaries, revisits, key-frames with a frame tolerance.

Choices:

* Matching is one-to-one and optimal (Hungarian, ``scipy.optimize.linear_sum_assignment``): among all
  pairings of predicted and true frames closer than or exactly ``tolerance`` frames, the one with the most
  pairs, and among those the least total distance. A greedy nearest-first matching can pair fewer.
* Empty sets: precision is 1 when nothing is predicted (no false claim), recall is 1 when there is nothing
  to find; F1 is their harmonic mean (0 when both are 0). So an empty prediction against empty truth
  scores 1, 1, 1.
* Boundaries are segment start frames, frame 0 excluded. ``true_boundaries(rule="segments")`` takes every
  labelled segment start; ``rule="items"`` only those where the item in focus changes (a transit, or any
  segment without an item, counts as item None). ``rule="views"`` moves each ``items`` boundary to where the
  rendered view changes (needs the per-frame ``item_in_view`` of ``keyshot synth``): the script's boundaries
  are where the walk starts and ends, but the camera turns away from the item (and towards the next one)
  within the transit's first (last) 1.5 s, so the view leaves the item 5-10 frames after the labelled
  boundary and reaches the next one as many frames before its boundary. A boundary out of an item moves to
  the first frame at or after it whose ``item_in_view`` is no longer that item; a boundary into an item moves
  back to the first frame of the run of ``item_in_view == item`` that reaches it. These are the changes an
  appearance method can see, and the rule the key-shot scores are quoted with.
* Revisits: see :func:`revisit_scores`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Literal, Sequence

import numpy as np

from ..errors import InputError

BOUNDARY_RULES = ("views", "items", "segments")
BOUNDARY_TOLERANCE = 5
"""Frames a predicted segment boundary may be from a true one (the default of every boundary score)."""


@dataclass(frozen=True)
class MatchScore:
    """Precision, recall and F1 of a tolerance matching, with the matched ``(predicted, true)`` pairs."""

    precision: float
    recall: float
    f1: float
    pairs: tuple[tuple[int, int], ...]
    predicted: int
    true: int


def _frames(values: Iterable[int], name: str) -> np.ndarray:
    array = np.asarray(sorted(set(int(v) for v in values)), dtype=np.int64)
    if array.size and array[0] < 0:
        raise InputError(f"{name}: frame indices must be >= 0, got {int(array[0])}")
    return array


def precision_recall_f1(matched: float, predicted: float, true: float) -> tuple[float, float, float]:
    """``(precision, recall, f1)`` of ``matched`` hits among ``predicted`` claims and ``true`` targets, with the
    empty-set rules of the module docstring (precision 1 without claims, recall 1 without targets, F1 0 when both
    are 0)."""
    precision = matched / predicted if predicted else 1.0
    recall = matched / true if true else 1.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return precision, recall, f1


def keyframe_tolerance_match(predicted: Iterable[int], true: Iterable[int], tolerance: int) -> MatchScore:
    """Optimal one-to-one matching of predicted to true frames within ``tolerance`` frames (inclusive).

    Duplicated frames count once. See the module docstring for the matching rule and empty sets.
    """
    from scipy.optimize import linear_sum_assignment  # here: the CLI reads this module's defaults at start-up

    if tolerance < 0:
        raise InputError(f"tolerance: expected a number of frames >= 0, got {tolerance}")
    pred = _frames(predicted, "predicted")
    truth = _frames(true, "true")
    pairs: list[tuple[int, int]] = []
    if pred.size and truth.size:
        distance = np.abs(pred[:, None] - truth[None, :]).astype(float)
        allowed = distance <= tolerance
        # A forbidden pair costs more than any set of allowed pairs, so the assignment first maximises the
        # number of allowed pairs and then minimises their total distance.
        forbidden_cost = (tolerance + 1.0) * (min(pred.size, truth.size) + 1)
        rows, cols = linear_sum_assignment(np.where(allowed, distance, forbidden_cost))
        pairs = sorted((int(pred[r]), int(truth[c])) for r, c in zip(rows, cols) if allowed[r, c])
    precision, recall, f1 = precision_recall_f1(len(pairs), pred.size, truth.size)
    return MatchScore(precision, recall, f1, tuple(pairs), int(pred.size), int(truth.size))


def boundary_scores(predicted_boundaries: Iterable[int], true_boundaries: Iterable[int],
                    tolerance: int = BOUNDARY_TOLERANCE) -> tuple[float, float, float]:
    """``(precision, recall, f1)`` of segment boundaries (start frames; frame 0 is ignored on both sides)."""
    score = keyframe_tolerance_match((b for b in predicted_boundaries if b != 0),
                                     (b for b in true_boundaries if b != 0), tolerance)
    return score.precision, score.recall, score.f1


# ----------------------------------------------------------------------------------------- labels

def _item_in_focus(segment: dict):
    return None if segment.get("kind") == "transit" else segment.get("item")


def true_boundaries(labels: dict, rule: Literal["views", "items", "segments"] = "segments") -> list[int]:
    """The labelled boundaries (segment start frames except 0) under ``rule`` (see the module docstring)."""
    if rule not in BOUNDARY_RULES:
        raise InputError(f"rule: expected one of {', '.join(BOUNDARY_RULES)}, got {rule!r}")
    segments = labels["segments"]
    if rule == "segments":
        return [s["start"] for s in segments[1:]]
    pairs = [(prev, s) for prev, s in zip(segments, segments[1:]) if _item_in_focus(prev) != _item_in_focus(s)]
    if rule == "items":
        return [s["start"] for _, s in pairs]
    if "views" not in rules_of(labels):
        raise InputError("rule 'views' needs the labels' per-frame 'item_in_view' (written by keyshot synth)")
    return [_view_change(labels["item_in_view"], prev, s) for prev, s in pairs]


def rules_of(labels: dict) -> tuple[str, ...]:
    """The boundary rules ``labels`` supports: ``views`` needs the per-frame ``item_in_view``."""
    return BOUNDARY_RULES if len(labels.get("item_in_view", ())) == labels["frames"] else BOUNDARY_RULES[1:]


def _view_change(item_in_view: Sequence, before: dict, segment: dict) -> int:
    """The ``views`` rule for the boundary at ``segment["start"]`` (module docstring)."""
    frame, entering, leaving = segment["start"], _item_in_focus(segment), _item_in_focus(before)
    if entering is not None and item_in_view[frame] == entering:
        while frame > before["start"] and item_in_view[frame - 1] == entering:
            frame -= 1
    elif leaving is not None:
        while frame <= segment["end"] and item_in_view[frame] == leaving:
            frame += 1
    return frame


def item_stretches(labels: dict) -> list[tuple[int, int, int]]:
    """``(start, end, item)`` of every run of consecutive labelled segments of one item (approach + orbit; a
    revisit), transits excluded."""
    runs: list[list[int]] = []
    previous = None
    for segment in labels["segments"]:
        item = _item_in_focus(segment)
        if item is not None and item == previous:
            runs[-1][1] = segment["end"]
        elif item is not None:
            runs.append([segment["start"], segment["end"], item])
        previous = item
    return [tuple(r) for r in runs]


def keyshot_coverage(keyshots: Iterable[int], labels: dict) -> tuple[int, int]:
    """``(item stretches with a key-shot inside, item stretches)``."""
    keyshots = sorted(int(k) for k in keyshots)
    stretches = item_stretches(labels)
    covered = sum(any(start <= k <= end for k in keyshots) for start, end, _ in stretches)
    return covered, len(stretches)


def boundaries_of_segments(starts: Iterable[int]) -> list[int]:
    """Segment start frames without frame 0."""
    return sorted(int(s) for s in starts if int(s) != 0)


def uniform_boundaries(frames: int, segments: int) -> list[int]:
    """Boundaries of ``segments`` equal segments of ``frames`` frames: ``round(i * frames / segments)``."""
    if segments <= 1 or frames <= 1:
        return []
    return sorted(set(int(round(i * frames / segments)) for i in range(1, segments)))


# ----------------------------------------------------------------------------------------- revisits

def _item_at(labels: dict) -> np.ndarray:
    items = np.full(labels["frames"], None, dtype=object)
    for s in labels["segments"]:
        items[s["start"]:s["end"] + 1] = _item_in_focus(s)
    return items


def revisit_scores(loop_closures: Sequence, labels: dict, merge_gap: int = 10) -> tuple[float, float]:
    """``(precision, recall)`` of loop closures (objects with ``frame`` and ``matched_frame``).

    A closure is correct when its ``frame`` lies inside a labelled revisit ``[start, end]`` and its
    ``matched_frame`` lies, before that revisit's start, in a segment of the same item. Recall: the share of
    labelled revisits with at least one correct closure. Precision, after de-duplication: all correct
    closures of one revisit count as one; the wrong closures are grouped into runs (sorted by frame, a new
    run where the gap to the previous wrong closure exceeds ``merge_gap`` frames), one false detection per
    run. Precision is 1 without closures, recall is 1 without labelled revisits.
    """
    revisits = labels.get("revisits", [])
    items = _item_at(labels)
    found: set[int] = set()
    wrong_frames: list[int] = []
    for closure in loop_closures:
        frame, matched = int(closure.frame), int(closure.matched_frame)
        hit = None
        for r, revisit in enumerate(revisits):
            if (revisit["start"] <= frame <= revisit["end"] and 0 <= matched < revisit["start"]
                    and items[matched] is not None and items[matched] == revisit["item"]):
                hit = r
                break
        if hit is None:
            wrong_frames.append(frame)
        else:
            found.add(hit)
    false_runs = 0
    previous = None
    for frame in sorted(wrong_frames):
        if previous is None or frame - previous > merge_gap:
            false_runs += 1
        previous = frame
    precision, recall, _ = precision_recall_f1(len(found), len(found) + false_runs, len(revisits))
    return precision, recall
