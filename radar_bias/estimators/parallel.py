"""Independent per-aircraft (or per-segment-group) work over forked processes.

The parametric method and the CRLB are sums over aircraft whose trajectories are
eliminated one at a time: the problems share nothing but read-only inputs. On a machine with
several cores they run in ``workers`` forked processes (``fork``: the inputs are inherited,
not pickled; only each task's small argument and result cross the pipe). Results come back
in task order, and each task runs the same code as in one process, so the numbers are
identical to a serial run (test_parallel).

Forking a process that runs other threads (a ROS node's executor) can deadlock the child,
so the nodes keep ``workers = 1``; the offline commands use every available core.
"""
from __future__ import annotations

import multiprocessing
import os
import signal

_TASK = None       # the function of the current map_tasks call, inherited by the children


def available_workers() -> int:
    """CPUs this process may run on (its affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def resolve_workers(workers: int) -> int:
    """``workers`` (0 = one per available CPU), at most 16."""
    workers = int(workers)
    if workers < 0:
        raise ValueError("workers must be >= 0 (0 = one per available CPU)")
    return min(16, available_workers() if workers == 0 else workers)


def _worker_init():
    # a process with rclpy initialised (a test session, a node) has rclpy's SIGTERM handler,
    # which the forked workers inherit: Pool.terminate() (the end of the ``with`` block)
    # then never ends them and waits forever; the workers take the default action again
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _run_chunk(args):
    return [_TASK(a) for a in args]


def map_tasks(func, args: list, workers: int = 1, min_tasks_per_worker: int = 8) -> list:
    """``[func(a) for a in args]``, over ``workers`` forked processes when there are at
    least ``min_tasks_per_worker`` tasks per worker (else, and where ``fork`` is not
    available, in this process). ``func`` may be a closure: it is not pickled."""
    global _TASK
    n = resolve_workers(workers)
    n = min(n, len(args) // max(1, min_tasks_per_worker))
    if n <= 1 or "fork" not in multiprocessing.get_all_start_methods():
        return [func(a) for a in args]
    # chunks in task order, several per worker so that a slow one does not hold the rest
    n_chunks = min(len(args), 4 * n)
    edges = [round(i * len(args) / n_chunks) for i in range(n_chunks + 1)]
    chunks = [args[a:b] for a, b in zip(edges[:-1], edges[1:])]
    _TASK = func
    try:
        with multiprocessing.get_context("fork").Pool(n, initializer=_worker_init) as pool:
            parts = pool.map(_run_chunk, chunks, chunksize=1)
    finally:
        _TASK = None
    return [r for part in parts for r in part]
