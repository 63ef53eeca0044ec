"""Trajectory files: TUM (``t[s] x y z qx qy qz qw``), EuRoC ground-truth csv and KITTI (3x4 row-major).

Readers are strict (FormatError with file and line). Quaternions are normalised (files round them; a norm
off 1 by more than 1e-2 is an error). Rows are kept by ``order``:

* ``"increasing"`` (the default, for every use that needs a function of time): the first of rows with the
  same time is kept (the TUM fr2/desk ground truth has one such pair), times that go back are an error;
* ``"file"`` (evaluation, as evo reads a file): every row in file order, repeated and decreasing times
  included; :func:`~keyshot_torch.evaluation.ate.associate` then matches them as evo does.

Times go through exact decimal text, so TUM files written here round-trip nanoseconds; each trajectory read
from a file also carries evo's float seconds of its rows (``Trajectory.t_s``). Writers are atomic.
"""
from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np

from ..errors import FormatError, InputError, ShapeError
from ..files import write_text_atomic
from . import csvio
from .euroc import EurocSequence, read_groundtruth_csv
from .euroc_writer import groundtruth_csv_text
from ..types import Trajectory

TrajectoryFormat = Literal["tum", "euroc", "kitti"]
RowOrder = Literal["increasing", "file"]


def read_tum(path: str | Path, order: RowOrder = "increasing") -> Trajectory:
    """A TUM trajectory file: ``t[s] x y z qx qy qz qw`` per line, ``#`` comments; rows by ``order``."""
    path = Path(path)
    _check_order(order)
    rows = csvio.read_rows(path, delimiter=None, widths=8)
    t_ns = np.array([csvio.seconds_to_ns(path, line, fields[0]) for line, fields in rows], dtype=np.int64)
    t_s = np.array([float(fields[0]) for _, fields in rows], dtype=np.float64)
    lines = np.array([line for line, _ in rows], dtype=int)
    # Validate every row before dropping duplicate times, so a malformed duplicate is still reported.
    values = csvio.float_columns(path, rows, 1, 7, ["tx", "ty", "tz", "qx", "qy", "qz", "qw"])
    quat_wxyz = csvio.unit_quaternions(path, values[:, [6, 3, 4, 5]], lines)
    keep = csvio.first_of_duplicates(path, t_ns, lines) if order == "increasing" else np.arange(len(rows))
    return Trajectory(t_ns[keep], values[keep, :3].copy(), quat_wxyz[keep], t_s=t_s[keep])


def _text_num(x: float) -> str:
    return repr(float(x))


def write_tum(path: str | Path, traj: Trajectory, header: str | None = "timestamp tx ty tz qx qy qz qw") -> None:
    """Write ``traj`` as TUM; times with 9 decimals (exact ns), values in their shortest exact form."""
    _check_finite(traj)
    lines = [f"# {header}"] if header else []
    q = traj.orientations_quat_wxyz
    for t, p, (w, x, y, z) in zip(traj.t_ns, traj.positions_xyz, q):
        numbers = " ".join(map(_text_num, (*p, x, y, z, w)))
        lines.append(f"{csvio.ns_to_seconds_text(t)} {numbers}")
    write_text_atomic(path, "\n".join(lines) + "\n")


def read_euroc_csv(path: str | Path, order: RowOrder = "increasing") -> Trajectory:
    """A EuRoC ground-truth style csv (``t_ns, p xyz, q wxyz[, ...]``, 8 or more columns); rows by ``order``."""
    _check_order(order)
    return read_groundtruth_csv(path, duplicates="keep_first" if order == "increasing" else "keep_all").trajectory


def write_euroc_csv(path: str | Path, traj: Trajectory, velocities_xyz: np.ndarray | None = None,
                    gyro_bias: np.ndarray | None = None, accel_bias: np.ndarray | None = None) -> None:
    """Write ``traj`` as a EuRoC ground-truth csv: 8 columns, or all 17 when any extra is given.

    Shape: each extra ``(N, 3)``; the ones not given are written as zeros in a 17-column file.
    """
    write_text_atomic(path, groundtruth_csv_text(traj, velocities_xyz, gyro_bias, accel_bias))


