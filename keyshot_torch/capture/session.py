"""A capture session: frames in one at a time, events out.

:class:`CaptureSession` runs, per frame and in this order:

1. the front end: the 2D tracker (:class:`~keyshot_torch.tracking.mono.MonoFrontEnd`, Shi-Tomasi corners
   tracked by Lucas-Kanade) for a monocular stream, or the stereo front end
   (:class:`~keyshot_torch.tracking.frontend.StereoFrontEnd`) when a :class:`~keyshot_torch.types.StereoRig` is
   given;
2. a tracking check: ``tracked`` = the points of this frame also seen in the previous one; when it falls below
   ``min_tracked`` a ``tracking_lost`` event is emitted (once), and ``tracking_regained`` when it is back;
3. the learned policy, through :class:`~keyshot_torch.selectors.learned.LearnedSelector` (latency 0, onnxruntime
   for a ``.onnx`` file, torch for a policy file);
4. an analytic selector beside it (any registered selector but ``learned``; its decisions may come ``latency``
   frames late). Each frame the analytic selector decides is compared with the learned decision for that frame:
   where exactly one of them takes the frame, a ``disagreement`` event names the one that did;
5. the key-shot method (:class:`~keyshot_torch.keyshot.pipeline.KeyShotPipeline`) on the (left) image: its
   closed segments with their key-shot, its revisits, and its key-frames (selector ``"keyshot"``; not emitted
   when the analytic selector is ``keyshot`` itself, whose decisions already report them).

Events (:class:`~keyshot_torch.capture.events.CaptureEvent` subclasses, ``to_dict()`` gives
``{"type": ..., "frame": ..., "t_ns": ...}`` and their own fields): ``session_start``, ``keyframe``, ``keyshot``, ``revisit``, ``tracking_lost``,
``tracking_regained``, ``disagreement``, ``session_end``. ``frame`` and ``t_ns`` name the frame the event is
about (its source index and time), which for a late selector or the key-shot method is earlier than the frame
being processed. :meth:`CaptureSession.finish` flushes what is held back and ends with ``session_end`` (its
``frame`` is the last processed frame, -1 when there was none).

Analytic default (:func:`default_analytic`): for a stereo stream with a pose per frame (a EuRoC or synthetic
folder with ground truth) the ``geometric`` selector, i.e. the policy's teacher, so disagreements measure the
student against it; for a stereo stream without poses ``orbslam3`` (it needs only track ids and stereo depths,
the geometric selector needs world positions, normals and poses); for a monocular stream ``vins``: VINS-Mono's
parallax rule reads the same 2D tracks (and the gyro when there is one) as the policy, is a SLAM key-frame rule
like the teacher and has latency 0, so disagreements are reported at once (``interval`` is a schedule, not a
judgement of the view; ``keyshot`` summarises appearance, is already reported by step 5 and answers only
seconds later). :func:`analytic_params` fills in the mode-dependent parameters (ORB-SLAM3's sensor, the
geometric IMU trigger, VINS's focal length) where the caller leaves them unset.

IMU: samples arrive with each frame (``Frame.imu``) or separately through :meth:`CaptureSession.add_imu` (they are
attached to the first frame at or after their time). A source without an IMU (a video, an image folder) still
runs: the policy's IMU features (``accel_change*``, ``gyro_*``, ``rotation_since_key``) are then 0, which the
policy saw in training only between IMU events, so it takes key-frames from its track features alone (its
teacher's IMU trigger has no counterpart); ``session_start`` says ``imu: false`` with a note.

Latency: per frame, the milliseconds of each component (``front_end``, ``learned``, ``analytic``, ``keyshot``)
and of the whole :meth:`CaptureSession.process` call (``total``) are kept in ``latency_ms``.
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..keyshot.config import KeyShotConfig
from ..selectors import make_selector, sensor_params
from ..selectors.base import Selector
from ..selectors.learned import LearnedConfig, LearnedSelector
from ..tracking.mono import MonoFrontEnd
from ..types import Decision, Frame, FrameObservation, ImuSamples, StereoFrame, StereoRig
from .events import (
    END_REASONS,
    CaptureEvent,
    Disagreement,
    KeyframeEvent,
    KeyShotClosed,
    Revisit,
    SessionEnd,
    SessionStart,
    TrackingLost,
    TrackingRegained,
)

LEARNED = "learned"
KEYSHOT = "keyshot"
COMPONENTS = ("front_end", "learned", "analytic", "keyshot", "total")
NO_IMU_NOTE = ("no IMU samples: the policy's IMU features are 0, so it decides from the 2D tracks alone "
               "(it has no counterpart of its teacher's IMU trigger)")


# -------------------------------------------------------------------------------------------- analytic choice

def default_analytic(stereo: bool, poses: bool) -> str:
    """The analytic selector run beside the policy (reasons in the module docstring)."""
    if stereo:
        return "geometric" if poses else "orbslam3"
    return "vins"


def analytic_params(name: str, *, stereo: bool, imu: bool, fps: float | None = None,
                    focal_px: float | None = None, rotation_cam_imu: np.ndarray | None = None,
                    params: dict | None = None) -> dict:
    """``params`` with the stream-dependent defaults filled in (never overriding a given value): ORB-SLAM3's
    ``sensor`` and the geometric IMU trigger (on with an IMU, as the teacher was trained) by
    :func:`~keyshot_torch.selectors.sensor_params`, then ORB-SLAM3's ``fps``, VINS's ``focal_px`` and gyro
    rotation, the key-shot and interval selectors' rate where it matters."""
    params = sensor_params(name, params, stereo=stereo, imu=imu)
    if name == "orbslam3" and fps:
        params.setdefault("fps", max(1.0, float(fps)))
    elif name == "vins":
        if focal_px:
            params.setdefault("focal_px", float(focal_px))
        if rotation_cam_imu is not None:
            params.setdefault("rotation_cam_imu", tuple(float(v) for v in np.asarray(rotation_cam_imu).ravel()))
        elif imu:
            params.setdefault("rotation", "none")  # the gyro's frame is unknown: do not rotate by it
    elif name == KEYSHOT and fps:
        params.setdefault("fps", float(fps))
    return params


