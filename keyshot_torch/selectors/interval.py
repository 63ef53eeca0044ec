"""Fixed-interval key-frames: every N frames and/or every S seconds, counted from the last key-frame."""
from __future__ import annotations

from dataclasses import dataclass

from ..errors import InputError
from ..types import Decision, FrameObservation
from .base import FIRST, Selector, keyframe, non_key


@dataclass(frozen=True)
class IntervalConfig:
    """``every_frames`` (processed frames) and ``every_seconds``; whichever is set and due first fires."""

    every_frames: int | None = 10
    every_seconds: float | None = None

    def __post_init__(self):
        if self.every_frames is None and self.every_seconds is None:
            raise InputError("IntervalConfig: set every_frames, every_seconds or both")
        if self.every_frames is not None and self.every_frames < 1:
            raise InputError(f"IntervalConfig.every_frames: expected >= 1, got {self.every_frames}")
        if self.every_seconds is not None and not self.every_seconds > 0:
            raise InputError(f"IntervalConfig.every_seconds: expected > 0, got {self.every_seconds}")


class IntervalSelector(Selector):
    """A key-frame every ``every_frames`` frames or ``every_seconds`` seconds (reason ``interval``). Latency 0."""

    name = "interval"
    stats_keys = ("frames_since_key", "seconds_since_key")

    def __init__(self, config: IntervalConfig | None = None):
        super().__init__()
        self.config = config or IntervalConfig()
        self.reset()

    def reset(self) -> None:
        self._frames_since = -1
        self._key_t_ns = 0
        self.last_stats = {}

    def process(self, obs: FrameObservation) -> list[Decision]:
        if self._frames_since < 0:
            self._frames_since, self._key_t_ns = 0, obs.t_ns
            self._record(frames_since_key=0, seconds_since_key=0.0)
            return [keyframe(obs, FIRST)]
        self._frames_since += 1
        seconds = (obs.t_ns - self._key_t_ns) * 1e-9
        self._record(frames_since_key=self._frames_since, seconds_since_key=seconds)
        cfg = self.config
        due = ((cfg.every_frames is not None and self._frames_since >= cfg.every_frames)
               or (cfg.every_seconds is not None and obs.t_ns - self._key_t_ns >= round(cfg.every_seconds * 1e9)))
        if not due:
            return [non_key(obs)]
        self._frames_since, self._key_t_ns = 0, obs.t_ns
        return [keyframe(obs, "interval")]
