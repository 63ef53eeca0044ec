"""The ablation runner: a grid of cells (variant x sequence x seed [x mode]) run on a backend, resumable.

Run folder ``DIR``:

* ``cache/``: the synthetic worlds, generated on demand (one per sequence, seed and frame limit; the folder
  name carries a hash of the resolved SynthConfig) and reused by later runs;
* ``cells/<cell>.json``: one finished cell's row, written atomically (temporary name, then rename) as soon as
  the cell finishes. A rerun skips the cells whose file holds ``status: ok`` for the same definition (the row's
  ``definition`` hash: variant, sequence, seed, mode, frames, tolerance and the settings with every default
  filled in, :func:`resolved_settings`, so a changed default runs the cells it affects again); failed cells and
  cells whose definition changed run again. Changes of the code itself are not seen: remove ``cells/`` then;
* ``runs/<cell>/``: a slam cell's odometry outputs (``trajectory.tum``, ``keyframes.tum``, ``keyframes.csv``,
  ``metrics.json``), which the plots read back;
* ``results.csv``, ``results.md`` and the plots (:mod:`.ablation_report`), rewritten at the end of every run;
  a sequence inside ``DIR`` (the cache) is named relative to it, so two identical runs give the same bytes;
* ``timing.csv``, ``timing.md``: the cells' wall-clock times, kept out of the results (the rows of ``cells/``
  and the ``timing.json`` of each ``runs/<cell>/`` hold them too);
* slam grids: ``protocol.md`` (:mod:`.protocol`: the geometric method against the baseline per sequence and
  mode over the seeds, the paper's figures beside, with the times) and ``protocol_cdf_<mode>.png``; with ``sweeps``,
  ``budget.md`` and ``budget_curves.png`` (:mod:`.budget_curves`: ATE at matched key-frame counts).

Per cell, slam: :func:`~keyshot_torch.evaluation.odometry_run.run_odometry` and
:func:`~keyshot_torch.evaluation.odometry_run.odometry_metrics` over the first ``frames`` frames, with the cell's seed
as the odometry seed; keyshot: :func:`~keyshot_torch.keyshot.pipeline.run_keyshot` at the sequence's frame
rate, scored against its ``labels.json``: boundary P/R/F1 by every rule of :mod:`.selection` the labels support
(``views``, the rule the method is judged by, needs their per-frame ``item_in_view``; ``items``; ``segments``)
and revisit P/R. The seed of a synthetic sequence is the world's seed. A cell that raises is recorded with
``status: error`` and its message; the rest of the grid goes on.
"""
from __future__ import annotations

import hashlib
import json
import time
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from ..config import from_dict, to_dict
from ..errors import InputError
from ..files import write_text_atomic
from .ablation_backends import DEFAULT_BACKEND, Done, check_backend, run_tasks
from .ablation_config import AblationConfig, Cell, expand_cells, synth_config_dict
from .ablation_report import (keyshot_markdown, keyshot_timing_markdown, results_csv_text, slam_markdown,
                              slam_timing_markdown, timing_csv_text, write_plots)

CELLS_DIR = "cells"
CACHE_DIR = "cache"
RUNS_DIR = "runs"
RESULTS_CSV = "results.csv"
RESULTS_MD = "results.md"
TIMING_CSV = "timing.csv"
TIMING_MD = "timing.md"
PROTOCOL_METHOD = "geometric"  # the variant protocol.md compares with the baseline


def _digest(data) -> str:
    return hashlib.sha1(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:10]


# ------------------------------------------------------------------------------------------------- tasks

@dataclass(frozen=True)
class WorldTask:
    """Generate one synthetic world into ``out`` unless it is there already."""

    synth: dict
    config_path: str
    out: str


@dataclass(frozen=True)
class CellTask:
    """Everything a worker needs to run one cell (plain, picklable values; paths absolute)."""

    cell: str
    kind: str
    selector: str
    params: dict
    sequence_path: str
    seed: int
    mode: str | None
    frames: int | None
    odometry: dict
    tolerance: int
    run_dir: str


