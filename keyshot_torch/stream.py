"""The one frame loop: the streaming contract every per-frame stage follows, the driver that feeds a source
through a stage, and the background threads a loop may read ahead with.

A :class:`Stage` takes items one at a time (:meth:`Stage.process`, usually a :class:`~keyshot_torch.types.Frame`
or a :class:`~keyshot_torch.types.FrameObservation`) and returns the outputs that became final (events,
decisions, observations); :meth:`Stage.finish` ends the stream and returns everything still held back. An output
about item t is returned at the latest while item ``t + latency`` is processed. The key-shot pipeline, every
selector, the odometry and the capture session are stages.

:func:`drive` is the loop: it reads the items (thinning belongs to the source:
:meth:`~keyshot_torch.sources.open.FrameSource.frames`), calls the stage, hands each call's outputs to a callback
(or collects them), shows the progress bar, times reading and processing apart, stops at a frame limit or when
asked to, and always finishes the stage.
"""
from __future__ import annotations

import queue
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Iterator, Protocol, runtime_checkable

import cv2
from tqdm import tqdm

from .errors import InputError
from .types import Frame


@runtime_checkable
class Stage(Protocol):
    """A per-frame stage of the stream (module docstring)."""

    latency: int

    def process(self, item: Any) -> list: ...

    def finish(self) -> list: ...


END_OF_STREAM = "end_of_stream"
LIMIT = "limit"
STOPPED = "stopped"
INTERRUPTED = "interrupted"


@dataclass
class StreamRun:
    """What :func:`drive` did.

    Attributes:
        items: items processed; outputs: every output, in order, when no callback took them;
        read_s: seconds spent getting items from the source (decoding, a front end); process_s: seconds in the
        stage (``process`` and ``finish``); ended: :data:`END_OF_STREAM`, :data:`LIMIT` (``limit`` items read),
        :data:`STOPPED` (``stop`` was set) or :data:`INTERRUPTED` (Ctrl-C, with ``interruptible``).
    """

    items: int = 0
    outputs: list = field(default_factory=list)
    read_s: float = 0.0
    process_s: float = 0.0
    ended: str = END_OF_STREAM

    def ms_per_item(self, seconds: float) -> float:
        return 1e3 * seconds / max(self.items, 1)


def drive(items: Iterable, stage: Stage, *, each: Callable[[Any, list], None] | None = None,
          limit: int | None = None, stop: threading.Event | None = None, interruptible: bool = False,
          progress: bool = False, desc: str = "", unit: str = "frame", total: int | None = None,
          finish: bool = True) -> StreamRun:
    """Feed ``items`` through ``stage``, one at a time, then finish it.

    Args:
        each: called as ``each(item, outputs)`` after every ``process(item)`` and as ``each(None, outputs)``
            after ``finish()``; when None the outputs are collected in :attr:`StreamRun.outputs`.
        limit: read at most this many items (None: all).
        stop: the loop ends before the next item once this event is set (e.g. from another thread).
        interruptible: a Ctrl-C while reading or processing ends the loop (the stage is still finished and the
            run says :data:`INTERRUPTED`); otherwise KeyboardInterrupt propagates.
        progress, desc, unit, total: the tqdm bar on stderr (``total`` defaults to ``len(items)`` when known).
        finish: call ``stage.finish()`` at the end (False leaves the stage open for the caller).

    The source's iterator is closed when the loop ends, whether it returns or raises.
    """
    if limit is not None and (isinstance(limit, bool) or limit < 1):
        raise InputError(f"frame limit: expected a positive count, got {limit!r}")
    if total is None and hasattr(items, "__len__"):
        total = len(items) or None
    if total is not None and limit is not None:
        total = min(total, limit)
    run = StreamRun()
    take = each if each is not None else (lambda item, outputs: run.outputs.extend(outputs))
    clock = time.perf_counter
    iterator = iter(items)
    with closing_iterator(iterator), tqdm(total=total, desc=desc, unit=unit, disable=not progress) as bar:
        try:
            while limit is None or run.items < limit:
                if stop is not None and stop.is_set():
                    run.ended = STOPPED
                    break
                started = clock()
                item = next(iterator, _END)
                run.read_s += clock() - started
                if item is _END:
                    break
                started = clock()
                outputs = stage.process(item)
                run.process_s += clock() - started
                run.items += 1
                take(item, outputs)
                bar.update(1)
            else:
                run.ended = LIMIT
        except KeyboardInterrupt:
            if not interruptible:
                raise
            run.ended = INTERRUPTED
    if finish:
        started = clock()
        outputs = stage.finish()
        run.process_s += clock() - started
        take(None, outputs)
    return run


