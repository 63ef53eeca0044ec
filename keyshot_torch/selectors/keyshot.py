"""The key-shot method's key-frames as a selector (appearance only, monocular).

Each :class:`~keyshot_torch.types.FrameObservation` must carry its ``image``; the selector feeds it to a
:class:`~keyshot_torch.keyshot.pipeline.KeyShotPipeline` and turns the pipeline's key-frames into
decisions. The decision for a frame is emitted when the frame is ``latency`` frames old (the pipeline's
latency), or by :meth:`KeyShotSelector.finish`, so the same input always gives the same decisions. Reasons:
``keyshot`` when the frame is the key-shot of a segment that closed by then, ``keyframe`` for the other
key-frames (consistency peaks and intermediate draws; a key-shot whose segment closes later is reported as
``keyframe`` too), and ``first`` for the first frame when the method did not pick it (the interface's first
frame is always a key-frame). The frame rate is ``config.fps`` (10 fps when None; observations carry no rate).
"""
from __future__ import annotations

from collections import deque

from ..errors import InputError
from ..keyshot.config import KeyShotConfig
from ..types import Decision, Frame, FrameObservation
from .base import FIRST, Selector, keyframe, non_key


class KeyShotSelector(Selector):
    """The key-shot method's key-frames: consistency peaks, intermediate draws and key-shots."""

    needs_image = True

    name = "keyshot"
    stats_keys = ("mean_similarity", "motion_confidence", "motion_flag", "key_models")

    def __init__(self, config: KeyShotConfig | None = None):
        super().__init__()
        self.config = config or KeyShotConfig()
        self.reset()

    def reset(self) -> None:
        from ..keyshot.pipeline import pipeline_for

        self._pipeline = pipeline_for(None, self.config)
        self.latency = self._pipeline.latency
        self._pending: deque[FrameObservation] = deque()
        self._emitted = 0  # stream positions decided so far
        self._keyframes: set[int] = set()
        self._keyshots: set[int] = set()
        self.last_stats = {}

    def process(self, obs: FrameObservation) -> list[Decision]:
        if obs.image is None:
            raise InputError(f"keyshot selector: frame {obs.index} has no image; the key-shot method needs "
                             "FrameObservation.image (gray or RGB uint8)")
        self._collect(self._pipeline.process(Frame(obs.index, obs.t_ns, obs.image)))
        self._pending.append(obs)
        self._record(**self._pipeline.last_frame_stats)
        return self._emit(self._pipeline.frames - self.latency)

    def finish(self) -> list[Decision]:
        self._collect(self._pipeline.finish())
        return self._emit(self._pipeline.frames)

    def _collect(self, events) -> None:
        for event in events:
            if event.kind == "keyframe":
                self._keyframes.add(event.index)
            elif event.kind == "segment" and event.segment.keyshot is not None:
                self._keyshots.add(event.segment.keyshot)

    def _emit(self, until: int) -> list[Decision]:
        """Decisions for the pending frames at stream positions below ``until``."""
        out = []
        while self._pending and self._emitted < until:
            obs, position = self._pending.popleft(), self._emitted
            self._emitted += 1
            if position in self._keyshots:
                out.append(keyframe(obs, "keyshot"))
            elif position in self._keyframes:
                out.append(keyframe(obs, "keyframe"))
            elif position == 0:
                out.append(keyframe(obs, FIRST))
            else:
                out.append(non_key(obs))
            self._keyframes.discard(position)
            self._keyshots.discard(position)
        return out
