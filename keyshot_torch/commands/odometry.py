"""``keyshot odometry``: the command around :mod:`keyshot_torch.evaluation.odometry_run` (outputs described there)."""
from __future__ import annotations

from pathlib import Path

from ..config import to_dict
from ..errors import InputError
from ..evaluation.odometry_run import (ODOMETRY_FILES, load_odometry_config, odometry_metrics, run_odometry,
                                       write_odometry)
from ..files import check_output
from ..odometry.config import OdometryConfig
from ..sources.euroc import EurocSequence


def odometry_command(sequence: str | Path, selector_name: str, selector_params: dict | None = None,
                     mode: str = OdometryConfig.mode, config_path: str | Path | None = None,
                     out_dir: str | Path | None = None, progress: bool = True, frames: int | None = None,
                     inputs=()) -> dict:
    """The whole ``keyshot odometry`` run; returns its summary (``out_dir`` None: nothing is written).

    ``frames`` limits the run to the first frames of the sequence (None: all). ``inputs``: other files the
    caller read (e.g. the selector's parameter file); no output may write over them, the sequence or the config.

    Raises:
        InputError: bad mode, selector or parameters, a sequence without cam1 (or without imu0 in
            an inertial mode, or, in mono-inertial mode, an IMU gap over 0.5 s), a selector needing what the front end
            does not give, a mono-inertial run that never initialises.
    """
    inputs = (sequence, config_path, *inputs)
    if out_dir is not None:
        check_output(out_dir, inputs, kind="into", names=ODOMETRY_FILES)
    config = load_odometry_config(config_path, mode)
    seq = EurocSequence(sequence)
    if frames is not None and frames < 1:
        raise InputError(f"odometry frames: expected a positive frame count, got {frames}")
    result, params = run_odometry(seq, selector_name, selector_params, config, progress, stop=frames)
    metrics, plot = odometry_metrics(seq, result)
    tracking = "local-map" if config.monocular else config.tracking  # mono-inertial always tracks on the map
    metrics.update(selector=selector_name, selector_params=params, mode=config.mode, back_end=config.back_end,
                   tracking=tracking, sequence=str(seq.root), config=to_dict(config))
    if out_dir is not None:
        write_odometry(result, metrics, plot, out_dir, inputs)
    summary = {"selector": selector_name, "mode": config.mode, "back_end": config.back_end, "tracking": tracking,
               "frames": result.frames, "keyframes": len(result.keyframes),
               "tracking_failures": len(result.failures),
               "ate_rmse_m": metrics["ate"]["rmse"] if metrics["ate"] else None,
               "ate_sim3_rmse_m": metrics["ate_sim3"]["rmse"] if metrics["ate_sim3"] else None,
               "ate_keyframes_rmse_m": metrics["ate_keyframes"]["rmse"] if metrics["ate_keyframes"] else None}
    summary.update({f"{k}_ms_per_frame": v for k, v in result.ms_per_frame().items()})
    if out_dir is not None:
        summary["out_dir"] = str(out_dir)
    return summary