_END = object()


def discard(item, outputs) -> None:
    """An ``each`` for :func:`drive` when the stage keeps what the caller needs (a result read after the loop)."""


def close_iterator(iterator) -> None:
    """Close ``iterator`` when it can be closed (a generator, a prefetching thread, a video's decoder)."""
    close = getattr(iterator, "close", None)
    if close is not None:
        close()


@contextmanager
def closing_iterator(iterator):
    """Close ``iterator`` (:func:`close_iterator`) when the block ends."""
    try:
        yield iterator
    finally:
        close_iterator(iterator)


PREFETCH_FRAMES = 8


@contextmanager
def opencv_threads(count: int):
    """Run OpenCV with ``count`` worker threads for the block, then restore the previous setting.

    While one thread decodes and another analyses, OpenCV's own workers only add synchronisation on the
    frame-sized images here.
    """
    previous = cv2.getNumThreads()
    cv2.setNumThreads(count)
    try:
        yield
    finally:
        cv2.setNumThreads(previous)


def prefetch(items: Iterable, depth: int = PREFETCH_FRAMES, apply: Callable | None = None,
             name: str = "keyshot-prefetch") -> Iterator:
    """Iterate ``items`` (e.g. decoded frames), or ``apply(item)`` of each, produced in a background thread at
    most ``depth`` ahead.

    An exception of the source or of ``apply`` is raised in the consumer. Closing this iterator (use
    ``contextlib.closing`` when leaving it early) returns once the thread has stopped, within one item, and
    has closed its iterator of ``items`` (e.g. a video source's capture).
    """
    buffer: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    end = object()

    def put(item) -> bool:
        while not stop.is_set():
            try:
                buffer.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        iterator = None
        try:
            iterator = iter(items)
            for item in iterator:
                if not put(item if apply is None else apply(item)):
                    return
            put(end)
        except BaseException as exc:  # handed to the consumer
            put(exc)
        finally:
            close_iterator(iterator)

    thread = threading.Thread(target=produce, name=name, daemon=True)
    thread.start()
    try:
        while True:
            item = buffer.get()
            if item is end:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        thread.join()


def staged_frames(source: Iterable[Frame], keep=None, prepare=None) -> Iterator[tuple[object, Frame]]:
    """``(keep(frame), prepare(frame))`` pairs made ahead in two background threads: decoding and ``keep`` in
    one, ``prepare`` (e.g. a pipeline's first stage) in the other; ``keep`` None gives None, ``prepare`` None
    passes the frame on (and needs no second thread). Two threads ahead of the consumer balance themselves over
    two cores, whether decoding (a large video) or the analysis (a small one) is the heavier part.

    Close the iterator when leaving it early (``with contextlib.closing(staged_frames(...))``): that stops
    both threads and closes the source's iterator before ``close()`` returns.
    """
    decoded = prefetch(source, apply=lambda frame: (None if keep is None else keep(frame), frame),
                       name="keyshot-decode")
    if prepare is None:
        return decoded
    return prefetch(decoded, apply=lambda pair: (pair[0], prepare(pair[1])), name="keyshot-prepare")