def _resolved_synth(cell: Cell, frames: int | None, world_seed: int | None = None) -> dict:
    """The SynthConfig of a synthetic cell's world, every default filled in, as plain values."""
    from ..synth.config import SynthConfig

    synth = synth_config_dict(cell.sequence, cell.seed, frames, world_seed)
    return to_dict(from_dict(SynthConfig, synth, where=f"{cell.name}: synth ({cell.sequence.path})"))


def world_folder(out_dir: Path, cell: Cell, frames: int | None, world_seed: int | None = None) -> Path:
    """Where the world of a synthetic cell's sequence and seed lives in the cache (named by a hash of the
    resolved SynthConfig, so a changed default generates the world again)."""
    digest = _digest(_resolved_synth(cell, frames, world_seed))
    return out_dir / CACHE_DIR / f"{cell.sequence.name}__seed{cell.seed}__{digest}"


def generate_world_task(task: WorldTask) -> str:
    """Worker: generate the world (atomically, by :func:`generate_world`) when the cache lacks it."""
    from ..synth.config import SynthConfig
    from ..synth.generate import generate_world

    out = Path(task.out)
    if not (out / "summary.json").is_file():
        config = from_dict(SynthConfig, task.synth, where=task.config_path)
        generate_world(config, out, config_path=task.config_path, overwrite=True, progress=False)
    return str(out)


def run_cell_task(task: CellTask) -> dict:
    """Worker: run one cell; returns its measurements (the row's kind-specific columns)."""
    return _slam_cell(task) if task.kind == "slam" else _keyshot_cell(task)


def _slam_cell(task: CellTask) -> dict:
    from ..odometry import OdometryConfig
    from ..sources.euroc import EurocSequence
    from .odometry_run import odometry_metrics, run_odometry, write_odometry

    sequence = EurocSequence(task.sequence_path)
    config = from_dict(OdometryConfig, {**task.odometry, "mode": task.mode, "seed": task.seed},
                       where=f"{task.cell}: odometry")
    started = time.perf_counter()
    result, params = run_odometry(sequence, task.selector, task.params, config, progress=False, stop=task.frames)
    wall_s = time.perf_counter() - started
    metrics, _ = odometry_metrics(sequence, result)
    metrics.update(selector=task.selector, selector_params=params, mode=task.mode, sequence=task.sequence_path)
    write_odometry(result, metrics, None, task.run_dir)
    ms = result.ms_per_frame()
    ate, ate_kf, ate_sim3 = metrics["ate"] or {}, metrics["ate_keyframes"] or {}, metrics["ate_sim3"] or {}
    map_stats = metrics.get("map") or {}
    return {"frames": result.frames, "keyframes": len(result.keyframes), "wall_s": wall_s,
            "keyframes_inserted": map_stats.get("keyframes_inserted"),
            "keyframes_alive": map_stats.get("keyframes_alive"), "ate_sim3_rmse_m": ate_sim3.get("rmse"),
            "tracking_failures": len(result.failures), "ate_rmse_m": ate.get("rmse"), "ate_mean_m": ate.get("mean"),
            "ate_median_m": ate.get("median"), "ate_max_m": ate.get("max"), "ate_keyframes_rmse_m": ate_kf.get("rmse"),
            **{f"{stage}_ms_per_frame": ms.get(stage) for stage in ("front_end", "selector")},
            "back_end_ms_per_frame": ms.get("tracking", 0.0) + ms.get("local_mapping", 0.0),
            "total_ms_per_frame": sum(ms.values()), "message": metrics.get("note", "")}


