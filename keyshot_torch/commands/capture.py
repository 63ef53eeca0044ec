"""``keyshot capture``: replay a recording as if it were live through a :class:`CaptureSession`, as JSON lines.

Sources (:func:`open_capture_source`):

* a EuRoC folder (or a synthetic world, which is one): stereo front end when it has cam1, the IMU when it has
  imu0, and the ground-truth cam0 pose of every frame when the ground truth spans all frames (then the analytic
  default is the geometric selector, the policy's teacher; see :func:`~keyshot_torch.capture.session.default_analytic`).
  It is opened with missing cam0 images allowed, and the replay stops at the first one (``source_error``),
  as a live stream that failed there;
* a video file or a folder of images: monocular front end, no IMU.

Every event is printed to stdout as one JSON object per line, flushed at once; with ``out`` the same lines go to
a file written under a temporary name next to it and renamed when the session has ended, so no half-written
file is left (a crash removes it). The session always ends with a ``session_end`` event whose ``reason`` is
``end_of_stream``, ``max_frames``, ``truncated`` (a video that decoded fewer frames than its container declares),
``source_error`` (a frame that could not be read: a missing or unreadable image, a decoder error; ``detail``
holds the error), ``processing_error`` (a frame the session itself could not process, e.g. of another size than
the ones before; ``detail`` names the frame and the error) or ``interrupted`` (Ctrl-C); what the selectors and the key-shot method held back is flushed
before it. ``realtime`` paces the replay at the source's timestamps (frames are never dropped: a frame that
arrives late is processed late and counted in ``late_frames``).

Latency in the summary: per frame, ``source`` (reading and decoding), then the session's components
(``front_end``, ``learned``, ``analytic``, ``keyshot``) and ``total`` (the session's whole step, without the
source), each as median, 95th percentile and max in milliseconds.
"""
from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

import cv2
import numpy as np

from ..capture.session import CaptureSession, analytic_params, default_analytic
from ..errors import FormatError, InputError, KeyshotError
from ..files import StagedFile
from ..selectors import make_selector
from ..sources.euroc import EurocSequence
from ..sources.open import open_sequence
from ..stream import INTERRUPTED, LIMIT, StreamRun, drive
from ..types import StereoRig


@dataclass
class CaptureSource:
    """A source ready to replay.

    Attributes:
        kind: ``"euroc"``, ``"video"`` or ``"images"``; frames: a function returning the frame iterator;
        fps; rig: the stereo rig (None: monocular); imu: whether frames carry IMU samples;
        poses: ``(N, 4, 4)`` cam0 poses by frame index, or None; poses_note: why there are none;
        total: the frame count where known; declared_frames: what a video container claims (0: unknown);
        focal_px, rotation_cam_imu: for VINS on a monocular EuRoC folder.
    """

    kind: str
    frames: Callable[[], Iterator]
    fps: float
    rig: StereoRig | None = None
    imu: bool = False
    poses: np.ndarray | None = None
    poses_note: str = ""
    total: int | None = None
    declared_frames: int = 0
    focal_px: float | None = None
    rotation_cam_imu: np.ndarray | None = field(default=None, repr=False)


def _euroc_frames(sequence: EurocSequence, stereo: bool) -> Iterator:
    """Frames up to the first cam0 row whose image is missing; there the stream fails (FormatError)."""
    missing = sorted(t for camera, t, _ in sequence.missing_images if camera == "cam0")
    gap = missing[0] if missing else None
    path = next((p for camera, t, p in sequence.missing_images if camera == "cam0" and t == gap), None)
    frames = sequence.stereo_frames(gray=True) if stereo else sequence.cam0_frames(gray=True)
    for frame in frames:
        if gap is not None and frame.t_ns > gap:
            break
        yield frame
    if gap is not None:
        raise FormatError(path, f"cam0 image of t_ns {gap} is listed in data.csv but does not exist")


