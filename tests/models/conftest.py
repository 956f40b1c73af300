import numpy as np
import pytest


def _two_state_data(seed: int = 0, n_seq: int = 4, n: int = 150, D: int = 3):
    """Small sequences alternating between two well separated Gaussian regimes."""
    rng = np.random.default_rng(seed)
    seqs = []
    for _ in range(n_seq):
        half = n // 2
        a = rng.normal(size=(half, D))
        b = rng.normal(size=(n - half, D)) + 4.0
        seqs.append(np.concatenate([a, b]))
    return seqs


@pytest.fixture(scope="session")
def two_state_seqs():
    return _two_state_data()


@pytest.fixture(scope="session")
def fitted_hmm(two_state_seqs):
    from revertive.models import GaussianHMM

    return GaussianHMM(n_states=2, random_state=0).fit(two_state_seqs)
