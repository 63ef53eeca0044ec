"""``keyshot select``: run one selector over a sequence through a front end, and write what it chose.

Outputs (written under temporary names, renamed when complete):

* ``keyframes.csv``: ``t_ns,frame_index,reason`` for every key-frame;
* ``stats.csv``: ``frame_index,t_ns`` and the selector's own per-frame stats keys.
"""
from __future__ import annotations

import csv
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from tqdm import tqdm

from ..config import load_yaml
from ..errors import InputError
from ..selectors import make_selector
from ..selectors.base import Selector
from ..sources.csvio import write_atomic
from ..types import Decision, FrameObservation

FRONT_ENDS = ("oracle", "stereo")


@dataclass(frozen=True)
class SelectionResult:
    decisions: list[Decision]
    stats: list[dict]
    front_end_ms_per_frame: float
    selector_ms_per_frame: float

    @property
    def keyframes(self) -> list[Decision]:
        return [d for d in self.decisions if d.is_keyframe]

    def reason_counts(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for d in self.keyframes:
            counts[d.reason] = counts.get(d.reason, 0) + 1
        return counts


def observations_for(path: str | Path, front_end: str, with_images: bool = False
                     ) -> tuple[Iterator[FrameObservation], int]:
    """The observation stream of ``path`` through ``front_end`` and its frame count; ``with_images`` attaches
    the (cam0 or rectified left) image to every observation."""
    if front_end not in FRONT_ENDS:
        raise InputError(f"unknown front end {front_end!r}; expected one of {', '.join(FRONT_ENDS)}")
    path = Path(path)
    if front_end == "oracle":
        from ..sources.synthetic import SyntheticSequence
        from ..tracking.oracle import OracleConfig, oracle_observations

        if not (path / "labels.json").is_file():
            raise InputError(f"{path}: the oracle front end needs a synthetic world folder (from `keyshot synth`); "
                             "use --front-end stereo for recorded data")
        sequence = SyntheticSequence(path)
        return oracle_observations(sequence, OracleConfig(with_images=with_images)), len(sequence.euroc)
    from ..sources.euroc import EurocSequence
    from ..tracking.frontend import FrontEndConfig, stereo_observations

    sequence = EurocSequence(path)
    poses = "groundtruth" if sequence.groundtruth is not None else None
    return stereo_observations(sequence, FrontEndConfig(keep_image=with_images), poses=poses), len(sequence)


def run_selection(selector: Selector, observations: Iterator[FrameObservation], total: int | None = None,
                  progress: bool = True) -> SelectionResult:
    """Drive ``selector`` over ``observations``, timing the front end and the selector separately."""
    selector.reset()
    decisions, stats = [], []
    front_s = select_s = 0.0
    bar = tqdm(total=total, desc=f"select {selector.name}", unit="frame", disable=not progress)
    iterator = iter(observations)
    while True:
        started = time.perf_counter()
        obs = next(iterator, None)
        front_s += time.perf_counter() - started
        if obs is None:
            break
        started = time.perf_counter()
        decisions.extend(selector.process(obs))
        select_s += time.perf_counter() - started
        stats.append({"frame_index": obs.index, "t_ns": obs.t_ns, **selector.last_stats})
        bar.update(1)
    decisions.extend(selector.flush())
    bar.close()
    n = max(len(stats), 1)
    return SelectionResult(decisions, stats, 1e3 * front_s / n, 1e3 * select_s / n)


def _write_csv_atomic(path: Path, header: list[str], rows: list[list]) -> None:
    def write(tmp: Path) -> None:
        with open(tmp, "w", newline="") as f:
            writer = csv.writer(f, lineterminator="\n")
            writer.writerow(header)
            writer.writerows(rows)

    write_atomic(path, write)


def write_keyframes_csv(path: str | Path, decisions) -> None:
    """``keyframes.csv`` (``t_ns,frame_index,reason``, one row per key-frame :class:`Decision`), atomically."""
    _write_csv_atomic(Path(path), ["t_ns", "frame_index", "reason"],
                      [[d.t_ns, d.frame_index, d.reason] for d in decisions])


def write_selection(result: SelectionResult, selector: Selector, out_dir: str | Path) -> None:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_keyframes_csv(out_dir / "keyframes.csv", result.keyframes)
    keys = ["frame_index", "t_ns", *selector.stats_keys]
    _write_csv_atomic(out_dir / "stats.csv", keys, [[s.get(k, "") for k in keys] for s in result.stats])


def select_command(sequence: str | Path, selector_name: str, config_path: str | Path | None, front_end: str,
                   out_dir: str | Path | None, progress: bool = True) -> dict:
    """The whole ``keyshot select`` run; returns its summary."""
    params = load_yaml(config_path) if config_path is not None else None
    selector = make_selector(selector_name, params)
    observations, total = observations_for(sequence, front_end, with_images=selector.needs_image)
    result = run_selection(selector, observations, total, progress)
    if out_dir is not None:
        write_selection(result, selector, out_dir)
    summary = {"selector": selector_name, "front_end": front_end, "frames": len(result.decisions),
               "keyframes": len(result.keyframes)}
    summary.update({f"reason {k}": v for k, v in sorted(result.reason_counts().items())})
    summary.update(front_end_ms_per_frame=result.front_end_ms_per_frame,
                   selector_ms_per_frame=result.selector_ms_per_frame)
    return summary
