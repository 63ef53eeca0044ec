"""Run one selector over a sequence through a front end (``keyshot select``'s library part).

Front ends: ``oracle`` (a synthetic world's true landmark observations) and ``stereo`` (the stereo tracker on any
EuRoC folder, with its ground-truth poses when it has them).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from ..errors import InputError
from ..types import Decision, FrameObservation
from .base import Selector, drive_selector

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
        from ..synth.world import SyntheticSequence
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
    """:func:`~keyshot_torch.selectors.base.drive_selector` with the front end and the selector timed apart; each
    stats record starts with the frame's ``frame_index`` and ``t_ns``."""
    decisions, stats, run = drive_selector(selector, observations, progress=progress, total=total)
    stats = [{"frame_index": d.index, "t_ns": d.t_ns, **s} for d, s in zip(decisions, stats)]
    return SelectionResult(decisions, stats, run.ms_per_item(run.read_s), run.ms_per_item(run.process_s))
