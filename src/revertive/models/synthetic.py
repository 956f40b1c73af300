"""Seeded synthetic sequences with known states (issue 2's evidence data).

Three variants, each an HMM with `n_states` states, self-transition `self_transition` (the rest
spread evenly), uniform start, D = `n_features`:

- "distinct": Gaussian states with well separated means and random full covariances;
- "var": VAR(1) states x_t = A_k x_{t-1} + e_t that share the zero mean and the noise covariance and
  differ only in their dynamics A_k (the first sample comes from the start state's stationary
  distribution);
- "overlapping": Gaussian states with one shared covariance and small mean differences.

`make_synthetic` returns the sequences, their true states and the true model (a revertive model, so
`true_model.score(test)` is the true held-out log-likelihood and `true_model.predict` its Viterbi
path).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg

from revertive._validation import check_random_state, check_scalar
from revertive.exceptions import ValidationError
from revertive.models.base import BaseHMM
from revertive.models.hmm import GaussianHMM

VARIANTS = ("distinct", "var", "overlapping")


@dataclass
class SyntheticData:
    """Train / held-out sequences (lists of (T, D) arrays), their true states and the true model."""

    variant: str
    train: list[np.ndarray]
    train_states: list[np.ndarray]
    test: list[np.ndarray]
    test_states: list[np.ndarray]
    true_model: BaseHMM


def _random_cov(rng: np.random.Generator, D: int, scale: float) -> np.ndarray:
    B = rng.normal(size=(D, D)) / np.sqrt(D)
    return scale * (B @ B.T + 0.3 * np.eye(D))


def _stable_dynamics(rng: np.random.Generator, D: int, radius: float) -> np.ndarray:
    """A random matrix with spectral radius `radius` (a rotation-and-shrink, strongly distinct)."""
    Q, _ = np.linalg.qr(rng.normal(size=(D, D)))
    eig = rng.uniform(-radius, radius, size=D)
    eig[0] = radius * np.sign(eig[0] or 1.0)
    return Q @ np.diag(eig) @ Q.T


def make_synthetic(
    variant: str,
    *,
    n_train: int = 10,
    n_test: int = 5,
    n_samples: int = 1000,
    n_states: int = 5,
    n_features: int = 13,
    self_transition: float = 0.97,
    random_state: None | int | np.random.Generator = 0,
) -> SyntheticData:
    """Generate one variant of the synthetic benchmark data (see the module docstring); one
    function because each variant is a few lines of the same draw, kept side by side to compare."""
    if variant not in VARIANTS:
        raise ValidationError(f"variant must be one of {VARIANTS}, got {variant!r}")
    for name, value in (("n_train", n_train), ("n_test", n_test), ("n_samples", n_samples),
                        ("n_states", n_states), ("n_features", n_features)):
        check_scalar(value, name, kind=int, min_val=1)
    check_scalar(self_transition, "self_transition", min_val=0.0, max_val=1.0)
    rng = check_random_state(random_state)
    K, D = n_states, n_features
    off = (1.0 - self_transition) / (K - 1) if K > 1 else 0.0
    transmat = np.full((K, K), off) + np.eye(K) * (self_transition - off)
    startprob = np.full(K, 1.0 / K)

    if variant == "distinct":
        means = rng.normal(size=(K, D)) * 3.0
        covs = np.array([_random_cov(rng, D, 1.0) for _ in range(K)])
    elif variant == "overlapping":
        # mean offsets of 0.7 noise standard deviations per channel along random directions
        noise = _random_cov(rng, D, 1.0)
        chol = np.linalg.cholesky(noise)
        means = (rng.choice([-1.0, 1.0], size=(K, D)) * 0.35) @ chol.T
        covs = np.repeat(noise[None], K, axis=0)
    else:
        dyn = np.array([_stable_dynamics(rng, D, 0.9) for _ in range(K)])
        noise = _random_cov(rng, D, 0.2)
        stat = np.array([linalg.solve_discrete_lyapunov(dyn[k], noise) for k in range(K)])

    def sample(n_seq):
        seqs, states = [], []
        for _ in range(n_seq):
            z = np.empty(n_samples, dtype=np.int64)
            z[0] = rng.choice(K, p=startprob)
            for t in range(1, n_samples):
                z[t] = rng.choice(K, p=transmat[z[t - 1]])
            if variant == "var":
                x = np.empty((n_samples, D))
                x[0] = rng.multivariate_normal(np.zeros(D), stat[z[0]])
                e = rng.multivariate_normal(np.zeros(D), noise, size=n_samples)
                for t in range(1, n_samples):
                    x[t] = dyn[z[t]] @ x[t - 1] + e[t]
            else:
                chols = np.linalg.cholesky(covs)
                eps = rng.normal(size=(n_samples, D))
                x = means[z] + np.einsum("tij,tj->ti", chols[z], eps)
            seqs.append(x)
            states.append(z)
        return seqs, states

    train, train_states = sample(n_train)
    test, test_states = sample(n_test)

    if variant == "var":
        from revertive.models.shdp import StickyHDPHMM

        true = StickyHDPHMM(observation="autoregressive", ar_order=1, n_max_states=K)
        true.ar_coefs_ = dyn
        true.ar_intercepts_ = np.zeros((K, D))
        true.covars_ = np.repeat(noise[None], K, axis=0)
        true.init_means_ = np.zeros((K, D))
        true.init_covars_ = stat
    else:
        true = GaussianHMM(n_states=K)
        true.means_ = means
        true.covars_ = covs
    true.n_states_, true.n_features_ = K, D
    true.startprob_, true.transmat_ = startprob, transmat
    return SyntheticData(variant, train, train_states, test, test_states, true)
