"""The key-shot method as one streaming pipeline (docs/architecture.md): frames in, events out, a result at the end.

Per analysed frame (see the choice on the 10 fps working rate below): convert to gray and resize to the working
size; estimate the motion from the previous analysed frame
(:class:`~keyshot_torch.appearance.motion.MotionEstimator`); warp that frame onto the current one and take the
per-cell histogram intersection over the pixels that came from inside the previous frame (the hard-binning numbers
of :func:`~keyshot_torch.appearance.histogram.grid_similarity` with ``soft=False``, from
:class:`~keyshot_torch.appearance.cell_histograms.CellHistograms`, its numpy / OpenCV form); push that map into
the space-time stack (:class:`~keyshot_torch.keyshot.stack.SpaceTimeStack`), whose consistency feeds the
segmenter (:class:`~keyshot_torch.keyshot.segment.StreamingSegmenter`); and update the scene models
(:class:`~keyshot_torch.keyshot.scene_model.SceneModels`) with the frame's 6 x 6 histograms.

Choices:

* The streaming path warps with OpenCV's ``warpAffine`` (bilinear, border replicated, pixel centres at
  integers, and the valid mask as the bilinear warp of an all-ones image with zero padding): the numbers of
  :func:`~keyshot_torch.appearance.warp.warp_previous` (kornia) to interpolation rounding, about ten times
  faster on a CPU. The kornia and torch layers stay the differentiable path for training; the streaming
  path uses no torch (importing this module loads neither torch nor kornia): on a 32 x 24 grid of a
  512 x 384 frame, per-call tensor overhead cost more than the arithmetic.
* Streaming in two stages: :meth:`KeyShotPipeline.measure` (the gray conversion and the motion estimation,
  about half of the work) can run in a thread ahead of :meth:`KeyShotPipeline.process` (the rest), as
  `keyshot video` runs it; :meth:`~KeyShotPipeline.process` of an unmeasured frame does both.
* The first frame has no previous one: its similarity map is all ones ("nothing changed") and its motion is
  the identity flagged ``"first"``. Frames without a measurable motion (blank, blurred, textureless) get the
  identity flagged by the estimator and never raise; a blank wall compares as identical histograms (a
  consistent segment), while a cut to or from it (an unmeasured motion into dissimilar cells) ends the
  stack's tracks (:func:`~keyshot_torch.keyshot.stack.accumulate`).
* The method's published values are at 10 fps (``KeyShotConfig.analysis_rate_hz``): a faster source is analysed
  every ``stride``-th frame (a 20 fps video every 2nd, 30 fps every 3rd) and the frames in between are only
  counted, which is what makes a decoder that skips their conversion worthwhile (`keyshot video`). Key-frames,
  key-shots and loop closures are analysed frames; a segment runs from its first analysed frame to the frame
  before the next segment's; the result has a row for every frame (:meth:`KeyShotPipeline.result`).
* Frame numbers in events and in the result are positions in the processed stream (0..N-1); key-frames,
  key-shots, loop closures and key models are multiples of ``stride``.
* Memory is bounded by the stack's ring buffer of ``2δ + 1`` similarity maps and motions and the segmenter's
  recent values; what grows with the length of the video is the material of the result
  (:class:`~keyshot_torch.keyshot.spill.FrameRecords`): O(N) per-frame scalars, the per-frame similarities
  to the key models (``scene_similarity``, ``(N, M)``), and, for the ``(K, N)`` similarity matrix, each analysed
  frame's 6 x 6 x 16 scene histogram as float16 (1.1 kB, 41 MB an hour at 10 fps), held in memory unless
  :meth:`KeyShotPipeline.spill_to` sends them to files as they are made (then only the key models grow). Both
  matrices are float32 and widened to all N frames by :meth:`KeyShotPipeline.result` (an hour at 30 fps with
  1000 key-frames: 430 MB).

Latency: an event about frame t is emitted while frame ``t + latency`` is processed at the latest, with
``latency = stride * (δ + segmenter latency)`` (revisits are reported at once).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import cv2
import numpy as np

from ..config import to_dict
from ..errors import InputError, ShapeError
from ..stream import discard, drive
from ..types import Frame
from ..appearance.cell_histograms import CellHistograms
from ..appearance.sharpness import laplacian_variance, relative_sharpness
from .config import KeyShotConfig
from ..appearance.motion import MotionEstimate, MotionEstimator
from .result import KeyShotEvent, KeyShotResult, LoopClosure, Segment
from .scene_model import SceneModels
from .segment import SegmentParams, StreamingSegmenter, appearance_similarity_matrix
from .spill import FrameRecords
from .stack import SpaceTimeStack
from .transitions import TransitionLabeller, TransitionParams


def segment_params(config: KeyShotConfig, fps: float) -> SegmentParams:
    """The segmenter's settings in frames at ``fps``."""
    frames = KeyShotConfig.frames
    return SegmentParams(
        boundary_window=max(1, frames(config.boundary_window_s, fps)),
        boundary_depth=config.boundary_depth,
        boundary_depth_both=config.boundary_depth_both,
        boundary_floor=config.boundary_floor,
        boundary_sigma=config.boundary_smoothing_s * fps,
        peak_window=max(1, frames(config.peak_window_s, fps)),
        peak_sigma=config.peak_smoothing_s * fps,
        max_gap=None if config.max_gap_s is None else max(1, frames(config.max_gap_s, fps)),
        seed=config.seed,
        adaptive=config.adaptive,
        prominence=config.boundary_prominence,
        prominence_both=config.boundary_prominence_both,
        view_slope=config.boundary_view_slope,
        view_knee=config.boundary_view_knee,
        noise_factor=config.boundary_noise,
        min_depth=config.boundary_min_depth,
        min_range=config.boundary_min_range,
        range_window=max(1, frames(config.boundary_range_s, fps)),
        sharp_window=(min(frames(config.sharp_window_s, fps), max(1, frames(config.peak_window_s, fps)))
                      if config.adaptive and config.sharp_window_s is not None else 0),
        keyshot_sharpness=config.keyshot_sharpness if config.adaptive else 0.0)


