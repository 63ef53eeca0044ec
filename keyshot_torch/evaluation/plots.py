"""Figures of a trajectory evaluation: top view of reference and aligned estimate, error over time.

Uses matplotlib's object API on the Agg canvas (no pyplot state), so it works headless and in threads.
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError
from ..figure import new_figure, save_png
from ..types import Trajectory
from .ate import ErrorStats

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def trajectory_figure(ref: Trajectory, est_aligned: Trajectory, errors: ErrorStats) -> "Figure":
    """A two-panel figure: x-y top view, and error over time.

    The estimate is drawn as a thin line, with its poses that carry an error (matched by ``errors.t_ns``)
    as points coloured by the error. Time is in seconds since the first error.
    """
    figure = new_figure(12, 5)
    top, over_time = figure.subplots(1, 2, width_ratios=(1, 1.3))

    top.plot(ref.positions_xyz[:, 0], ref.positions_xyz[:, 1], color="0.35", lw=1.2, label="reference")
    top.plot(est_aligned.positions_xyz[:, 0], est_aligned.positions_xyz[:, 1], color="tab:blue", lw=0.6,
             alpha=0.6, label="estimate (aligned)")
    rows = np.searchsorted(est_aligned.t_ns, errors.t_ns)
    found = (rows < len(est_aligned)) & (est_aligned.t_ns[np.minimum(rows, len(est_aligned) - 1)] == errors.t_ns)
    if found.any():
        xy = est_aligned.positions_xyz[rows[found], :2]
        points = top.scatter(xy[:, 0], xy[:, 1], c=errors.errors[found], s=6, cmap="viridis", zorder=3)
        figure.colorbar(points, ax=top, label="error [m]")
    top.set(xlabel="x [m]", ylabel="y [m]", title="top view (x-y)", aspect="equal")
    top.legend(loc="best", fontsize="small")

    seconds = (errors.t_ns - errors.t_ns[0]) / 1e9
    over_time.plot(seconds, errors.errors, color="tab:blue", lw=0.8, label="error")
    for value, name, style in ((errors.rmse, "rmse", "-"), (errors.median, "median", ":"),
                               (errors.mean, "mean", "--")):
        over_time.axhline(value, color="tab:red", ls=style, lw=1.0, label=f"{name} {value:.4f} m")
    over_time.set(xlabel="time since first error [s]", ylabel="error [m]",
                  title=f"error over time (alignment {errors.alignment}, scale {errors.scale:.4f}, "
                        f"{errors.count} poses)")
    over_time.set_ylim(bottom=0)
    over_time.legend(loc="upper right", fontsize="small")
    return figure


def plot_trajectories(ref: Trajectory, est_aligned: Trajectory, errors: ErrorStats, path: str | Path) -> Path:
    """Write :func:`trajectory_figure` as a PNG to ``path`` atomically (temporary name, then rename).

    Raises:
        InputError: ``errors`` is empty or the folder of ``path`` does not exist.
    """
    path = Path(path)
    if errors.count == 0:
        raise InputError(f"{path}: no errors to plot")
    if not path.parent.is_dir():
        raise InputError(f"{path}: folder {path.parent} does not exist")
    return save_png(trajectory_figure(ref, est_aligned, errors), path)
