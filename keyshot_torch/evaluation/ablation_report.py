"""The ablation's outputs: ``results.csv`` (one tidy row per cell), ``results.md`` (tables) and plots, and
apart from them the wall-clock timings, ``timing.csv`` (a row per cell) and ``timing.md`` (tables), so that the
results files of two identical runs are byte-identical.

Aggregation rules:

* A table cell is the mean over the seeds of the finished (``status == "ok"``) cells that have the value; ``-``
  when there is none, and a ``*`` when some seeds are missing (failed cells); the missing values are counted
  below the table.
* Key-shot boundaries are judged by the ``views`` rule of :mod:`.selection` (where the rendered view leaves one
  item and reaches the next); a cell whose labels lack the per-frame ``item_in_view`` that rule needs falls back
  to ``items`` (where the item in focus changes). The per-sequence table and the F1 plot show that headline
  score; the scores table shows every rule.
* The change against the baseline (ORB-SLAM3's rules, the variant with selector ``orbslam3``, unless the config
  names another) is taken per mode over the cells both finished (same sequence, seed and mode), as the change of
  the mean: ``100 * (mean(variant) / mean(baseline) - 1)`` percent (a ratio of means, so a near-zero baseline
  cell cannot dominate). Negative is lower (better, for ATE and time). The geometric method's paper reports
  about -26 % ATE and +9 % processing time against ORB-SLAM3.
"""
from __future__ import annotations

import csv
import io
import math
from collections import defaultdict
from pathlib import Path
from typing import Iterable

import numpy as np

from ..figure import new_figure, save_png
from .selection import BOUNDARY_RULES

COMMON_COLUMNS = ("cell", "kind", "variant", "selector", "sequence", "seed", "mode", "status", "message",
                  "frames", "keyframes")
SLAM_COLUMNS = COMMON_COLUMNS + ("keyframes_inserted", "keyframes_alive", "tracking_failures", "ate_rmse_m",
                                 "ate_mean_m", "ate_median_m", "ate_max_m", "ate_sim3_rmse_m", "ate_keyframes_rmse_m",
                                 "sweep", "sweep_param", "sweep_value", "sequence_path", "run_dir")
SCORES = {"precision": "P", "recall": "R", "f1": "F1"}  # a boundary rule's columns and their table labels
KEYSHOT_COLUMNS = (COMMON_COLUMNS + ("segments",)
                   + tuple(f"{rule}_{score}" for rule in BOUNDARY_RULES for score in SCORES)
                   + ("revisit_precision", "revisit_recall", "loop_closures", "sequence_path"))
TIMING_COLUMNS = {"slam": ("cell", "status", "wall_s", "front_end_ms_per_frame", "selector_ms_per_frame",
                           "back_end_ms_per_frame", "total_ms_per_frame"),
                  "keyshot": ("cell", "status", "wall_s", "ms_per_frame")}
HEADLINE_RULE, FALLBACK_RULE = "views", "items"
PAPER_NOTE = ("The geometric method's paper reports, against ORB-SLAM3's rules on EuRoC, about 26 % lower ATE "
              "(-26 %) for about 9 % more processing time (+9 %).")


def columns_for(kind: str) -> tuple[str, ...]:
    return SLAM_COLUMNS if kind == "slam" else KEYSHOT_COLUMNS


def results_csv_text(rows: list[dict], kind: str, columns: tuple[str, ...] | None = None) -> str:
    """The rows as CSV with the kind's columns (or ``columns``; missing values empty)."""
    columns = columns or columns_for(kind)
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({key: "" if row.get(key) is None else row.get(key) for key in columns})
    return text.getvalue()


def timing_csv_text(rows: list[dict], kind: str) -> str:
    """``timing.csv``: every cell's wall-clock times (:data:`TIMING_COLUMNS`)."""
    return results_csv_text(rows, kind, TIMING_COLUMNS[kind])


# ------------------------------------------------------------------------------------------------ numbers

def _ok(rows: Iterable[dict]) -> list[dict]:
    return [r for r in rows if r.get("status") == "ok"]


def _mean(values: list) -> float | None:
    values = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return float(np.mean(values)) if values else None