def _keyshot_cell(task: CellTask) -> dict:

    from ..keyshot.config import KeyShotConfig
    from ..keyshot.pipeline import run_keyshot
    from ..sources.open import open_sequence
    from ..sources.labels import read_labels
    from ..synth.trajectory import cut_labels
    from .selection import boundaries_of_segments, boundary_scores, revisit_scores, rules_of, true_boundaries

    config = from_dict(KeyShotConfig, task.params, where=f"{task.cell}: params")
    source = open_sequence(task.sequence_path)
    labels = read_labels(Path(task.sequence_path) / "labels.json")
    started = time.perf_counter()
    result = run_keyshot(source, config, progress=False, limit=task.frames)
    wall_s = time.perf_counter() - started
    if labels["frames"] > result.frames:
        labels = cut_labels(labels, result.frames)
    predicted = boundaries_of_segments(s.start for s in result.segments)
    row = {"frames": result.frames, "keyframes": len(result.keyframes), "segments": len(result.segments),
           "loop_closures": len(result.loop_closures), "wall_s": wall_s,
           "ms_per_frame": 1e3 * wall_s / max(result.frames, 1)}
    for rule in rules_of(labels):  # views only when the labels carry item_in_view
        precision, recall, f1 = boundary_scores(predicted, true_boundaries(labels, rule), task.tolerance)
        row.update({f"{rule}_precision": precision, f"{rule}_recall": recall, f"{rule}_f1": f1})
    row["revisit_precision"], row["revisit_recall"] = revisit_scores(result.loop_closures, labels)
    return row


# ------------------------------------------------------------------------------------------------ runner

@dataclass(frozen=True)
class AblationRun:
    """What :func:`run_ablation` did: every cell's row (grid order) and the counts."""

    rows: list
    computed: int
    skipped: int
    worlds_generated: int
    seconds: float
    workers: int  # the most tasks that could run at once (0 when nothing ran)


def resolved_settings(config: AblationConfig, cell: Cell) -> dict:
    """The settings a cell runs with, every default filled in, as plain values.

    slam: the selector's config (after the mode's defaults of ``selector_params_for_mode``) and the
    :class:`~keyshot_torch.odometry.OdometryConfig`; keyshot: the :class:`KeyShotConfig` (``fps`` as set; None
    takes the sequence's rate); a synthetic sequence adds its :class:`~keyshot_torch.synth.config.SynthConfig`.
    """
    settings = ({"synth": _resolved_synth(cell, config.frames, config.world_seed)} if cell.sequence.synthetic
                else {})
    if config.kind == "keyshot":
        from ..keyshot.config import KeyShotConfig

        settings["keyshot"] = to_dict(from_dict(KeyShotConfig, cell.variant.params, where=f"{cell.name}: params"))
        return settings
    from ..odometry import OdometryConfig
    from ..selectors import SELECTORS
    from .odometry_run import selector_params_for_mode

    selector = cell.variant.selector
    params = selector_params_for_mode(selector, cell.variant.params, cell.mode)
    settings["selector"] = to_dict(from_dict(SELECTORS[selector][1], params, where=f"{cell.name}: params"))
    settings["odometry"] = to_dict(from_dict(OdometryConfig, {**config.odometry, "mode": cell.mode,
                                                              "seed": cell.seed}, where=f"{cell.name}: odometry"))
    return settings


def _identity(config: AblationConfig, cell: Cell) -> dict:
    definition = {"kind": config.kind, "selector": cell.variant.selector, "sequence": str(cell.sequence.path),
                  "seed": cell.seed, "mode": cell.mode, "frames": config.frames, "tolerance": config.tolerance,
                  "settings": resolved_settings(config, cell)}
    identity = {"cell": cell.name, "kind": config.kind, "variant": cell.variant.name,
                "selector": cell.variant.selector, "sequence": cell.sequence.name, "seed": cell.seed, "mode": cell.mode,
                "definition": _digest(definition)}
    if cell.variant.sweep is not None:
        identity.update(sweep=cell.variant.sweep, sweep_param=cell.variant.sweep_param,
                        sweep_value=cell.variant.sweep_value)
    return identity


def _finished_row(path: Path, identity: dict) -> dict | None:
    try:
        row = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if row.get("status") == "ok" and row.get("definition") == identity["definition"]:
        return row
    return None


