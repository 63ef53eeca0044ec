"""The learned policy's input features: cheap 2D-track and IMU cues relative to the policy's own last key-frame.

``FEATURE_NAMES`` is the contract between the feature extractor, the torch model and the exported ONNX file (whose
metadata lists the names it was trained on); :data:`POLICY_VERSION` is bumped whenever a definition below, the
order, or the model's inputs and outputs change. Every feature is computed from the front end's point ids and pixel
positions and from the IMU, never from 3D positions, normals or poses. K is the policy's last key-frame (the frame
last passed to :meth:`PolicyFeatureExtractor.mark_keyframe`), t the current frame, "matched" the points seen in
both (by id), and pixel quantities are divided by the image diagonal so that they do not depend on the resolution:

``tracked_fraction``
    matched / points of K: how much of the key-frame is still tracked.
``new_point_fraction``
    points of t not in K / points of t.
``log_matched``
    ``log(1 + matched)``: the absolute support of the other track features.
``displacement_mean``
    mean ``|uv_t - uv_K|`` of the matched points.
``parallax_median``, ``parallax_p90``
    median and 90th percentile of the matched points' residuals after the least-squares 2D affine map K -> t.
    The affine map absorbs most of the image motion that a rotation or a zoom causes, so the residual is the
    depth-dependent part that only a translation produces (what changes the viewing angles).
``affine_log_scale``, ``affine_rotation``
    ``log sqrt|det A|`` (approach or retreat) and the in-plane rotation (rad) of that affine map.
``balance_distance``
    the matched points counted in a 3 x 3 grid over the image at t, weighted by their residual parallax: distance
    (in cells) of the centre of gravity from the centre cell, 0 to ``sqrt(2)`` (the geometric selector's
    :func:`~keyshot_torch.geometry.balance_distance`; 0 where that is undefined: no parallax at all).
``grid_entropy``
    entropy of the matched points' 3 x 3 grid distribution over ``log 9``: 1 when spread evenly, 0 when all in
    one cell.
``frames_since_key``, ``time_since_key_s``
    frames and seconds since K.
``accel_change``
    ``|a_t - a_K|`` (m/s^2), ``a`` the mean specific force over the last ``imu_window_s`` seconds of samples.
``accel_change_step``
    ``|a_t - a_(t-1)|``: the change since the previous frame.
``accel_change_settled``
    ``|a_t - a_S|``, S the first frame at least ``settle_s`` seconds after K (0 until then): the change since the
    motion that caused the key-frame (a jolt, a turn) has settled.
``gyro_rate_mean``
    mean ``|omega|`` (rad/s) of the samples since K.
``rotation_since_key``
    angle (rad) of the rotation integrated from the gyro samples since K (one exponential map per frame).
``gyro_rate_now``
    mean ``|omega|`` of the samples since the previous frame.
``displacement_step``
    mean ``|uv_t - uv_(t-1)|`` of the points also seen in the previous frame.
``tracked_fraction_step``
    points of the previous frame still seen / points of the previous frame.

Degenerate cases give finite values: with no point in K (or t), track features are 0 (fractions 0, entropy 0);
with fewer than :data:`MIN_AFFINE_POINTS` matches, the parallax is the raw displacement and the affine terms are 0;
residuals below :data:`ROUND_OFF_PARALLAX` (an exact affine motion, e.g. the first frame against itself) are 0, so
such a frame has no balance either;
without IMU samples, the IMU features are 0. At the first frame (no key-frame yet) the frame is compared with
itself. Points with non-finite pixels are ignored; a repeated id keeps its first occurrence.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..geometry import GRID, balance_distance, cell_counts, grid_cells, so3_exp, so3_log
from ..types import FrameObservation

FEATURE_NAMES: tuple[str, ...] = (
    "tracked_fraction",
    "new_point_fraction",
    "log_matched",
    "displacement_mean",
    "parallax_median",
    "parallax_p90",
    "affine_log_scale",
    "affine_rotation",
    "balance_distance",
    "grid_entropy",
    "frames_since_key",
    "time_since_key_s",
    "accel_change",
    "accel_change_step",
    "accel_change_settled",
    "gyro_rate_mean",
    "rotation_since_key",
    "gyro_rate_now",
    "displacement_step",
    "tracked_fraction_step",
)
"""The ordered feature vector (the torch/ONNX contract)."""

POLICY_VERSION = 1
"""Version of the policy contract: feature definitions and order, model inputs and outputs."""

MIN_AFFINE_POINTS = 6
ROUND_OFF_PARALLAX = 1e-12  # affine residuals below this (in image diagonals) are the fit's round-off: 0


def check_threshold(threshold, where: str = "threshold") -> float:
    """A key-frame probability threshold: a number strictly between 0 and 1 (a frame is a key-frame when its
    probability exceeds it: at 1 or more none would be, at 0 or less every one)."""
    if isinstance(threshold, bool) or not isinstance(threshold, (int, float, np.floating)) or not 0 < threshold < 1:
        raise InputError(f"{where}: expected a probability threshold strictly between 0 and 1, got {threshold!r}")
    return float(threshold)


@dataclass
class _Tracks:
    """One frame's usable points. Shape: ids ``(P,)`` sorted unique int64, uv ``(P, 2)`` pixels."""

    ids: np.ndarray
    uv: np.ndarray


