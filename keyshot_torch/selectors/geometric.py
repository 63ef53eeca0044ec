"""The geometric key-frame selector: IND zone changes, an adaptive threshold, image balance and an IMU trigger.

For frame t and the last key-frame K, the ``M_t`` map points seen in both are compared by IND zone
(:mod:`keyshot_torch.selectors.zones`); ``C_t`` of them changed zone. A frame *passes* when ``C_t > T_t``
(:func:`change_threshold`). With balance on, the first passing frame opens a candidate window of
``balance_window`` further frames; when the window closes, the passing frame whose changed points are best centred
in the image (3 x 3 grid, :func:`~keyshot_torch.geometry.balance_distance`) becomes the key-frame and the
frames after it are re-examined against it. Independently, :class:`ImuTrigger` takes a key-frame on a change of
acceleration. Each part is switched by :class:`GeometricConfig` for ablations.

Reasons: ``"first"``, ``"ind"`` (a passing frame chosen alone), ``"ind_balance"`` (chosen by balance among two or
more passing frames), ``"coverage"`` (the matches with K fell below ``coverage_ratio`` of K's points: the view has
moved on and zone changes can no longer be counted), ``"imu"``.

Bad input: points with a non-finite position, normal or pixel are ignored. A frame with no usable point cannot be
a key-frame visually: it is decided non-key and its stats say ``no_points``; inside a candidate window it makes the
matches collapse, which closes the window. Missing positions, normals or pose raise :class:`InputError` naming
this selector at the first frame that needs them (never when ``ind`` is off). IMU gaps re-initialise the trigger.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..geometry import balance_distance
from ..types import Decision, FrameObservation, ImuSamples
from .base import FIRST, Selector, keyframe, non_key
from .zones import ZoneRecord, compare_zones, empty_record, zone_record


@dataclass(frozen=True)
class ImuTriggerConfig:
    """Settings of :class:`ImuTrigger` (the ``imu`` selector's; :class:`GeometricConfig`'s ``imu_*`` fields take
    their defaults from here): ``threshold_m_s2``, ``window_s``, ``refractory_s``, ``rate_hz`` (nominal sample
    rate), ``gap_periods``."""

    threshold_m_s2: float = 1.0
    window_s: float = 0.1
    refractory_s: float = 0.5
    rate_hz: float = 200.0
    gap_periods: float = 3.0

    def __post_init__(self):
        if not (self.threshold_m_s2 > 0 and self.window_s > 0 and self.refractory_s >= 0 and self.rate_hz > 0
                and self.gap_periods > 1):
            raise InputError("ImuTriggerConfig: expected threshold_m_s2, window_s, rate_hz > 0, refractory_s >= 0 "
                             "and gap_periods > 1")


@dataclass(frozen=True)
class GeometricConfig:
    """Settings of :class:`GeometricSelector` (the only place their defaults live).

    IND zones: ``ind`` switches the visual criterion; ``zone_width_deg``, ``zone_count`` (beyond is
    ``zone_width_deg * zone_count`` and more); ``azimuth_quadrants`` splits each ring into four.
    Threshold (:func:`change_threshold`): ``adaptive_threshold`` (off: ``fixed_ratio * Z_t``), ``change_ratio``,
    ``loss_exponent``, ``ease``, floor ``max(floor_abs, floor_ratio * M_t)``; ``coverage_ratio`` (0 disables);
    ``threshold_scale`` multiplies ``T_t`` above its floor (1: the paper's; budget sweeps vary it).
    Balance: ``balance``, ``balance_window`` (frames a passing frame waits for a better-centred rival; the latency),
    ``collapse_ratio`` (the window closes early when ``M_t`` drops below this share of the first candidate's).
    IMU (:class:`ImuTrigger`): ``imu``, then the fields of :class:`ImuTriggerConfig` prefixed ``imu_``
    (:attr:`imu_trigger` gathers them).
    """

    ind: bool = True
    zone_width_deg: float = 10.0
    zone_count: int = 4
    azimuth_quadrants: bool = False
    adaptive_threshold: bool = True
    change_ratio: float = 0.9
    loss_exponent: float = 0.5
    ease: float = 0.5
    fixed_ratio: float = 0.6
    threshold_scale: float = 1.0
    floor_abs: int = 5
    floor_ratio: float = 0.05
    coverage_ratio: float = 0.3
    balance: bool = True
    balance_window: int = 3
    collapse_ratio: float = 0.5
    imu: bool = True
    imu_threshold_m_s2: float = ImuTriggerConfig.threshold_m_s2
    imu_window_s: float = ImuTriggerConfig.window_s
    imu_refractory_s: float = ImuTriggerConfig.refractory_s
    imu_rate_hz: float = ImuTriggerConfig.rate_hz
    imu_gap_periods: float = ImuTriggerConfig.gap_periods

    def __post_init__(self):
        checks = [("zone_width_deg", self.zone_width_deg > 0), ("zone_count", self.zone_count >= 1),
                  ("change_ratio", 0 <= self.change_ratio < 1), ("loss_exponent", self.loss_exponent >= 0),
                  ("ease", 0 <= self.ease < 1), ("fixed_ratio", 0 <= self.fixed_ratio < 1),
                  ("threshold_scale", self.threshold_scale > 0),
                  ("floor_abs", self.floor_abs >= 1), ("floor_ratio", 0 <= self.floor_ratio < 1),
                  ("coverage_ratio", 0 <= self.coverage_ratio < 1), ("balance_window", self.balance_window >= 0),
                  ("collapse_ratio", 0 <= self.collapse_ratio <= 1),
                  ("imu_threshold_m_s2", self.imu_threshold_m_s2 > 0), ("imu_window_s", self.imu_window_s > 0),
                  ("imu_refractory_s", self.imu_refractory_s >= 0), ("imu_rate_hz", self.imu_rate_hz > 0),
                  ("imu_gap_periods", self.imu_gap_periods > 1)]
        bad = [name for name, ok in checks if not ok]
        if bad:
            raise InputError(f"GeometricConfig: out-of-range value for {', '.join(bad)}")

    @property
    def imu_trigger(self) -> ImuTriggerConfig:
        """The ``imu_*`` fields as the trigger's own settings."""
        return ImuTriggerConfig(self.imu_threshold_m_s2, self.imu_window_s, self.imu_refractory_s, self.imu_rate_hz,
                                self.imu_gap_periods)


def change_threshold(matched: int, changed: int, zoned: int, reference: tuple[int, int] | None,
                     config: GeometricConfig) -> float:
    """The number of changed points ``T_t`` that frame t must exceed (``C_t > T_t``) to pass.

    R is the first frame after the key-frame K (``reference = (M_R, C_R)``); ``Z_t <= M_t`` counts the matched
    points inside the zones (not "beyond") in K or in t, the only ones that can change zone::

        T0    = (C_R / M_R) * M_t                       the reference frame's change ratio, kept
        s_t   = max(1, M_R / M_t) ** loss_exponent      stricter as matches are lost
        e_t   = 1 - ease * C_t / Z_t                    easier as the changed share grows
        T_t   = max(floor, (T0 + change_ratio * Z_t) * s_t * e_t)
        floor = max(floor_abs, floor_ratio * M_t)

    Reasoning. ``T0`` alone is passed as soon as the change exceeds one frame's worth, which in steady motion is
    the second frame after K: key-frames would be spaced in frames, not in viewing angle. So ``T0`` serves as the
    baseline (one frame of motion plus the flicker of points sitting on a zone boundary, both measured at R), on
    top of which a share of the points that can change zone must have changed: the spacing is then set by the
    viewing-angle change, and fast motion or a noisy pose (a large ``C_R``) raises the bar by what R showed.
    The share is taken of ``Z_t`` rather than ``M_t`` so that points seen at grazing angles in both frames (a
    floor seen from standing height) do not dilute it: the spacing then hardly depends on the scene.
    The share measured on fewer points is noisier (its standard error grows like ``1/sqrt(M_t)``), hence
    ``s_t = sqrt(M_R / M_t)`` by default. A frame where most of its points changed zone shows a real view change
    even when ``s_t`` has grown, hence ``e_t``, which halves the requirement (``ease = 0.5``) when every point
    changed. ``e_t`` depends on ``C_t``: solved for the share, a frame with ``s_t = 1`` and a small ``T0`` passes
    when ``C_t / Z_t > change_ratio / (1 + ease * change_ratio)``, 0.62 with the defaults (about 8 to 10 degrees
    of orbit with 10 degree zones). The floor keeps a still camera from ever passing (``C_t = 0``; and
    ``C_R = 0`` makes ``T0 = 0``). With ``adaptive_threshold`` off, ``T_t = max(floor, fixed_ratio * Z_t)``.
    """
    floor = max(float(config.floor_abs), config.floor_ratio * matched)
    if matched == 0:
        return floor
    if not config.adaptive_threshold:
        return max(floor, config.threshold_scale * config.fixed_ratio * zoned)
    ref_matched, ref_changed = reference if reference is not None else (matched, 0)
    t0 = (ref_changed / ref_matched if ref_matched else 0.0) * matched
    stricter = max(1.0, ref_matched / matched) ** config.loss_exponent
    easier = 1.0 - config.ease * (changed / zoned if zoned else 0.0)
    return max(floor, config.threshold_scale * (t0 + config.change_ratio * zoned) * stricter * easier)


class ImuTrigger:
    """Key-frame on a change of acceleration, independent of the camera (settings: :class:`ImuTriggerConfig`).

    Definition: at each frame, ``m_t`` is the mean specific force (body frame) over the samples of the last
    ``window_s`` seconds. The *change* is ``|m_t - m_ref|`` where ``m_ref`` is the same mean at the last key-frame.
    Gravity cancels in the difference as long as the attitude is unchanged; a turn by angle ``a`` in gravity
    shows as a change of about ``9.81 * a`` (1 m/s^2 for about 6 degrees), which is counted too: turning is a
    view change as well. Constant accelerometer bias cancels; white noise (EuRoC density 2e-3 m/s^2/sqrt(Hz) at
    200 Hz gives about 0.006 m/s^2 per 0.1 s mean) and bias random walk stay far below 1 m/s^2.

    Re-arm rule: the trigger fires when the change exceeds ``threshold_m_s2``, then is disarmed for
    ``refractory_s``; when it re-arms, ``m_ref`` becomes the mean at that moment (the signal after the jolt).
    So one jolt (shorter than the refractory period) gives exactly one key-frame, and a lasting change of
    acceleration gives one when it starts and, if it lasts beyond the refractory period, one when it ends.
    Key-frames from other criteria re-anchor ``m_ref`` (outside the refractory period).

    Gaps: when consecutive samples are more than ``gap_periods`` sample periods apart (or out of order), the
    window and the reference are re-initialised: the first full window after the gap becomes ``m_ref``, so a gap
    never fires. Until a window is full (``0.8 * window_s * rate_hz`` samples) the change is NaN.
    """

    def __init__(self, config: ImuTriggerConfig | None = None, history: int = 8):
        c = config or ImuTriggerConfig()
        self.threshold = c.threshold_m_s2
        self._window_ns = int(round(c.window_s * 1e9))
        self._refractory_ns = int(round(c.refractory_s * 1e9))
        self._gap_ns = c.gap_periods * 1e9 / c.rate_hz
        self._full = max(1, int(0.8 * c.window_s * c.rate_hz))
        self._history = history
        self.reset()

    def reset(self) -> None:
        self._t = np.zeros(0, dtype=np.int64)
        self._f = np.zeros((0, 3))
        self._reference: np.ndarray | None = None
        self._rearm_ns: int | None = None
        self._means: deque[tuple[int, np.ndarray | None]] = deque(maxlen=self._history)

    def update(self, frame_index: int, t_ns: int, imu: ImuSamples) -> tuple[float, bool]:
        """Add the samples since the previous frame; return ``(change, fired)`` for this frame."""
        if len(imu):
            self._append(imu.t_ns, np.asarray(imu.accel_m_s2, dtype=float))
        mean = self._f.mean(axis=0) if len(self._t) >= self._full else None
        self._means.append((frame_index, mean))
        if mean is None:
            return float("nan"), False
        if self._reference is None:
            self._reference = mean
        if self._rearm_ns is not None and t_ns >= self._rearm_ns:
            self._reference, self._rearm_ns = mean, None
        change = float(np.linalg.norm(mean - self._reference))
        fired = self._rearm_ns is None and change > self.threshold
        if fired:
            self._rearm_ns = t_ns + self._refractory_ns
        return change, fired

    def on_keyframe(self, frame_index: int) -> None:
        """Re-anchor the reference at a key-frame taken by another criterion (a recent frame)."""
        if self._rearm_ns is not None:
            return
        for index, mean in self._means:
            if index == frame_index and mean is not None:
                self._reference = mean

    def _append(self, t: np.ndarray, f: np.ndarray) -> None:
        previous = self._t[-1:] if len(self._t) else t[:1]
        steps = np.diff(np.concatenate([previous, t]))
        broken = np.flatnonzero((steps > self._gap_ns) | (steps <= 0))
        if len(self._t) == 0:
            broken = broken[broken > 0]
        if len(broken):
            start = int(broken[-1])
            t, f = t[start:], f[start:]
            self._t, self._f = self._t[:0], self._f[:0]
            self._reference, self._rearm_ns = None, None
        keep_from = t[-1] - self._window_ns
        self._t = np.concatenate([self._t, t])
        self._f = np.concatenate([self._f, f])
        inside = self._t > keep_from
        self._t, self._f = self._t[inside], self._f[inside]


def _imu_trigger(config: GeometricConfig) -> ImuTrigger:
    return ImuTrigger(config.imu_trigger, history=config.balance_window + 2)


@dataclass(frozen=True)
class _Evaluation:
    """One frame judged against the current key-frame."""

    record: ZoneRecord
    matched: int
    changed: int
    threshold: float
    passes: bool
    coverage: bool
    balance_distance: float


class GeometricSelector(Selector):
    """The geometric IND zone / balance / IMU key-frame selector.

    See the module docstring. Latency: ``balance_window`` frames with ``ind`` and ``balance`` on, else 0.
    """

    name = "geometric"
    stats_keys = ("matched", "changed", "threshold", "passes", "balance_distance", "imu_change", "no_points")

    def __init__(self, config: GeometricConfig | None = None):
        super().__init__()
        self.config = config or GeometricConfig()
        self.latency = self.config.balance_window if (self.config.ind and self.config.balance) else 0
        self._imu = _imu_trigger(self.config) if self.config.imu else None
        self._beyond = self.config.zone_count * (4 if self.config.azimuth_quadrants else 1)
        self.reset()

    def reset(self) -> None:
        self._started = False
        self._key: ZoneRecord | None = None
        self._reference: tuple[int, int] | None = None
        self._window: list[_Evaluation] = []
        self.last_stats = {}
        if self._imu is not None:
            self._imu.reset()

    def process(self, obs: FrameObservation) -> list[Decision]:
        cfg = self.config
        record = (zone_record(obs, zone_width_deg=cfg.zone_width_deg, zone_count=cfg.zone_count,
                              azimuth_quadrants=cfg.azimuth_quadrants, who=self.name)
                  if cfg.ind else empty_record(obs.index, obs.t_ns))
        imu_change, imu_fired = (self._imu.update(obs.index, obs.t_ns, obs.imu) if self._imu is not None
                                 else (float("nan"), False))
        out: list[Decision] = []
        if not self._started:
            self._started = True
            out.append(keyframe(obs, FIRST))
            self._set_key(record)
            evaluation = _Evaluation(record, record.count, 0, float("nan"), False, False, float("nan"))
        elif imu_fired:
            evaluation = self._evaluate(record) if cfg.ind else None
            out.extend(Decision(e.record.index, e.record.t_ns, False) for e in self._window)
            self._window = []
            out.append(keyframe(obs, "imu"))
            self._set_key(record)
        elif cfg.ind:
            evaluation = self._step(record, out)
        else:
            evaluation = None
            out.append(non_key(obs))
        self._record_stats(evaluation, imu_change, record.count == 0 and cfg.ind)
        return out

    def finish(self) -> list[Decision]:
        out: list[Decision] = []
        while self._window:
            self._close_window(out)
        return out

    def _record_stats(self, e: _Evaluation | None, imu_change: float, no_points: bool) -> None:
        if e is None:
            self._record(matched=0, changed=0, threshold=float("nan"), passes=False,
                         balance_distance=float("nan"), imu_change=imu_change, no_points=no_points)
        else:
            self._record(matched=e.matched, changed=e.changed, threshold=e.threshold, passes=e.passes,
                         balance_distance=e.balance_distance, imu_change=imu_change, no_points=no_points)

    def _set_key(self, record: ZoneRecord) -> None:
        self._key, self._reference = record, None
        if self._imu is not None:
            self._imu.on_keyframe(record.index)

    def _evaluate(self, record: ZoneRecord) -> _Evaluation:
        cfg = self.config
        cmp = compare_zones(self._key, record, self._beyond)
        if self._reference is None:
            self._reference = (cmp.matched, cmp.changed)
        threshold = change_threshold(cmp.matched, cmp.changed, cmp.zoned, self._reference, cfg)
        coverage = cfg.coverage_ratio > 0 and record.count > 0 and (
            self._key.count == 0 or cmp.matched < cfg.coverage_ratio * self._key.count)
        return _Evaluation(record, cmp.matched, cmp.changed, threshold, cmp.changed > threshold, coverage,
                           balance_distance(cmp.cell_counts))

    def _step(self, record: ZoneRecord, out: list[Decision]) -> _Evaluation:
        """Judge one frame against the current key-frame; append the decisions that become final."""
        e = self._evaluate(record)
        if self._window:
            if e.matched < self.config.collapse_ratio * self._window[0].matched:
                self._close_window(out)
                return self._step(record, out)
            self._window.append(e)
            if record.index - self._window[0].record.index >= self.latency:
                self._close_window(out)
            return e
        if e.coverage:
            out.append(Decision(record.index, record.t_ns, True, "coverage"))
            self._set_key(record)
        elif not e.passes:
            out.append(Decision(record.index, record.t_ns, False))
        elif not self.config.balance:
            out.append(Decision(record.index, record.t_ns, True, "ind"))
            self._set_key(record)
        else:
            self._window = [e]
            if self.latency == 0:
                self._close_window(out)
        return e

    def _close_window(self, out: list[Decision]) -> None:
        """Make the best-centred passing frame of the window the key-frame; re-examine the frames after it."""
        window, self._window = self._window, []
        candidates = [e for e in window if e.passes]
        chosen = min(candidates, key=lambda e: (_nan_last(e.balance_distance), e.record.index))
        reason = "ind_balance" if len(candidates) > 1 else "ind"
        later = []
        for e in window:
            if e.record.index < chosen.record.index:
                out.append(Decision(e.record.index, e.record.t_ns, False))
            elif e is chosen:
                out.append(Decision(e.record.index, e.record.t_ns, True, reason))
            else:
                later.append(e.record)
        self._set_key(chosen.record)
        for record in later:
            self._step(record, out)


def _nan_last(value: float) -> float:
    return math.inf if math.isnan(value) else value


class ImuSelector(Selector):
    """The IMU trigger alone, as a selector (to combine with a visual baseline through :class:`AnyOf`)."""

    name = "imu"
    stats_keys = ("imu_change",)

    def __init__(self, config: ImuTriggerConfig | None = None):
        super().__init__()
        self.config = config or ImuTriggerConfig()
        self._trigger = ImuTrigger(self.config)
        self.reset()

    def reset(self) -> None:
        self._trigger.reset()
        self._started = False
        self.last_stats = {}

    def process(self, obs: FrameObservation) -> list[Decision]:
        change, fired = self._trigger.update(obs.index, obs.t_ns, obs.imu)
        self._record(imu_change=change)
        if not self._started:
            self._started = True
            self._trigger.on_keyframe(obs.index)
            return [keyframe(obs, FIRST)]
        return [keyframe(obs, "imu") if fired else non_key(obs)]
