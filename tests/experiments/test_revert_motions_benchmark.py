"""benchmarks/revert_motions.py turns seconds into samples at each recording's own rate."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from helpers.benchmarks import load_benchmark
from revertive.exceptions import ValidationError
from revertive.io import Dataset
from revertive.recording import Recording


@pytest.fixture(scope="module")
def bench():
    return load_benchmark("revert_motions")


def _run(rate_hz: float, n: int = 300) -> Recording:
    X = np.zeros((n, 13))
    X[:, 3] = 1.0
    skill = np.array(["pick"] * (n // 3) + ["revert:pre_pick"] * (n - n // 3))
    return Recording(np.arange(n) / rate_hz, X, skill)


def test_rates_come_from_the_recordings_and_set_the_pulse_length(bench, tmp_path):
    ds = Dataset.create(tmp_path / "training", metadata={"task": "pick_and_place"})
    ds.add(_run(200.0), name="revert_s0_000")
    ds.add(_run(100.0), name="revert_s0_001")
    executions = bench.revert_executions(tmp_path / "training")
    assert [e[0] for e in executions] == ["revert:pre_pick"] * 2
    assert [e[3] for e in executions] == pytest.approx([200.0, 100.0])
    pulse = (0.5, 30.0, 0.2, np.array([1.0, 0.0, 0.0]))
    for (_, X, _, rate), n_samples in zip(executions, (40, 20), strict=True):
        Y, i0, i1 = bench.with_pulse(X, pulse, rate)
        assert i1 - i0 == n_samples  # 0.2 s
        changed = np.flatnonzero(Y[:, 7] != X[:, 7])
        assert changed.min() >= i0 and changed.max() < i1 and len(changed) >= n_samples - 1


def test_the_pulses_are_the_draws_of_the_fixed_rate_benchmark(bench):
    rng = np.random.default_rng(2024)  # the draws the benchmark made at its former fixed 200 Hz
    for at, force, duration_s, direction in bench.pulses(5, 2024):
        d = rng.normal(size=3)
        assert (at, force) == (rng.uniform(0.2, 0.8), rng.uniform(20, 60))
        assert int(duration_s * 200.0) == int(rng.uniform(0.1, 0.3) * 200.0)
        assert np.array_equal(direction, d / np.linalg.norm(d))


def test_an_execution_at_another_rate_than_its_library_is_refused(bench):
    bench._check_rate(SimpleNamespace(sample_rate_hz=200.0), 200.5, "revert:pick")
    bench._check_rate(SimpleNamespace(sample_rate_hz=None), 100.0, "revert:pick")  # unknown
    with pytest.raises(ValidationError, match="sampled at 100.0 Hz, its library at 200.0 Hz"):
        bench._check_rate(SimpleNamespace(sample_rate_hz=200.0), 100.0, "revert:pick")