def _tracks(obs: FrameObservation) -> _Tracks:
    uv = np.asarray(obs.uv, dtype=float)
    keep = np.isfinite(uv).all(axis=1)
    ids, uv = obs.point_ids[keep], uv[keep]
    if len(ids) > 1 and not (ids[1:] > ids[:-1]).all():
        ids, first = np.unique(ids, return_index=True)
        uv = uv[first]
    return _Tracks(ids, uv)


def _match(a: _Tracks, b: _Tracks) -> tuple[np.ndarray, np.ndarray]:
    """Indices into ``a`` and ``b`` of the ids present in both, in increasing id order (both id arrays are sorted
    and unique: one binary search of ``b``'s ids in ``a``'s)."""
    if len(a.ids) == 0 or len(b.ids) == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    position = np.searchsorted(a.ids, b.ids)
    np.minimum(position, len(a.ids) - 1, out=position)
    hit = a.ids[position] == b.ids
    return position[hit], np.flatnonzero(hit)


def _quantiles(values: np.ndarray, q: tuple[float, ...]) -> list[float]:
    """Quantiles with linear interpolation between order statistics (numpy's default method)."""
    ordered = np.sort(values)
    out = []
    for p in q:
        position = p * (len(ordered) - 1)
        low = int(position)
        high = min(low + 1, len(ordered) - 1)
        out.append(float(ordered[low] + (ordered[high] - ordered[low]) * (position - low)))
    return out


def _lengths(d: np.ndarray) -> np.ndarray:
    """Row lengths of ``(M, 2)`` vectors."""
    return np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)


