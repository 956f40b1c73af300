"""One way to run independent jobs over worker processes, used by calibration and preparation.

Workers are spawned, not forked: a forked child can inherit a locked OpenMP/BLAS or numba thread
pool and hang, and spawned workers start from the same clean state whatever ran before, so a
job's result does not depend on which worker ran it. Every job runs its BLAS and OpenMP calls
on one thread (`single_threaded`), in a worker or in this process alike: the workers already fill
the cores, the small matrices here gain nothing from more threads but lose to oversubscription
(docs/performance.md), and a threaded BLAS rounds differently, so results would depend on the
number of workers.
"""

from __future__ import annotations

import multiprocessing
import numbers
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from threadpoolctl import threadpool_limits

from revertive.exceptions import ParameterError

__all__ = ["effective_n_jobs", "one_thread", "process_map", "single_threaded", "worker_pool"]


def one_thread() -> threadpool_limits:
    """A context limiting BLAS and OpenMP to one thread (see the module docstring).

    threadpoolctl limits only the runtimes already loaded, and scikit-learn's OpenMP runtime loads
    with scikit-learn: it is imported first, or the first k-means of a process ran threaded.
    """
    import sklearn  # noqa: F401

    return threadpool_limits(limits=1)


def single_threaded(fn: Callable[..., Any], *args: Any) -> Any:
    """`fn(*args)` with BLAS and OpenMP limited to one thread (`one_thread`)."""
    with one_thread():
        return fn(*args)


def worker_pool(n_workers: int) -> ProcessPoolExecutor:
    """A pool of `n_workers` spawned processes (submit jobs through `single_threaded`)."""
    return ProcessPoolExecutor(max_workers=n_workers, mp_context=multiprocessing.get_context("spawn"))


def effective_n_jobs(n_jobs: int | None) -> int:
    """`n_jobs` as a worker count: None or -1 mean every CPU; anything else must be an int >= 1."""
    if n_jobs is None or (isinstance(n_jobs, numbers.Integral) and n_jobs == -1):
        return os.cpu_count() or 1
    if isinstance(n_jobs, bool) or not isinstance(n_jobs, numbers.Integral) or n_jobs < 1:
        raise ParameterError(f"n_jobs must be None, -1 (every CPU) or an int >= 1, got "
                             f"{n_jobs!r} ({type(n_jobs).__name__})")
    return int(n_jobs)


def process_map(fn: Callable[..., Any], jobs: Sequence[tuple], n_jobs: int | None = 1,
                on_result: Callable[[int, Any], None] | None = None) -> list:
    """`[fn(*job) for job in jobs]`, in `n_jobs` spawned processes when there are two or more jobs.

    `fn` must be importable (a module-level function) and its arguments and results picklable.
    `on_result(index, result)` is called in this process for every job in job order, as soon as
    it and every job before it have finished (so what it writes does not depend on which worker
    was faster). A job's exception is raised here once the jobs before it are delivered; jobs
    not yet started are cancelled.
    """
    n = min(effective_n_jobs(n_jobs), len(jobs))
    results: list = [None] * len(jobs)
    if n <= 1:
        for i, job in enumerate(jobs):
            results[i] = single_threaded(fn, *job)
            if on_result is not None:
                on_result(i, results[i])
        return results
    with worker_pool(n) as pool:
        futures = [pool.submit(single_threaded, fn, *job) for job in jobs]
        try:
            for i, fut in enumerate(futures):
                results[i] = fut.result()
                if on_result is not None:
                    on_result(i, results[i])
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise
    return results
