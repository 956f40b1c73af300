"""One way to run independent jobs over worker processes, used by calibration and preparation.

Workers are spawned, not forked: a forked child can inherit a locked OpenMP/BLAS or numba thread
pool and hang, and spawned workers start from the same clean state whatever ran before, so a
job's result does not depend on which worker ran it.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

from revertive.exceptions import ValidationError

__all__ = ["effective_n_jobs", "process_map"]


def effective_n_jobs(n_jobs: int | None) -> int:
    """`n_jobs` as a worker count: None or -1 mean every CPU; anything else must be >= 1."""
    if n_jobs is None or (isinstance(n_jobs, int) and n_jobs == -1):
        return os.cpu_count() or 1
    if isinstance(n_jobs, bool) or not isinstance(n_jobs, int) or n_jobs < 1:
        raise ValidationError(f"n_jobs must be None, -1 (every CPU) or an int >= 1, got {n_jobs!r}")
    return n_jobs


def process_map(fn: Callable[..., Any], jobs: Sequence[tuple], n_jobs: int | None = 1,
                on_result: Callable[[int, Any], None] | None = None) -> list:
    """`[fn(*job) for job in jobs]`, in `n_jobs` spawned processes when there are two or more jobs.

    `fn` must be importable (a module-level function) and its arguments and results picklable.
    `on_result(index, result)` is called in this process as each job finishes (in completion
    order); the returned list is in job order either way. A job's exception is raised here.
    """
    n = min(effective_n_jobs(n_jobs), len(jobs))
    results: list = [None] * len(jobs)
    if n <= 1:
        for i, job in enumerate(jobs):
            results[i] = fn(*job)
            if on_result is not None:
                on_result(i, results[i])
        return results
    with ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn")) as pool:
        pending = {pool.submit(fn, *job): i for i, job in enumerate(jobs)}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in sorted(done, key=pending.__getitem__):
                i = pending.pop(fut)
                results[i] = fut.result()
                if on_result is not None:
                    on_result(i, results[i])
    return results