def run_ablation(config: AblationConfig, out_dir: str | Path, backend: str = DEFAULT_BACKEND,
                 workers: int | None = None, ray_address: str | None = None, progress: bool = True) -> AblationRun:
    """Run the grid of ``config`` into ``out_dir`` (module docstring) and write the results.

    Raises:
        InputError: ``out_dir`` is a file; a bad backend or worker count; ray missing for the ray backend.
    """
    out_dir = Path(out_dir).resolve()
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"{out_dir}: exists and is not a folder")
    check_backend(backend, workers)
    started = time.perf_counter()
    for sub in (CELLS_DIR, CACHE_DIR, RUNS_DIR):
        (out_dir / sub).mkdir(parents=True, exist_ok=True)
    cells = expand_cells(config)
    identities = [_identity(config, cell) for cell in cells]
    rows: list[dict | None] = [_finished_row(out_dir / CELLS_DIR / f"{cell.name}.json", identity)
                               for cell, identity in zip(cells, identities)]
    todo = [i for i, row in enumerate(rows) if row is None]
    sequence_paths = {i: str(cells[i].sequence.path) for i in todo}
    worlds: dict[str, WorldTask] = {}
    for i in todo:
        cell = cells[i]
        if cell.sequence.synthetic:
            folder = world_folder(out_dir, cell, config.frames, config.world_seed)
            sequence_paths[i] = str(folder)
            if not (folder / "summary.json").is_file():
                synth = synth_config_dict(cell.sequence, cell.seed, config.frames, config.world_seed)
                worlds.setdefault(str(folder), WorldTask(synth, str(cell.sequence.path), str(folder)))
    world_tasks = list(worlds.values())
    world_errors: dict[str, str] = {}
    parallel = [0]  # the worker counts the backend reports
    with tqdm(total=len(world_tasks) + len(todo), desc=f"ablation {config.kind}", unit="task",
              disable=not progress) as bar:
        if world_tasks:
            bar.set_postfix_str("generating worlds")
            with closing(run_tasks(generate_world_task, world_tasks, backend, workers, ray_address,
                                   parallel.append)) as outcomes:
                for index, outcome in outcomes:
                    if not isinstance(outcome, Done):
                        world_errors[world_tasks[index].out] = f"world generation failed: {outcome.message}"
                    bar.update(1)
        bar.set_postfix_str("running cells")
        tasks, task_rows = [], []
        for i in todo:
            identity = {**identities[i], "sequence_path": sequence_paths[i]}
            if sequence_paths[i] in world_errors:
                rows[i] = _record(out_dir, {**identity, "status": "error", "message": world_errors[sequence_paths[i]]})
                bar.update(1)
                continue
            cell = cells[i]
            run_dir = out_dir / RUNS_DIR / cell.name
            tasks.append(CellTask(cell.name, config.kind, cell.variant.selector, cell.variant.params,
                                  sequence_paths[i], cell.seed, cell.mode, config.frames, config.odometry,
                                  config.tolerance, str(run_dir)))
            task_rows.append((i, identity, run_dir))
        failures = 0
        with closing(run_tasks(run_cell_task, tasks, backend, workers, ray_address, parallel.append)) as outcomes:
            for index, outcome in outcomes:
                i, identity, run_dir = task_rows[index]
                if isinstance(outcome, Done):
                    row = {**identity, "status": "ok", **outcome.value}
                    if config.kind == "slam":
                        row["run_dir"] = run_dir.relative_to(out_dir).as_posix()
                else:
                    failures += 1
                    row = {**identity, "status": "error", "message": outcome.message, "traceback": outcome.detail}
                rows[i] = _record(out_dir, row)
                bar.update(1)
                bar.set_postfix(failed=failures)
    write_results(config, rows, out_dir)
    return AblationRun(rows, len(todo), len(cells) - len(todo), len(world_tasks) - len(world_errors),
                       time.perf_counter() - started, max(parallel))


