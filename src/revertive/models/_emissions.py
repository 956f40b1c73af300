"""Conjugate emission families for variational inference (standardised data space).

`MNIWFamily`: x_t = W_k phi_t + e, e ~ N(0, Sigma_k), phi_t = [1, x_{t-1}, ..., x_{t-r}] (P = 1 + r D),
with the matrix-normal inverse-Wishart prior Sigma_k ~ IW(nu0, S0), W_k | Sigma_k ~ MN(0, Sigma_k,
K0^{-1}). With r = 0 (phi = [1]) it is the Gaussian with a Normal-Wishart prior (full covariance).
`DiagNormalGammaFamily`: independent Normal-Gamma per dimension (diagonal covariance).

Sufficient statistics are additive over samples, batches and states (merging two states adds
theirs). A floor `min_covar` (one value, or one per channel: c) is built in as a jitter: every
sample counts as if it carried independent N(0, diag(c)) noise, which adds N_k * diag(c) to the
scatter and the matching -1/2 E[tr(diag(c) Lambda)] to the expected log-likelihood, so the bound
stays exact and covariances never collapse on constant channels.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import digamma, gammaln, multigammaln

_LOG_2PI = math.log(2.0 * math.pi)


def _chol_logdet(S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched lower Cholesky factors and log-determinants of SPD matrices (..., n, n)."""
    L = np.linalg.cholesky(S)
    logdet = 2.0 * np.sum(np.log(np.diagonal(L, axis1=-2, axis2=-1)), axis=-1)
    return L, logdet


def _tri_inv_lower(L: np.ndarray) -> np.ndarray:
    eye = np.broadcast_to(np.eye(L.shape[-1]), L.shape)
    return np.linalg.solve(L, eye)  # batched; L is small (<= 1 + r D)


