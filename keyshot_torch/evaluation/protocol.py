"""A paper's protocol over an ablation's rows: N runs per sequence and mode, one method against a baseline.

Per sequence and mode (over the runs both methods finished, paired by seed): the mean Sim(3)-aligned ATE of
each method (``ate_sim3_rmse_m``, the RMSE of one run), their ratio ``mean(method) / mean(baseline)``,
key-frames inserted and alive at the end, processing time per frame and wall-clock time per run, and a paired
Wilcoxon signed-rank test of the per-seed ATEs (:func:`paired_wilcoxon`). Beside them the figures of the
geometric method's paper (:data:`PAPER_ATE_M`, seed 001: mean of 10 runs on EuRoC). The cumulative
distribution of the runs' ATE (:func:`ate_cdf`) is plotted per mode, one curve per method and sequence.
"""
from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy.stats import wilcoxon

from ..errors import InputError
from ..figure import new_figure, save_png

ATE_KEY = "ate_sim3_rmse_m"
# (sequence, mode) -> (ORB-SLAM3, geometric) Sim(3) ATE in m, mean of 10 runs (the paper's tables).
PAPER_ATE_M = {("mh01", "stereo-inertial"): (0.0366, 0.0310), ("mh02", "stereo-inertial"): (0.0318, 0.0280),
               ("mh01", "mono-inertial"): (0.0350, 0.0185), ("mh02", "mono-inertial"): (0.0625, 0.0410)}


