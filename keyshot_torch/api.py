"""One call per main job, as the package's top level offers them: ``keyshot_torch.keyshots``, ``select`` and
``run_odometry``.

Each call opens its input, runs the job through the one frame loop and returns a typed result; bad input raises a
:class:`~keyshot_torch.errors.KeyshotError` naming what is wrong. The command line wraps the same calls and adds
the files it writes.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from .config import from_dict
from .errors import InputError
from .evaluation import odometry_run
from .keyshot.config import KeyShotConfig
from .keyshot.pipeline import run_keyshot
from .keyshot.result import KeyShotResult
from .odometry import OdometryConfig, OdometryResult
from .odometry.config import MODES
from .selectors import make_selector
from .selectors.run import SelectionResult, observations_for, run_selection
from .sources.euroc import EurocSequence


def keyshots(video: str | Path, config: KeyShotConfig | dict | None = None, *, progress: bool = False
             ) -> KeyShotResult:
    """The key-shot method over a video file, an image folder or a EuRoC folder (cam0): segments with their
    key-shot, key-frames, revisits and the per-frame curves (the content of ``keyshots.json``).

    ``config``: a :class:`KeyShotConfig`, a mapping of its fields, or None for the published settings.
    """
    return run_keyshot(video, _config(KeyShotConfig, config), progress=progress)


def select(sequence: str | Path, selector: str = "geometric", params: dict | None = None, *,
           front_end: str = "stereo", progress: bool = False) -> SelectionResult:
    """One registered key-frame selector (``keyshot selectors`` lists them) over a EuRoC or synthetic folder,
    through the ``stereo`` tracker or, for a synthetic world, the ``oracle`` front end; one decision per frame."""
    chosen = make_selector(selector, params)
    observations, total = observations_for(sequence, front_end, with_images=chosen.needs_image)
    return run_selection(chosen, observations, total, progress)


@dataclass(frozen=True)
class OdometryRun:
    """An odometry run: the poses and key-frames (``result``), the selector's parameters after the mode's
    defaults, and ``metrics`` (what ``metrics.json`` holds: ATE and RPE against the ground truth when the
    sequence has one, key-frame counts, failures, time per frame)."""

    result: OdometryResult
    selector_params: dict
    metrics: dict


def run_odometry(sequence: str | Path, selector: str = "geometric", params: dict | None = None, *,
             mode: str = OdometryConfig.mode, config: OdometryConfig | dict | None = None,
             frames: int | None = None, progress: bool = False) -> OdometryRun:
    """The key-frame stereo(-inertial) odometry over a EuRoC folder with ``selector`` deciding the key-frames,
    scored by ATE when the folder has ground truth; ``frames`` limits the run to the first frames."""
    if mode not in MODES:
        raise InputError(f"odometry mode {mode!r}: expected one of {', '.join(MODES)}")
    odometry_config = dataclasses.replace(_config(OdometryConfig, config), mode=mode)
    if frames is not None and (isinstance(frames, bool) or frames < 1):
        raise InputError(f"odometry frames: expected a positive frame count, got {frames!r}")
    seq = EurocSequence(sequence)
    result, selector_params = odometry_run.run_odometry(seq, selector, params, odometry_config, progress, stop=frames)
    metrics, _ = odometry_run.odometry_metrics(seq, result)
    return OdometryRun(result, selector_params, metrics)


def _config(cls, value):
    if value is None or isinstance(value, cls):
        return value if value is not None else cls()
    if isinstance(value, dict):
        return from_dict(cls, value, where=cls.__name__)
    raise InputError(f"{cls.__name__}: expected the config, a mapping of its fields or None, got "
                     f"{type(value).__name__}")