def open_capture_source(path: str | Path) -> CaptureSource:
    """Open ``path`` for a capture replay (module docstring).

    Raises:
        InputError, FormatError: no such path, or a source that cannot be opened.
    """
    source = open_sequence(path, allow_missing=True)
    if isinstance(source, EurocSequence):
        stereo = source.rig is not None
        imu = len(source.imu) > 0
        poses, note = None, ""
        if not stereo:
            note = "monocular: no poses are used"
        elif source.groundtruth is None:
            note = "no ground truth"
        else:
            from ..tracking.frontend import groundtruth_cam0_poses

            try:
                poses = groundtruth_cam0_poses(source)
            except InputError as exc:
                note = f"the ground truth does not cover every frame ({exc})"
        rotation = None
        if source.T_body_imu is not None:
            rotation = (np.linalg.inv(source.cam0.T_body_cam) @ source.T_body_imu)[:3, :3]
        return CaptureSource("euroc", lambda: _euroc_frames(source, stereo), source.fps or 20.0,
                             source.rig if stereo else None, imu, poses, note, len(source),
                             focal_px=source.cam0.fx, rotation_cam_imu=rotation)
    kind = "video" if Path(path).is_file() else "images"
    return CaptureSource(kind, source.__iter__, float(source.fps), total=len(source) or None,
                         declared_frames=getattr(source, "frame_count", 0), poses_note="monocular: no poses")


class _EventLines:
    """Prints each event as a JSON line (flushed) and, with ``path``, writes it to a :class:`StagedFile`."""

    def __init__(self, path: str | Path | None):
        self.count = 0
        self._staged = None
        if path is not None:
            path = Path(path)
            if path.is_dir():
                raise InputError(f"{path}: is a folder; --out takes a file name (events.jsonl)")
            path.parent.mkdir(parents=True, exist_ok=True)
            self._staged = StagedFile(path)

    def emit(self, events) -> None:
        for event in events:
            line = json.dumps(event.to_dict(), default=_plain)
            print(line, flush=True)
            if self._staged is not None:
                self._staged.file.write(line + "\n")
                self._staged.file.flush()
            self.count += 1

    def commit(self) -> None:
        if self._staged is not None:
            self._staged.commit()

    def discard(self) -> None:
        if self._staged is not None:
            self._staged.discard()


def _plain(value):
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"capture event: cannot write {type(value).__name__} as JSON")


def _build_session(source: CaptureSource, policy, policy_path, analytic: str | None) -> CaptureSession:
    stereo = source.rig is not None
    name = analytic or default_analytic(stereo, source.poses is not None)
    if name == "geometric" and source.poses is None:
        raise InputError(f"capture analytic 'geometric': it needs the stereo front end and a pose per frame "
                         f"(a EuRoC folder with cam1 and ground truth); this source has none "
                         f"({source.poses_note}); use orbslam3, vins, interval or keyshot")
    params = analytic_params(name, stereo=stereo, imu=source.imu, fps=source.fps,
                             focal_px=source.focal_px if not stereo else None,
                             rotation_cam_imu=source.rotation_cam_imu if not stereo else None)
    return CaptureSession(policy, make_selector(name, params), rig=source.rig, fps=source.fps,
                          policy_name=str(policy_path))


