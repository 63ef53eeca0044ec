"""The selector interface: per-frame processing, one end-of-stream verb (finish), a declared latency, one stats record per frame.

Every key-frame selector (geometric, ORB-SLAM3, VINS-Mono, interval, ...) is one small class behind
:class:`Selector`. The frame loop calls :meth:`Selector.process` once per :class:`FrameObservation` and
:meth:`Selector.finish` at the end; together they return exactly one :class:`Decision` per frame, in frame order.
A selector may hold a frame back for up to ``latency`` frames (the geometric selector's balance window does), so
``process`` returns zero or more decisions for the current or earlier frames.

After each ``process`` call, ``last_stats`` holds the per-frame metrics of that frame; its keys are exactly the
class's ``stats_keys`` (declared once, next to the code that fills them). Stats describe the frame against the
selector's state when the frame was processed.

Parts that must share the last key-frame (the geometric selector's zone counter, threshold, balance window and IMU
trigger) are composed inside one selector. :class:`AnyOf` composes whole selectors that keep their own key-frame
history, for example a visual baseline plus the IMU trigger.
"""
from __future__ import annotations

import abc
from collections import deque
from typing import ClassVar, Iterable, Sequence

from ..errors import InputError
from ..stream import StreamRun, drive
from ..types import Decision, FrameObservation

FIRST = "first"
"""Reason of the first frame of a sequence, which is always a key-frame."""


def keyframe(obs: FrameObservation, reason: str) -> Decision:
    """A key-frame decision for ``obs``, naming the criterion that fired."""
    return Decision(obs.index, obs.t_ns, True, reason)


def non_key(obs: FrameObservation) -> Decision:
    return Decision(obs.index, obs.t_ns, False, None)


class Selector(abc.ABC):
    """A streaming key-frame selector.

    Class attributes:
        name: the registry name.
        stats_keys: the keys of ``last_stats``, in order.
        needs_image: True when the selector reads ``FrameObservation.image`` (front ends then attach it).

    Instance attributes:
        latency: a decision for frame t is emitted while processing frame ``t + latency`` at the latest
            (or by :meth:`finish`).
        last_stats: the stats record of the latest processed frame (empty before the first frame).
    """

    name: ClassVar[str] = ""
    stats_keys: ClassVar[tuple[str, ...]] = ()
    needs_image: ClassVar[bool] = False

    def __init__(self) -> None:
        self.latency = 0
        self.last_stats: dict = {}

    @abc.abstractmethod
    def process(self, obs: FrameObservation) -> list[Decision]:
        """Take one frame; return the decisions that became final (current or earlier frames, in order)."""

    def finish(self) -> list[Decision]:
        """Decide every frame still held back at the end of the sequence."""
        return []

    @abc.abstractmethod
    def reset(self) -> None:
        """Forget the sequence: the next frame is treated as the first."""

    def _record(self, **values) -> None:
        """Set ``last_stats`` from ``values``, whose keys must be exactly ``stats_keys``."""
        if len(values) != len(self.stats_keys) or any(k not in values for k in self.stats_keys):
            raise RuntimeError(f"{type(self).__name__}: stats keys {sorted(values)} differ from "
                               f"the declared {list(self.stats_keys)}")
        self.last_stats = {k: values[k] for k in self.stats_keys}


class AnyOf(Selector):
    """A frame is a key-frame when any child selector says so; the reason is the first such child's (in order).

    Each child keeps its own key-frame history (a key-frame from one child does not reset another). The
    latency is the largest child latency. Stats keys are ``"<child name>/<key>"``.
    """

    name = "any_of"

    def __init__(self, children: Sequence[Selector]):
        super().__init__()
        if not children:
            raise InputError("any_of: expected at least one child selector")
        names = [c.name for c in children]
        if len(set(names)) != len(names):
            raise InputError(f"any_of: child selector names must be distinct, got {names}")
        self.children = list(children)
        self.stats_keys = tuple(f"{c.name}/{k}" for c in self.children for k in c.stats_keys)
        self.latency = max(c.latency for c in self.children)
        self.reset()

    def reset(self) -> None:
        for child in self.children:
            child.reset()
        self._pending: deque[int] = deque()
        self._decided: list[dict[int, Decision]] = [{} for _ in self.children]
        self.last_stats = {}

    def process(self, obs: FrameObservation) -> list[Decision]:
        self._pending.append(obs.index)
        for child, decided in zip(self.children, self._decided):
            for d in child.process(obs):
                decided[d.index] = d
        self.last_stats = {f"{c.name}/{k}": v for c in self.children for k, v in c.last_stats.items()}
        return self._emit()

    def finish(self) -> list[Decision]:
        for child, decided in zip(self.children, self._decided):
            for d in child.finish():
                decided[d.index] = d
        return self._emit()

    def _emit(self) -> list[Decision]:
        out = []
        while self._pending and all(self._pending[0] in decided for decided in self._decided):
            index = self._pending.popleft()
            votes = [decided.pop(index) for decided in self._decided]
            reason = next((v.reason for v in votes if v.is_keyframe), None)
            out.append(Decision(index, votes[0].t_ns, reason is not None, reason))
        return out


def drive_selector(selector: Selector, observations: Iterable[FrameObservation], *, progress: bool = False,
                   total: int | None = None) -> tuple[list[Decision], list[dict], StreamRun]:
    """Run ``selector`` over a sequence from its start (it is reset first) through the one frame loop
    (:func:`~keyshot_torch.stream.drive`).

    Returns:
        decisions: one per frame, in frame order.
        stats: one record per frame (in input order), each with keys ``selector.stats_keys``.
        run: the loop's counts and timings (``read_s`` is the front end's time, ``process_s`` the selector's).

    Raises:
        RuntimeError: when the selector breaks its contract (a frame decided twice, out of order, or never).
    """
    selector.reset()
    decisions: list[Decision] = []
    stats: list[dict] = []
    indices: list[int] = []

    def take(obs: FrameObservation | None, out: list[Decision]) -> None:
        decisions.extend(out)
        if obs is not None:
            indices.append(obs.index)
            stats.append(dict(selector.last_stats))

    run = drive(observations, selector, each=take, progress=progress, total=total, desc=f"select {selector.name}")
    decided = [d.index for d in decisions]
    if decided != indices:
        raise RuntimeError(f"{type(selector).__name__}: decisions for frames {decided[:20]}... do not match "
                           f"the input frames {indices[:20]}... one to one and in order")
    return decisions, stats, run


def run_selector(selector: Selector, observations: Iterable[FrameObservation]
                 ) -> tuple[list[Decision], list[dict]]:
    """:func:`drive_selector` without the progress bar and timings: ``(decisions, stats)``."""
    decisions, stats, _ = drive_selector(selector, observations)
    return decisions, stats
