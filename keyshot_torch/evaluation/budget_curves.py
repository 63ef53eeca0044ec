"""Selectors compared at equal key-frame budgets: ATE against the key-frame count along each parameter sweep.

A *curve* is one selector's sweep of its main parameter on one sequence, mode and seed: points
``(count, ATE)`` with ``count`` the key-frames alive at the end or inserted (``keyframes_alive``,
``keyframes_inserted`` of the odometry's map stats). A sweep's curve holds its own variants and the plain
variant of the same selector (no parameters: the sweep's default point), as :func:`curve_members` says.

ATE at a matched count (:func:`interpolate_at`): points of equal count are averaged, then a monotone
piecewise-cubic (PCHIP, :class:`scipy.interpolate.PchipInterpolator`) through the points sorted by count is
evaluated; it never overshoots the data between two points, and counts outside a curve's range give NaN (no
extrapolation). Two curves are compared at counts inside both their ranges on every seed where both have two
points or more (:func:`matched_counts`), and the per-seed differences at each count are tested by the paired
Wilcoxon signed-rank test of :func:`~keyshot_torch.evaluation.protocol.paired_wilcoxon`.
"""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy.interpolate import PchipInterpolator

from ..errors import InputError
from ..figure import new_figure, save_png
from .protocol import ATE_KEY, paired_wilcoxon

COUNT_KEYS = ("keyframes_alive", "keyframes_inserted")


def interpolate_at(counts, ates, at) -> np.ndarray:
    """The ATE of the curve through ``(counts, ates)`` at the counts ``at`` (module docstring).

    Shape: counts, ates ``(P,)``; at ``(Q,)`` -> ``(Q,)``; NaN outside ``[min(counts), max(counts)]``.

    Raises:
        InputError: arrays of different lengths, or non-finite values.
    """
    counts, ates = np.asarray(counts, float), np.asarray(ates, float)
    at = np.atleast_1d(np.asarray(at, float))
    if counts.shape != ates.shape or counts.ndim != 1 or len(counts) == 0:
        raise InputError(f"interpolate_at: expected counts and ates of one length >= 1, got {counts.shape}, "
                         f"{ates.shape}")
    if not (np.all(np.isfinite(counts)) and np.all(np.isfinite(ates))):
        raise InputError("interpolate_at: expected finite counts and ATEs")
    unique, inverse = np.unique(counts, return_inverse=True)
    mean_ate = np.bincount(inverse, weights=ates) / np.bincount(inverse)
    out = np.full(at.shape, np.nan)
    inside = (at >= unique[0]) & (at <= unique[-1])
    if len(unique) == 1:
        out[inside] = mean_ate[0]
    elif inside.any():
        out[inside] = PchipInterpolator(unique, mean_ate, extrapolate=False)(at[inside])
    return out


def curve_seeds(curves_a: dict, curves_b: dict) -> list:
    """The seeds on which both selectors have a curve of at least two distinct counts (a partial grid leaves
    some seeds with the default point alone)."""
    return sorted(s for s in set(curves_a) & set(curves_b)
                  if len(np.unique(curves_a[s][0])) >= 2 and len(np.unique(curves_b[s][0])) >= 2)


def matched_counts(curves_a: dict, curves_b: dict, points: int = 5) -> np.ndarray:
    """``points`` evenly spaced counts inside the ranges of both selectors' curves on every seed of
    :func:`curve_seeds`.

    Args:
        curves_a, curves_b: seed -> ``(counts (P,), ates (P,))``.

    Returns:
        ``(points,)`` counts, or ``(0,)`` when the ranges do not overlap on some such seed (or there is none).
    """
    seeds = curve_seeds(curves_a, curves_b)
    if not seeds:
        return np.zeros(0)
    low = max(min(c[0]) for curves in (curves_a, curves_b) for s, c in curves.items() if s in seeds)
    high = min(max(c[0]) for curves in (curves_a, curves_b) for s, c in curves.items() if s in seeds)
    if high < low:
        return np.zeros(0)
    return np.linspace(low, high, points) if high > low else np.array([low])


def curve_members(variants) -> dict[str, list[str]]:
    """sweep name -> the variant names on its curve: its variants and the plain variant of its selector.

    Args:
        variants: :class:`~keyshot_torch.evaluation.ablation_config.VariantSpec` of the grid.
    """
    members = defaultdict(list)
    plain = {v.selector: v.name for v in variants if v.sweep is None and not v.params}
    for v in variants:
        if v.sweep is not None:
            if not members[v.sweep] and v.selector in plain:
                members[v.sweep].append(plain[v.selector])
            members[v.sweep].append(v.name)
    return dict(members)


def seed_curves(rows: list[dict], members: list[str], sequence: str, mode: str, count_key: str) -> dict:
    """seed -> ``(counts, ates)`` of the finished runs of ``members`` on one sequence and mode."""
    if count_key not in COUNT_KEYS:
        raise InputError(f"count_key: expected one of {', '.join(COUNT_KEYS)}, got {count_key!r}")
    points = defaultdict(list)
    for row in rows:
        if (row.get("status") == "ok" and row.get("variant") in members and row.get("sequence") == sequence
                and row.get("mode") == mode and row.get(ATE_KEY) is not None and row.get(count_key) is not None):
            points[row["seed"]].append((float(row[count_key]), float(row[ATE_KEY])))
    return {seed: tuple(np.array(v) for v in zip(*sorted(p))) for seed, p in points.items()}


