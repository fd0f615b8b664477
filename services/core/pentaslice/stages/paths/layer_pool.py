"""Work out per-layer values on several forked processes, handed back in layer order.

The path planner's per-layer geometry (walls, skins, infill, support) does not depend on the other
layers' results, only on the layer stack, so it can run on every core while the calling process
orders the finished layers one after another. The children are forked: they inherit the stack and
its manifold3d sections as they are (those cannot be pickled); only the results travel back.

Used where one process owns the machine (the CLI, like PrusaSlicer using every core). A Celery
worker keeps ``workers=1``: its pool already runs one job per core.
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

T = TypeVar("T")

MIN_LAYERS_PER_WORKER = 16
"""Fewer layers than this per worker do not pay for forking and pickling the results back."""
CHUNK = 4
"""Layers a child works out per round trip: enough to amortise the pipe, few enough to keep every child busy."""
PROBE_LAYERS = 8
"""Layers worked out here first, timed, to tell whether the rest is worth forking for."""
FORK_WORTH_S = 0.15
"""When the layers left would take less than this in one process (a small part, thin layers), they are
worked out here. Measured warm on two cores: forking saved about half of the layers' time less 75 ms
(starting and stopping the pool, pickling the results back, three processes on two cores), so it
pays from about 0.15 s (pi_3mm's 0.09 s lost 30 ms forked, arc's 0.33 s gained 90 ms)."""

_task: Callable[[int], Any] | None = None
"""The job of the current pool, set before forking so the children inherit it (closures do not pickle)."""


def _run(n: int) -> Any:
    assert _task is not None
    return _task(n)


def in_order(task: Callable[[int], T], count: int, workers: int) -> Iterator[T]:
    """``task(0) .. task(count - 1)`` in that order, worked out by up to ``workers`` processes.

    One process (in this one, lazily) when ``workers`` is 1, when there are too few layers, when the
    first ``PROBE_LAYERS`` say the rest would take less than ``FORK_WORTH_S`` here, or where fork is not
    available. An exception in a child is raised here, as it would be in sequence.
    """
    workers = min(workers, count // MIN_LAYERS_PER_WORKER)
    if workers <= 1 or "fork" not in multiprocessing.get_all_start_methods():
        return (task(n) for n in range(count))
    return _probed(task, count, workers)


def _probed(task: Callable[[int], T], count: int, workers: int) -> Iterator[T]:
    spent = 0.0
    for n in range(PROBE_LAYERS):
        started = time.perf_counter()
        done = task(n)
        spent += time.perf_counter() - started  # the task alone: the caller's work between yields is not counted
        yield done
    if spent / PROBE_LAYERS * (count - PROBE_LAYERS) < FORK_WORTH_S:
        yield from (task(n) for n in range(PROBE_LAYERS, count))
    else:
        yield from _pooled(task, PROBE_LAYERS, count, workers)


def _pooled(task: Callable[[int], T], start: int, count: int, workers: int) -> Iterator[T]:
    global _task
    if _task is not None:
        raise RuntimeError("in_order is not re-entrant: a pool is already running in this process")
    _task = task  # before the fork, and kept while the pool lives: a child it replaces forks again
    try:
        pool = multiprocessing.get_context("fork").Pool(workers)
        try:
            yield from pool.imap(_run, range(start, count), chunksize=CHUNK)
        finally:
            pool.terminate()
            pool.join()
    finally:
        _task = None