def relative_changes(rows: list[dict], baseline: str, metrics: tuple[str, ...]) -> list[dict]:
    """Per non-baseline variant and mode: ``{variant, mode, pairs, <metric>_change_pct...}`` (module docstring).

    ``pairs`` is the number of (sequence, seed) cells both finished; a change is None without pairs with the
    value, or when the baseline's mean is not positive.
    """
    ok = _ok(rows)
    base = {(r["sequence"], r["seed"], r["mode"]): r for r in ok if r["variant"] == baseline}
    variants = list(dict.fromkeys(r["variant"] for r in rows if r["variant"] != baseline))
    modes = list(dict.fromkeys(r["mode"] for r in rows))
    changes = []
    for variant in variants:
        for mode in modes:
            matched = [(r, base[(r["sequence"], r["seed"], mode)]) for r in ok
                       if r["variant"] == variant and r["mode"] == mode and (r["sequence"], r["seed"], mode) in base]
            entry = {"variant": variant, "mode": mode, "pairs": len(matched)}
            for metric in metrics:
                pairs = [(v[metric], b[metric]) for v, b in matched if v.get(metric) is not None
                         and b.get(metric) is not None]
                mean_v, mean_b = _mean([p[0] for p in pairs]), _mean([p[1] for p in pairs])
                entry[f"{metric}_change_pct"] = (100.0 * (mean_v / mean_b - 1.0)
                                                 if pairs and mean_b is not None and mean_b > 0 else None)
            changes.append(entry)
    return changes