def compare_curves(curves_a: dict, curves_b: dict, points: int = 5) -> list[dict]:
    """At each matched count: both curves' mean ATE over the seeds of :func:`curve_seeds` and the paired test of
    ``a - b``."""
    at = matched_counts(curves_a, curves_b, points)
    seeds = curve_seeds(curves_a, curves_b)
    out = []
    for count in at:
        a = [float(interpolate_at(*curves_a[s], [count])[0]) for s in seeds]
        b = [float(interpolate_at(*curves_b[s], [count])[0]) for s in seeds]
        out.append({"count": float(count), "ate_a_m": float(np.mean(a)), "ate_b_m": float(np.mean(b)),
                    "wilcoxon": paired_wilcoxon(a, b)})
    return out


def budget_markdown(rows: list[dict], variants, baseline_selector: str = "orbslam3", points: int = 3) -> str:
    """Per sequence, mode and count kind: every other selector's sweep against each sweep of
    ``baseline_selector`` at matched counts (module docstring). Empty without a sweep of that selector."""
    members = curve_members(variants)
    selector_of = {v.sweep: v.selector for v in variants if v.sweep is not None}
    references = [name for name in members if selector_of[name] == baseline_selector]
    others = [name for name in members if selector_of[name] != baseline_selector]
    if not references:
        return ""
    ok = [r for r in rows if r.get("status") == "ok"]
    lines = ["## Equal key-frame budgets", "",
             "ATE (Sim(3), mean over seeds) at matched key-frame counts, interpolated (PCHIP) on each seed's curve "
             "(seeds where both curves have two points or more); ratio = sweep / reference; p: paired Wilcoxon "
             "signed-rank over those seeds of sweep - reference.", "",
             "| sequence | mode | count | sweep | reference | count value | ATE [m] | reference ATE [m] | ratio | p | "
             "seeds |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for sequence in dict.fromkeys(r["sequence"] for r in ok):
        for mode in dict.fromkeys(r["mode"] for r in ok):
            for key in COUNT_KEYS:
                for reference in references:
                    ref = seed_curves(ok, members[reference], sequence, mode, key)
                    for sweep in others:
                        head = f"| {sequence} | {mode} | {key} | {sweep} | {reference} |"
                        compared = compare_curves(seed_curves(ok, members[sweep], sequence, mode, key), ref, points)
                        if not compared:
                            lines.append(f"{head} no count range common to both curves on the seeds | - | - | - | "
                                         "- | - |")
                        for c in compared:
                            ratio = c["ate_a_m"] / c["ate_b_m"] if c["ate_b_m"] else float("nan")
                            p = c["wilcoxon"]["p"]
                            lines.append(f"{head} {c['count']:.0f} | {c['ate_a_m']:.4f} | {c['ate_b_m']:.4f} | "
                                         f"{ratio:.3f} | {'-' if p is None else f'{p:.3f}'} | {c['wilcoxon']['n']} |")
    return "\n".join(lines) + "\n"


def plot_budget_curves(rows: list[dict], variants, path: str | Path) -> Path | None:
    """ATE against key-frames alive (left) and inserted (right), a panel row per sequence and mode; each sweep's
    mean over seeds (points of one variant averaged) with the seeds' points behind it."""
    members = curve_members(variants)
    ok = [r for r in rows if r.get("status") == "ok" and r.get(ATE_KEY) is not None]
    panels = list(dict.fromkeys((r["sequence"], r["mode"]) for r in ok))
    if not members or not panels:
        return None
    figure = new_figure(11, 4 * len(panels))
    axes = np.atleast_2d(figure.subplots(len(panels), 2, squeeze=False))
    for i, (sequence, mode) in enumerate(panels):
        for j, key in enumerate(COUNT_KEYS):
            ax = axes[i, j]
            for sweep, names in members.items():
                chosen = [r for r in ok if r["variant"] in names and (r["sequence"], r["mode"]) == (sequence, mode)
                          and r.get(key) is not None]
                if not chosen:
                    continue
                mean = [(np.mean([r[key] for r in chosen if r["variant"] == n]),
                         np.mean([r[ATE_KEY] for r in chosen if r["variant"] == n]))
                        for n in names if any(r["variant"] == n for r in chosen)]
                mean.sort()
                line, = ax.plot(*zip(*mean), marker="o", label=sweep)
                ax.scatter([r[key] for r in chosen], [r[ATE_KEY] for r in chosen], s=8, alpha=0.35,
                           color=line.get_color())
            ax.set(xlabel=key.replace("_", " "), ylabel="ATE Sim(3) RMSE [m]", title=f"{sequence}, {mode}")
            ax.legend(fontsize=7)
    return save_png(figure, path)
