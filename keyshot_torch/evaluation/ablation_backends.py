"""Where the ablation's tasks run: in this process, in local worker processes, or on Ray.

A backend runs ``fn(task)`` for every task (``fn`` a module-level function, tasks picklable) and yields
``(index, outcome)`` as the tasks finish, in any order; ``outcome`` is :class:`Done` or :class:`Failed`. A task
that raises an exception, or a worker that dies, gives :class:`Failed` for that task only: the other tasks
still run. A ``KeyboardInterrupt`` (in this process or in a worker) is never recorded as a failure: it stops
the run, cancels the tasks not started yet, ends the workers and propagates.

* ``serial``: one task after the other in this process (debugging, tests).
* ``local``: ``workers`` worker processes (default ``min(2, cpu count)``), started by ``spawn`` (no forked
  torch / OpenMP state), each with torch and OpenCV single-threaded. Each worker is a one-process
  :class:`concurrent.futures.ProcessPoolExecutor` given one task at a time, so when a worker process dies the
  task it was running is known: that task alone gets a strike and goes back to the queue, the worker is
  replaced, and a task with :data:`MAX_POOL_BREAKS` strikes is reported as failed.
* ``ray``: ``ray`` is imported only here. Without ``address`` a local Ray instance with ``workers`` CPUs is
  started (and shut down at the end); with one, the cluster at that address is joined. Tasks ask for one CPU
  each. The tasks read and write the run folder, so the Ray workers must share its file system.

``report_workers``, when given, is called once with the number of tasks that can run at once (1 for serial,
the worker processes for local, the cluster's CPUs for ray) as soon as it is known.
"""
from __future__ import annotations

import os
import traceback
from collections import deque
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Callable, Iterator, Sequence

from ..errors import InputError

PARALLEL_BACKENDS = ("local", "ray")
"""The backends that run tasks side by side (those ``keyshot ablate --backend`` offers)."""
BACKENDS = PARALLEL_BACKENDS + ("serial",)
DEFAULT_BACKEND = "local"
MAX_POOL_BREAKS = 2


@dataclass(frozen=True)
class Done:
    value: object


@dataclass(frozen=True)
class Failed:
    message: str
    detail: str = ""


Outcomes = Iterator[tuple[int, Done | Failed]]


def default_workers() -> int:
    return max(1, min(2, os.cpu_count() or 1))