class MNIWFamily:
    """Matrix-normal inverse-Wishart emissions (r = 0: Normal-Wishart Gaussian, full covariance).

    Statistics: ``S`` (K, P + D, P + D) = sum_t r_tk psi_t psi_t^T with psi_t = [phi_t, x_t].
    """

    def __init__(self, n_features: int, order: int, *, kappa0: float, ar_precision: float,
                 nu0: float, prior_cov: float | np.ndarray, min_covar: float | np.ndarray):
        D = n_features
        self.D = D
        self.order = order
        self.P = 1 + order * D
        self.nu0 = float(nu0)
        # prior_cov: a scalar (times I) or a (D, D) matrix, the prior expected covariance
        self.S0 = (self.nu0 - D - 1.0) * np.broadcast_to(
            prior_cov * np.eye(D) if np.ndim(prior_cov) == 0 else prior_cov, (D, D)
        ).copy()
        self.K0 = np.diag([kappa0] + [ar_precision] * (self.P - 1))
        self.min_covar = np.broadcast_to(np.asarray(min_covar, dtype=float), (D,)).copy()
        self.prior_logz = self._log_z(
            np.array([self.nu0]), self.S0[None], self.K0[None]
        )[0]

    # -- statistics
    def stats(self, psi: np.ndarray, resp: np.ndarray) -> np.ndarray:
        """(K, P+D, P+D) from features psi (T, P+D) and responsibilities (T, K)."""
        K = resp.shape[1]
        out = np.empty((K, psi.shape[1], psi.shape[1]))
        for k in range(K):  # K small BLAS calls: faster than one (T, n K) product here
            w = psi * resp[:, k : k + 1]
            out[k] = w.T @ psi
        return out

    @staticmethod
    def counts(S: np.ndarray) -> np.ndarray:
        return S[:, 0, 0]

    def zero_stats(self, K: int) -> np.ndarray:
        n = self.P + self.D
        return np.zeros((K, n, n))

    # -- posterior
    def posterior(self, S: np.ndarray) -> dict[str, np.ndarray]:
        P = self.P
        N = S[:, 0, 0]
        Sxx, Syx, Syy = S[:, :P, :P], S[:, P:, :P], S[:, P:, P:]
        Kn = self.K0[None] + Sxx
        # M0 = 0: Mn = Syx Kn^{-1}
        Mn = np.linalg.solve(Kn, Syx.transpose(0, 2, 1)).transpose(0, 2, 1)
        Sn = (self.S0[None] + Syy + N[:, None, None] * np.diag(self.min_covar)
              - Mn @ Kn @ Mn.transpose(0, 2, 1))
        Sn = 0.5 * (Sn + Sn.transpose(0, 2, 1))
        return {"nu": self.nu0 + N, "S": Sn, "K": Kn, "M": Mn, "N": N}

    def _log_z(self, nu: np.ndarray, S: np.ndarray, Kmat: np.ndarray) -> np.ndarray:
        D = self.D
        _, logdet_s = _chol_logdet(S)
        _, logdet_k = _chol_logdet(Kmat)
        lmg = np.array([multigammaln(0.5 * v, D) for v in nu])
        return 0.5 * nu * D * math.log(2.0) + lmg - 0.5 * nu * logdet_s - 0.5 * D * logdet_k

    def elbo(self, post: dict[str, np.ndarray]) -> float:
        """Data term of the bound: sum_k log Z(post_k) - log Z(prior) - N_k D/2 log 2 pi."""
        logz = self._log_z(post["nu"], post["S"], post["K"])
        return float(np.sum(logz - self.prior_logz - 0.5 * post["N"] * self.D * _LOG_2PI))

    def merge_gain(self, S: np.ndarray) -> np.ndarray:
        """(K, K) change of the data term if states j and k were merged (upper triangle valid)."""
        K = S.shape[0]
        own = self._log_z(*self._nsk(S))
        jj, kk = np.triu_indices(K, 1)
        pair = self._log_z(*self._nsk(S[jj] + S[kk]))
        gain = np.full((K, K), -np.inf)
        gain[jj, kk] = pair - own[jj] - own[kk] + self.prior_logz
        return gain

    def _nsk(self, S):
        post = self.posterior(S)
        return post["nu"], post["S"], post["K"]

    # -- scoring forms
    def expected_kernel_params(self, post):
        """(W, U, logc) so that the kernel density equals E_q[log N(x; W phi, Sigma)] minus the
        regressor-uncertainty term -D/2 phi^T Kn^{-1} phi (returned separately by `phi_penalty`)."""
        D = self.D
        nu, Sn = post["nu"], post["S"]
        L, logdet = _chol_logdet(Sn)
        Linv = _tri_inv_lower(L)
        U = np.sqrt(nu)[:, None, None] * Linv.transpose(0, 2, 1)  # nu S^{-1} = U U^T
        # tr(diag(c) S^-1) with S^-1 = Linv^T Linv: (S^-1)_jj is the column sum of Linv**2
        floor_trace = np.sum(Linv**2 * self.min_covar, axis=(1, 2))
        i = np.arange(1, D + 1)
        e_logdet_lam = (digamma(0.5 * (nu[:, None] + 1 - i[None])).sum(1) + D * math.log(2.0)
                        - logdet)
        logc = (-0.5 * D * _LOG_2PI + 0.5 * e_logdet_lam
                - 0.5 * nu * floor_trace)
        return np.ascontiguousarray(post["M"]), np.ascontiguousarray(U), logc

    def phi_penalty(self, post, phi: np.ndarray) -> np.ndarray:
        """(T, K): -D/2 phi_t^T Kn^{-1} phi_t, the expected-log-lik term from uncertainty in W."""
        Lk = np.linalg.cholesky(post["K"])
        Lkinv = _tri_inv_lower(Lk)  # Kn^{-1} = Lkinv^T Lkinv
        if self.P == 1:
            return np.broadcast_to(-0.5 * self.D * Lkinv[:, 0, 0] ** 2, (phi.shape[0], Lk.shape[0]))
        out = np.empty((phi.shape[0], Lk.shape[0]))
        for k in range(Lk.shape[0]):
            y = phi @ Lkinv[k].T
            out[:, k] = -0.5 * self.D * np.einsum("tp,tp->t", y, y)
        return out

    def point_estimates(self, post):
        """Posterior means: W (K, D, P) and Sigma (K, D, D)."""
        cov = post["S"] / (post["nu"] - self.D - 1.0)[:, None, None]
        return post["M"], cov