def transition_params(config: KeyShotConfig, fps: float) -> TransitionParams:
    """The cut / blank / fade labeller's settings in frames at ``fps`` (every rule off in the published
    profile)."""
    frames = KeyShotConfig.frames
    return TransitionParams(
        blank_contrast=config.blank_contrast if config.adaptive else None,
        fade=frames(config.fade_s, fps),
        fade_fraction=config.fade_fraction,
        cut_similarity=config.cut_similarity if config.adaptive else None,
        cut_ratio=config.cut_ratio,
        cut_scene=config.cut_scene,
        context=max(1, frames(config.cut_context_s, fps)))


def to_working_gray(image: np.ndarray, size: tuple[int, int], index: int = 0) -> np.ndarray:
    """A frame's image as gray uint8 at the working size ``(width, height)``.

    Shape: image ``(H, W)`` gray or ``(H, W, 3)`` RGB uint8 -> ``(height, width)`` uint8.
    """
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or not (
            image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)) or min(image.shape[:2]) == 0:
        raise ShapeError(f"frame {index}: expected a uint8 (H, W) gray or (H, W, 3) RGB image, got "
                         f"{getattr(image, 'dtype', type(image).__name__)} {getattr(image, 'shape', '')}")
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
    width, height = size
    if gray.shape != (height, width):
        shrink = gray.shape[0] > height or gray.shape[1] > width
        gray = cv2.resize(gray, (width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    return np.ascontiguousarray(gray)


class WarpedCellSimilarity:
    """Per-cell similarity of the current frame and the previous frame warped onto it: the fast path.

    The previous frame is warped by OpenCV's ``warpAffine`` (bilinear, border replicated, pixel centres at
    integers) and the valid mask is the bilinear warp of an all-ones image with zero padding: the numbers of
    :func:`~keyshot_torch.appearance.warp.warp_previous` (kornia) to interpolation rounding. Only pixels whose
    mask value exceeds ``mask_threshold`` count, in both histograms, which are hard-binned by
    :class:`~keyshot_torch.appearance.cell_histograms.CellHistograms` (the numbers of
    :func:`~keyshot_torch.appearance.histogram.grid_similarity` with ``soft=False``).

    Args:
        grid: ``(columns, rows)``; size: ``(width, height)`` of the frames; bins; mask_threshold.
    """

    def __init__(self, grid: tuple[int, int], size: tuple[int, int], bins: int,
                 mask_threshold: float = KeyShotConfig.mask_threshold):
        self.cells = CellHistograms(tuple(grid), tuple(size), bins)
        self.mask_threshold = float(mask_threshold)
        self._ones = np.ones((size[1], size[0]), np.float32)

    def __call__(self, previous: np.ndarray, current_bins: np.ndarray, matrix: np.ndarray) -> np.ndarray:
        """Shape: previous ``(H, W)`` float32 in [0, 1]; current_bins ``(H, W)``, the current frame's bin image
        (:meth:`CellHistograms.bins_uint8` or ``bins_float``); matrix ``(2, 3)``; output ``(rows, columns)``
        float64."""
        height, width = previous.shape
        warped = cv2.warpAffine(previous, matrix, (width, height), flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REPLICATE)
        valid = cv2.warpAffine(self._ones, matrix, (width, height), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0.0) > self.mask_threshold
        return self.cells.similarity(current_bins, self.cells.bins_float(warped), valid)


def warped_cell_similarity(previous: np.ndarray, current, matrix: np.ndarray, grid: tuple[int, int], bins: int,
                           mask_threshold: float = KeyShotConfig.mask_threshold) -> np.ndarray:
    """One-off form of :class:`WarpedCellSimilarity`.

    Shape:
        previous: ``(H, W)`` float32 in [0, 1]; current: ``(H, W)`` float32 or a ``(1, 1, H, W)`` tensor;
        matrix ``(2, 3)``; output ``(rows, columns)`` float64.
    """
    height, width = previous.shape
    current = np.asarray(current, dtype=np.float32).reshape(height, width)
    similarity = WarpedCellSimilarity(grid, (width, height), bins, mask_threshold)
    return similarity(previous, similarity.cells.bins_float(current), np.asarray(matrix, dtype=np.float64))


@dataclass(frozen=True)
class MeasuredFrame(Frame):
    """A frame at the working gray size with the motion into it measured (:meth:`KeyShotPipeline.measure`).

    Attributes:
        motion: the motion from the previously measured frame.
        position: the frame's position in the measured stream (0, 1, ...).
    """

    motion: MotionEstimate | None = None
    position: int = -1


SKIPPED = "skipped"
"""The motion flag of a frame between analysed ones (:attr:`KeyShotPipeline.stride`)."""


class KeyShotPipeline:
    """Streaming key-shot method: :meth:`process` each frame, :meth:`finish` at the end, then :meth:`result`.

    Args:
        config: the method's settings (defaults: the published values).
        fps: the source's frame rate; None takes ``config.fps`` or 10.

    Attributes:
        fps: the source's rate; stride: every ``stride``-th frame (0, stride, ...) is analysed
            (:meth:`KeyShotConfig.analysis_stride`), at :attr:`analysis_fps`, the rate that turns the config's
            seconds into frames.
        latency: frames after which every event about a frame has been emitted.
    """

    def __init__(self, config: KeyShotConfig | None = None, fps: float | None = None):
        self.config = config or KeyShotConfig()
        self.fps = self.config.rate(fps)
        self.stride = self.config.analysis_stride(self.fps)
        rate = self.analysis_fps
        appearance = self.config.appearance
        self._size = appearance.working_size
        self._delta = self.config.delta_frames(rate)
        self._sigma = self.config.sigma_frames(rate)
        self._motion = MotionEstimator(appearance)
        self._cell_similarity = WarpedCellSimilarity(appearance.grid, appearance.working_size, appearance.bins,
                                                     self.config.mask_threshold)
        self._scene_cells = CellHistograms(tuple(self.config.scene_grid), appearance.working_size,
                                           self.config.scene_bins)
        self._stack = SpaceTimeStack(appearance.grid, appearance.working_size, self._delta, self._sigma,
                                     self.config.track_break)
        self._segmenter = StreamingSegmenter(segment_params(self.config, rate), keep_history=False)
        self._labeller = TransitionLabeller(transition_params(self.config, rate))
        # what the segmenter takes per frame, in frame order, until all three are known: the consistency, the
        # final label and the sharpness
        self._waiting: deque[float] = deque()
        self._kinds: deque[str] = deque()
        self._sharpness: deque[float] = deque()
        self._scenes: deque[np.ndarray] = deque()
        self._records = FrameRecords(self._scene_shape())
        frames = KeyShotConfig.frames
        self._scene = SceneModels(
            alpha=self.config.alpha_at(rate),
            key_after=frames(self.config.key_model_after_s, rate),
            key_threshold=self.config.key_model_threshold,
            revisit_threshold=self.config.revisit_threshold,
            exclude_recent=frames(self.config.revisit_exclude_s, rate),
            leave_threshold=self.config.revisit_leave_threshold,
            release=self.config.revisit_release,
            stability=self.config.key_model_stability,
            rows=self._records.scene_rows)
        self.latency = self.stride * (max(self._stack.latency, self._labeller.latency) + self._segmenter.latency)
        self._previous: np.ndarray | None = None
        self._previous_scene: np.ndarray | None = None
        self._measured = 0  # frames through measure() (or the measuring part of process())
        self._finished = False

    @property
    def working_size(self) -> tuple[int, int]:
        """``(width, height)`` every analysed frame is converted to."""
        return tuple(self._size)

    @property
    def analysis_fps(self) -> float:
        """The rate of the analysed frames: ``fps / stride``."""
        return self.fps / self.stride

    def analyses(self, position: int) -> bool:
        """Whether the frame at ``position`` of the stream (0, 1, ...) is analysed (the others are only counted)."""
        return position % self.stride == 0

    def _frame(self, analysed: int) -> int:
        """The stream position of the ``analysed``-th analysed frame."""
        return analysed * self.stride

    def _segment(self, segment: Segment) -> Segment:
        """A segment of analysed frames as stream positions: it runs to the frame before the next one's start."""
        end = min(self._frame(segment.end + 1) - 1, self.frames - 1)
        keyshot = None if segment.keyshot is None else self._frame(segment.keyshot)
        return Segment(self._frame(segment.start), end, keyshot, segment.kind, segment.cut)

    def _closure(self, closure: LoopClosure) -> LoopClosure:
        return LoopClosure(self._frame(closure.frame), self._frame(closure.matched_frame), closure.similarity)

    def _event(self, event: KeyShotEvent) -> KeyShotEvent:
        if event.segment is not None:
            segment = self._segment(event.segment)
            return KeyShotEvent(event.kind, segment.end, segment=segment)
        closure = None if event.loop_closure is None else self._closure(event.loop_closure)
        return KeyShotEvent(event.kind, self._frame(event.index), loop_closure=closure)

    def _spread(self, values: np.ndarray) -> np.ndarray:
        """Per-analysed-frame ``values`` ``(A, ...)`` as per-frame ``(N, ...)`` of the same dtype: an analysed frame
        keeps its value, a frame between two analysed ones is linear between them, a frame after the last
        analysed one holds its value (NaN stays NaN next to NaN)."""
        values = np.asarray(values)
        stride, count = self.stride, len(values)
        if stride == 1 or count == 0:
            return values
        out = np.empty((self.frames,) + values.shape[1:], values.dtype)
        out[::stride] = values
        for offset in range(1, stride):
            between = out[offset::stride]  # frames offset, stride + offset, ...: after analysed 0, 1, ...
            inner = min(len(between), count - 1)
            weight = offset / stride
            between[:inner] = (1.0 - weight) * values[:inner] + weight * values[1:inner + 1]
            between[inner:] = values[count - 1]
        return out

    @property
    def frames(self) -> int:
        """Frames processed so far."""
        return self._records.frames

    def spill_to(self, folder: str | Path) -> None:
        """Append the per-frame records to files in ``folder`` as they are made, instead of keeping them in
        memory (:class:`~keyshot_torch.keyshot.spill.FrameRecords`); call before the first frame, keep the
        folder until :meth:`result` has returned, then :meth:`close`."""
        self._records.spill_to(folder)

    def close(self) -> None:
        """Close the files of spilled records."""
        self._records.close()

    @property
    def held_records(self) -> int:
        """Per-frame values held in memory (records and the segmenter's history): bounded once spilled."""
        return self._records.held + self._segmenter.held

    @property
    def decided(self) -> int:
        """Frames ``0..decided-1`` have final key-frame decisions (and closed segments up to there)."""
        return min(self._frame(self._segmenter.decided), self.frames)

    @property
    def key_model_frames(self) -> tuple[int, ...]:
        """The frame of every key model stored so far (a loop closure's matched frame is one of them)."""
        return tuple(self._frame(f) for f in self._scene.key_model_frames)

    @property
    def last_frame_stats(self) -> dict:
        """The latest frame's ``mean_similarity``, ``motion_confidence``, ``motion_flag`` and the number of
        ``key_models`` so far (empty before the first frame); a frame the pipeline did not analyse has the flag
        :data:`SKIPPED`, confidence 0 and the mean similarity of the analysed frame before it."""
        if self._records.last_analysed is None:
            return {}
        analysed = self.analyses(self.frames - 1)
        mean_similarity, confidence, flag = self._records.last_analysed
        return {"mean_similarity": mean_similarity,
                "motion_confidence": confidence if analysed else 0.0,
                "motion_flag": flag if analysed else SKIPPED,
                "key_models": len(self._scene.key_model_frames)}

    def measure(self, frame: Frame) -> MeasuredFrame:
        """The first stage of :meth:`process`, for a thread running ahead of it: the frame at the working gray size
        and the motion into it from the previously measured frame; a frame the pipeline does not analyse
        (:meth:`analyses`) passes with no image and no motion (its image may be None).

        Measured frames must then be processed once each, in the order measured (the motion estimator keeps
        the previous frame). Its cost is about half of the analysis, so a thread measuring ahead overlaps the
        motion estimation with the rest.
        """
        position = self._measured
        gray, motion = self._measure(frame) if self.analyses(position) else (None, None)
        self._measured = position + 1
        return MeasuredFrame(frame.index, frame.t_ns, gray, frame.imu, motion=motion, position=position)

    def _measure(self, frame: Frame) -> tuple[np.ndarray, MotionEstimate]:
        gray = to_working_gray(frame.image, self._size, frame.index)
        return gray, self._motion.update(gray)

    def process(self, frame: Frame) -> list[KeyShotEvent]:
        """Take the next frame (a :class:`MeasuredFrame` from :meth:`measure`, or any frame; the image of a frame
        the pipeline does not analyse is not used and may be None); return the events that became final,
        ordered by frame."""
        if self._finished:
            raise InputError("KeyShotPipeline.process: the pipeline was finished; create a new one")
        position = self.frames
        last_t_ns = self._records.last_t_ns
        if last_t_ns is not None and int(frame.t_ns) <= last_t_ns:
            raise InputError(f"frame {frame.index}: t_ns {int(frame.t_ns)} does not increase "
                             f"(the previous frame is at {last_t_ns})")
        if isinstance(frame, MeasuredFrame):
            if frame.position != position:
                raise InputError(f"frame {frame.index}: measured at position {frame.position}, processed at "
                                 f"{position} (process measured frames once each, in the order measured)")
            gray, motion = frame.image, frame.motion
        else:
            if self._measured != position:
                raise InputError(f"frame {frame.index}: {self._measured - position} measured frames are still to be "
                                 "processed before an unmeasured one")
            measured = self.measure(frame)
            gray, motion = measured.image, measured.motion
        self._records.add_frame(int(frame.t_ns))
        if not self.analyses(position):
            return []
        return [self._event(e) for e in self._analyse(gray, motion)]

    def _analyse(self, gray: np.ndarray, motion: MotionEstimate) -> list[KeyShotEvent]:
        """Steps 2-5 on one analysed frame; events in analysed-frame numbers."""
        index = self._records.analysed
        current = gray.astype(np.float32) * np.float32(1.0 / 255.0)
        if self._previous is None:
            columns, rows = self.config.appearance.grid
            similarity = np.ones((rows, columns))
        else:
            similarity = self._cell_similarity(self._previous, self._cell_similarity.cells.bins_uint8(gray),
                                               motion.matrix)
        scene = self._scene_cells.histograms(self._scene_cells.bins_uint8(gray)).astype(np.float32)
        self._previous = current
        m = motion.matrix
        mean_similarity = float(similarity.mean())
        self._records.add_analysed((0.5 * (m[0, 0] + m[1, 1]), 0.5 * (m[1, 0] - m[0, 1]), m[0, 2], m[1, 2]),
                                   motion.confidence, motion.flag, mean_similarity, scene)
        sharpness = laplacian_variance(gray)
        self._records.add_sharpness(sharpness)
        self._sharpness.append(sharpness)
        self._scenes.append(scene)
        contrast = float(cv2.meanStdDev(gray)[1][0, 0]) / 255.0
        scene_step = 1.0 if self._previous_scene is None else float(
            np.minimum(scene, self._previous_scene).sum(-1).mean())
        self._previous_scene = scene

        events = []
        for _, accumulated in self._stack.push(similarity, motion.matrix, motion.ok):
            self._waiting.append(float(accumulated.mean()))
        events += self._push_labels(self._labeller.push(contrast, mean_similarity, scene_step))
        closure = self._scene.update(index, scene)
        if closure is not None:
            events.append(KeyShotEvent("revisit", index, loop_closure=closure))
        return sorted(events, key=lambda e: e.index)

    def _push_labels(self, labels: list[str]) -> list[KeyShotEvent]:
        """Record the newly final frame labels and hand every consistency value whose label is known to the
        segmenter, in frame order."""
        for kind in labels:
            self._records.add_kind(kind)
            self._kinds.append(kind)
        events = []
        while self._waiting and self._kinds:
            value = self._waiting.popleft()
            events += self._segmenter.push(value, self._kinds.popleft(), self._sharpness.popleft(),
                                           self._scenes.popleft() if self.config.adaptive else None)
            self._records.add_consistency(value)
        return events

    def finish(self) -> list[KeyShotEvent]:
        """Decide everything still held back (end of the sequence); later calls return nothing."""
        if self._finished:
            return []
        self._finished = True
        for _, accumulated in self._stack.finish():
            self._waiting.append(float(accumulated.mean()))
        events = self._push_labels(self._labeller.finish())
        events += self._segmenter.finish()
        return sorted((self._event(e) for e in events), key=lambda e: e.index)

    def analysed_sharpness(self) -> np.ndarray:
        """``(K,)`` the variance of the Laplacian of each frame analysed so far (the raw values behind
        ``KeyShotResult.sharpness``)."""
        return self._records.sharpness.array()

    def result(self) -> KeyShotResult:
        """The whole sequence's result (finishes first if needed).

        Per-frame values of the frames between analysed ones: the motion is the identity flagged
        :data:`SKIPPED` (the next analysed frame's motion spans the step) with zero confidence; the mean
        similarity, consistency, scene similarity and similarity-matrix columns are :meth:`_spread` from the
        analysed frames.
        """
        self.finish()
        segmenter, scene, records = self._segmenter, self._scene, self._records
        n = self.frames
        keyframes = tuple(self._frame(f) for f in segmenter.keyframes)
        histograms = records.histograms.array()
        matrix = appearance_similarity_matrix(histograms[list(segmenter.keyframes)], histograms)
        analysed = np.arange(n) % self.stride == 0
        motion = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        motion[analysed] = records.motion.array()
        confidence = np.zeros(n)
        confidence[analysed] = records.confidence.array()
        flags = iter(records.flags())
        return KeyShotResult(
            fps=self.fps,
            t_ns=records.t_ns.array(),
            motion=motion,
            motion_confidence=confidence,
            motion_flags=tuple(next(flags) if a else SKIPPED for a in analysed),
            mean_similarity=self._spread(records.mean_similarity.array()),
            consistency=self._spread(records.consistency.array()),
            segments=tuple(self._segment(s) for s in segmenter.segments),
            keyframes=keyframes,
            loop_closures=tuple(self._closure(c) for c in scene.loop_closures),
            similarity_matrix=self._spread(matrix.T).T,
            scene_similarity=self._spread(scene.scene_similarity()),
            key_model_frames=np.asarray(self.key_model_frames, dtype=np.int64),
            parameters=self.parameters(),
            sharpness=self._spread(relative_sharpness(records.sharpness.array())))

    def _scene_shape(self) -> tuple[int, int, int]:
        columns, rows = self.config.scene_grid
        return rows, columns, self.config.scene_bins

    def parameters(self) -> dict:
        """The config and the values derived from it at this frame rate (frame counts are analysed frames,
        except ``latency_frames``)."""
        params = segment_params(self.config, self.analysis_fps)
        return {"config": to_dict(self.config), "fps": self.fps, "analysis_stride": self.stride,
                "analysis_fps": self.analysis_fps, "delta_frames": self._delta,
                "sigma_frames": self._sigma, "latency_frames": self.latency,
                "alpha_per_frame": self.config.alpha_at(self.analysis_fps),
                "segment": {k: getattr(params, k) for k in params.__dataclass_fields__},
                "transitions": to_dict(transition_params(self.config, self.analysis_fps))}


def pipeline_for(source=None, config: KeyShotConfig | None = None) -> KeyShotPipeline:
    """The one place the key-shot pipeline's frame rate is chosen: ``config.fps`` when set, else the rate of
    ``source`` (a source with a positive finite ``fps``, or that rate as a number), else 10."""
    config = config or KeyShotConfig()
    fps = config.fps
    if fps is None:
        source_fps = source if isinstance(source, (int, float)) else getattr(source, "fps", None)
        fps = float(source_fps) if source_fps and np.isfinite(source_fps) and source_fps > 0 else None
    return KeyShotPipeline(config, fps)


def run_keyshot(source: Iterable[Frame] | str | Path, config: KeyShotConfig | None = None,
                progress: bool = True, limit: int | None = None) -> KeyShotResult:
    """Run the key-shot method over a whole source (a path is opened with ``open_sequence``), or its first
    ``limit`` frames, read as `keyshot video` reads it (:func:`~keyshot_torch.sources.open.thinned` to the
    pipeline's stride and working size), so both give the same result.

    The frame rate is chosen by :func:`pipeline_for`.
    """
    from ..sources.open import open_sequence, thinned

    if isinstance(source, (str, Path)):
        source = open_sequence(source)
    pipeline = pipeline_for(source, config)
    total = len(source) if hasattr(source, "__len__") else None
    drive(thinned(source, pipeline.stride, pipeline.working_size), pipeline, each=discard, limit=limit,
          progress=progress, desc="key-shots", total=total)
    return pipeline.result()
