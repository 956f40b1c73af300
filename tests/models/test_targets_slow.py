"""Issue 2's quality targets at full size (D=13, 5 states, 10 x 1000 training samples): slow tier.

Speeds are printed by benchmarks/models.py; nothing here asserts a time.
"""

import numpy as np
import pytest
from sklearn.metrics import adjusted_rand_score

from revertive.models import GaussianHMM, StickyHDPHMM, make_synthetic

pytestmark = pytest.mark.slow


@pytest.mark.parametrize(
    ("variant", "observation", "min_ari", "max_state_error"),
    [
        ("distinct", "gaussian", 0.9, 0),
        ("var", "autoregressive", 0.9, 0),
        ("overlapping", "gaussian", 0.85, 1),
    ],
)
def test_shdp_meets_issue_targets(variant, observation, min_ari, max_state_error):
    data = make_synthetic(variant, random_state=0)
    n = sum(len(s) for s in data.test)
    truth = np.concatenate(data.test_states)
    m = StickyHDPHMM(observation=observation, n_max_states=20, random_state=0).fit(data.train)
    hmm = GaussianHMM(n_states=5, random_state=0).fit(data.train)
    assert abs(m.n_states_ - 5) <= max_state_error
    assert m.score(data.test) / n >= hmm.score(data.test) / n - 0.02
    assert adjusted_rand_score(truth, m.predict(data.test)) >= min_ari
    history = m.elbo_history_
    assert np.all(np.diff(history) >= -1e-9 * np.abs(history[1:]))


def test_autoregressive_beats_gaussian_full_size():
    data = make_synthetic("var", random_state=0)
    n = sum(len(s) for s in data.test)
    ar = StickyHDPHMM(observation="autoregressive", random_state=0).fit(data.train)
    gauss = StickyHDPHMM(observation="gaussian", n_laps=30, random_state=0).fit(data.train)
    assert ar.score(data.test) / n > gauss.score(data.test) / n + 1.0


def test_filter_stable_over_a_million_samples():
    rng = np.random.default_rng(0)
    data = make_synthetic("distinct", n_train=2, n_test=1, n_samples=500, random_state=1)
    m = GaussianHMM(n_states=5, random_state=0).fit(data.train)
    X = np.tile(data.test[0], (2000, 1)) + rng.normal(scale=0.01, size=(10**6, 13))
    L = m.cumulative_log_likelihood(X)
    f = m.filter()
    for x in X:
        step = f.update(x)
    assert np.isfinite(step.cum_log_lik) and abs(step.posterior.sum() - 1.0) < 1e-12
    assert step.cum_log_lik == pytest.approx(L[-1], rel=1e-8)