def read_kitti(path: str | Path) -> np.ndarray:
    """A KITTI pose file (12 numbers per line: the top 3x4 of ``T_world_cam``, row-major).

    KITTI has no times: callers associate poses by index. Shape: ``(N, 4, 4)``.
    """
    path = Path(path)
    rows = csvio.read_rows(path, delimiter=None, widths=12)
    values = csvio.float_columns(path, rows, 0, 12)
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :] = values.reshape(-1, 3, 4)
    for (line, _), R in zip(rows, poses[:, :3, :3]):
        with np.errstate(over="ignore", invalid="ignore"):  # huge entries overflow: not a rotation either
            is_rotation = np.allclose(R @ R.T, np.eye(3), atol=1e-3) and np.linalg.det(R) > 0
        if not is_rotation:
            raise FormatError(path, "the 3x3 rotation part is not a rotation matrix", line)
    return poses


def write_kitti(path: str | Path, poses: np.ndarray) -> None:
    """Write poses as KITTI (top 3x4 of each, row-major). Shape: ``poses`` ``(N, 4, 4)``."""
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ShapeError(f"poses: expected shape (N, 4, 4), got {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise ShapeError("poses: contains NaN or infinity")
    lines = [" ".join(map(_text_num, T[:3].reshape(-1))) for T in poses]
    write_text_atomic(path, "\n".join(lines) + ("\n" if lines else ""))


def guess_format(path: str | Path) -> TrajectoryFormat:
    """``euroc`` for comma-separated files, else ``tum`` (8 fields) or ``kitti`` (12), by the first data row."""
    path = Path(path)
    rows = csvio.read_rows(path, delimiter=None)
    if not rows:
        raise FormatError(path, "no data rows; cannot tell the trajectory format")
    line, fields = rows[0]
    if "," in fields[0]:
        return "euroc"
    if len(fields) == 8:
        return "tum"
    if len(fields) == 12:
        return "kitti"
    raise FormatError(path, f"{len(fields)} whitespace-separated fields: expected 8 (TUM) or 12 (KITTI), "
                            "or a comma-separated EuRoC csv", line)


def read_trajectory(path: str | Path, format: TrajectoryFormat | None = None,
                    order: RowOrder = "increasing") -> Trajectory:
    """Read a trajectory in any supported format (guessed from the content when ``format`` is None).

    A EuRoC ASL folder gives its ground truth (strictly increasing times). KITTI poses get
    ``t_ns = index`` (0, 1, 2, ...). ``order``: see the module docstring.
    """
    path = Path(path)
    _check_order(order)
    if path.is_dir():
        sequence = EurocSequence(path)
        if sequence.groundtruth is None:
            raise InputError(f"{path}: EuRoC folder without {sequence.mav0.name}/state_groundtruth_estimate0")
        return sequence.groundtruth
    if not path.is_file():
        raise InputError(f"{path}: file not found")
    format = format or guess_format(path)
    if format == "tum":
        return read_tum(path, order)
    if format == "euroc":
        return read_euroc_csv(path, order)
    if format == "kitti":
        poses = read_kitti(path)
        return Trajectory.from_poses(np.arange(len(poses), dtype=np.int64), poses)
    raise InputError(f"trajectory format {format!r}: expected one of tum, euroc, kitti")


def _check_order(order: str) -> None:
    if order not in ("increasing", "file"):
        raise InputError(f"order={order!r}: expected 'increasing' or 'file'")


def _check_finite(traj: Trajectory) -> None:
    for name in ("positions_xyz", "orientations_quat_wxyz"):
        if not np.all(np.isfinite(getattr(traj, name))):
            raise ShapeError(f"Trajectory.{name}: contains NaN or infinity")
