"""Key-frame stereo(-inertial) or mono-inertial odometry with one selector, scored by ATE.

Outputs in ``out_dir`` (all computed first, written to a temporary folder next to it, then each file moved
into ``out_dir`` by an atomic rename, so a failed run leaves no partial output):

* ``trajectory.tum``: every frame's **body** pose ``T_world_body`` (the EuRoC ground truth's frame, so the file
  compares directly with it, e.g. by ``keyshot ate``), in the odometry's world frame;
* ``keyframes.tum``: the key-frames' body poses; ``keyframes.csv``: ``t_ns,frame_index,reason``;
* ``metrics.json``: always written. ``groundtruth`` says whether the sequence has one. With it: ``ate`` and
  ``ate_keyframes`` (``ErrorStats.to_dict()`` after an SE(3) Umeyama alignment, plus ``alignment``
  ``{R, t}``), ``ate_sim3`` (the same after a Sim(3) alignment; its ``scale`` is the factor applied to the
  estimate), ``rpe`` (consecutive 1 s frame pairs, ``delta`` and ``unit``); without it (or when there are too
  few poses to align) those keys are null and ``note`` says why. Always: ``frames``, ``keyframes`` (count),
  ``keyframe_reasons``, ``tracking_failures`` (count) and ``failures`` (each with frame, stage, detail and
  recovery), ``map`` (``keyframes_inserted``, ``keyframes_culled``, ``keyframes_alive``, ``map_points`` at
  the end, ``map_points_culled``, ``observations_erased``, ``map_points_refound``), in stereo-inertial mode
  ``imu`` (``gaps`` longer than ``imu_max_gap_s``, run vision-only: ``frames_without_imu``,
  ``keyframe_pairs_without_imu_factor``; :attr:`~keyshot_torch.odometry.stereo_vo.OdometryResult.imu`), and
  the run's settings; no wall-clock time, so two identical runs write
  identical files;
* ``timing.json``: ``time_per_frame_ms`` ``{front_end, tracking, selector, local_mapping}``
  (:func:`odometry_timing`), the only output that differs between two identical runs;
* ``trajectory.png`` (with ground truth): top view and error over time (evaluation/plots).

In mono-inertial mode ``metrics.json`` also holds ``initialisation`` (when the map and the IMU were
initialised, failed attempts, scale and biases; :class:`~keyshot_torch.odometry.mono_vo.MonoInertialOdometry`)
and ``timing.json`` an ``initialisation`` stage.

Selector parameters follow the mode where the user leaves them unset: ORB-SLAM3's ``sensor`` is ``stereo``,
``imu_stereo`` or ``imu_monocular``, and the geometric selector's IMU trigger is on only in the inertial modes
(a vision-only run uses no IMU anywhere).
"""
from __future__ import annotations

import json
from pathlib import Path

from ..config import from_dict, load_yaml
from ..errors import InputError
from ..files import staged_files, write_timing
from ..odometry import OdometryConfig, OdometryResult, StereoOdometry
from ..odometry.backend import ImuModel, largest_gap
from ..odometry.config import MODES
from ..odometry.mono_vo import MonoInertialOdometry
from ..selectors import make_selector, sensor_params
from ..sources.euroc import GROUNDTRUTH_DIR, EurocSequence
from ..sources.keyframes_csv import write_keyframes_csv
from ..sources.trajectory_io import write_tum
from ..stream import discard, drive
from ..types import Trajectory
from .ate import ErrorStats, associate, ate, fit_alignment, rpe, transform_trajectory
from .plots import plot_trajectories


def selector_params_for_mode(selector_name: str, params: dict | None, mode: str) -> dict:
    """``params`` with the mode-dependent defaults of the module docstring filled in (never overriding): a stereo
    rig or the left camera alone (mono-inertial), with an IMU in the inertial modes
    (:func:`~keyshot_torch.selectors.sensor_params`)."""
    return sensor_params(selector_name, params, stereo=mode != "mono-inertial", imu=mode.endswith("-inertial"))


def load_odometry_config(config_path: str | Path | None, mode: str) -> OdometryConfig:
    """The odometry settings from a YAML mapping of :class:`OdometryConfig` fields (or the defaults); the
    ``mode`` argument wins over a ``mode`` key of the file."""
    if mode not in MODES:
        raise InputError(f"odometry mode {mode!r}: expected one of {', '.join(MODES)}")
    data = load_yaml(config_path) if config_path is not None else {}
    data["mode"] = mode
    return from_dict(OdometryConfig, data, where=str(config_path) if config_path else "odometry config")


def check_imu_gaps(sequence: EurocSequence, stop: int | None, max_gap_s: float) -> None:
    """InputError naming the first gap longer than ``max_gap_s`` between IMU samples (or before the first /
    after the last one) within the frames ``[0, stop)``."""
    frames_ns = sequence.cam0_t_ns[:stop]
    if len(frames_ns) == 0:
        return
    start_ns, length_ns = largest_gap(sequence.imu, int(frames_ns[0]), int(frames_ns[-1]))
    if length_ns * 1e-9 > max_gap_s:
        raise InputError(f"{sequence.mav0}: imu0 has a gap of {length_ns * 1e-9:.3f} s (more than {max_gap_s} s) "
                         f"after {start_ns} ns; the mono-inertial odometry needs the IMU throughout")


