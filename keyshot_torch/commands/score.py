"""``keyshot score RUN_DIR LABELS``: the key-shot run against the labels, beside the baselines, as a table.

Rows: the key-shot method (the run), PySceneDetect's AdaptiveDetector and ContentDetector (default
parameters, on the run's input), and uniform sampling with the same number of key-frames as the run
(``K`` equal segments, so ``K - 1`` evenly spaced boundaries) and with the same number of segments.
Columns: boundary precision / recall / F1 within ``tolerance`` frames for each labelled-boundary rule of
:mod:`keyshot_torch.evaluation.selection` (``views``: where the rendered view changes from one item to the
next, the rule the method is judged by; ``items``: the script's boundaries where the item in focus changes;
``segments``: every labelled segment start, approach -> orbit included), revisit precision /
recall (only the key-shot method detects revisits) and the key-frame count (for PySceneDetect, one per scene).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..evaluation.selection import (
    BOUNDARY_TOLERANCE,
    boundaries_of_segments,
    boundary_scores,
    keyshot_coverage,
    revisit_scores,
    rules_of,
    true_boundaries,
    uniform_boundaries,
)
from ..keyshot.run_io import KeyShotRun, read_keyshot_run
from ..sources.labels import read_labels


@dataclass(frozen=True)
class ScoreRow:
    """One method on one sequence. ``boundaries``: rule -> (precision, recall, f1); ``revisits``:
    (precision, recall) or None for a method without revisit detection."""

    method: str
    boundaries: dict[str, tuple[float, float, float]]
    revisits: tuple[float, float] | None
    keyframes: int
    predicted_boundaries: int


def _row(method: str, predicted: list[int], labels: dict, tolerance: int, keyframes: int,
         revisits: tuple[float, float] | None = None) -> ScoreRow:
    scores = {rule: boundary_scores(predicted, true_boundaries(labels, rule), tolerance) for rule in rules_of(labels)}
    return ScoreRow(method, scores, revisits, keyframes, len(predicted))


def score_run(run: KeyShotRun, labels: dict, tolerance: int = BOUNDARY_TOLERANCE, baselines: bool = True
              ) -> list[ScoreRow]:
    """Score ``run`` and (with ``baselines``) the baselines on its input against ``labels``."""
    result = run.result
    if labels["frames"] != result.frames:
        raise InputError(f"the labels describe {labels['frames']} frames but the run has {result.frames}: "
                         "are they of the same sequence?")
    ours = boundaries_of_segments(s.start for s in result.segments)
    rows = [_row("key-shot (ours)", ours, labels, tolerance, len(result.keyframes),
                 revisit_scores(result.loop_closures, labels))]
    if baselines:
        from ..evaluation.scenedetect_baseline import scenedetect_runs

        if not Path(run.input_path).exists():
            raise InputError(f"{run.input_path}: the run's input is gone, so the PySceneDetect baselines cannot "
                             "run on it (score without baselines)")
        for name, (boundaries, frames) in scenedetect_runs(run.input_path).items():
            if frames != result.frames:
                raise InputError(f"{run.input_path}: PySceneDetect read {frames} frames, the run has "
                                 f"{result.frames}")
            rows.append(_row(f"PySceneDetect {name}", boundaries, labels, tolerance, len(boundaries) + 1))
    keyframes = max(len(result.keyframes), 1)
    rows.append(_row(f"uniform ({keyframes} key-frames)", uniform_boundaries(result.frames, keyframes), labels,
                     tolerance, keyframes))
    segments = max(len(result.segments), 1)
    rows.append(_row(f"uniform ({segments} segments)", uniform_boundaries(result.frames, segments), labels,
                     tolerance, segments))
    return rows


def mean_rows(tables: list[list[ScoreRow]]) -> list[ScoreRow]:
    """Per-method means over several sequences' tables (methods matched by position; uniform rows whose
    counts differ between sequences are named ``uniform (same key-frames)`` / ``(same segments)``)."""
    if not tables:
        return []
    rules = [rule for rule in tables[0][0].boundaries if all(rule in t[0].boundaries for t in tables)]
    means = []
    for rows in zip(*tables):
        method = rows[0].method
        if any(r.method != method for r in rows):
            method = "uniform (same key-frames)" if "key-frames" in method else "uniform (same segments)"
        boundaries = {rule: tuple(float(np.mean([r.boundaries[rule][k] for r in rows])) for k in range(3))
                      for rule in rules}
        revisits = (None if rows[0].revisits is None else
                    tuple(float(np.mean([r.revisits[k] for r in rows])) for k in range(2)))
        means.append(ScoreRow(method, boundaries, revisits, round(float(np.mean([r.keyframes for r in rows]))),
                              round(float(np.mean([r.predicted_boundaries for r in rows])))))
    return means


def format_table(rows: list[ScoreRow], tolerance: int) -> str:
    """The rows as a fixed-width text table."""
    rules = list(rows[0].boundaries) if rows else []
    header = ["method", *(f"{rule} {m}" for rule in rules for m in ("P", "R", "F1")), "revisit P", "revisit R",
              "boundaries", "key-frames"]
    lines = [header]
    for row in rows:
        cells = [row.method, *(f"{v:.3f}" for rule in rules for v in row.boundaries[rule])]
        cells += [f"{v:.3f}" for v in row.revisits] if row.revisits is not None else ["-", "-"]
        cells += [str(row.predicted_boundaries), str(row.keyframes)]
        lines.append(cells)
    widths = [max(len(line[c]) for line in lines) for c in range(len(header))]
    text = ["  ".join(cell.ljust(w) if c == 0 else cell.rjust(w) for c, (cell, w) in enumerate(zip(line, widths)))
            for line in lines]
    text.insert(1, "-" * len(text[0]))
    return "\n".join(text) + f"\n(boundary tolerance {tolerance} frames, one-to-one matching)\n"


def _coverage_line(run: KeyShotRun, labels: dict) -> str:
    covered, stretches = keyshot_coverage(run.result.keyshots, labels)
    return f"item stretches with a key-shot of ours: {covered} of {stretches}"


def _footer(labels: dict, baselines: bool, run: KeyShotRun | None = None) -> str:
    counts = ", ".join(f"{rule}: {len(true_boundaries(labels, rule))}" for rule in rules_of(labels))
    lines = [f"labelled boundaries: {counts}; labelled revisits: {len(labels.get('revisits', []))}"]
    if run is not None:
        lines.append(_coverage_line(run, labels))
    if baselines:
        from ..evaluation.scenedetect_baseline import describe_detector

        lines.append(f"PySceneDetect defaults: {describe_detector('adaptive')}; {describe_detector('content')}")
    return "\n".join(lines) + "\n"


def score_command(run_dir: str | Path, labels_path: str | Path, tolerance: int = BOUNDARY_TOLERANCE,
                  baselines: bool = True) -> str:
    """The ``keyshot score`` table of one run folder against its ``labels.json``."""
    run = read_keyshot_run(run_dir)
    labels = read_labels(labels_path)
    rows = score_run(run, labels, tolerance, baselines)
    return f"{run_dir}\n" + format_table(rows, tolerance) + _footer(labels, baselines, run)


def score_many_command(pairs: list[tuple[str | Path, str | Path]], tolerance: int = BOUNDARY_TOLERANCE,
                       baselines: bool = True) -> str:
    """One table per ``(run_dir, labels_path)`` pair and a table of the means over all of them."""
    parts, tables = [], []
    for run_dir, labels_path in pairs:
        labels = read_labels(labels_path)
        run = read_keyshot_run(run_dir)
        rows = score_run(run, labels, tolerance, baselines)
        tables.append(rows)
        parts.append(f"{run_dir}\n" + format_table(rows, tolerance) + _coverage_line(run, labels) + "\n")
    if len(tables) > 1:
        parts.append(f"mean over {len(tables)} sequences\n" + format_table(mean_rows(tables), tolerance))
    return "\n".join(parts)