# ------------------------------------------------------------------------------------------------ front ends

def _stereo_front_end(rig: StereoRig, keep_image: bool):
    from ..tracking.frontend import FrontEndConfig, StereoFrontEnd

    return StereoFrontEnd(rig, FrontEndConfig(keep_image=keep_image))


def _load_policy(policy):
    if isinstance(policy, (str, Path)):
        from ..policy.runtime import load_policy

        return load_policy(policy)
    return policy


def _percentiles(values: list[float]) -> tuple[float, float, float]:
    if not values:
        return 0.0, 0.0, 0.0
    a = np.asarray(values)
    return float(np.median(a)), float(np.percentile(a, 95)), float(a.max())


# --------------------------------------------------------------------------------------------------- session

class CaptureSession:
    """The key-shot method, the learned policy and an analytic selector over one live stream (module docstring).

    Args:
        policy: an exported ``.onnx`` (run by onnxruntime) or a policy file (torch), as a path or loaded
            (:class:`~keyshot_torch.policy.runtime.OnnxPolicy` / ``TorchPolicy``). The feature contract is checked
            when it loads: a file trained on other features or another version raises :class:`InputError`.
        analytic: a selector, a registered name (built with ``analytic_config``), or None for
            :func:`default_analytic` (without poses).
        rig: a stereo rig for :class:`StereoFrame` input (the stereo front end); None for monocular frames.
        fps: the stream's frame rate (the key-shot method's time constants); None: 10 fps or its config's.
        threshold: the policy's key-frame probability threshold.
        keyshots: run the key-shot method (step 5).
        keyshot_config: its settings (defaults: the published values).
        min_tracked: fewer points tracked from the previous frame is a lost track.
        policy_name: how ``session_start`` names the policy (default: its path).

    Attributes:
        learned, analytic: the two selectors; front_end and front_end_kind (``"mono"``, ``"stereo"``);
        pipeline: the key-shot method (None when off); latency_ms: component -> per-frame milliseconds;
        counts: event counts (``keyframes_learned``, ``keyframes_analytic``, ``keyframes_keyshot``,
        ``keyshots``, ``revisits``, ``tracking_lost``, ``disagreements``, ``learned_only``, ``analytic_only``).
    """

    def __init__(self, policy, analytic: Selector | str | None = None, *, analytic_config: dict | None = None,
                 rig: StereoRig | None = None, fps: float | None = None, threshold: float = LearnedConfig.threshold,
                 keyshots: bool = True, keyshot_config: KeyShotConfig | None = None, min_tracked: int = 20,
                 policy_name: str | None = None):
        runtime = _load_policy(policy)
        self.policy_name = policy_name or str(getattr(runtime, "path", policy))
        self.learned = LearnedSelector(LearnedConfig(threshold=threshold), policy=runtime)
        if analytic is None:
            analytic = default_analytic(rig is not None, poses=False)
        if isinstance(analytic, str):
            analytic = make_selector(analytic, analytic_config)
        if not isinstance(analytic, Selector) or isinstance(analytic, LearnedSelector):
            raise InputError(f"capture analytic selector: expected an analytic selector (not the learned one), "
                             f"got {getattr(analytic, 'name', analytic)!r}")
        if min_tracked < 0:
            raise InputError(f"capture min_tracked: expected >= 0, got {min_tracked}")
        self.analytic = analytic
        self.min_tracked = int(min_tracked)
        self.front_end_kind = "mono" if rig is None else "stereo"
        self.front_end = (MonoFrontEnd(keep_image=analytic.needs_image) if rig is None
                          else _stereo_front_end(rig, analytic.needs_image))
        self.pipeline = None
        if keyshots:
            from ..keyshot.pipeline import pipeline_for

            self.pipeline = pipeline_for(fps, keyshot_config)
        self.latency = max(analytic.latency, 0 if self.pipeline is None else self.pipeline.latency)
        self.latency_ms: dict[str, list[float]] = {c: [] for c in COMPONENTS}
        self.counts = dict.fromkeys(("keyframes_learned", "keyframes_analytic", "keyframes_keyshot", "keyshots",
                                     "revisits", "tracking_lost", "disagreements", "learned_only",
                                     "analytic_only"), 0)
        self.learned.reset()
        self.analytic.reset()
        self._frames: list[tuple[int, int]] = []  # (index, t_ns) per stream position, for the key-shot events
        self._learned_pending: dict[int, tuple[Decision, float]] = {}
        self._previous_ids: np.ndarray | None = None
        self._lost = False
        self._imu = ImuSamples.empty()
        self._finished = False

    @property
    def frames(self) -> int:
        """Frames processed so far."""
        return len(self._frames)

    def add_imu(self, samples: ImuSamples) -> None:
        """Queue IMU samples that arrive apart from the frames; each frame takes those up to its time."""
        if len(samples) == 0:
            return
        if len(self._imu) and int(samples.t_ns[0]) <= int(self._imu.t_ns[-1]):
            raise InputError(f"capture IMU: sample time {int(samples.t_ns[0])} ns does not increase "
                             f"(the previous sample is at {int(self._imu.t_ns[-1])} ns)")
        self._imu = ImuSamples(np.concatenate([self._imu.t_ns, samples.t_ns]),
                               np.concatenate([self._imu.gyro_rad_s, samples.gyro_rad_s]),
                               np.concatenate([self._imu.accel_m_s2, samples.accel_m_s2]))

    def _attach_imu(self, frame: Frame | StereoFrame) -> Frame | StereoFrame:
        if len(self._imu) == 0:
            return frame
        queued = self._imu.between(np.iinfo(np.int64).min, int(frame.t_ns))
        if len(queued) == 0:
            return frame
        self._imu = self._imu.between(int(frame.t_ns), np.iinfo(np.int64).max)
        own = frame.imu
        t_ns = np.concatenate([own.t_ns, queued.t_ns])
        order = np.argsort(t_ns, kind="stable")
        merged = ImuSamples(t_ns[order], np.concatenate([own.gyro_rad_s, queued.gyro_rad_s])[order],
                            np.concatenate([own.accel_m_s2, queued.accel_m_s2])[order])
        return dataclasses.replace(frame, imu=merged)

    def _lap(self, component: str, started: float) -> float:
        now = time.perf_counter()
        self.latency_ms[component].append(1e3 * (now - started))
        return now

    def process(self, frame: Frame | StereoFrame, T_world_cam: np.ndarray | None = None) -> list[CaptureEvent]:
        """Take the next frame (``T_world_cam``: its cam0 pose when known); return the events that became final.

        Raises:
            InputError: after :meth:`finish`; a stereo frame without a rig or a mono frame with one.
        """
        if self._finished:
            raise InputError("CaptureSession.process: the session has finished; start a new one")
        stereo = isinstance(frame, StereoFrame)
        if stereo != (self.front_end_kind == "stereo"):
            raise InputError(f"capture frame {frame.index}: got a {'stereo' if stereo else 'mono'} frame, the "
                             f"session runs the {self.front_end_kind} front end")
        started = time.perf_counter()
        frame = self._attach_imu(frame)
        events: list[CaptureEvent] = []
        if not self._frames:
            imu = len(frame.imu) > 0
            events.append(SessionStart(frame.index, int(frame.t_ns), self.front_end_kind, self.analytic.name,
                                       self.policy_name, imu, "" if imu else NO_IMU_NOTE))
        self._frames.append((frame.index, int(frame.t_ns)))

        lap = started
        obs = self.front_end.process(frame, T_world_cam)
        lap = self._lap("front_end", lap)
        events += self._check_tracking(obs)

        (decision,) = self.learned.process(obs)
        probability = float(self.learned.last_stats["probability"])
        lap = self._lap("learned", lap)
        self._learned_pending[obs.index] = (decision, probability)
        if decision.is_keyframe:
            self.counts["keyframes_learned"] += 1
            events.append(KeyframeEvent(obs.index, obs.t_ns, LEARNED, decision.reason, probability))

        decided = self.analytic.process(obs)
        lap = self._lap("analytic", lap)
        for d in decided:
            events += self._compare(d)

        if self.pipeline is not None:
            image = frame.left if stereo else frame.image
            keyshot_events = self.pipeline.process(Frame(frame.index, int(frame.t_ns), image))
            self._lap("keyshot", lap)
            events += self._keyshot_events(keyshot_events)
        self._lap("total", started)
        return events

    def finish(self, reason: str = "end_of_stream", detail: str = "") -> list[CaptureEvent]:
        """Flush the held-back decisions and segments; the last event is ``session_end``. Later calls return
        nothing."""
        if self._finished:
            return []
        if reason not in END_REASONS:
            raise InputError(f"capture end reason {reason!r}: expected one of {', '.join(END_REASONS)}")
        self._finished = True
        events: list[CaptureEvent] = []
        if self._frames:
            for d in self.analytic.finish():
                events += self._compare(d)
            if self.pipeline is not None:
                events += self._keyshot_events(self.pipeline.finish())
        index, t_ns = self._frames[-1] if self._frames else (-1, -1)
        events.append(SessionEnd(index, t_ns, reason, detail, self.frames))
        return events

    def _check_tracking(self, obs: FrameObservation) -> list[CaptureEvent]:
        previous, self._previous_ids = self._previous_ids, obs.point_ids
        if previous is None:
            return []
        tracked = len(np.intersect1d(previous, obs.point_ids))
        if not self._lost and tracked < self.min_tracked:
            self._lost = True
            self.counts["tracking_lost"] += 1
            return [TrackingLost(obs.index, obs.t_ns, tracked, len(previous))]
        if self._lost and tracked >= self.min_tracked:
            self._lost = False
            return [TrackingRegained(obs.index, obs.t_ns, tracked)]
        return []

    def _compare(self, analytic: Decision) -> list[CaptureEvent]:
        """Events of one analytic decision: its key-frame, and a disagreement with the learned decision."""
        learned, probability = self._learned_pending.pop(analytic.index)
        events: list[CaptureEvent] = []
        if analytic.is_keyframe:
            self.counts["keyframes_analytic"] += 1
            events.append(KeyframeEvent(analytic.index, analytic.t_ns, self.analytic.name, analytic.reason,
                                        None))
        if analytic.is_keyframe != learned.is_keyframe:
            fired, name = (learned, LEARNED) if learned.is_keyframe else (analytic, self.analytic.name)
            self.counts["disagreements"] += 1
            self.counts["learned_only" if fired is learned else "analytic_only"] += 1
            events.append(Disagreement(analytic.index, analytic.t_ns, name, fired.reason, probability))
        return events

    def _keyshot_events(self, keyshot_events) -> list[CaptureEvent]:
        """The key-shot method's events, its stream positions turned into source frames."""
        events: list[CaptureEvent] = []
        for e in keyshot_events:
            index, t_ns = self._frames[e.index]
            if e.kind == "segment" and e.segment.keyshot is None:
                continue  # a blank stretch: no key-shot
            if e.kind == "segment":
                self.counts["keyshots"] += 1
                keyshot_index, keyshot_t_ns = self._frames[e.segment.keyshot]
                events.append(KeyShotClosed(keyshot_index, keyshot_t_ns, self._frames[e.segment.start][0],
                                            self._frames[e.segment.end][0]))
            elif e.kind == "revisit":
                self.counts["revisits"] += 1
                matched_index, matched_t_ns = self._frames[e.loop_closure.matched_frame]
                events.append(Revisit(index, t_ns, matched_index, matched_t_ns, float(e.loop_closure.similarity)))
            elif e.kind == "keyframe" and self.analytic.name != KEYSHOT:
                self.counts["keyframes_keyshot"] += 1
                events.append(KeyframeEvent(index, t_ns, KEYSHOT, "keyframe", None))
        return events

    def latency_summary(self) -> dict[str, float]:
        """``latency_<component>_{median,p95,max}_ms`` over the frames processed (0 before any)."""
        out = {}
        for component, values in self.latency_ms.items():
            median, p95, peak = _percentiles(values)
            out.update({f"latency_{component}_median_ms": median, f"latency_{component}_p95_ms": p95,
                        f"latency_{component}_max_ms": peak})
        return out