def affine_residuals(uv_from: np.ndarray, uv_to: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Residuals of the least-squares affine map ``uv_to ~ A uv_from + b``, with ``log sqrt|det A|`` and the
    in-plane rotation of ``A`` (rad).

    Shape: ``(M, 2)``, ``(M, 2)`` -> ``(M,)`` residual lengths in the units of the input.
    """
    centred = uv_from - uv_from.mean(axis=0)
    scatter = centred.T @ centred  # (2, 2); the centred columns are orthogonal to the constant one, so b = mean
    sxx, sxy, syy = float(scatter[0, 0]), float(scatter[0, 1]), float(scatter[1, 1])
    det_scatter = sxx * syy - sxy * sxy
    if det_scatter > 1e-10 * (sxx + syy) ** 2:  # well conditioned: the normal equations, solved in closed form
        inverse = np.array([[syy, -sxy], [-sxy, sxx]]) / det_scatter
        At = inverse @ (centred.T @ uv_to)  # (2, 2), uv_to = centred @ At + b
        residuals = _lengths(uv_to - centred @ At - uv_to.mean(axis=0))
    else:  # (nearly) collinear points: numpy's minimum-norm least squares
        design = np.column_stack([centred, np.ones(len(uv_from))])
        solution, *_ = np.linalg.lstsq(design, uv_to, rcond=None)
        residuals = _lengths(uv_to - design @ solution)
        At = solution[:2]
    A = At.T  # uv_to = A (uv_from - centre) + b
    det = abs(float(A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]))
    log_scale = 0.5 * math.log(det) if det > 1e-12 else 0.0
    rotation = math.atan2(A[1, 0] - A[0, 1], A[0, 0] + A[1, 1])
    return residuals, log_scale, rotation


def _entropy(counts: np.ndarray) -> float:
    total = counts.sum()
    if total <= 0:
        return 0.0
    p = counts.ravel() / total
    p = p[p > 0]
    return float(-(p * np.log(p)).sum() / math.log(GRID * GRID))


def _block_rotation(t_ns: np.ndarray, gyro: np.ndarray, last_ns: int | None) -> np.ndarray:
    """The rotation of one frame's gyro samples (each held over the interval before it), as one exponential of the
    summed rotation vector: exact for a constant axis, and within ``|omega|^2 dt^2`` otherwise."""
    previous = np.concatenate([[t_ns[0] if last_ns is None else last_ns], t_ns[:-1]])
    dt = np.clip((t_ns - previous) * 1e-9, 0.0, None)
    return so3_exp(dt @ gyro)


class PolicyFeatureExtractor:
    """Streaming computation of :data:`FEATURE_NAMES` (definitions in the module docstring).

    Call :meth:`step` once per frame, in order; when the policy takes the frame as a key-frame, call
    :meth:`mark_keyframe` before the next :meth:`step`.

    Args:
        imu_window_s: the window of the mean specific force in the ``accel_change*`` features.
        settle_s: the delay after the key-frame of the reference of ``accel_change_settled``.
    """

    def __init__(self, imu_window_s: float = 0.1, settle_s: float = 0.5):
        self._window_ns = int(round(imu_window_s * 1e9))
        self._settle_ns = int(round(settle_s * 1e9))
        self.reset()

    def reset(self) -> None:
        """Forget the sequence and the key-frame."""
        self._key: _Tracks | None = None
        self._key_index = 0
        self._key_t_ns = 0
        self._key_accel: np.ndarray | None = None
        self._settled_accel: np.ndarray | None = None
        self._current: tuple[_Tracks, int, int, np.ndarray | None] | None = None
        self._previous: _Tracks | None = None
        self._previous_accel: np.ndarray | None = None
        self._accel_t = np.zeros(0, dtype=np.int64)
        self._accel = np.zeros((0, 3))
        self._last_imu_ns: int | None = None
        self._rotation = np.eye(3)
        self._gyro_sum = 0.0
        self._gyro_count = 0

    def mark_keyframe(self) -> None:
        """Make the frame last given to :meth:`step` the key-frame of the following frames."""
        if self._current is None:
            raise RuntimeError("PolicyFeatureExtractor.mark_keyframe: no frame has been processed yet")
        self._key, self._key_index, self._key_t_ns, self._key_accel = self._current
        self._settled_accel = None
        self._rotation = np.eye(3)
        self._gyro_sum, self._gyro_count = 0.0, 0

    def step(self, obs: FrameObservation) -> np.ndarray:
        """The features of ``obs`` against the current key-frame.

        Shape: ``(len(FEATURE_NAMES),)`` float32.
        """
        tracks = _tracks(obs)
        gyro_now = self._add_imu(obs)
        accel = self._accel.mean(axis=0) if len(self._accel) else None
        key = self._key if self._key is not None else tracks
        key_index = self._key_index if self._key is not None else obs.index
        key_t_ns = self._key_t_ns if self._key is not None else obs.t_ns
        key_accel = self._key_accel if self._key is not None else accel
        previous = self._previous if self._previous is not None else tracks
        previous_accel = self._previous_accel if self._previous is not None else accel
        if self._settled_accel is None and self._key is not None and obs.t_ns - key_t_ns >= self._settle_ns:
            self._settled_accel = accel

        values = self._track_features(key, tracks, obs.image_size)
        values.update(self._step_features(previous, tracks, obs.image_size))
        values.update(
            frames_since_key=float(obs.index - key_index),
            time_since_key_s=(obs.t_ns - key_t_ns) * 1e-9,
            accel_change=_distance(accel, key_accel),
            accel_change_step=_distance(accel, previous_accel),
            accel_change_settled=_distance(accel, self._settled_accel),
            gyro_rate_mean=self._gyro_sum / self._gyro_count if self._gyro_count else 0.0,
            rotation_since_key=_rotation_angle(self._rotation),
            gyro_rate_now=gyro_now,
        )
        self._current = (tracks, obs.index, obs.t_ns, accel)
        self._previous, self._previous_accel = tracks, accel
        return np.array([values[name] for name in FEATURE_NAMES], dtype=np.float32)

    def _add_imu(self, obs: FrameObservation) -> float:
        """Append the frame's IMU samples: the accel window, the rotation and rate since K. Returns the mean rate
        of these samples (0 without samples)."""
        imu = obs.imu
        if len(imu) == 0:
            return 0.0
        gyro = np.asarray(imu.gyro_rad_s, dtype=float)
        rates = np.sqrt(np.einsum("ij,ij->i", gyro, gyro))
        self._rotation = self._rotation @ _block_rotation(imu.t_ns, gyro, self._last_imu_ns)
        self._last_imu_ns = int(imu.t_ns[-1])
        self._gyro_sum += float(rates.sum())
        self._gyro_count += len(rates)
        self._accel_t = np.concatenate([self._accel_t, imu.t_ns])
        self._accel = np.concatenate([self._accel, np.asarray(imu.accel_m_s2, dtype=float)])
        inside = self._accel_t > self._accel_t[-1] - self._window_ns
        self._accel_t, self._accel = self._accel_t[inside], self._accel[inside]
        return float(rates.mean())

    @staticmethod
    def _track_features(key: _Tracks, tracks: _Tracks, image_size: tuple[int, int]) -> dict[str, float]:
        diagonal = math.hypot(*image_size)
        ik, it = _match(key, tracks)
        matched = len(ik)
        values = dict(tracked_fraction=matched / len(key.ids) if len(key.ids) else 0.0,
                      new_point_fraction=(len(tracks.ids) - matched) / len(tracks.ids) if len(tracks.ids) else 0.0,
                      log_matched=math.log1p(matched), displacement_mean=0.0, parallax_median=0.0,
                      parallax_p90=0.0, affine_log_scale=0.0, affine_rotation=0.0, balance_distance=0.0,
                      grid_entropy=0.0)
        if matched == 0:
            return values
        uv_key, uv_now = key.uv[ik] / diagonal, tracks.uv[it] / diagonal
        displacement = _lengths(uv_now - uv_key)
        if matched >= MIN_AFFINE_POINTS:
            parallax, log_scale, rotation = affine_residuals(uv_key, uv_now)
            parallax[parallax < ROUND_OFF_PARALLAX] = 0.0  # an exact affine motion leaves round-off, not parallax
        else:
            parallax, log_scale, rotation = displacement, 0.0, 0.0
        median, p90 = _quantiles(parallax, (0.5, 0.9))
        cells = grid_cells(tracks.uv[it], image_size)
        balance = balance_distance(cell_counts(cells, parallax))
        values.update(displacement_mean=float(displacement.mean()), parallax_median=float(median),
                      parallax_p90=float(p90), affine_log_scale=log_scale, affine_rotation=rotation,
                      balance_distance=0.0 if math.isnan(balance) else balance,  # no parallax at all
                      grid_entropy=_entropy(cell_counts(cells)))
        return values

    @staticmethod
    def _step_features(previous: _Tracks, tracks: _Tracks, image_size: tuple[int, int]) -> dict[str, float]:
        ip, it = _match(previous, tracks)
        if len(ip) == 0:
            return dict(displacement_step=0.0, tracked_fraction_step=0.0)
        step = _lengths(tracks.uv[it] - previous.uv[ip]) / math.hypot(*image_size)
        return dict(displacement_step=float(step.mean()), tracked_fraction_step=len(ip) / len(previous.ids))


def _distance(a: np.ndarray | None, b: np.ndarray | None) -> float:
    if a is None or b is None:
        return 0.0
    d = a - b
    return math.sqrt(float(d @ d))


def _rotation_angle(R: np.ndarray) -> float:
    """``|so3_log(R)|`` (rad, 0 to pi): ``atan2(sin, cos)`` from the antisymmetric part and the trace, as
    :func:`so3_log` computes it; beyond 120 degrees, :func:`so3_log` itself (its quaternion branch)."""
    cos = 0.5 * (float(R[0, 0] + R[1, 1] + R[2, 2]) - 1.0)
    if cos < -0.5:
        return float(np.linalg.norm(so3_log(R)))
    wx, wy, wz = float(R[2, 1] - R[1, 2]), float(R[0, 2] - R[2, 0]), float(R[1, 0] - R[0, 1])
    return math.atan2(0.5 * math.sqrt(wx * wx + wy * wy + wz * wz), cos)