def paired_wilcoxon(a, b) -> dict:
    """Two-sided Wilcoxon signed-rank test of the paired differences ``a - b``.

    Shape: a, b ``(N,)``. Returns ``{"n", "median_difference", "statistic", "p"}``; ``p`` is None when fewer than
    one pair differ, and the smallest ``p`` any outcome could reach with ``n`` pairs is ``2 / 2**n`` (exact
    distribution), so three seeds can never show p < 0.05.
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape or a.ndim != 1:
        raise InputError(f"paired_wilcoxon: expected two (N,) arrays, got {a.shape} and {b.shape}")
    keep = np.isfinite(a) & np.isfinite(b)
    difference = a[keep] - b[keep]
    result = {"n": int(keep.sum()), "median_difference": float(np.median(difference)) if len(difference) else None,
              "statistic": None, "p": None}
    if np.count_nonzero(difference) >= 1:
        test = wilcoxon(difference, zero_method="wilcox", alternative="two-sided")
        result.update(statistic=float(test.statistic), p=float(test.pvalue))
    return result


def ate_cdf(values) -> tuple[np.ndarray, np.ndarray]:
    """The empirical cumulative distribution: sorted values and the share of runs at or below each.

    Shape: ``(N,)`` -> ``(N,)``, ``(N,)`` (non-finite values dropped).
    """
    x = np.sort(np.asarray(values, float)[np.isfinite(np.asarray(values, float))])
    return x, np.arange(1, len(x) + 1) / max(len(x), 1)


def _mean(values) -> float | None:
    values = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(values)) if values else None


def protocol_table(rows: list[dict], baseline: str, method: str) -> list[dict]:
    """One entry per (sequence, mode) that has finished runs of both variants (module docstring)."""
    by_key = defaultdict(dict)
    for row in rows:
        if row.get("status") == "ok" and row.get("variant") in (baseline, method) and row.get(ATE_KEY) is not None:
            by_key[(row["sequence"], row["mode"])].setdefault(row["variant"], {})[row["seed"]] = row
    table = []
    for (sequence, mode), runs in by_key.items():
        seeds = sorted(set(runs.get(baseline, {})) & set(runs.get(method, {})))
        if not seeds:
            continue
        base = [runs[baseline][s] for s in seeds]
        ours = [runs[method][s] for s in seeds]
        entry = {"sequence": sequence, "mode": mode, "runs": len(seeds)}
        for name, group in (("baseline", base), ("method", ours)):
            entry[f"{name}_ate_m"] = _mean([r[ATE_KEY] for r in group])
            entry[f"{name}_inserted"] = _mean([r.get("keyframes_inserted") for r in group])
            entry[f"{name}_alive"] = _mean([r.get("keyframes_alive") for r in group])
            entry[f"{name}_ms_per_frame"] = _mean([r.get("total_ms_per_frame") for r in group])
            entry[f"{name}_s_per_run"] = _mean([r.get("wall_s") for r in group])
        entry["ratio"] = (entry["method_ate_m"] / entry["baseline_ate_m"] if entry["baseline_ate_m"] else None)
        entry["time_ratio"] = (entry["method_ms_per_frame"] / entry["baseline_ms_per_frame"]
                               if entry["baseline_ms_per_frame"] else None)
        entry["wilcoxon"] = paired_wilcoxon([r[ATE_KEY] for r in ours], [r[ATE_KEY] for r in base])
        paper = PAPER_ATE_M.get((sequence.lower(), mode))
        entry["paper_baseline_ate_m"], entry["paper_method_ate_m"] = paper if paper else (None, None)
        table.append(entry)
    return sorted(table, key=lambda e: (e["mode"], e["sequence"]))


def _f(value, digits: int = 4) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def protocol_markdown(table: list[dict], baseline: str, method: str) -> str:
    """The table as Markdown, the paper's figures beside ours."""
    header = ["sequence", "mode", "runs", f"{baseline} ATE [m]", f"{method} ATE [m]", "ratio", "p (Wilcoxon)",
              "paper ORB-SLAM3", "paper geometric", "paper ratio", "KF inserted / alive", "ms/frame",
              "time ratio", "s/run"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for e in table:
        paper_ratio = (e["paper_method_ate_m"] / e["paper_baseline_ate_m"] if e["paper_baseline_ate_m"] else None)
        kf = (f"{_f(e['baseline_inserted'], 0)} / {_f(e['baseline_alive'], 0)} vs "
              f"{_f(e['method_inserted'], 0)} / {_f(e['method_alive'], 0)}")
        lines.append("| " + " | ".join([
            e["sequence"], e["mode"], str(e["runs"]), _f(e["baseline_ate_m"]), _f(e["method_ate_m"]),
            _f(e["ratio"], 3), _f(e["wilcoxon"]["p"], 3), _f(e["paper_baseline_ate_m"]), _f(e["paper_method_ate_m"]),
            _f(paper_ratio, 3), kf, f"{_f(e['baseline_ms_per_frame'], 1)} vs {_f(e['method_ms_per_frame'], 1)}",
            _f(e["time_ratio"], 3), f"{_f(e['baseline_s_per_run'], 1)} vs {_f(e['method_s_per_run'], 1)}"]) + " |")
    note = ("\nATE: Sim(3)-aligned RMSE of each run, mean over the runs (paired by seed: the same world and noise "
            "seed for both methods); ratio = ours / baseline (< 1: the method is better). p: two-sided Wilcoxon "
            "signed-rank over the seeds (the smallest p n pairs can give is 2 / 2^n). Paper: the geometric "
            "method's seed-001 figures on the real EuRoC (10 runs each).\n")
    return "\n".join(lines) + "\n" + note


def plot_ate_cdf(rows: list[dict], variants: list[str], path: str | Path) -> list[Path]:
    """One PNG per mode (``path`` with ``_<mode>`` before its suffix): the ATE's cumulative distribution of each
    variant and sequence over the runs. Returns the files written (none without data)."""
    path = Path(path)
    ok = [r for r in rows if r.get("status") == "ok" and r.get("variant") in variants and r.get(ATE_KEY) is not None]
    written = []
    for mode in dict.fromkeys(r["mode"] for r in ok):
        figure = new_figure(6.5, 4.5)
        ax = figure.add_subplot(1, 1, 1)
        for variant in variants:
            for sequence in dict.fromkeys(r["sequence"] for r in ok):
                values = [r[ATE_KEY] for r in ok if (r["mode"], r["variant"], r["sequence"]) == (mode, variant,
                                                                                                sequence)]
                if values:
                    x, y = ate_cdf(values)
                    ax.step(np.concatenate([[0.0], x]), np.concatenate([[0.0], y]), where="post",
                            label=f"{variant} {sequence} (n={len(x)})")
        ax.set(xlabel="ATE, Sim(3)-aligned RMSE [m]", ylabel="share of runs", title=f"Cumulative ATE, {mode}")
        ax.set_ylim(0, 1.02)
        ax.legend(fontsize=8)
        out = path.with_name(f"{path.stem}_{mode}{path.suffix}")
        save_png(figure, out)
        written.append(out)
    return written
