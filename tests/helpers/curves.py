"""Synthetic L-curves shared by the introspection tests."""

from __future__ import annotations

import numpy as np


def nominal_curves(n_curves: int, n: int, rng: np.random.Generator, slope: float = 30.0,
                   noise: float = 2.0) -> list[np.ndarray]:
    """L-curves as cumulative sums of noisy per-sample log-likelihoods (lengths vary by +-10%)."""
    out = []
    for _ in range(n_curves):
        m = int(n * rng.uniform(0.9, 1.1))
        out.append(np.cumsum(slope + noise * rng.standard_normal(m)))
    return out
