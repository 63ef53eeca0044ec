"""A smooth continuous-time trajectory and the playback of real EuRoC ground truth.

:class:`ContinuousTrajectory` is a uniform cumulative cubic B-spline: positions on R^3 and orientations on
SO(3) (``R(t) = C_i exp(b1 d_i) exp(b2 d_(i+1)) exp(b3 d_(i+2))`` with ``d_k = log(C_k^T C_(k+1))``). Both are C2,
and velocity, acceleration, body angular velocity and angular acceleration are analytic, so an IMU derived
from it is exact up to floating point.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from ..errors import InputError, ShapeError
from ..geometry import poses_from_xyz_quat, so3_exp_batch, so3_log
from ..sources.trajectory_io import read_tum
from ..types import Trajectory
from .config import EurocPlaybackConfig

# Rows: cumulative basis functions B~_0..B~_3; columns: coefficients of 1, u, u^2, u^3.
_CUMULATIVE_BASIS = np.array([[6, 0, 0, 0], [5, 3, -3, 1], [1, 3, 3, -2], [0, 0, 0, 1]], float) / 6.0
# Rows: ordinary uniform cubic B-spline basis functions B_0..B_3 (used to fit control points).
_BASIS = np.array([[1, -3, 3, -1], [4, 0, -6, 3], [1, 3, 3, -3], [0, 0, 0, 1]], float) / 6.0

# Knot spacing of the EuRoC playback fit: smooths the ground truth's mm jitter while keeping its motion
# (measured against the real V1_01 IMU, see tests/test_synth_imu.py).
EUROC_KNOT_SPACING_S = 0.1


def _as_t_ns(t_ns) -> np.ndarray:
    t = np.asarray(t_ns)
    if t.ndim == 0:
        t = t[None]
    if t.ndim != 1 or not np.issubdtype(t.dtype, np.integer):
        raise ShapeError(f"t_ns: expected a (N,) integer array of nanoseconds, got {t.dtype} {t.shape}")
    return t.astype(np.int64)


class ContinuousTrajectory:
    """``T_world_body(t)``: a uniform cumulative cubic B-spline on positions and on SO(3).

    Control pose ``k`` sits at ``start_ns + (k - 1) * knot_spacing_s``; the curve is defined on
    ``[start_ns, end_ns]`` (at most ``start_ns + (K - 3) * knot_spacing_s``).

    Args:
        start_ns: first valid time.
        knot_spacing_s: time between control poses.
        positions_xyz: ``(K, 3)`` control positions, ``K >= 4``.
        rotations: ``(K, 3, 3)`` control rotations ``R_world_body``.
        end_ns: last valid time; default the end of the last spline segment.
    """

    def __init__(self, start_ns: int, knot_spacing_s: float, positions_xyz: np.ndarray, rotations: np.ndarray,
                 end_ns: int | None = None):
        P = np.asarray(positions_xyz, float)
        C = np.asarray(rotations, float)
        if P.ndim != 2 or P.shape[1] != 3 or len(P) < 4:
            raise ShapeError(f"positions_xyz: expected (K, 3) with K >= 4, got {P.shape}")
        if C.shape != (len(P), 3, 3):
            raise ShapeError(f"rotations: expected {(len(P), 3, 3)}, got {C.shape}")
        if not knot_spacing_s > 0:
            raise InputError(f"knot_spacing_s: expected > 0, got {knot_spacing_s}")
        self._dt = float(knot_spacing_s)
        self._start_ns = int(start_ns)
        last_ns = self._start_ns + int(np.floor((len(P) - 3) * self._dt * 1e9))
        self._end_ns = last_ns if end_ns is None else int(end_ns)
        if not self._start_ns < self._end_ns <= last_ns + 1:
            raise InputError(f"end_ns: expected in ({self._start_ns}, {last_ns}], got {self._end_ns}")
        self._P = P
        self._C = C
        self._dP = np.diff(P, axis=0)
        self._dlog = so3_log(np.einsum("kji,kjl->kil", C[:-1], C[1:]))

    # ----------------------------------------------------------------------------------------- properties
    @property
    def start_ns(self) -> int:
        return self._start_ns

    @property
    def end_ns(self) -> int:
        return self._end_ns

    @property
    def knot_spacing_s(self) -> float:
        return self._dt

    @property
    def control_positions_xyz(self) -> np.ndarray:
        """``(K, 3)`` control positions (a copy)."""
        return self._P.copy()

    # ----------------------------------------------------------------------------------------- evaluation
    def _locate(self, t_ns) -> tuple[np.ndarray, np.ndarray]:
        t = _as_t_ns(t_ns)
        if len(t) and (t.min() < self._start_ns or t.max() > self._end_ns):
            raise InputError(f"t_ns: expected times in [{self._start_ns}, {self._end_ns}], "
                             f"got [{t.min()}, {t.max()}]")
        return self._segment_of((t - self._start_ns) * 1e-9)

    def _segment_of(self, seconds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = seconds / self._dt
        i = np.clip(np.floor(x).astype(np.int64), 0, len(self._P) - 4)
        return i, x - i

    def _weights(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cumulative weights and their first and second time derivatives, each ``(N, 4)``."""
        one, zero = np.ones_like(u), np.zeros_like(u)
        powers = np.stack([one, u, u * u, u**3], 1)
        d_powers = np.stack([zero, one, 2 * u, 3 * u * u], 1) / self._dt
        dd_powers = np.stack([zero, zero, 2 * one, 6 * u], 1) / self._dt**2
        return powers @ _CUMULATIVE_BASIS.T, d_powers @ _CUMULATIVE_BASIS.T, dd_powers @ _CUMULATIVE_BASIS.T

    def _position_terms(self, i, u, derivative: int) -> np.ndarray:
        w = self._weights(u)[derivative]
        out = self._P[i].copy() if derivative == 0 else np.zeros((len(i), 3))
        for j in (1, 2, 3):
            out += w[:, j, None] * self._dP[i + j - 1]
        return out

    def _rotation_terms(self, i, u) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``R_world_body`` ``(N, 3, 3)``, body angular velocity and acceleration ``(N, 3)``."""
        b, db, ddb = self._weights(u)
        R = self._C[i].copy()
        omega = np.zeros((len(i), 3))
        alpha = np.zeros((len(i), 3))
        for j in (1, 2, 3):
            d = self._dlog[i + j - 1]
            A = so3_exp_batch(b[:, j, None] * d)
            omega_rot = np.einsum("nji,nj->ni", A, omega)  # A^T omega
            alpha = np.einsum("nji,nj->ni", A, alpha) + ddb[:, j, None] * d + np.cross(omega_rot, db[:, j, None] * d)
            omega = omega_rot + db[:, j, None] * d
            R = R @ A
        return R, omega, alpha

    def position(self, t_ns) -> np.ndarray:
        """World position. Shape: ``(N,)`` int64 -> ``(N, 3)``."""
        return self._position_terms(*self._locate(t_ns), 0)

    def velocity(self, t_ns) -> np.ndarray:
        """World velocity in m/s. Shape: ``(N,)`` -> ``(N, 3)``."""
        return self._position_terms(*self._locate(t_ns), 1)

    def acceleration(self, t_ns) -> np.ndarray:
        """World acceleration in m/s^2 (no gravity). Shape: ``(N,)`` -> ``(N, 3)``."""
        return self._position_terms(*self._locate(t_ns), 2)

    def rotation(self, t_ns) -> np.ndarray:
        """``R_world_body``. Shape: ``(N,)`` -> ``(N, 3, 3)``."""
        return self._rotation_terms(*self._locate(t_ns))[0]

    def angular_velocity_body(self, t_ns) -> np.ndarray:
        """Angular velocity in the body frame, rad/s (``R^T dR/dt = hat(omega)``). Shape: ``(N,)`` -> ``(N, 3)``."""
        return self._rotation_terms(*self._locate(t_ns))[1]

    def angular_acceleration_body(self, t_ns) -> np.ndarray:
        """Time derivative of :meth:`angular_velocity_body`, rad/s^2. Shape: ``(N,)`` -> ``(N, 3)``."""
        return self._rotation_terms(*self._locate(t_ns))[2]

    def pose(self, t_ns) -> np.ndarray:
        """``T_world_body``. Shape: ``(N,)`` -> ``(N, 4, 4)``."""
        i, u = self._locate(t_ns)
        T = np.tile(np.eye(4), (len(i), 1, 1))
        T[:, :3, :3] = self._rotation_terms(i, u)[0]
        T[:, :3, 3] = self._position_terms(i, u, 0)
        return T

    def sample(self, t_ns) -> Trajectory:
        """The poses at ``t_ns`` as a :class:`~keyshot_torch.types.Trajectory`."""
        t = _as_t_ns(t_ns)
        return Trajectory.from_poses(t, self.pose(t))

    # ----------------------------------------------------------------------------------------- fitting
    @staticmethod
    def from_samples(t_ns, T_world_body: np.ndarray, knot_spacing_s: float | None = None,
                     smoothing: float = 1e-6, iterations: int = 10) -> "ContinuousTrajectory":
        """Least-squares fit of a spline to sampled poses.

        With the default knot spacing (the median sample spacing) the spline passes through the samples;
        a wider spacing smooths them. Positions are a linear least-squares problem; rotations are fitted by
        Gauss-Newton steps ``C_k <- C_k exp(delta_k)`` where ``delta`` solves the same linear problem on the
        body-frame residuals ``log(R_spline^T R_sample)``. ``smoothing`` (relative) penalises second
        differences of the controls, which only matters where no sample constrains them.

        Shape:
            t_ns: ``(N,)`` int64 strictly increasing, ``N >= 2``; T_world_body: ``(N, 4, 4)``.
        """
        t = _as_t_ns(t_ns)
        T = np.asarray(T_world_body, float)
        if T.shape != (len(t), 4, 4) or len(t) < 2:
            raise ShapeError(f"T_world_body: expected ({len(t)}, 4, 4) with at least 2 samples, got {T.shape}")
        if np.any(np.diff(t) <= 0):
            raise InputError("t_ns: expected strictly increasing times")
        seconds = (t - t[0]) * 1e-9
        spacing = float(np.median(np.diff(seconds))) if knot_spacing_s is None else float(knot_spacing_s)
        if not spacing > 0:
            raise InputError(f"knot_spacing_s: expected > 0, got {knot_spacing_s}")
        n_segments = max(1, int(round(seconds[-1] / spacing)))
        dt = seconds[-1] / n_segments
        K = n_segments + 3
        x = seconds / dt
        i = np.clip(np.floor(x).astype(np.int64), 0, n_segments - 1)
        u = x - i
        W = np.stack([np.ones_like(u), u, u * u, u**3], 1) @ _BASIS.T
        rows = np.repeat(np.arange(len(t)), 4)
        cols = (i[:, None] + np.arange(4)).ravel()
        B = sp.csr_matrix((W.ravel(), (rows, cols)), shape=(len(t), K))
        D = sp.diags([np.ones(K - 2), -2 * np.ones(K - 2), np.ones(K - 2)], [0, 1, 2], shape=(K - 2, K))
        lam = smoothing * len(t) / K
        solver = splu(sp.csc_matrix(B.T @ B + lam * (D.T @ D)))

        positions = solver.solve(B.T @ T[:, :3, 3])
        # Initial control rotations: the sample nearest to each control's time.
        control_s = np.clip((np.arange(K) - 1) * dt, 0.0, seconds[-1])
        nearest = np.clip(np.searchsorted(seconds, control_s), 0, len(t) - 1)
        rotations = T[nearest, :3, :3].copy()
        end_ns = int(t[-1])
        traj = ContinuousTrajectory(int(t[0]), dt, positions, rotations, end_ns)
        for _ in range(iterations):
            R_fit = traj._rotation_terms(i, u)[0]
            residual = so3_log(np.einsum("nji,njk->nik", R_fit, T[:, :3, :3]))
            delta = solver.solve(B.T @ residual)
            rotations = rotations @ so3_exp_batch(delta)
            traj = ContinuousTrajectory(int(t[0]), dt, positions, rotations, end_ns)
            if np.abs(delta).max() < 1e-12:
                break
        return traj


# --------------------------------------------------------------------------------------------- EuRoC playback
def euroc_playback(config: EurocPlaybackConfig, path: Path,
                   knot_spacing_s: float = EUROC_KNOT_SPACING_S) -> ContinuousTrajectory:
    """The real EuRoC ground truth (body = IMU frame) of ``config.groundtruth``, cropped and smoothed.

    The crop is ``[t_first + start_s, t_first + start_s + duration_s]`` in the file's own timestamps, which
    the returned trajectory keeps (``start_ns`` is the first ground-truth time in the crop). A spline with
    knots every ``knot_spacing_s`` is fitted to it, which removes the ground truth's mm jitter so that the
    derived IMU is realistic.

    Args:
        config: the playback settings (crop and margin).
        path: the ground-truth file (TUM layout), ``config.groundtruth`` resolved by the caller.
    """
    if not config.start_s >= 0:
        raise InputError(f"euroc.start_s: expected >= 0, got {config.start_s}")
    if not config.duration_s > 0:
        raise InputError(f"euroc.duration_s: expected > 0, got {config.duration_s}")
    groundtruth = read_tum(path)
    t_ns, positions, quat_wxyz = groundtruth.t_ns, groundtruth.positions_xyz, groundtruth.orientations_quat_wxyz
    first = t_ns[0] + int(round(config.start_s * 1e9))
    last = first + int(round(config.duration_s * 1e9))
    available_s = (t_ns[-1] - t_ns[0]) * 1e-9
    if last > t_ns[-1]:
        raise InputError(f"{path}: euroc.start_s + euroc.duration_s = {config.start_s + config.duration_s:.3f} s "
                         f"goes beyond the file, which holds {available_s:.3f} s")
    keep = (t_ns >= first) & (t_ns <= last)
    if keep.sum() < 4 or (t_ns[keep][-1] - t_ns[keep][0]) * 1e-9 < 2 * knot_spacing_s:
        raise InputError(f"{path}: euroc.duration_s = {config.duration_s} s holds too few poses "
                         f"({keep.sum()}); expected at least {2 * knot_spacing_s} s")
    T = poses_from_xyz_quat(positions[keep], quat_wxyz[keep])
    return ContinuousTrajectory.from_samples(t_ns[keep], T, knot_spacing_s=knot_spacing_s)


def room_bounds_enclosing(traj: ContinuousTrajectory, margin_m: float) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned room ``(room_min_xyz, room_max_xyz)`` holding the trajectory with ``margin_m`` all round.

    Shape: two ``(3,)`` arrays.
    """
    if not margin_m >= 0:
        raise InputError(f"euroc.room_margin_m: expected >= 0, got {margin_m}")
    t = np.arange(traj.start_ns, traj.end_ns, 10_000_000, dtype=np.int64)
    positions = traj.position(np.append(t, traj.end_ns))
    return positions.min(0) - margin_m, positions.max(0) + margin_m


def cut_labels(labels: dict, n_frames: int) -> dict:
    """Labels (``frames``, ``segments``, ``revisits``, see :mod:`.handheld`) of the first ``n_frames`` frames.

    Segments and revisits that start later are dropped, the last ones shortened, per-frame ``item_in_view``
    cut to ``n_frames``; other keys are kept.
    """
    if not isinstance(n_frames, (int, np.integer)) or n_frames < 1:
        raise InputError(f"frames: expected a positive integer, got {n_frames!r}")
    n = min(int(n_frames), int(labels["frames"]))

    def cut(entries):
        return [{**e, "end": min(e["end"], n - 1)} for e in entries if e["start"] < n]

    out = {**labels, "frames": n, "segments": cut(labels["segments"]), "revisits": cut(labels["revisits"])}
    if "item_in_view" in labels:
        out["item_in_view"] = list(labels["item_in_view"])[:n]
    return out