class _Replay:
    """The replay as a stage of the frame loop: the source's frames (paced at their timestamps when ``realtime``,
    each read timed) into the session with each frame's pose; a source or processing error ends the stream
    (``failed``) with its reason instead of raising."""

    def __init__(self, session: CaptureSession, source: CaptureSource, realtime: bool):
        self.session, self.source, self.realtime = session, source, realtime
        self.latency = 0
        self.failed = threading.Event()
        self.reason, self.detail = "", ""
        self.source_ms: list[float] = []
        self.late = 0

    def frames(self):
        period_s = 1.0 / self.source.fps if self.source.fps > 0 else 0.0
        frames, clock = self.source.frames(), None
        while True:
            started = time.perf_counter()
            try:
                frame = next(frames, None)
            except (KeyshotError, OSError, cv2.error) as exc:
                self._fail("source_error", f"{type(exc).__name__}: {exc}")
                return
            if frame is None:
                return
            self.source_ms.append(1e3 * (time.perf_counter() - started))
            if self.realtime:
                clock = clock or (time.perf_counter(), int(frame.t_ns))
                wait = clock[0] + (int(frame.t_ns) - clock[1]) * 1e-9 - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
                elif -wait > period_s:
                    self.late += 1
            yield frame

    def process(self, frame) -> list:
        pose = self.source.poses[frame.index] if self.source.poses is not None else None
        try:
            return self.session.process(frame, pose)
        except (KeyshotError, cv2.error) as exc:
            self._fail("processing_error", f"frame {frame.index}: {type(exc).__name__}: {exc}")
            return []

    def finish(self) -> list:
        return []

    def _fail(self, reason: str, detail: str) -> None:
        self.reason, self.detail = reason, detail
        self.failed.set()

    def end(self, run: StreamRun) -> tuple[str, str]:
        """``(reason, detail)`` of the session's end after ``run``."""
        if self.reason:
            return self.reason, self.detail
        if run.ended == INTERRUPTED:
            return "interrupted", "stopped by the user"
        if run.ended == LIMIT:
            return "max_frames", ""
        declared, frames = self.source.declared_frames, self.session.frames
        if declared and frames < declared:
            return "truncated", f"decoded {frames} of the {declared} frames the container declares"
        return "end_of_stream", ""


def capture_command(source: str | Path, policy_path: str | Path, analytic: str | None = None,
                    realtime: bool = False, out: str | Path | None = None, progress: bool = False,
                    max_frames: int | None = None) -> dict:
    """Replay ``source`` through a capture session, printing its events as JSON lines; return the summary.

    Args:
        source: a EuRoC folder, a video file or a folder of images.
        policy_path: the exported ``.onnx`` policy (or a policy file, run by torch).
        analytic: the analytic selector's registry name; None for the default of the source.
        realtime: pace the replay at the source's timestamps.
        out: also write the events to this JSON-lines file (atomically).
        progress: a progress bar on stderr.
        max_frames: stop after this many frames.

    Returns:
        a flat summary: the source and selectors, ``frames``, ``end_reason``, ``end_detail``, event counts,
        ``disagreement_rate`` and ``latency_<component>_{median,p95,max}_ms``.

    Raises:
        InputError, FormatError: a missing or foreign policy file, a policy trained on other features or another
            version (at load, before any frame), an unusable source or analytic selector.
    """
    if max_frames is not None and max_frames < 1:
        raise InputError(f"capture frames: expected a positive frame count, got {max_frames}")
    if policy_path is None:
        raise InputError("capture: a policy file is required (--policy FILE.onnx from `keyshot export`)")
    from ..policy.runtime import load_policy

    policy = load_policy(policy_path)
    opened = open_capture_source(source)
    session = _build_session(opened, policy, policy_path, analytic)
    lines = _EventLines(out)
    replay = _Replay(session, opened, realtime)
    total = opened.total if max_frames is None else min(max_frames, opened.total or max_frames)
    try:
        run = drive(replay.frames(), replay, each=lambda frame, events: lines.emit(events), limit=max_frames,
                    stop=replay.failed, interruptible=True, progress=progress, desc="capture", total=total,
                    finish=False)
        reason, detail = replay.end(run)
        lines.emit(session.finish(reason, detail))
    except BaseException:
        lines.discard()
        raise
    lines.commit()

    session.latency_ms["source"] = replay.source_ms
    counts = session.counts
    summary = {"source": str(source), "source_kind": opened.kind, "front_end": session.front_end_kind,
               "analytic": session.analytic.name, "policy": str(policy_path), "imu": int(opened.imu),
               "poses": "groundtruth" if opened.poses is not None else "none", "frames": session.frames,
               "end_reason": reason, "end_detail": detail, "events": lines.count, **counts,
               "disagreement_rate": counts["disagreements"] / session.frames if session.frames else 0.0,
               "realtime": int(realtime), "late_frames": replay.late}
    summary.update(session.latency_summary())
    if out is not None:
        summary["out"] = str(out)
    return summary
