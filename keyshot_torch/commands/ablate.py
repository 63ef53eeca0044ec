"""``keyshot ablate --config FILE --out DIR``: run an ablation grid (configs/ablation/) and write its results.

See :mod:`keyshot_torch.evaluation.ablation` for the run folder (resumable: a rerun skips finished cells) and
:mod:`keyshot_torch.evaluation.ablation_report` for ``results.csv``, ``results.md`` and the plots.
"""
from __future__ import annotations

from pathlib import Path

from ..evaluation.ablation import RESULTS_CSV, RESULTS_MD, config_summary, run_ablation
from ..evaluation.ablation_backends import DEFAULT_BACKEND
from ..evaluation.ablation_config import load_ablation_config
from ..evaluation.ablation_report import relative_changes
from ..files import check_output


def ablate_command(config_path: str | Path, out_dir: str | Path, backend: str = DEFAULT_BACKEND,
                   workers: int | None = None, ray_address: str | None = None, progress: bool = True) -> dict:
    """Run the grid of ``config_path`` into ``out_dir`` on ``backend`` (``local``, ``ray`` or ``serial``).

    Returns a flat summary: the grid's shape, cells computed / skipped / failed, the backend and ``workers`` (the
    most tasks it could run at once: 1 for serial, the worker processes for local, the cluster's CPUs for ray;
    0 when every cell was finished already), the output files, and for a slam grid with a baseline the ATE and
    total-time change of every variant per mode (``ate_change_pct_<variant>_<mode>``,
    ``time_change_pct_<variant>_<mode>``).

    Raises:
        InputError / FormatError: a bad config (its file and entry named), backend or worker count.
    """
    config = load_ablation_config(config_path)
    check_output(out_dir, (config_path, *(s.path for s in config.sequences)), kind="into")
    run = run_ablation(config, out_dir, backend=backend, workers=workers, ray_address=ray_address, progress=progress)
    out_dir = Path(out_dir)
    failed = sum(1 for row in run.rows if row.get("status") != "ok")
    summary = {"config": str(config_path), **config_summary(config), "cells": len(run.rows),
               "computed": run.computed, "skipped": run.skipped, "failed": failed,
               "worlds_generated": run.worlds_generated, "backend": backend,
               "workers": run.workers, "seconds": round(run.seconds, 1),
               "results_csv": str(out_dir / RESULTS_CSV), "results_md": str(out_dir / RESULTS_MD)}
    if config.kind == "slam" and config.baseline is not None:
        summary["baseline"] = config.baseline
        for change in relative_changes(run.rows, config.baseline, ("ate_rmse_m", "total_ms_per_frame")):
            for key, metric in (("ate", "ate_rmse_m"), ("time", "total_ms_per_frame")):
                value = change[f"{metric}_change_pct"]
                if value is not None:
                    summary[f"{key}_change_pct_{change['variant']}_{change['mode']}"] = round(value, 2)
    return summary
