"""The conjugate families' bound terms against independent formulas."""

import numpy as np
import pytest
from scipy.stats import multivariate_t, t

from revertive.models._emissions import DiagNormalGammaFamily, MNIWFamily


def _sequential_nw(X, kappa0, nu0, S0):
    """log p(x_1..x_N) under a Normal-Wishart prior (mean 0) as a product of Student-t predictives."""
    D = X.shape[1]
    m, kappa, nu, S = np.zeros(D), kappa0, nu0, S0.copy()
    total = 0.0
    for x in X:
        dof = nu - D + 1
        shape = S * (kappa + 1) / (kappa * dof)
        total += multivariate_t(loc=m, shape=shape, df=dof).logpdf(x)
        m_new = (kappa * m + x) / (kappa + 1)
        S = S + kappa / (kappa + 1) * np.outer(x - m, x - m)
        m, kappa, nu = m_new, kappa + 1, nu + 1
    return total


def test_normal_wishart_bound_is_the_exact_marginal_likelihood():
    rng = np.random.default_rng(0)
    D, N = 3, 25
    X = rng.normal(size=(N, D)) @ rng.normal(size=(D, D)) + 1.0
    fam = MNIWFamily(D, 0, kappa0=0.5, ar_precision=1.0, nu0=D + 3.0, prior_cov=0.7,
                     min_covar=0.0)
    psi = np.concatenate([np.ones((N, 1)), X], axis=1)
    post = fam.posterior(fam.stats(psi, np.ones((N, 1))))
    expected = _sequential_nw(X, 0.5, D + 3.0, fam.S0)
    assert fam.elbo(post) == pytest.approx(expected, rel=1e-10)


def test_normal_gamma_bound_is_the_exact_marginal_likelihood():
    rng = np.random.default_rng(1)
    D, N = 2, 30
    X = rng.normal(size=(N, D)) * [0.5, 3.0] + [1.0, -2.0]
    fam = DiagNormalGammaFamily(D, kappa0=0.3, prior_cov=np.diag([0.4, 2.0]), a0=2.0,
                                min_covar=0.0)
    psi = np.concatenate([np.ones((N, 1)), X], axis=1)
    post = fam.posterior(fam.stats(psi, np.ones((N, 1))))
    expected = 0.0
    for d in range(D):
        m, kappa, a, b = 0.0, 0.3, 2.0, fam.b0[d]
        for x in X[:, d]:
            expected += t(df=2 * a, loc=m, scale=np.sqrt(b * (kappa + 1) / (a * kappa))).logpdf(x)
            b += kappa * (x - m) ** 2 / (2 * (kappa + 1))
            m = (kappa * m + x) / (kappa + 1)
            kappa, a = kappa + 1, a + 0.5
    assert fam.elbo(post) == pytest.approx(expected, rel=1e-10)


def test_mniw_regression_bound_matches_the_chain_rule():
    """AR emissions: log p(Y | Phi) equals the sum of one-step posterior predictive log-densities.

    The one-step predictive of matrix-normal inverse-Wishart regression is a multivariate t with
    dof nu - D + 1, location M phi and shape S (1 + phi^T K^{-1} phi) / dof.
    """
    rng = np.random.default_rng(2)
    D, r, N = 2, 1, 30
    fam = MNIWFamily(D, r, kappa0=0.2, ar_precision=0.8, nu0=D + 2.5, prior_cov=0.5,
                     min_covar=0.0)
    phi = np.concatenate([np.ones((N, 1)), rng.normal(size=(N, D * r))], axis=1)
    Y = phi @ rng.normal(size=(1 + D * r, D)) + rng.normal(scale=0.3, size=(N, D))
    psi = np.concatenate([phi, Y], axis=1)
    post = fam.posterior(fam.stats(psi, np.ones((N, 1))))
    expected = 0.0
    for n in range(N):
        if n == 0:
            M, Kmat, S, nu = np.zeros((D, 1 + D * r)), fam.K0, fam.S0, fam.nu0
        else:
            p = fam.posterior(fam.stats(psi[:n], np.ones((n, 1))))
            M, Kmat, S, nu = p["M"][0], p["K"][0], p["S"][0], p["nu"][0]
        dof = nu - D + 1
        scale = 1.0 + phi[n] @ np.linalg.solve(Kmat, phi[n])
        expected += multivariate_t(loc=M @ phi[n], shape=S * scale / dof, df=dof).logpdf(Y[n])
    assert fam.elbo(post) == pytest.approx(expected, rel=1e-9)


def test_merge_gain_is_the_change_of_the_data_term():
    rng = np.random.default_rng(3)
    fam = MNIWFamily(2, 0, kappa0=0.1, ar_precision=1.0, nu0=5.0, prior_cov=1.0,
                     min_covar=1e-3)
    X = rng.normal(size=(60, 2))
    psi = np.concatenate([np.ones((60, 1)), X], axis=1)
    R = np.zeros((60, 3))
    R[np.arange(60), rng.integers(0, 3, 60)] = 1.0
    S = fam.stats(psi, R)
    gain = fam.merge_gain(S)
    merged = np.stack([S[0] + S[2], S[1]])
    direct = fam.elbo(fam.posterior(merged)) - fam.elbo(fam.posterior(S))
    assert gain[0, 2] == pytest.approx(direct, rel=1e-10)


def test_allocation_bound_is_the_polya_urn_marginal_and_its_gradient_is_right():
    from scipy.optimize import approx_fprime

    from revertive.models.shdp import _alloc_bound, _beta_from_v

    rng = np.random.default_rng(4)
    K, alpha, kappa, gamma = 3, 1.5, 4.0, 2.0
    z = rng.integers(0, K, size=40)  # one hard state sequence
    start = np.bincount(z[:1], minlength=K).astype(float)
    trans = np.zeros((K, K))
    np.add.at(trans, (z[:-1], z[1:]), 1.0)
    v = rng.normal(size=K)
    value, grad = _alloc_bound(v, alpha, kappa, gamma, start, trans)
    # chain rule with Polya urns: p(z_1) p(z_2 | z_1) ..., each row its own urn
    beta = _beta_from_v(v)
    u = 1.0 / (1.0 + np.exp(-v))
    log_prior_u = np.sum(np.log(gamma) + (gamma - 1.0) * np.log1p(-u))
    counts = np.zeros((K + 1, K))  # row K: the start urn
    logp = 0.0
    prev = K
    for s in z:
        a = alpha * beta[:K] + (kappa * np.eye(K)[prev] if prev < K else 0.0)
        total_a = alpha + (kappa if prev < K else 0.0)
        logp += np.log((a[s] + counts[prev, s]) / (total_a + counts[prev].sum()))
        counts[prev, s] += 1
        prev = s
    assert value == pytest.approx(logp + log_prior_u, rel=1e-10)
    numeric = approx_fprime(v, lambda w: _alloc_bound(w, alpha, kappa, gamma, start, trans)[0],
                            1e-6)
    np.testing.assert_allclose(grad, numeric, rtol=1e-4, atol=1e-6)