def single_thread() -> None:
    """Run torch and OpenCV single-threaded in this (worker) process."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import cv2
    import torch

    torch.set_num_threads(1)
    cv2.setNumThreads(1)


def guarded(fn: Callable, task) -> Done | Failed:
    """``fn(task)`` as :class:`Done`, or the exception it raised as :class:`Failed` (message and traceback).

    Only :class:`Exception` is caught: ``KeyboardInterrupt`` and ``SystemExit`` pass through, so an interrupt
    in a worker reaches the caller instead of becoming a failed task.
    """
    try:
        return Done(fn(task))
    except Exception as exc:  # recorded in the task's row, so the grid goes on
        return Failed(f"{type(exc).__name__}: {exc}", traceback.format_exc())


def _guarded_single_thread(fn: Callable, task) -> Done | Failed:
    single_thread()
    return guarded(fn, task)


def check_backend(backend: str, workers: int | None = None) -> None:
    """Raise :class:`InputError` for an unknown backend, a bad worker count, or the ray backend without ray."""
    if backend not in BACKENDS:
        raise InputError(f"backend {backend!r}: expected one of {', '.join(BACKENDS)}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise InputError(f"workers: expected a positive integer, got {workers!r}")
    if backend == "ray":
        _import_ray()


def run_tasks(fn: Callable, tasks: Sequence, backend: str = DEFAULT_BACKEND, workers: int | None = None,
              ray_address: str | None = None, report_workers: Callable[[int], None] | None = None) -> Outcomes:
    """Run ``fn`` over ``tasks`` on ``backend`` (module docstring); yields ``(index, outcome)`` as they finish.

    The backend is checked at the call; the tasks start with the first ``next``. Close the iterator (or let
    it be collected) to stop the tasks still running.
    """
    check_backend(backend, workers)
    report = report_workers or (lambda count: None)
    if backend == "serial" or not tasks:
        return _run_serial(fn, list(tasks), report)
    if backend == "local":
        return _run_local(fn, list(tasks), workers or default_workers(), report)
    return _run_ray(fn, list(tasks), workers or default_workers(), ray_address, report)


def _run_serial(fn: Callable, tasks: list, report: Callable[[int], None]) -> Outcomes:
    if tasks:
        report(1)
    for i, task in enumerate(tasks):
        yield i, guarded(fn, task)


def _new_worker() -> ProcessPoolExecutor:
    import multiprocessing

    return ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                               initializer=single_thread)


def _stop_worker(worker: ProcessPoolExecutor) -> None:
    """Shut ``worker`` down without waiting for its task: cancel what is queued, end its process."""
    processes = list((worker._processes or {}).values())  # shutdown(wait=False) leaves a running task running
    worker.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.terminate()


def _run_local(fn: Callable, tasks: list, workers: int, report: Callable[[int], None]) -> Outcomes:
    queue = deque(range(len(tasks)))
    strikes = dict.fromkeys(queue, 0)
    idle: list[ProcessPoolExecutor] = []
    running: dict[Future, tuple[int, ProcessPoolExecutor]] = {}
    try:
        idle += [_new_worker() for _ in range(min(workers, len(tasks)))]
        report(len(idle))
        while queue or running:
            while queue and idle:
                worker, i = idle.pop(), queue.popleft()
                running[worker.submit(guarded, fn, tasks[i])] = (i, worker)
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in finished:
                i, worker = running.pop(future)
                try:
                    outcome = future.result()
                except BrokenProcessPool:  # the worker process died while it ran task i
                    _stop_worker(worker)
                    idle.append(_new_worker())
                    strikes[i] += 1
                    if strikes[i] < MAX_POOL_BREAKS:
                        queue.append(i)
                        continue
                    outcome = Failed(f"the worker process died ({strikes[i]} times while it ran this task)")
                except Exception as exc:  # e.g. the task or its result could not be pickled
                    idle.append(worker)
                    outcome = Failed(f"{type(exc).__name__}: {exc}")
                else:
                    idle.append(worker)
                yield i, outcome
    except BaseException:  # KeyboardInterrupt, or the caller closed the iterator: do not wait for the tasks
        for worker in idle + [worker for _, worker in running.values()]:
            _stop_worker(worker)
        raise
    for worker in idle:
        worker.shutdown(wait=True)


def _import_ray():
    try:
        import ray
    except ImportError as exc:
        raise InputError(f"the ray backend needs the ray package (pip install 'ray[default]'): {exc}") from None
    return ray


def _run_ray(fn: Callable, tasks: list, workers: int, address: str | None,
             report: Callable[[int], None]) -> Outcomes:
    ray = _import_ray()
    started = False
    refs: dict = {}
    try:
        if not ray.is_initialized():
            options = dict(include_dashboard=False, logging_level="ERROR", log_to_driver=False,
                           runtime_env={"env_vars": {"OMP_NUM_THREADS": "1"}})
            if address:
                ray.init(address=address, **options)
            else:
                ray.init(num_cpus=workers, **options)
            started = True
        report(int(ray.cluster_resources().get("CPU", 0)))
        remote = ray.remote(num_cpus=1, max_retries=0)(_guarded_single_thread)
        refs = {remote.remote(fn, task): i for i, task in enumerate(tasks)}
        while refs:
            finished, _ = ray.wait(list(refs), num_returns=1)
            i = refs.pop(finished[0])
            try:
                outcome = ray.get(finished[0])
            except Exception as exc:  # the worker died, or the result could not be fetched
                if isinstance(exc, KeyboardInterrupt):  # ray's error for an interrupted task is both
                    raise
                outcome = Failed(f"{type(exc).__name__}: {exc}")
            yield i, outcome
    except BaseException:
        for ref in refs:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()