def _record(out_dir: Path, row: dict) -> dict:
    write_text_atomic(out_dir / CELLS_DIR / f"{row['cell']}.json", json.dumps(row, indent=1, default=str) + "\n")
    return row


def _relative_sequence(row: dict, out_dir: Path) -> dict:
    """``row`` with a ``sequence_path`` inside ``out_dir`` (a cached world) relative to it."""
    path = row.get("sequence_path")
    if path and Path(path).is_relative_to(out_dir):
        return {**row, "sequence_path": Path(path).relative_to(out_dir).as_posix()}
    return row


def write_results(config: AblationConfig, rows: list[dict], out_dir: Path) -> list[str]:
    """``results.csv``, ``results.md``, the plots, ``timing.csv`` and ``timing.md`` of ``rows``; returns the plot
    file names."""
    write_text_atomic(out_dir / RESULTS_CSV, results_csv_text([_relative_sequence(r, out_dir) for r in rows],
                                                              config.kind))
    write_text_atomic(out_dir / TIMING_CSV, timing_csv_text(rows, config.kind))
    title = f"Ablation {config.source.stem if config.source else ''} ({config.kind})".replace("  ", " ")
    if config.kind == "slam":
        text = slam_markdown(rows, title, config.baseline, len(config.seeds))
        timing = slam_timing_markdown(rows, title, config.baseline)
    else:
        text = keyshot_markdown(rows, title, len(config.seeds), config.tolerance)
        timing = keyshot_timing_markdown(rows, title)
    write_text_atomic(out_dir / TIMING_MD, timing)
    plots = write_plots(rows, config.kind, out_dir)
    if config.kind == "slam":
        plots += _protocol_outputs(config, rows, out_dir)
    if plots:
        text += "\n## Plots\n\n" + "\n".join(f"![{name}]({name})" for name in plots) + "\n"
    write_text_atomic(out_dir / RESULTS_MD, text)
    return plots


def _protocol_outputs(config: AblationConfig, rows: list[dict], out_dir: Path) -> list[str]:
    """``protocol.md`` with the CDF plots and, for a grid with sweeps, ``budget.md`` with the curves; returns the
    plot file names."""
    from .budget_curves import budget_markdown, plot_budget_curves
    from .protocol import plot_ate_cdf, protocol_markdown, protocol_table

    names = [v.name for v in config.variants]
    plots = []
    if config.baseline and PROTOCOL_METHOD in names and PROTOCOL_METHOD != config.baseline:
        table = protocol_table(rows, config.baseline, PROTOCOL_METHOD)
        text = f"# Protocol: {PROTOCOL_METHOD} against {config.baseline}\n\n" + protocol_markdown(
            table, config.baseline, PROTOCOL_METHOD)
        written = plot_ate_cdf(rows, [config.baseline, PROTOCOL_METHOD], out_dir / "protocol_cdf.png")
        plots += [p.name for p in written]
        text += "".join(f"\n![{p.name}]({p.name})\n" for p in written)
        write_text_atomic(out_dir / "protocol.md", text)
    if any(v.sweep for v in config.variants):
        text = budget_markdown(rows, config.variants)
        if text:
            figure = plot_budget_curves(rows, config.variants, out_dir / "budget_curves.png")
            if figure is not None:
                plots.append(figure.name)
                text += f"\n![{figure.name}]({figure.name})\n"
            write_text_atomic(out_dir / "budget.md", text)
    return plots


def config_summary(config: AblationConfig) -> dict:
    """The grid's shape as plain values."""
    return {"kind": config.kind, "variants": len(config.variants), "sequences": len(config.sequences),
            "seeds": len(config.seeds), "modes": len(config.modes) or 1, "frames": config.frames or 0}


__all__ = ["AblationRun", "CellTask", "WorldTask", "config_summary", "resolved_settings", "run_ablation",
           "run_cell_task", "write_results"]
