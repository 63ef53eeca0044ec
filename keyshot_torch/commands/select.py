"""``keyshot select``: run one selector over a sequence through a front end, and write what it chose.

Outputs (written under temporary names, renamed when complete):

* ``keyframes.csv``: ``t_ns,frame_index,reason`` for every key-frame;
* ``stats.csv``: ``frame_index,t_ns`` and the selector's own per-frame stats keys.
"""
from __future__ import annotations

from pathlib import Path

from ..config import load_yaml
from ..files import check_output, staged_files, write_csv_atomic
from ..selectors import make_selector
from ..selectors.base import Selector
from ..selectors.run import SelectionResult, observations_for, run_selection
from ..sources.keyframes_csv import write_keyframes_csv


SELECTION_FILES = ("keyframes.csv", "stats.csv")


def write_selection(result: SelectionResult, selector: Selector, out_dir: str | Path, inputs=()) -> None:
    """``keyframes.csv`` and ``stats.csv`` into ``out_dir``, both complete before either appears; ``inputs``
    as for :func:`~keyshot_torch.files.check_output`."""
    with staged_files(out_dir, inputs=inputs) as staging:
        write_keyframes_csv(staging / "keyframes.csv", result.keyframes)
        keys = ["frame_index", "t_ns", *selector.stats_keys]
        write_csv_atomic(staging / "stats.csv", keys, [[s.get(k, "") for k in keys] for s in result.stats])


def select_command(sequence: str | Path, selector_name: str, config_path: str | Path | None, front_end: str,
                   out_dir: str | Path | None, progress: bool = True) -> dict:
    """The whole ``keyshot select`` run; returns its summary."""
    inputs = (sequence, config_path)
    if out_dir is not None:
        check_output(out_dir, inputs, kind="into", names=SELECTION_FILES)
    params = load_yaml(config_path) if config_path is not None else None
    selector = make_selector(selector_name, params)
    observations, total = observations_for(sequence, front_end, with_images=selector.needs_image)
    result = run_selection(selector, observations, total, progress)
    if out_dir is not None:
        write_selection(result, selector, out_dir, inputs)
    summary = {"selector": selector_name, "front_end": front_end, "frames": len(result.decisions),
               "keyframes": len(result.keyframes)}
    summary.update({f"reason {k}": v for k, v in sorted(result.reason_counts().items())})
    summary.update(front_end_ms_per_frame=result.front_end_ms_per_frame,
                   selector_ms_per_frame=result.selector_ms_per_frame)
    return summary
