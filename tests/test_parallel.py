"""process_map: results and deliveries in job order whatever finishes first; errors surface."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from revertive._parallel import effective_n_jobs, process_map
from revertive.exceptions import ParameterError


def test_results_are_delivered_in_job_order_even_when_a_later_job_finishes_first():
    seen = []
    # job 0 sleeps longest: a delivery in completion order would see 1 and 2 first
    out = process_map(time.sleep, [(0.6,), (0.0,), (0.0,)], 2,
                      on_result=lambda i, r: seen.append(i))
    assert seen == [0, 1, 2] and out == [None, None, None]


def test_a_failing_job_raises_here_after_the_jobs_before_it_are_delivered():
    seen = []
    with pytest.raises(ValueError, match="math domain error"):
        process_map(math.sqrt, [(4.0,), (-1.0,), (9.0,)], 2,
                    on_result=lambda i, r: seen.append((i, r)))
    assert seen == [(0, 2.0)]


def test_one_job_or_one_process_runs_here_in_order():
    seen = []
    assert process_map(math.sqrt, [(1.0,), (4.0,)], 1, on_result=lambda i, r: seen.append(i)) == [1.0, 2.0]
    assert seen == [0, 1]


def test_n_jobs_is_checked():
    assert effective_n_jobs(np.int64(2)) == 2 and effective_n_jobs(None) >= 1
    for bad in (0, -2, 1.5, True, "2"):
        with pytest.raises(ParameterError, match="n_jobs must be None, -1"):
            effective_n_jobs(bad)
