"""``keyshot ate REF EST``: absolute trajectory error like ``evo_ape``, with an optional plot."""
from __future__ import annotations

from pathlib import Path

from ..evaluation.ate import DEFAULT_ALIGNMENT, MAX_DIFF_S, align_estimate, ate
from ..files import check_output
from ..sources.trajectory_io import read_trajectory


def ate_command(ref_path: str | Path, est_path: str | Path, align: str = DEFAULT_ALIGNMENT,
                max_diff_s: float = MAX_DIFF_S,
                plot: str | Path | None = None) -> dict:
    """ATE statistics of ``est_path`` against ``ref_path`` (TUM, EuRoC csv or KITTI, guessed per file).

    Both files are read as evo reads them: every row in file order, repeated and unsorted times included.

    Returns:
        the ``--json`` object: ``rmse, mean, median, std, min, max, sse, count, scale`` and ``alignment``.
    """
    if plot is not None:
        check_output(plot, (ref_path, est_path), kind="file")
    ref = read_trajectory(ref_path, order="file")
    est = read_trajectory(est_path, order="file")
    stats = ate(ref, est, align=align, max_diff_s=max_diff_s)
    if plot is not None:
        from ..evaluation.plots import plot_trajectories

        plot_trajectories(ref, align_estimate(ref, est, align=align, max_diff_s=max_diff_s), stats, plot)
    return stats.to_dict()
