"""The camera's exposure over a recording: when each frame's shutter is open, and its gain.

Motion blur integrates the true trajectory while the shutter is open: :func:`shutter_times` spreads
``samples`` instants evenly over ``exposure_time_s`` centred on each frame time (an odd count puts one at the
frame time itself, the pose the ground truth and the landmark observations belong to).

Auto-exposure drift (:func:`drifting_gains`): the log-gain is an Ornstein-Uhlenbeck process, smooth over its
correlation time ``tau`` and of stationary standard deviation ``sigma``; sampled exactly at regular frame times,
``x[k] = a x[k-1] + sqrt(1 - a^2) sigma n[k]`` with ``a = exp(-dt / tau)`` and ``x[0] ~ N(0, sigma^2)`` (a
first-order recursive filter, run by :func:`scipy.signal.lfilter`).
"""
from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

from ..errors import InputError, ShapeError


def shutter_times(frame_t_ns: np.ndarray, exposure_time_s: float, samples: int, start_ns: int | None = None,
                  end_ns: int | None = None) -> np.ndarray:
    """The instants each frame's image integrates over, clipped to ``[start_ns, end_ns]`` when given.

    Shape: frame_t_ns ``(N,)`` int64 -> ``(N, S)`` int64 (S = ``samples``; all equal to the frame time when the
    exposure is 0 s or S is 1).
    """
    frame_t_ns = np.asarray(frame_t_ns)
    if frame_t_ns.ndim != 1:
        raise ShapeError(f"frame_t_ns: expected (N,), got {frame_t_ns.shape}")
    if samples < 1 or exposure_time_s < 0:
        raise InputError(f"shutter: expected samples >= 1 and exposure_time_s >= 0, got {samples}, {exposure_time_s}")
    fractions = np.linspace(-0.5, 0.5, samples) if samples > 1 else np.zeros(1)
    offsets_ns = np.round(fractions * exposure_time_s * 1e9).astype(np.int64)
    times = frame_t_ns.astype(np.int64)[:, None] + offsets_ns[None, :]
    low = np.iinfo(np.int64).min if start_ns is None else int(start_ns)
    high = np.iinfo(np.int64).max if end_ns is None else int(end_ns)
    return np.clip(times, low, high)


def drifting_gains(frame_t_ns: np.ndarray, sigma: float, tau_s: float, rng: np.random.Generator) -> np.ndarray:
    """``exp`` of the Ornstein-Uhlenbeck log-gain (module docstring) at each of the regular frame times.

    Shape: frame_t_ns ``(N,)`` -> ``(N,)`` positive gains (all 1 when ``sigma`` is 0; rng is then not drawn).
    """
    frame_t_ns = np.asarray(frame_t_ns)
    if frame_t_ns.ndim != 1:
        raise ShapeError(f"frame_t_ns: expected (N,), got {frame_t_ns.shape}")
    if sigma < 0 or tau_s <= 0:
        raise InputError(f"gain drift: expected sigma >= 0 and tau_s > 0, got {sigma}, {tau_s}")
    if sigma == 0 or len(frame_t_ns) == 0:
        return np.ones(len(frame_t_ns))
    steps = rng.standard_normal(len(frame_t_ns))
    dt_s = np.diff(frame_t_ns.astype(np.int64)) * 1e-9
    if len(dt_s) and (np.any(dt_s <= 0) or np.ptp(dt_s) > 1e-6 * dt_s.mean() + 2e-9):
        raise InputError("gain drift: expected regular, increasing frame times")
    keep = float(np.exp(-dt_s.mean() / tau_s)) if len(dt_s) else 0.0
    first = sigma * steps[0]
    rest, _ = lfilter([np.sqrt(1.0 - keep**2) * sigma], [1.0, -keep], steps[1:], zi=[keep * first])
    return np.exp(np.concatenate([[first], rest]))
