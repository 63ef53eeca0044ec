"""The one frame loop (keyshot_torch.stream.drive) and the stages that run through it."""
from __future__ import annotations

import threading

import numpy as np
import pytest

from keyshot_torch.errors import InputError
from keyshot_torch.stream import END_OF_STREAM, INTERRUPTED, LIMIT, STOPPED, Stage, drive


class Delay:
    """A stage that holds every item back by ``latency`` items and outputs ``2 * item``."""

    def __init__(self, latency: int = 2):
        self.latency = latency
        self.held: list[int] = []
        self.finished = 0

    def process(self, item: int) -> list[int]:
        self.held.append(item)
        out = []
        while len(self.held) > self.latency:
            out.append(2 * self.held.pop(0))
        return out

    def finish(self) -> list[int]:
        self.finished += 1
        out, self.held = [2 * i for i in self.held], []
        return out


class Closable:
    """An iterator over ``range(n)`` that records whether it was closed."""

    def __init__(self, n: int, fail_at: int | None = None, interrupt_at: int | None = None):
        self.items = iter(range(n))
        self.fail_at, self.interrupt_at = fail_at, interrupt_at
        self.closed = False

    def __iter__(self):
        return self

    def __next__(self) -> int:
        item = next(self.items)
        if item == self.fail_at:
            raise OSError("read error")
        if item == self.interrupt_at:
            raise KeyboardInterrupt
        return item

    def close(self) -> None:
        self.closed = True


def test_outputs_are_collected_in_order_and_the_stage_is_finished_once():
    stage = Delay(2)
    run = drive(range(6), stage)
    assert run.outputs == [0, 2, 4, 6, 8, 10]
    assert (run.items, run.ended, stage.finished) == (6, END_OF_STREAM, 1)


def test_each_sees_every_item_with_its_outputs_then_the_end():
    calls = []
    run = drive(range(4), Delay(1), each=lambda item, outputs: calls.append((item, outputs)))
    assert calls == [(0, []), (1, [0]), (2, [2]), (3, [4]), (None, [6])]
    assert run.outputs == []


def test_an_output_comes_at_most_latency_items_late():
    seen = []
    drive(range(10), Delay(3), each=lambda item, outputs: seen.extend((item, o // 2) for o in outputs))
    assert all(item is None or item - about <= 3 for item, about in seen)


def test_limit_stops_reading_and_still_finishes():
    source = Closable(10)
    stage = Delay(1)
    run = drive(source, stage, limit=4)
    assert (run.items, run.ended, run.outputs) == (4, LIMIT, [0, 2, 4, 6])
    assert source.closed and next(source) == 4  # nothing past the limit was read


@pytest.mark.parametrize("limit", [0, -1, True])
def test_a_bad_limit_is_refused(limit):
    with pytest.raises(InputError, match="frame limit"):
        drive(range(3), Delay(), limit=limit)


def test_a_stop_event_ends_the_loop_before_the_next_item():
    stop = threading.Event()

    def each(item, outputs):
        if item == 2:
            stop.set()

    run = drive(range(10), Delay(0), each=each, stop=stop)
    assert (run.items, run.ended) == (3, STOPPED)


def test_ctrl_c_ends_an_interruptible_loop_and_propagates_otherwise():
    source = Closable(10, interrupt_at=3)
    stage = Delay(1)
    run = drive(source, stage, interruptible=True)
    assert (run.items, run.ended, run.outputs, stage.finished) == (3, INTERRUPTED, [0, 2, 4], 1)
    assert source.closed
    with pytest.raises(KeyboardInterrupt):
        drive(Closable(10, interrupt_at=3), Delay(1))


def test_the_source_is_closed_when_the_source_or_the_stage_raises():
    source = Closable(10, fail_at=2)
    with pytest.raises(OSError):
        drive(source, Delay())
    assert source.closed

    class Failing(Delay):
        def process(self, item):
            raise ValueError("stage error")

    source = Closable(10)
    with pytest.raises(ValueError):
        drive(source, Failing())
    assert source.closed


def test_finish_false_leaves_the_stage_open():
    stage = Delay(2)
    run = drive(range(3), stage, finish=False)
    assert run.outputs == [0] and stage.finished == 0 and stage.held == [1, 2]


def test_time_is_split_between_reading_and_processing():
    run = drive(range(5), Delay(1))
    assert run.read_s >= 0 and run.process_s >= 0
    assert run.ms_per_item(1.0) == pytest.approx(200.0)


def test_every_streaming_part_of_the_package_is_a_stage():
    from keyshot_torch.keyshot.pipeline import KeyShotPipeline
    from keyshot_torch.selectors import SELECTORS, make_selector

    assert isinstance(Delay(), Stage)
    assert isinstance(KeyShotPipeline(), Stage)
    for name in SELECTORS:
        if name != "learned":  # needs a policy file
            assert isinstance(make_selector(name, {}), Stage), name


def test_a_selector_through_the_loop_decides_every_frame_once():
    from keyshot_torch.selectors.base import drive_selector
    from keyshot_torch.selectors.interval import IntervalConfig, IntervalSelector
    from keyshot_torch.types import FrameObservation

    observations = [FrameObservation(i, 1_000 * i, (64, 48), np.zeros(0, np.int64), np.zeros((0, 2)))
                    for i in range(7)]
    decisions, stats, run = drive_selector(IntervalSelector(IntervalConfig(every_frames=3)), observations)
    assert [d.index for d in decisions] == list(range(7))
    assert [d.index for d in decisions if d.is_keyframe] == [0, 3, 6]
    assert len(stats) == 7 and run.items == 7
