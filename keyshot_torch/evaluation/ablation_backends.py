"""Where the ablation's tasks run: in this process, in a local process pool, or on Ray.

A backend runs ``fn(task)`` for every task (``fn`` a module-level function, tasks picklable) and yields
``(index, outcome)`` as the tasks finish, in any order; ``outcome`` is :class:`Done` or :class:`Failed`. A task
that raises, or a worker that dies, gives :class:`Failed` for that task only: the other tasks still run.

* ``serial``: one task after the other in this process (debugging, tests).
* ``local``: :class:`concurrent.futures.ProcessPoolExecutor` with ``workers`` processes (default
  ``min(2, cpu count)``), started by ``spawn`` (no forked torch / OpenMP state), each with torch and OpenCV
  single-threaded. When a worker process dies the pool breaks; the tasks that had not finished go to a new pool,
  and a task that was unfinished in two broken pools is reported as failed.
* ``ray``: ``ray`` is imported only here. Without ``address`` a local Ray instance with ``workers`` CPUs is
  started (and shut down at the end); with one, the cluster at that address is joined. Tasks ask for one CPU
  each. The tasks read and write the run folder, so the Ray workers must share its file system.
"""
from __future__ import annotations

import os
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Callable, Iterator, Sequence

from ..errors import InputError

BACKENDS = ("local", "ray", "serial")
MAX_POOL_BREAKS = 2


@dataclass(frozen=True)
class Done:
    value: object


@dataclass(frozen=True)
class Failed:
    message: str
    detail: str = ""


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
    """``fn(task)`` as :class:`Done`, or the exception it raised as :class:`Failed` (message and traceback)."""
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


def run_tasks(fn: Callable, tasks: Sequence, backend: str = "local", workers: int | None = None,
              ray_address: str | None = None) -> Iterator[tuple[int, Done | Failed]]:
    """Run ``fn`` over ``tasks`` on ``backend`` (module docstring); yields ``(index, outcome)`` as they finish."""
    check_backend(backend, workers)
    if not tasks:
        return iter(())
    if backend == "serial":
        return ((i, guarded(fn, task)) for i, task in enumerate(tasks))
    if backend == "local":
        return _run_local(fn, list(tasks), workers or default_workers())
    return _run_ray(fn, list(tasks), workers or default_workers(), ray_address)


def _run_local(fn: Callable, tasks: list, workers: int) -> Iterator[tuple[int, Done | Failed]]:
    import multiprocessing

    context = multiprocessing.get_context("spawn")
    pending = dict(enumerate(tasks))
    breaks = {i: 0 for i in pending}
    while pending:
        broken: list[int] = []
        with ProcessPoolExecutor(max_workers=min(workers, len(pending)), mp_context=context,
                                 initializer=single_thread) as pool:
            futures = {pool.submit(guarded, fn, task): i for i, task in pending.items()}
            while futures:
                finished, _ = wait(futures, return_when=FIRST_COMPLETED)
                for future in finished:
                    i = futures.pop(future)
                    try:
                        outcome = future.result()
                    except BrokenProcessPool:
                        broken.append(i)
                        continue
                    except Exception as exc:  # e.g. the task or its result could not be pickled
                        outcome = Failed(f"{type(exc).__name__}: {exc}")
                    del pending[i]
                    yield i, outcome
        for i in broken:
            breaks[i] += 1
            if breaks[i] >= MAX_POOL_BREAKS:
                del pending[i]
                yield i, Failed(f"the worker process died (the pool broke {breaks[i]} times while this task ran)")


def _import_ray():
    try:
        import ray
    except ImportError as exc:
        raise InputError(f"the ray backend needs the ray package (pip install 'ray[default]'): {exc}") from None
    return ray


def _run_ray(fn: Callable, tasks: list, workers: int, address: str | None) -> Iterator[tuple[int, Done | Failed]]:
    ray = _import_ray()
    started = False
    if not ray.is_initialized():
        options = dict(include_dashboard=False, logging_level="ERROR", log_to_driver=False,
                       runtime_env={"env_vars": {"OMP_NUM_THREADS": "1"}})
        if address:
            ray.init(address=address, **options)
        else:
            ray.init(num_cpus=workers, **options)
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(_guarded_single_thread)
        refs = {remote.remote(fn, task): i for i, task in enumerate(tasks)}
        while refs:
            finished, _ = ray.wait(list(refs), num_returns=1)
            i = refs.pop(finished[0])
            try:
                outcome = ray.get(finished[0])
            except Exception as exc:  # the worker died, or the result could not be fetched
                outcome = Failed(f"{type(exc).__name__}: {exc}")
            yield i, outcome
    finally:
        if started:
            ray.shutdown()