def _format(value, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _signed(value) -> str:
    return "-" if value is None else f"{value:+.1f} %"


def _md_table(header: list[str], lines: list[list[str]], text_columns: int = 1) -> str:
    """A markdown table; the first ``text_columns`` columns left-aligned, the numbers right-aligned."""
    rule = ["---"] * text_columns + ["---:"] * (len(header) - text_columns)
    out = ["| " + " | ".join(header) + " |", "|" + "|".join(rule) + "|"]
    out += ["| " + " | ".join(line) + " |" for line in lines]
    return "\n".join(out) + "\n"


def _grid_table(rows: list[dict], columns: list, key, metric: str, digits: int,
                variants: list[str], seeds: int) -> tuple[list[list[str]], int]:
    """Lines ``variant, value per column..., mean`` and how many of the ``seeds`` values per table cell are
    missing in all; a column is a key matched by ``key(row)``."""
    lines, missing = [], 0
    for variant in variants:
        mine = [r for r in rows if r["variant"] == variant]
        cells, all_values = [], []
        for column in columns:
            values = [r.get(metric) for r in _ok(mine) if key(r) == column and r.get(metric) is not None]
            all_values += values
            missing += max(seeds - len(values), 0)
            text = _format(_mean(values), digits)
            cells.append(text + "*" if values and len(values) < seeds else text)
        lines.append([variant, *cells, _format(_mean(all_values), digits)])
    return lines, missing


def _missing_note(missing: int, variants: int, columns: int, seeds: int) -> str:
    if not missing:
        return ""
    return (f"\n{missing} of the {variants * columns * seeds} values behind this table are missing (failed cells, or "
            f"cells without the value): `*` marks a mean over fewer than {seeds} seed(s), `-` no value.\n")


def slam_markdown(rows: list[dict], title: str, baseline: str | None, seeds: int) -> str:
    """``results.md`` of a slam grid (tables described in the module docstring)."""
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    columns = list(dict.fromkeys((r["sequence"], r["mode"]) for r in rows))
    header = ["selector", *(f"{s} {m}" for s, m in columns), "mean"]
    failed = [r for r in rows if r.get("status") != "ok"]
    parts = [f"# {title}\n", f"{len(rows)} cells ({len(rows) - len(failed)} finished, {len(failed)} failed); "
             f"values are means over {seeds} seed(s); `*`: some seeds failed.\n"]
    for name, metric, digits in (("ATE RMSE [m] (all frames, SE(3)-aligned)", "ate_rmse_m", 4),
                                 ("ATE RMSE of the key-frames [m]", "ate_keyframes_rmse_m", 4),
                                 ("Key-frames", "keyframes", 1)):
        lines, missing = _grid_table(rows, columns, lambda r: (r["sequence"], r["mode"]), metric, digits, variants,
                                     seeds)
        parts.append(f"## {name}\n\n" + _md_table(header, lines)
                     + _missing_note(missing, len(variants), len(columns), seeds))
    if baseline is not None:
        parts.append(_change_section(rows, baseline, {"ate_rmse_m": "ATE", "keyframes": "key-frames"},
                                     f"{PAPER_NOTE} Processing times: `timing.md`."))
    parts.append(_failures(failed))
    return "\n".join(parts)


def _change_section(rows: list[dict], baseline: str, metrics: dict[str, str], note: str) -> str:
    """The "Change against the baseline" section: per variant and mode, each metric's change (``metrics``: key ->
    column name) and the number of cell pairs behind it."""
    lines = [[c["variant"], c["mode"], *(_signed(c[f"{m}_change_pct"]) for m in metrics), str(c["pairs"])]
             for c in relative_changes(rows, baseline, tuple(metrics))]
    return (f"## Change against {baseline} (ratio of means over the cells both finished)\n\n"
            + _md_table(["selector", "mode", *metrics.values(), "pairs"], lines, 2) + f"\n{note}\n")


def slam_timing_markdown(rows: list[dict], title: str, baseline: str | None) -> str:
    """``timing.md`` of a slam grid: processing time per variant and mode, and its change against the baseline."""
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    modes = list(dict.fromkeys(r["mode"] for r in rows))
    time_header = ["selector", *(f"{kind} {m}" for m in modes for kind in ("selector", "total"))]
    time_lines = []
    for variant in variants:
        line = [variant]
        for mode in modes:
            mine = [r for r in _ok(rows) if r["variant"] == variant and r["mode"] == mode]
            line += [_format(_mean([r.get("selector_ms_per_frame") for r in mine]), 2),
                     _format(_mean([r.get("total_ms_per_frame") for r in mine]), 1)]
        time_lines.append(line)
    parts = [f"# {title}: wall-clock timings\n",
             "## Processing time [ms per frame] (mean over sequences and seeds; total = front end + selector "
             "+ back end)\n\n" + _md_table(time_header, time_lines)]
    if baseline is not None:
        parts.append(_change_section(rows, baseline, {"selector_ms_per_frame": "selector time",
                                                      "total_ms_per_frame": "total time"}, PAPER_NOTE))
    return "\n".join(parts)


def keyshot_timing_markdown(rows: list[dict], title: str) -> str:
    """``timing.md`` of a keyshot grid: milliseconds per frame per variant (mean over sequences and seeds)."""
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    lines = []
    for variant in variants:
        mine = [r for r in _ok(rows) if r["variant"] == variant]
        lines.append([variant, _format(_mean([r.get("ms_per_frame") for r in mine]), 1), str(len(mine))])
    return (f"# {title}: wall-clock timings\n\n## Whole run of the method [ms per frame] (mean over sequences "
            "and seeds)\n\n" + _md_table(["variant", "ms/frame", "cells"], lines))


def headline_rule(row: dict) -> str:
    """The rule a keyshot row's boundaries are judged by (module docstring)."""
    return HEADLINE_RULE if row.get(f"{HEADLINE_RULE}_f1") is not None else FALLBACK_RULE


def with_headline(rows: list[dict]) -> list[dict]:
    """Keyshot rows with ``boundary_rule`` and ``boundary_precision`` / ``_recall`` / ``_f1`` of that rule."""
    scored = []
    for row in rows:
        rule = headline_rule(row)
        scored.append({**row, "boundary_rule": rule, **{f"boundary_{s}": row.get(f"{rule}_{s}") for s in SCORES}})
    return scored


def _rules_used(rows: list[dict]) -> str:
    used = {r["boundary_rule"] for r in _ok(rows) if r.get("boundary_f1") is not None}
    return "/".join(rule for rule in BOUNDARY_RULES if rule in used) or HEADLINE_RULE


def keyshot_markdown(rows: list[dict], title: str, seeds: int, tolerance: int) -> str:
    """``results.md`` of a keyshot grid: scores per variant (means over sequences and seeds), and per sequence
    the headline boundary F1 (module docstring) and the revisit recall."""
    rows = with_headline(rows)
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    failed = [r for r in rows if r.get("status") != "ok"]
    metrics = [(f"{rule}_{score}", f"{rule} {label}") for rule in BOUNDARY_RULES for score, label in SCORES.items()]
    metrics += [("revisit_precision", "revisit P"), ("revisit_recall", "revisit R")]
    lines = []
    for variant in variants:
        mine = [r for r in _ok(rows) if r["variant"] == variant]
        lines.append([variant, *(_format(_mean([r.get(m) for r in mine]), 3) for m, _ in metrics),
                      _format(_mean([r.get("keyframes") for r in mine]), 1), str(len(mine))])
    header = ["variant", *(label for _, label in metrics), "key-frames", "cells"]
    parts = [f"# {title}\n", f"{len(rows)} cells ({len(rows) - len(failed)} finished, {len(failed)} failed); "
             f"boundary tolerance {tolerance} frames. Boundary rules: `views` (the rule the method is judged by): "
             "where the rendered view leaves one item and reaches the next (needs the labels' per-frame "
             "`item_in_view`; `items` stands in where they lack it); `items`: where the item in focus changes; "
             "`segments`: every labelled segment start.\n",
             "## Scores (mean over sequences and seeds)\n\n" + _md_table(header, lines)]
    sequences = list(dict.fromkeys(r["sequence"] for r in rows))
    for metric, name, labels in (
            ("boundary_f1", "Boundary F1 (views rule; items where the labels lack item_in_view)",
             [f"{s} ({_rules_used([r for r in rows if r['sequence'] == s])})" for s in sequences]),
            ("revisit_recall", "Revisit recall", sequences)):
        grid, missing = _grid_table(rows, sequences, lambda r: r["sequence"], metric, 3, variants, seeds)
        parts.append(f"## {name} per sequence\n\n" + _md_table(["variant", *labels, "mean"], grid)
                     + _missing_note(missing, len(variants), len(sequences), seeds))
    parts.append(_failures(failed))
    return "\n".join(parts)


def _failures(failed: list[dict]) -> str:
    if not failed:
        return ""
    lines = [[r["cell"], str(r.get("message", "")).replace("|", "/").replace("\n", " ")[:300]] for r in failed]
    return "## Failed cells\n\n" + _md_table(["cell", "message"], lines, 2)


# ------------------------------------------------------------------------------------------------- plots

MARKERS = ("o", "^", "s", "D", "v", "P")


def _colours(variants: list[str]) -> dict[str, tuple]:
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    return {v: cmap(i % 10) for i, v in enumerate(variants)}


def plot_metric_vs_keyframes(rows: list[dict], metric: str, label: str, path: str | Path) -> Path | None:
    """Scatter of ``metric`` against the key-frame count: a colour per variant, a marker per mode."""
    ok = [r for r in _ok(rows) if r.get(metric) is not None and r.get("keyframes") is not None]
    if not ok:
        return None
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    modes = list(dict.fromkeys(r["mode"] for r in rows))
    colours = _colours(variants)
    figure = new_figure(7.5, 5)
    ax = figure.subplots()
    for variant in variants:
        for m, mode in enumerate(modes):
            mine = [r for r in ok if r["variant"] == variant and r["mode"] == mode]
            if mine:
                ax.scatter([r["keyframes"] for r in mine], [r[metric] for r in mine], color=colours[variant],
                           marker=MARKERS[m % len(MARKERS)], s=36, alpha=0.85,
                           label=variant if mode is None else f"{variant} ({mode})")
    ax.set(xlabel="key-frames", ylabel=label, title=f"{label} against key-frame count (one point per cell)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small", loc="best")
    return save_png(figure, path)


class _Trajectories:
    """Reference and aligned estimate of finished slam cells, read from the run folders (cached references)."""

    def __init__(self, out_dir: Path):
        self.out_dir = out_dir
        self._references: dict[str, object] = {}

    def reference(self, sequence_path: str):
        if sequence_path not in self._references:
            from ..sources.euroc import EurocSequence

            self._references[sequence_path] = EurocSequence(sequence_path).groundtruth
        return self._references[sequence_path]

    def pair(self, row: dict):
        """``(reference cut to the estimate's span, aligned estimate, per-pose errors)`` or None."""
        from ..errors import KeyshotError
        from ..sources.trajectory_io import read_tum
        from .ate import align_estimate, ate

        try:
            ref = self.reference(row["sequence_path"])
            est = read_tum(self.out_dir / row["run_dir"] / "trajectory.tum")
            if ref is None or len(est) < 3:
                return None
            keep = (ref.t_ns >= est.t_ns[0]) & (ref.t_ns <= est.t_ns[-1])
            return ref.positions_xyz[keep], align_estimate(ref, est, "se3"), ate(ref, est, "se3").errors
        except (KeyshotError, OSError):
            return None


def plot_slam_trajectories(rows: list[dict], out_dir: Path, path: str | Path) -> Path | None:
    """Top views (x-y) of the reference and every variant's aligned estimate: a panel per sequence and mode,
    for the first seed."""
    ok = [r for r in _ok(rows) if r.get("run_dir")]
    if not ok:
        return None
    seed = min(r["seed"] for r in ok)
    sequences = list(dict.fromkeys(r["sequence"] for r in rows))
    modes = list(dict.fromkeys(r["mode"] for r in rows))
    colours = _colours(list(dict.fromkeys(r["variant"] for r in rows)))
    reader = _Trajectories(out_dir)
    figure = new_figure(5.5 * len(modes), 4.5 * len(sequences))
    axes = np.atleast_2d(figure.subplots(len(sequences), len(modes), squeeze=False))
    for i, sequence in enumerate(sequences):
        for j, mode in enumerate(modes):
            ax = axes[i, j]
            drawn_reference = False
            for row in [r for r in ok if r["sequence"] == sequence and r["mode"] == mode and r["seed"] == seed]:
                pair = reader.pair(row)
                if pair is None:
                    continue
                ref_xyz, aligned, _ = pair
                if not drawn_reference:
                    ax.plot(ref_xyz[:, 0], ref_xyz[:, 1], color="0.2", lw=2.0, alpha=0.5, label="ground truth")
                    drawn_reference = True
                ax.plot(aligned.positions_xyz[:, 0], aligned.positions_xyz[:, 1], color=colours[row["variant"]],
                        lw=0.9, label=f"{row['variant']} ({row['ate_rmse_m'] or float('nan'):.3f} m)")
            ax.set(xlabel="x [m]", ylabel="y [m]", title=f"{sequence}, {mode}, seed {seed}", aspect="equal")
            if drawn_reference:
                ax.legend(fontsize="x-small", loc="best")
    return save_png(figure, path)


def plot_error_distribution(rows: list[dict], out_dir: Path, path: str | Path) -> Path | None:
    """Cumulative distribution of the per-pose position errors, pooled over the cells of a variant, per mode."""
    ok = [r for r in _ok(rows) if r.get("run_dir")]
    if not ok:
        return None
    modes = list(dict.fromkeys(r["mode"] for r in rows))
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    colours = _colours(variants)
    reader = _Trajectories(out_dir)
    errors: dict[tuple, list] = defaultdict(list)
    for row in ok:
        pair = reader.pair(row)
        if pair is not None:
            errors[(row["variant"], row["mode"])].append(pair[2])
    if not errors:
        return None
    figure = new_figure(6 * len(modes), 4.5)
    axes = np.atleast_1d(figure.subplots(1, len(modes), squeeze=False)[0])
    for ax, mode in zip(axes, modes):
        for variant in variants:
            if (variant, mode) in errors:
                values = np.sort(np.concatenate(errors[(variant, mode)]))
                ax.plot(values, np.arange(1, len(values) + 1) / len(values), color=colours[variant], label=variant)
        ax.set(xlabel="position error [m]", ylabel="share of poses", title=f"ATE error distribution, {mode}",
               ylim=(0, 1.01))
        ax.set_xlim(left=0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small", loc="lower right")
    return save_png(figure, path)


def write_plots(rows: list[dict], kind: str, out_dir: Path) -> list[str]:
    """The kind's plots into ``out_dir``; returns the file names written."""
    written = []
    if kind == "slam":
        plots = [(plot_metric_vs_keyframes, (rows, "ate_rmse_m", "ATE RMSE [m]"), "ate_vs_keyframes.png"),
                 (plot_slam_trajectories, (rows, out_dir), "trajectories.png"),
                 (plot_error_distribution, (rows, out_dir), "ate_cdf.png")]
    else:
        scored = with_headline(rows)
        plots = [(plot_metric_vs_keyframes, (scored, "boundary_f1", f"boundary F1 ({_rules_used(scored)})"),
                  "f1_vs_keyframes.png"),
                 (plot_metric_vs_keyframes, (rows, "revisit_recall", "revisit recall"), "recall_vs_keyframes.png")]
    for function, args, name in plots:
        if function(*args, out_dir / name) is not None:
            written.append(name)
    return written
