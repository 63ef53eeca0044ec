"""Background threads for a frame loop: items made ahead in a thread, and OpenCV's own thread count."""
from __future__ import annotations

import queue
import threading
from contextlib import contextmanager
from typing import Callable, Iterable, Iterator

import cv2

from .types import Frame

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


def _close(iterator) -> None:
    close = getattr(iterator, "close", None)
    if close is not None:
        close()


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
            _close(iterator)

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
