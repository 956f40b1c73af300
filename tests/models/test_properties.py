"""Property: for any model (K, D, AR order) and any sequence, online == batch scoring."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from revertive.models import BatchFilter, GaussianHMM, StickyHDPHMM


def _model(rng, K, D, order):
    if order == 0:
        m = GaussianHMM(n_states=K)
        m.means_ = rng.normal(size=(K, D))
    else:
        m = StickyHDPHMM(observation="autoregressive", ar_order=order)
        m.ar_intercepts_ = rng.normal(size=(K, D))
        m.ar_coefs_ = rng.normal(scale=0.3 / (order * D), size=(K, D, order * D))
        m.init_means_ = rng.normal(size=(K, D))
        m.init_covars_ = np.array([np.eye(D) * rng.uniform(0.5, 2.0) for _ in range(K)])
    B = rng.normal(size=(K, D, D))
    m.covars_ = B @ B.transpose(0, 2, 1) + 0.2 * np.eye(D)
    m.n_states_, m.n_features_ = K, D
    m.startprob_ = rng.dirichlet(np.ones(K))
    m.transmat_ = rng.dirichlet(np.ones(K), size=K)
    return m


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    K=st.integers(1, 6),
    D=st.integers(1, 4),
    orders=st.lists(st.integers(0, 3), min_size=1, max_size=3),
    T=st.integers(1, 40),
)
def test_online_equals_batch(seed, K, D, orders, T):
    rng = np.random.default_rng(seed)
    models = [_model(rng, K + i, D, order) for i, order in enumerate(orders)]
    X = rng.normal(size=(T, D)) * 2
    curves = [m.cumulative_log_likelihood(X) for m in models]
    for m, L in zip(models, curves, strict=True):
        f = m.filter()
        np.testing.assert_allclose([f.update(x).cum_log_lik for x in X], L, rtol=1e-8)
        np.testing.assert_allclose(m.score_samples(X).sum(), L[-1], rtol=1e-10)
    bf = BatchFilter(models)
    for x in X:
        _, cum = bf.update(x)
    np.testing.assert_allclose(cum, [L[-1] for L in curves], rtol=1e-8)
