"""Trajectory error metrics: absolute (ATE) and relative (RPE) translation error, as evo defines them.

The definitions follow evo 1.38 (``evo_ape`` / ``evo_rpe``), so numbers agree with evo to rounding:

* **Association** (:func:`associate`): evo's ``sync.associate_trajectories`` with ``nearest_time``. Every pose
  of the trajectory with *fewer* poses (the estimate when both have as many) takes the nearest-in-time pose of
  the other, ties going to the earlier one, and is kept when the time difference is at most ``max_diff_s``.
  The match is not one-to-one: two short-side poses may share a long-side pose. ``offset_s`` is added to the
  estimate's times. Repeated and unsorted times count and match as in evo (which keeps every row of a file):
  read files with ``read_trajectory(order="file")``, as ``keyshot ate`` does, to score what evo scores.
  KITTI poses have no times: see :func:`ate_by_index`.
* **Alignment** of the estimate onto the reference from the associated positions, like
  ``evo_ape --align [--correct_scale]``: ``p' = s R p + t``, orientations ``R q``. ``"se3"`` and ``"sim3"``
  use Umeyama (1991); ``"posyaw"`` is the 4-DOF alignment (yaw about gravity z + translation) of
  visual-inertial runs, whose roll and pitch are observable; ``"none"`` leaves the estimate as it is.
* **ATE** (:func:`ate`): ``evo_ape -r trans_part``: the norms of ``p_ref - p_est`` at the associated poses.
* **RPE** (:func:`rpe`): ``evo_rpe -r trans_part`` with consecutive pairs (``--all_pairs`` off): for each pair
  (i, j) of associated poses, ``E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)`` (Q reference, P estimate) and the error is
  ``||trans(E)||``.
* **Statistics** (:class:`ErrorStats`) as evo's: RMSE, mean, median, population std (numpy's default),
  min, max, SSE (sum of squared errors).

All functions are pure: inputs are never modified.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ..errors import InputError, ShapeError
from ..geometry import umeyama
from ..types import Trajectory

Alignment = Literal["none", "se3", "sim3", "posyaw"]
ALIGNMENTS = ("none", "se3", "sim3", "posyaw")
DEFAULT_ALIGNMENT: Alignment = "se3"
"""The alignment of the ATE by default (``evo_ape --align``)."""
MAX_DIFF_S = 0.01
"""The largest time difference (s) of associated poses by default (evo's ``max_diff``)."""
_MIN_POSES = {"none": 1, "se3": 3, "sim3": 3, "posyaw": 2}
# A covariance singular value this small relative to the largest means the positions are collinear.
_DEGENERATE_RATIO = 1e-12
# Elements of the time-difference matrix per block of evo's linear search (unsorted times): 32 MB.
_LINEAR_SEARCH_BLOCK = 1 << 22


@dataclass(frozen=True)
class ErrorStats:
    """Statistics of a set of translation errors (metres), with the alignment that preceded them.

    Attributes:
        rmse, mean, median, std, min, max, sse: of ``errors``; ``std`` is the population std and ``sse``
            the sum of squared errors (as evo).
        count: number of errors.
        scale: the alignment's scale factor applied to the estimate (1.0 unless ``alignment`` is ``"sim3"``).
        alignment: one of ``"none"``, ``"se3"``, ``"sim3"``, ``"posyaw"``.
        errors: the individual errors.
        t_ns: the estimate's time of each error (for RPE, the time of the pair's second pose).

    Shape:
        errors: ``(M,)`` float; t_ns: ``(M,)`` int64.
    """

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    sse: float
    count: int
    scale: float
    alignment: str
    errors: np.ndarray = field(repr=False)
    t_ns: np.ndarray = field(repr=False)

    @staticmethod
    def from_errors(errors: np.ndarray, t_ns: np.ndarray, scale: float, alignment: str) -> "ErrorStats":
        errors = np.asarray(errors, dtype=float)
        return ErrorStats(
            rmse=float(np.sqrt(np.mean(errors**2))), mean=float(np.mean(errors)),
            median=float(np.median(errors)), std=float(np.std(errors)), min=float(np.min(errors)),
            max=float(np.max(errors)), sse=float(np.sum(errors**2)), count=int(len(errors)), scale=float(scale),
            alignment=alignment,
            errors=errors, t_ns=np.asarray(t_ns, dtype=np.int64))

    def to_dict(self) -> dict:
        """The scalar fields: ``rmse, mean, median, std, min, max, sse, count, scale, alignment``."""
        keys = ("rmse", "mean", "median", "std", "min", "max", "sse", "count", "scale", "alignment")
        return {key: getattr(self, key) for key in keys}


# --------------------------------------------------------------------------------------------- association

def associate(ref: Trajectory, est: Trajectory, max_diff_s: float = MAX_DIFF_S,
              offset_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Match poses of ``ref`` and ``est`` by time, as evo's ``associate_trajectories`` (see module doc).

    Times are compared as the float64 seconds evo reads from the files (``Trajectory.t_s``; without them
    ``t_ns / 1e9`` correctly rounded, which is what evo reads from a TUM file with these times) with evo's
    arithmetic, because real files have exact ties (fr2/desk: an estimate stamp 1.65 ms from two
    ground-truth stamps) that evo breaks by the rounding of the float differences. Like evo: when the longer
    trajectory's times (after the offset) are sorted, repeats allowed, each pose of the shorter one takes the
    nearer of its two neighbours; when they are not, the first pose at the smallest absolute difference
    (evo's linear search, with no test of the time span).

    Args:
        max_diff_s: largest accepted time difference, seconds.
        offset_s: added to the estimate's times before matching.

    Returns:
        ``(ref_index, est_index)``: int64 ``(M,)`` each, in the row order of the trajectory with fewer poses
        (the estimate when both have as many); pair k is ``ref[ref_index[k]]`` with ``est[est_index[k]]``.

    Raises:
        InputError: a trajectory is empty, ``max_diff_s`` is negative, or no pair is within ``max_diff_s``
            (the message gives both time spans).
    """
    if len(ref) == 0 or len(est) == 0:
        raise InputError(f"associate: empty trajectory (ref has {len(ref)} poses, est has {len(est)})")
    if not max_diff_s >= 0:
        raise InputError(f"associate: max_diff_s={max_diff_s}: expected a number >= 0")
    ref_s, est_s = _seconds(ref), _seconds(est)
    est_is_longer = len(est) > len(ref)
    short_s, long_s = (ref_s, est_s) if est_is_longer else (est_s, ref_s)
    long_s = long_s + (offset_s if est_is_longer else -offset_s)  # evo shifts the longer one
    if np.all(np.diff(long_s) >= 0):
        short_index, long_index = _nearest_in_sorted(short_s, long_s, max_diff_s)
    else:
        short_index, long_index = _nearest_by_linear_search(short_s, long_s, max_diff_s)
    if len(short_index) == 0:
        est_s = est_s + offset_s
        overlap = ref_s.min() <= est_s.max() + max_diff_s and est_s.min() <= ref_s.max() + max_diff_s
        problem = "no pair of timestamps is within" if overlap else "the time spans do not overlap, even with"
        raise InputError(
            f"associate: {problem} max_diff_s={max_diff_s}: ref spans [{ref_s.min():.6f}, {ref_s.max():.6f}] s, "
            f"est spans [{est_s.min():.6f}, {est_s.max():.6f}] s (after offset_s={offset_s})")
    return (short_index, long_index) if est_is_longer else (long_index, short_index)


def _nearest_in_sorted(short_s: np.ndarray, long_s: np.ndarray,
                       max_diff_s: float) -> tuple[np.ndarray, np.ndarray]:
    """evo's binary search (``long_s`` sorted): the nearer neighbour, the earlier one on a tie."""
    upper = np.minimum(np.searchsorted(long_s, short_s, side="right"), len(long_s) - 1)
    diff_upper = long_s[upper] - short_s
    diff_lower = np.where(upper > 0, short_s - long_s[upper - 1], np.inf)
    in_range = (short_s >= long_s[0] - max_diff_s) & (short_s <= long_s[-1] + max_diff_s)
    take_upper = (diff_upper <= max_diff_s) & (diff_upper < diff_lower)
    take_lower = ~take_upper & (diff_lower <= max_diff_s) & (diff_lower <= diff_upper)
    keep = in_range & (take_upper | take_lower)
    return np.flatnonzero(keep).astype(np.int64), np.where(take_upper, upper, upper - 1)[keep].astype(np.int64)


def _nearest_by_linear_search(short_s: np.ndarray, long_s: np.ndarray,
                              max_diff_s: float) -> tuple[np.ndarray, np.ndarray]:
    """evo's linear search (``long_s`` unsorted): the first index of the smallest ``|long - short|``."""
    best = np.empty(len(short_s), dtype=np.int64)
    best_diff = np.empty(len(short_s))
    block = max(1, _LINEAR_SEARCH_BLOCK // len(long_s))
    for start in range(0, len(short_s), block):
        diffs = np.abs(long_s[None, :] - short_s[start:start + block, None])
        index = np.argmin(diffs, axis=1)
        best[start:start + block] = index
        best_diff[start:start + block] = diffs[np.arange(len(index)), index]
    keep = best_diff <= max_diff_s
    return np.flatnonzero(keep).astype(np.int64), best[keep]


def _seconds(traj: Trajectory) -> np.ndarray:
    """evo's float seconds of the rows: ``t_s`` when read from a file, else ``t_ns / 1e9`` correctly rounded
    (Python's int division rounds once; numpy's float path twice)."""
    if traj.t_s is not None:
        return traj.t_s
    return np.array([t / 1_000_000_000 for t in traj.t_ns.tolist()], dtype=float)


# ----------------------------------------------------------------------------------------------- alignment

def align_umeyama(source_xyz: np.ndarray, target_xyz: np.ndarray,
                  with_scale: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares similarity (or rigid) transform taking ``source`` onto ``target`` (Umeyama 1991).

    Minimises ``sum ||target_k - (s R source_k + t)||^2``; ``s = 1`` unless ``with_scale``. Same as evo's
    ``geometry.umeyama_alignment(source.T, target.T, with_scale)``.

    Shape:
        source_xyz, target_xyz: ``(N, 3)``, N >= 3. Returns ``R (3, 3)``, ``t (3,)``, ``s`` float.

    Raises:
        ShapeError: shapes differ, or not ``(N, 3)``, or non-finite values.
        InputError: fewer than 3 points, or the source or target points are collinear or coincident (the
            rotation about their line is then undetermined). evo rejects only a covariance whose second
            singular value is below machine epsilon in absolute terms; here the test is relative
            (``1e-12`` of the largest), so a scaled-down collinear set is rejected too.
    """
    source, target = _check_point_pairs(source_xyz, target_xyz, minimum=3, what="Umeyama alignment")
    R, t, s, d = umeyama(source, target, with_scale=with_scale)
    if not d[1] > _DEGENERATE_RATIO * d[0]:
        raise InputError(f"Umeyama alignment: the {len(source)} positions are collinear or coincident "
                         f"(covariance singular values {d}); the rotation is undetermined")
    return R, t, s


def align_position_yaw(source_xyz: np.ndarray, target_xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares rotation about z (yaw) and translation taking ``source`` onto ``target``; scale 1.

    The 4-DOF alignment of visual-inertial runs, where gravity fixes roll and pitch. A rotation about z leaves
    z unchanged, so the rotation minimises the x-y residual alone: with the centred x-y points ``a_k``
    (source) and ``b_k`` (target), the 2D Kabsch/Umeyama solution is ``yaw = atan2(sum a x b, sum a . b)``
    (cross and dot products). The translation is then ``mean(target) - R mean(source)``, which also takes
    the z offset from the means.

    Shape:
        source_xyz, target_xyz: ``(N, 3)``, N >= 2. Returns ``R (3, 3)``, ``t (3,)``, ``s = 1.0``.

    Raises:
        ShapeError: bad shapes or non-finite values.
        InputError: fewer than 2 points, or all source (or target) points share one x-y position (a purely
            vertical or static path), so the yaw is undetermined. Collinear x-y points are fine.
    """
    source, target = _check_point_pairs(source_xyz, target_xyz, minimum=2, what="position-yaw alignment")
    mean_source, mean_target = source.mean(axis=0), target.mean(axis=0)
    a, b = source[:, :2] - mean_source[:2], target[:, :2] - mean_target[:2]
    scale = np.sqrt(np.sum(a**2) * np.sum(b**2))
    cross = float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
    dot = float(np.sum(a * b))
    if not np.hypot(cross, dot) > _DEGENERATE_RATIO * scale:
        raise InputError(f"position-yaw alignment: the {len(source)} positions have no x-y extent "
                         "(or no x-y correlation with the target); the yaw is undetermined")
    yaw = np.arctan2(cross, dot)
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return R, mean_target - R @ mean_source, 1.0


def fit_alignment(source_xyz: np.ndarray, target_xyz: np.ndarray,
                  align: Alignment) -> tuple[np.ndarray, np.ndarray, float]:
    """``(R, t, s)`` of the chosen alignment (identity for ``"none"``). Shape: as :func:`align_umeyama`."""
    _check_alignment(align)
    if align == "none":
        _check_point_pairs(source_xyz, target_xyz, minimum=1, what="alignment 'none'")
        return np.eye(3), np.zeros(3), 1.0
    if align == "posyaw":
        return align_position_yaw(source_xyz, target_xyz)
    return align_umeyama(source_xyz, target_xyz, with_scale=align == "sim3")


def transform_trajectory(traj: Trajectory, R: np.ndarray, t: np.ndarray, s: float = 1.0) -> Trajectory:
    """A new trajectory with positions ``s R p + t`` and orientations ``R R_k`` (same times).

    Shape: R ``(3, 3)`` rotation; t ``(3,)``.
    """
    return Trajectory.from_poses(traj.t_ns.copy(), _transform_poses(traj.poses, R, t, s))


def align_estimate(ref: Trajectory, est: Trajectory, align: Alignment = DEFAULT_ALIGNMENT,
                   max_diff_s: float = MAX_DIFF_S,
                   offset_s: float = 0.0) -> Trajectory:
    """The whole estimate aligned onto the reference, the alignment fitted on the associated poses."""
    ref_index, est_index = _associate_checked(ref, est, align, max_diff_s, offset_s)
    R, t, s = fit_alignment(est.positions_xyz[est_index], ref.positions_xyz[ref_index], align)
    return transform_trajectory(est, R, t, s)


# ------------------------------------------------------------------------------------------------- metrics

def ate(ref: Trajectory, est: Trajectory, align: Alignment = DEFAULT_ALIGNMENT, max_diff_s: float = MAX_DIFF_S,
        offset_s: float = 0.0) -> ErrorStats:
    """Absolute trajectory error (translation part of evo's APE) of ``est`` against ``ref``.

    Associates by time (:func:`associate`), aligns the estimate onto the reference (``align``), and
    returns the statistics of the position error norms.

    Raises:
        ShapeError: NaN or infinity in a trajectory (the message names it and the row).
        InputError: no association, too few associated poses for the alignment (3 for se3/sim3, 2 for
            posyaw), or degenerate positions (see :func:`align_umeyama`).
    """
    ref_index, est_index = _associate_checked(ref, est, align, max_diff_s, offset_s)
    return _ate_of_matched(ref.positions_xyz[ref_index], est.positions_xyz[est_index],
                           est.t_ns[est_index], align)


def ate_by_index(ref_poses: np.ndarray, est_poses: np.ndarray, align: Alignment = DEFAULT_ALIGNMENT) -> ErrorStats:
    """ATE of pose lists without times (KITTI): pose k of the estimate is matched with pose k of the reference.

    ``t_ns`` of the result is the pose index. Trajectories read from KITTI files by ``read_trajectory``
    (``t_ns = index``) give the same numbers through :func:`ate` and :func:`rpe`, which then match by index
    too; there the longer list is cut to the shorter one, here both must have as many poses.

    Shape:
        ref_poses, est_poses: ``(N, 4, 4)`` ``T_world_x``.
    """
    ref_poses, est_poses = np.asarray(ref_poses, float), np.asarray(est_poses, float)
    for name, poses in (("ref_poses", ref_poses), ("est_poses", est_poses)):
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise ShapeError(f"ate_by_index: {name}: expected shape (N, 4, 4), got {poses.shape}")
        _check_finite_rows(f"ate_by_index: {name}", poses.reshape(len(poses), -1))
    if len(ref_poses) != len(est_poses):
        raise InputError(f"ate_by_index: ref_poses has {len(ref_poses)} poses and est_poses {len(est_poses)}: "
                         "poses without times are matched by index, so the counts must be equal")
    _check_alignment(align)
    _check_count(len(ref_poses), align)
    return _ate_of_matched(ref_poses[:, :3, 3], est_poses[:, :3, 3], np.arange(len(ref_poses)), align)


def rpe(ref: Trajectory, est: Trajectory, delta: float = 1, unit: Literal["frames", "m"] = "frames",
        align: Alignment = "none", max_diff_s: float = MAX_DIFF_S, offset_s: float = 0.0,
        pairs_from: Literal["ref", "est"] = "ref") -> ErrorStats:
    """Relative pose error, translation part, as ``evo_rpe -r trans_part --delta D --delta_unit f|m``.

    The poses are associated and aligned as in :func:`ate` (alignment only matters through its scale:
    relative poses do not change under a rigid transform). Pairs (i, j) of associated poses are consecutive:

    * ``unit="frames"``: i = 0, delta, 2 delta, ... and j = i + delta (evo's ``filter_pairs_by_index``).
    * ``unit="m"``: evo's ``filter_pairs_by_path``: walking along the path, the travelled distance since the
      last kept pose is summed step by step, and a pose is kept (and the sum reset) as soon as it is
      ``>= delta``; pairs are consecutive kept poses. evo's tolerance (``delta * rel_delta_tol``) applies
      only to ``--all_pairs``, so none is used here. The path is the reference's by default
      (``pairs_from="ref"``, ``evo_rpe --pairs_from_reference``), so every estimate is scored on the same
      pairs; ``"est"`` is evo_rpe's default.

    Raises:
        InputError: bad ``delta``/``unit``/``pairs_from``, no pair, plus the errors of :func:`ate`.
    """
    if unit not in ("frames", "m"):
        raise InputError(f"rpe: unit={unit!r}: expected 'frames' or 'm'")
    if pairs_from not in ("ref", "est"):
        raise InputError(f"rpe: pairs_from={pairs_from!r}: expected 'ref' or 'est'")
    if unit == "frames" and not (float(delta).is_integer() and delta >= 1):
        raise InputError(f"rpe: delta={delta} frames: expected a whole number >= 1")
    if not delta > 0:
        raise InputError(f"rpe: delta={delta} m: expected a distance > 0")
    ref_index, est_index = _associate_checked(ref, est, align, max_diff_s, offset_s)
    Q = ref.poses[ref_index]
    P = est.poses[est_index]
    R, t, s = fit_alignment(P[:, :3, 3], Q[:, :3, 3], align)
    P = _transform_poses(P, R, t, s)

    if unit == "frames":
        kept = np.arange(0, len(Q), int(delta))
    else:
        kept = _kept_by_path((Q if pairs_from == "ref" else P)[:, :3, 3], float(delta))
    i, j = kept[:-1], kept[1:]
    if len(i) == 0:
        raise InputError(f"rpe: delta={delta} {unit} gives no pose pair among the {len(Q)} associated poses")
    E = _rigid_inverse(_rigid_inverse(Q[i]) @ Q[j]) @ (_rigid_inverse(P[i]) @ P[j])
    errors = np.linalg.norm(E[:, :3, 3], axis=1)
    return ErrorStats.from_errors(errors, est.t_ns[est_index][j], s, align)


# ------------------------------------------------------------------------------------------------- helpers

def _ate_of_matched(ref_xyz: np.ndarray, est_xyz: np.ndarray, t_ns: np.ndarray, align: str) -> ErrorStats:
    R, t, s = fit_alignment(est_xyz, ref_xyz, align)
    aligned = s * est_xyz @ R.T + t
    return ErrorStats.from_errors(np.linalg.norm(ref_xyz - aligned, axis=1), t_ns, s, align)


def _transform_poses(poses: np.ndarray, R: np.ndarray, t: np.ndarray, s: float) -> np.ndarray:
    """``(N, 4, 4)`` poses moved by ``p -> s R p + t`` (rotations by R), as evo's ``scale`` then ``transform``."""
    moved = np.tile(np.eye(4), (len(poses), 1, 1))
    moved[:, :3, :3] = R @ poses[:, :3, :3]
    moved[:, :3, 3] = s * poses[:, :3, 3] @ R.T + t
    return moved


def _kept_by_path(positions_xyz: np.ndarray, delta_m: float) -> np.ndarray:
    steps = np.linalg.norm(np.diff(positions_xyz, axis=0), axis=1)
    kept, travelled = [0], 0.0
    for k, step in enumerate(steps, start=1):
        travelled += float(step)
        if travelled >= delta_m:
            kept.append(k)
            travelled = 0.0
    return np.array(kept, dtype=np.int64)


def _rigid_inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of ``(N, 4, 4)`` poses whose 3x3 block is a rotation."""
    Rt = np.swapaxes(T[:, :3, :3], 1, 2)
    out = np.tile(np.eye(4), (len(T), 1, 1))
    out[:, :3, :3] = Rt
    out[:, :3, 3] = -(Rt @ T[:, :3, 3, None])[:, :, 0]
    return out


def _associate_checked(ref: Trajectory, est: Trajectory, align: str, max_diff_s: float,
                       offset_s: float) -> tuple[np.ndarray, np.ndarray]:
    _check_alignment(align)
    for name, traj in (("ref", ref), ("est", est)):
        _check_finite_rows(f"{name}.positions_xyz", traj.positions_xyz)
        _check_finite_rows(f"{name}.orientations_quat_wxyz", traj.orientations_quat_wxyz)
    ref_index, est_index = associate(ref, est, max_diff_s, offset_s)
    _check_count(len(ref_index), align)
    return ref_index, est_index


def _check_alignment(align: str) -> None:
    if align not in ALIGNMENTS:
        raise InputError(f"align={align!r}: expected one of {', '.join(ALIGNMENTS)}")


def _check_count(count: int, align: str) -> None:
    needed = _MIN_POSES[align]
    if count < needed:
        raise InputError(f"{count} associated poses: alignment {align!r} needs at least {needed}")


def _check_finite_rows(name: str, values: np.ndarray) -> None:
    bad = np.flatnonzero(~np.all(np.isfinite(values), axis=1))
    if len(bad):
        raise ShapeError(f"{name}: row {bad[0]} (0-based) is not finite (NaN or infinity); "
                         f"{len(bad)} such rows in all")


def _check_point_pairs(source_xyz, target_xyz, minimum: int, what: str) -> tuple[np.ndarray, np.ndarray]:
    source, target = np.asarray(source_xyz, dtype=float), np.asarray(target_xyz, dtype=float)
    if source.ndim != 2 or source.shape[1] != 3 or source.shape != target.shape:
        raise ShapeError(f"{what}: source_xyz {source.shape} and target_xyz {target.shape}: "
                         "expected the same shape (N, 3)")
    _check_finite_rows(f"{what}: source_xyz", source)
    _check_finite_rows(f"{what}: target_xyz", target)
    if len(source) < minimum:
        raise InputError(f"{what}: {len(source)} point pairs: needs at least {minimum}")
    return source, target