def run_odometry(sequence: EurocSequence, selector_name: str, selector_params: dict | None,
                 config: OdometryConfig, progress: bool = True, stop: int | None = None
                 ) -> tuple[OdometryResult, dict]:
    """Run the odometry over ``sequence`` (frames ``[0, stop)``); returns the result and the selector params."""
    if sequence.rig is None and not config.monocular:
        raise InputError(f"{sequence.mav0}: the stereo odometry needs cam0 and cam1")
    params = selector_params_for_mode(selector_name, selector_params, config.mode)
    selector = make_selector(selector_name, params)
    imu = gravity = None
    if sequence.T_body_imu is not None and len(sequence.imu):
        imu = ImuModel(sequence.T_body_imu, sequence.imu_noise, config.gravity_m_s2)
        t0 = int(sequence.cam0_t_ns[0])
        gravity = sequence.imu.between(t0 - 1, t0 + int(config.gravity_init_s * 1e9))
    if config.inertial and imu is None:
        raise InputError(f"{sequence.mav0}: mode {config.mode!r} needs imu0 (data.csv and sensor.yaml)")
    total = len(sequence) if stop is None else min(stop, len(sequence))
    if config.monocular:
        check_imu_gaps(sequence, stop, config.imu_max_gap_s)
        odometry = MonoInertialOdometry(sequence.cam0, selector, config, imu=imu)
        frames = sequence.cam0_frames(0, stop, gray=True)
    else:
        odometry = StereoOdometry(sequence.rig, selector, config, imu=imu, gravity_samples=gravity)
        frames = sequence.stereo_frames(0, stop, gray=True)
    drive(frames, odometry, each=discard, progress=progress, desc=f"odometry {selector_name} {config.mode}",
          total=total)
    result = odometry.result()
    return result, params


def aligned_stats(ref: Trajectory, est: Trajectory, align: str = "se3"
                  ) -> tuple[dict | None, ErrorStats | None, Trajectory | None, str | None]:
    """ATE after an ``align`` ("se3" or "sim3") alignment as a dict with its alignment, the stats, the aligned
    estimate, or a reason it failed."""
    try:
        stats = ate(ref, est, align)
        ref_index, est_index = associate(ref, est)
        R, t, scale = fit_alignment(est.positions_xyz[est_index], ref.positions_xyz[ref_index], align)
    except InputError as exc:
        return None, None, None, str(exc)
    return ({**stats.to_dict(), "alignment_R": R.tolist(), "alignment_t": t.tolist()}, stats,
            transform_trajectory(est, R, t, scale), None)


def odometry_metrics(sequence: EurocSequence, result: OdometryResult) -> tuple[dict, tuple | None]:
    """``metrics.json`` content (see the module docstring) and, with ground truth, ``(ref, aligned, stats)``
    for the plot."""
    reasons: dict[str, int] = {}
    for d in result.keyframes:
        reasons[str(d.reason)] = reasons.get(str(d.reason), 0) + 1
    metrics = {"groundtruth": sequence.groundtruth is not None, "ate": None, "ate_sim3": None,
               "ate_keyframes": None, "rpe": None, "frames": result.frames, "keyframes": len(result.keyframes),
               "keyframe_reasons": reasons, "tracking_failures": len(result.failures),
               "failures": [f.to_dict() for f in result.failures], "map": dict(result.map_stats)}
    if result.imu:
        metrics["imu"] = dict(result.imu)
    if result.initialisation is not None:
        metrics["initialisation"] = result.initialisation
    if sequence.groundtruth is None:
        metrics["note"] = f"no ground truth ({sequence.mav0 / GROUNDTRUTH_DIR} is absent): ATE and RPE not computed"
        return metrics, None
    ref = sequence.groundtruth
    notes = []
    metrics["ate"], stats, aligned, why = aligned_stats(ref, result.trajectory)
    if why:
        notes.append(f"ate: {why}")
    metrics["ate_sim3"], _, _, why_sim3 = aligned_stats(ref, result.trajectory, "sim3")
    if why_sim3:
        notes.append(f"ate_sim3: {why_sim3}")
    metrics["ate_keyframes"], _, _, why_kf = aligned_stats(ref, result.keyframe_trajectory)
    if why_kf:
        notes.append(f"ate_keyframes: {why_kf}")
    delta = max(1, int(round(sequence.fps))) if sequence.fps > 0 else 1
    try:
        metrics["rpe"] = {**rpe(ref, result.trajectory, delta=delta, unit="frames").to_dict(), "delta": delta,
                          "unit": "frames"}
    except InputError as exc:
        notes.append(f"rpe: {exc}")
    if notes:
        metrics["note"] = "; ".join(notes)
    return metrics, (ref, aligned, stats) if stats is not None else None


def odometry_timing(result: OdometryResult) -> dict:
    """``timing.json`` content: ``time_per_frame_ms`` per stage (``front_end``, ``tracking``, ``selector``,
    ``local_mapping``)."""
    return {"time_per_frame_ms": result.ms_per_frame()}


ODOMETRY_FILES = ("trajectory.tum", "keyframes.tum", "keyframes.csv", "metrics.json", "timing.json", "trajectory.png")


def write_odometry(result: OdometryResult, metrics: dict, plot: tuple | None, out_dir: str | Path,
                   inputs=()) -> Path:
    """Write the outputs (module docstring) into ``out_dir``, every file complete before any appears; ``inputs``
    as for :func:`~keyshot_torch.files.check_output`."""
    out_dir = Path(out_dir)
    with staged_files(out_dir, inputs=inputs) as staging:
        write_tum(staging / "trajectory.tum", result.trajectory)
        write_tum(staging / "keyframes.tum", result.keyframe_trajectory)
        write_keyframes_csv(staging / "keyframes.csv", result.keyframes)
        (staging / "metrics.json").write_text(json.dumps(metrics, indent=1) + "\n")
        write_timing(staging, odometry_timing(result))
        if plot is not None:
            plot_trajectories(*plot, staging / "trajectory.png")
    return out_dir