class DiagNormalGammaFamily:
    """Independent Normal-Gamma emissions per dimension (diagonal covariance, Gaussian only).

    Statistics: ``S`` (K, 1 + 2 D) = [N, sum x, sum x^2] per state.
    """

    order = 0
    P = 1

    def __init__(self, n_features: int, *, kappa0: float, prior_cov: float | np.ndarray,
                 a0: float = 1.0, min_covar: float | np.ndarray = 1e-3):
        self.D = n_features
        self.kappa0 = float(kappa0)
        self.a0 = float(a0)
        # prior E[1/sigma^2] = a0 / b0: b0 from the prior variance (scalar or the diagonal of a matrix)
        var = np.diag(prior_cov) if np.ndim(prior_cov) == 2 else np.full(n_features, prior_cov)
        self.b0 = var * self.a0
        self.min_covar = np.broadcast_to(np.asarray(min_covar, dtype=float), (n_features,)).copy()
        self.prior_logz = float(self.D * (gammaln(self.a0) - 0.5 * math.log(self.kappa0))
                                - self.a0 * np.sum(np.log(self.b0)))

    def stats(self, psi: np.ndarray, resp: np.ndarray) -> np.ndarray:
        x = psi[:, 1:]
        return np.concatenate([resp.sum(0)[:, None], resp.T @ x, resp.T @ (x * x)], axis=1)

    @staticmethod
    def counts(S: np.ndarray) -> np.ndarray:
        return S[:, 0]

    def zero_stats(self, K: int) -> np.ndarray:
        return np.zeros((K, 1 + 2 * self.D))

    def posterior(self, S):
        D = self.D
        N, sx, sxx = S[:, 0], S[:, 1 : 1 + D], S[:, 1 + D :]
        kn = self.kappa0 + N
        mn = sx / kn[:, None]
        an = self.a0 + 0.5 * N
        bn = self.b0 + 0.5 * (sxx + N[:, None] * self.min_covar - kn[:, None] * mn**2)
        bn = np.maximum(bn, 1e-12 * self.b0[None, :])
        return {"kappa": kn, "m": mn, "a": an, "b": bn, "N": N}

    def _log_z(self, post):
        return (self.D * gammaln(post["a"]) - post["a"] * np.log(post["b"]).sum(1)
                - 0.5 * self.D * np.log(post["kappa"]))

    def elbo(self, post) -> float:
        logz = self._log_z(post)
        return float(np.sum(logz - self.prior_logz - 0.5 * post["N"] * self.D * _LOG_2PI))

    def merge_gain(self, S):
        K = S.shape[0]
        own = self._log_z(self.posterior(S))
        jj, kk = np.triu_indices(K, 1)
        pair = self._log_z(self.posterior(S[jj] + S[kk]))
        gain = np.full((K, K), -np.inf)
        gain[jj, kk] = pair - own[jj] - own[kk] + self.prior_logz
        return gain

    def expected_kernel_params(self, post):
        D = self.D
        K = post["a"].shape[0]
        prec = post["a"][:, None] / post["b"]  # (K, D)
        U = np.zeros((K, D, D))
        idx = np.arange(D)
        U[:, idx, idx] = np.sqrt(prec)
        logc = np.sum(0.5 * (digamma(post["a"])[:, None] - np.log(post["b"])) - 0.5 * _LOG_2PI
                      - 0.5 * self.min_covar * prec, axis=1)
        return np.ascontiguousarray(post["m"][:, :, None]), U, logc

    def phi_penalty(self, post, phi):
        return np.broadcast_to(-0.5 * self.D / post["kappa"], (phi.shape[0], post["a"].shape[0]))

    def point_estimates(self, post):
        D = self.D
        var = post["b"] / np.maximum(post["a"] - 1.0, 0.5)[:, None]  # E[sigma^2] when a > 1
        cov = np.zeros((var.shape[0], D, D))
        idx = np.arange(D)
        cov[:, idx, idx] = var
        return post["m"][:, :, None], cov
