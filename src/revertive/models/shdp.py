"""`StickyHDPHMM`: the sticky HDP-HMM fitted by memoized variational inference with moves.

Model (truncated at K <= `n_max_states` active states, plus one remainder entry):

- global state weights beta = GEM(gamma) by stick-breaking, beta_k = u_k prod_{l<k} (1 - u_l),
  u_k ~ Beta(1, gamma); q(beta) is a point estimate (coordinate ascent on the exact collapsed
  bound, L-BFGS on logit(u), kept only if the bound does not drop) -- the direct-assignment style of
  Hughes, Stephenson & Sudderth (NIPS 2015);
- transitions pi_j ~ Dir(alpha beta + kappa delta_j) (kappa: stickiness), start pi_0 ~ Dir(alpha beta);
  q(pi_j) = Dir(alpha beta + kappa delta_j + M_j) with M the expected transition counts;
- emissions in standardised space: Gaussian with a Normal-Wishart prior ("gaussian", full
  covariance), Normal-Gamma per dimension ("diagonal"), or vector autoregressive of order r with a
  matrix-normal inverse-Wishart prior ("autoregressive"); see `revertive.models._emissions`.
- the first r samples of every sequence of an autoregressive model have no full history: they are
  emitted by a per-state Gaussian (Normal-Wishart prior centred on the data mean with unit prior
  variance in standardised units), fitted in the same bound from those samples only. Fitted, it
  becomes `init_means_` / `init_covars_`, used for the first r samples in every scoring method and
  in the online filter.

Inference (memoized VB, Hughes & Sudderth 2013): the sequences are split into `n_batches` batches;
each lap visits every batch, runs the exact local step (forward-backward with exp E[log pi] and
E[log p(x|theta)]) and replaces that batch's cached sufficient statistics (emission statistics,
start and transition counts, entropy of q(z)), then updates the global factors from the summed
statistics. The bound (`elbo_history_`, once per lap) never decreases. After each lap, moves are
proposed; each is evaluated exactly (a full local step under the proposal, a global step, the bound)
and accepted only if the bound improves:

- delete: numerically empty states together, then up to 3 small states, smallest first, their
  data reassigned by the local step;
- merge (from lap 2): pairs ranked by the exact gain of the data term when their statistics are
  added, best first, until 2 proposals in a row are rejected;
- birth (one per lap, from lap 1): the largest (odd laps: second largest) state split in two by
  2-means on features of its contiguous runs (run mean; for AR also lag-1 autocorrelations), then 2
  passes before the bound is compared.

The emission prior defaults to empirical Bayes (`prior_cov="auto"`): its expected covariance is a
typical within-state covariance estimated without the states (see `_empirical_prior_cov`). With a
fixed isotropic guess instead, overlapping states are merged whenever the guess is far off, since
then the Occam penalty of each extra full-covariance state outweighs a small mean difference.

Users pass raw data: the estimator standardises every channel (pose and wrench scales differ by
orders of magnitude) and initialises by k-means++ on short windows; the fitted attributes are
mapped back to raw units (and the scaler is kept in `scaler_mean_` / `scaler_scale_`).
"""

from __future__ import annotations

import logging
import math
import warnings

import numpy as np
from scipy.optimize import minimize
from scipy.special import digamma, expit, gammaln

from revertive._validation import check_random_state, check_scalar
from revertive.exceptions import ImpossibleSequenceError, ParameterError, ValidationError
from revertive.models import _kernels
from revertive.models._emissions import DiagNormalGammaFamily, MNIWFamily
from revertive.models._scaling import (
    autoregressive_to_raw,
    fit_scaler,
    gaussian_to_raw,
    standardise,
    variance_floor,
)
from revertive.models.base import MODELS, BaseHMM, check_log_z, state_last

logger = logging.getLogger(__name__)

_OBSERVATIONS = ("gaussian", "diagonal", "autoregressive")
_MOVES = ("birth", "merge", "delete")


# ------------------------------------------------------------------------ allocation bound
def _beta_from_v(v: np.ndarray) -> np.ndarray:
    log_u = -np.logaddexp(0.0, -v)
    log_1mu = -np.logaddexp(0.0, v)
    cum = np.concatenate([[0.0], np.cumsum(log_1mu)])
    return np.exp(np.concatenate([log_u + cum[:-1], [cum[-1]]]))


def _v_from_beta(beta: np.ndarray) -> np.ndarray:
    tail = np.cumsum(beta[::-1])[::-1]  # tail[k] = sum_{l >= k} beta_l
    u = beta[:-1] / np.maximum(tail[:-1], 1e-300)
    u = np.clip(u, 1e-10, 1 - 1e-10)
    return np.log(u) - np.log1p(-u)


def _alloc_bound(v, alpha, kappa, gamma, start, trans):
    """Collapsed allocation bound and its gradient in v = logit(u).

    sum over the start row and each transition row of log B(theta) - log B(a), with
    a = alpha beta (+ kappa on the diagonal) and theta = a + counts, plus log p(u).
    """
    K = v.shape[0]
    u = expit(v)
    beta = _beta_from_v(v)
    A = alpha * beta
    a = np.tile(A, (K, 1))
    a[np.arange(K), np.arange(K)] += kappa
    th = a.copy()
    th[:, :K] += trans
    th_s = A.copy()
    th_s[:K] += start
    value = (np.sum(gammaln(a.sum(1)) - gammaln(a).sum(1) + gammaln(th).sum(1)
                    - gammaln(th.sum(1)))
             + gammaln(A.sum()) - gammaln(A).sum() + gammaln(th_s).sum() - gammaln(th_s.sum()))
    log_1mu = -np.logaddexp(0.0, v)
    value += K * math.log(gamma) + (gamma - 1.0) * np.sum(log_1mu)
    g_beta = alpha * ((digamma(th) - digamma(a)).sum(0) + digamma(th_s) - digamma(A))
    gb = g_beta * beta
    tail = np.cumsum(gb[::-1])[::-1]  # tail[m] = sum_{k >= m} gb_k
    after = tail[1:]  # sum_{k > m}
    grad = gb[:K] * (1.0 - u) - after * u - (gamma - 1.0) * u
    return float(value), grad


def _empirical_prior_cov(Z: list[np.ndarray], order: int, window: int = 10) -> np.ndarray:
    """Empirical-Bayes prior covariance (standardised units) of one state's emission noise.

    Gaussian emissions: the pooled covariance within short windows (a state rarely changes within
    10 samples, so this estimates a typical within-state covariance without knowing the states).
    Autoregressive emissions: the residual covariance of one least-squares VAR(r) fit to all data.
    A small ridge and a floor of 1e-4 on the variances keep it positive definite.
    """
    D = Z[0].shape[1]
    if order == 0:
        scatter = np.zeros((D, D))
        n = 0
        for z in Z:
            T = (z.shape[0] // window) * window
            if T < window:
                continue
            w = z[:T].reshape(-1, window, D)
            c = w - w.mean(axis=1, keepdims=True)
            scatter += np.einsum("nti,ntj->ij", c, c)
            n += c.shape[0] * (window - 1)
        if n == 0:
            return np.eye(D)
        cov = scatter / n
    else:
        rows = [np.concatenate([np.ones((z.shape[0] - order, 1))]
                               + [z[order - 1 - lag : z.shape[0] - 1 - lag] for lag in range(order)]
                               + [z[order:]], axis=1) for z in Z]
        psi = np.concatenate(rows)
        P = 1 + order * D
        coef, *_ = np.linalg.lstsq(psi[:, :P], psi[:, P:], rcond=None)
        resid = psi[:, P:] - psi[:, :P] @ coef
        cov = resid.T @ resid / max(1, resid.shape[0] - P)
    cov = cov + (1e-3 * np.trace(cov) / D + 1e-6) * np.eye(D)
    # a channel constant within windows (or everywhere) must not get a degenerate prior
    idx = np.arange(D)
    cov[idx, idx] = np.maximum(cov[idx, idx], 1e-4)
    return cov


def _default_nu0(D: int, empirical: bool) -> float:
    """Wishart degrees of freedom when `nu0` is None: 4 D with the empirical-Bayes prior, else D + 2.

    The empirical prior covariance is estimated from all data, so it deserves more weight than a
    guess; a weak one (D + 2) makes every extra full-covariance state pay an Occam penalty that
    merges overlapping states (measured in docs/introspection.md).
    """
    return 4.0 * D if empirical else D + 2.0


class _Globals:
    """Global variational factors and the kernel parameters derived from them."""

    def __init__(self, model: _VB, post_main, post_init, beta: np.ndarray, alloc_value: float):
        self.post_main = post_main
        self.post_init = post_init
        self.beta = beta
        self.alloc_value = alloc_value
        self.K = beta.shape[0] - 1
        W, U, self.logc = model.main.expected_kernel_params(post_main)
        self.W, self.U = state_last(W), state_last(U)
        if post_init is not None:
            W0, U0, self.logc0 = model.init.expected_kernel_params(post_init)
            self.W0, self.U0 = state_last(W0), state_last(U0)
        else:
            self.W0, self.U0, self.logc0 = self.W, self.U, self.logc


class _Cache:
    """Sufficient statistics of one batch (or of all data when summed)."""

    __slots__ = ("S_main", "S_init", "start", "trans", "entropy")

    def __init__(self, S_main, S_init, start, trans, entropy):
        self.S_main = S_main
        self.S_init = S_init
        self.start = start
        self.trans = trans
        self.entropy = entropy

    @staticmethod
    def total(caches: list[_Cache]) -> _Cache:
        out = _Cache(
            sum(c.S_main for c in caches),
            None if caches[0].S_init is None else sum(c.S_init for c in caches),
            sum(c.start for c in caches),
            sum(c.trans for c in caches),
            float(sum(c.entropy for c in caches)),
        )
        return out


class _VB:
    """Working state of one fit (standardised data, features, families, hyperparameters)."""

    def __init__(self, est: StickyHDPHMM, Z: list[np.ndarray], rng: np.random.Generator,
                 min_covar: np.ndarray):
        self.est = est
        self.rng = rng
        self.Z = Z
        self.D = Z[0].shape[1]
        self.r = est.ar_order if est.observation == "autoregressive" else 0
        D, r = self.D, self.r
        auto = isinstance(est.prior_cov, str) and est.prior_cov == "auto"
        nu0 = _default_nu0(D, auto) if est.nu0 is None else float(est.nu0)
        nu0_init = D + 2.0 if est.nu0 is None else float(est.nu0)
        prior_cov = _empirical_prior_cov(Z, r) if auto else est.prior_cov
        if auto:  # the floor bounds the prior's share of each posterior covariance too
            idx = np.arange(D)
            prior_cov[idx, idx] = np.maximum(prior_cov[idx, idx], min_covar)
        self.prior_cov = prior_cov
        if est.observation == "diagonal":
            self.main = DiagNormalGammaFamily(
                D, kappa0=est.kappa0, prior_cov=prior_cov, min_covar=min_covar
            )
        else:
            self.main = MNIWFamily(
                D, r, kappa0=est.kappa0, ar_precision=est.ar_precision, nu0=nu0,
                prior_cov=prior_cov, min_covar=min_covar,
            )
        self.init = None
        if r > 0:
            self.init = MNIWFamily(
                D, 0, kappa0=est.kappa0, ar_precision=1.0, nu0=nu0_init, prior_cov=1.0,
                min_covar=min_covar,
            )
        # features: psi_main rows are [phi_t, z_t] for t >= r; psi_init rows [1, z_t] for t < r
        self.psi_main, self.psi_init = [], []
        for z in Z:
            T = z.shape[0]
            cols = [np.ones((T - r, 1))]
            cols += [z[r - 1 - lag : T - 1 - lag] for lag in range(r)]
            cols.append(z[r:])
            self.psi_main.append(np.ascontiguousarray(np.concatenate(cols, axis=1)))
            self.psi_init.append(np.concatenate([np.ones((r, 1)), z[:r]], axis=1))
        n_batches = min(est.n_batches, len(Z))
        self.batches = [list(range(b, len(Z), n_batches)) for b in range(n_batches)]
        self.n_total = sum(z.shape[0] for z in Z)
        self.labels: list[np.ndarray] = [np.zeros(z.shape[0], dtype=np.int64) for z in Z]
        self.n_passes = 0  # full local steps spent on move proposals (diagnostics)

    # -------------------------------------------------------------- statistics from assignments
    def cache_from_resp(self, seq_ids, resps, xis=None, entropy=0.0) -> _Cache:
        K = resps[0].shape[1]
        S_main = self.main.zero_stats(K)
        S_init = None if self.init is None else self.init.zero_stats(K)
        start = np.zeros(K)
        trans = np.zeros((K, K))
        for n, i in enumerate(seq_ids):
            R = resps[n]
            S_main += self.main.stats(self.psi_main[i], R[self.r :])
            if self.init is not None:
                S_init += self.init.stats(self.psi_init[i], R[: self.r])
            start += R[0]
            trans += R[:-1].T @ R[1:] if xis is None else xis[n]
        return _Cache(S_main, S_init, start, trans, entropy)

    # -------------------------------------------------------------- global step
    def global_step(self, total: _Cache, beta: np.ndarray, optimise: bool = True) -> _Globals:
        est = self.est
        post_main = self.main.posterior(total.S_main)
        post_init = None if self.init is None else self.init.posterior(total.S_init)
        v0 = _v_from_beta(beta)
        args = (est.alpha, est.kappa, est.gamma, total.start, total.trans)
        f0, _ = _alloc_bound(v0, *args)
        v_best, f_best = v0, f0
        if optimise:
            res = minimize(
                lambda v: tuple(-x for x in _alloc_bound(v, *args)), v0, jac=True,
                method="L-BFGS-B", bounds=[(-25.0, 25.0)] * v0.shape[0],
                options={"maxiter": 50},
            )
            if np.isfinite(res.fun) and -res.fun > f0:
                v_best, f_best = res.x, -float(res.fun)
        return _Globals(self, post_main, post_init, _beta_from_v(v_best), f_best)

    def elog_pi(self, g: _Globals, total: _Cache) -> tuple[np.ndarray, np.ndarray]:
        est = self.est
        K = g.K
        A = est.alpha * g.beta
        th = np.tile(A, (K, 1))
        th[np.arange(K), np.arange(K)] += est.kappa
        th[:, :K] += total.trans
        th_s = A.copy()
        th_s[:K] += total.start
        elog_trans = digamma(th[:, :K]) - digamma(th.sum(1))[:, None]
        elog_start = digamma(th_s[:K]) - digamma(th_s.sum())
        return elog_start, elog_trans

    def bound(self, total: _Cache, g: _Globals) -> float:
        value = self.main.elbo(g.post_main) + g.alloc_value + total.entropy
        if self.init is not None:
            value += self.init.elbo(g.post_init)
        return float(value)

    # -------------------------------------------------------------- local step
    def frame(self, i: int, g: _Globals) -> np.ndarray:
        z = self.Z[i]
        f = _kernels._frame_loglik(z, self.r, g.K, g.W, g.U, g.logc, g.W0, g.U0, g.logc0)
        f[self.r :] += self.main.phi_penalty(g.post_main, self.psi_main[i][:, : self.main.P])
        if self.init is not None:
            f[: self.r] += self.init.phi_penalty(g.post_init, self.psi_init[i][:, :1])
        return f

    def local_step(self, seq_ids, g: _Globals, elog: tuple[np.ndarray, np.ndarray]) -> _Cache:
        elog_start, elog_trans = elog
        start_w, trans_w = np.exp(elog_start), np.exp(elog_trans)
        resps, xis = [], []
        entropy = 0.0
        for i in seq_ids:
            f = self.frame(i, g)
            log_z, resp, xi = _kernels._forward_backward(start_w, trans_w, f)
            check_log_z(log_z, f"training sequence {i} ({len(f)} samples)",
                        "the current variational parameters")
            # H[q(z)] = log Z - E_q[log of the unnormalised chain weights]
            entropy += log_z - (resp[0] @ elog_start + np.sum(xi * elog_trans)
                                + np.einsum("tk,tk->", resp, f))
            resps.append(resp)
            xis.append(xi)
            self.labels[i] = np.argmax(resp, axis=1)
        return self.cache_from_resp(seq_ids, resps, xis, entropy)

    def full_pass(self, g: _Globals, total: _Cache) -> list[_Cache]:
        self.n_passes += 1
        elog = self.elog_pi(g, total)
        return [self.local_step(b, g, elog) for b in self.batches]


@MODELS.register("shdp")
class StickyHDPHMM(BaseHMM):
    """Sticky HDP-HMM with Gaussian or autoregressive emissions (memoized VB with moves).

    Parameters
    ----------
    observation : {"gaussian", "diagonal", "autoregressive"}
        Emission family: full-covariance Gaussian (Normal-Wishart prior), diagonal Gaussian
        (Normal-Gamma) or vector autoregressive of order `ar_order` (matrix-normal inverse-Wishart).
    n_max_states : int
        Truncation level: the largest number of states the model may use.
    ar_order : int
        Order r of the autoregressive emissions (ignored otherwise).
    alpha, gamma, kappa : float
        Transition concentration, top-level GEM concentration and stickiness.
    kappa0, prior_cov, nu0, ar_precision : float
        Emission prior (standardised units): mean/intercept precision; prior expected covariance,
        `prior_cov * I` or "auto" (empirical Bayes: the pooled within-window covariance, or for
        autoregressive emissions the residual covariance of one VAR fit to all data); Wishart
        degrees of freedom (None: 4 D with the empirical-Bayes prior, D + 2 with a fixed one);
        AR-coefficient precision.
    min_covar : float
        Covariance floor (standardised units), built into the bound as a jitter.
    noise_floor : None, float or sequence of D floats
        Smallest standard deviation of any emission, in raw units (one for all channels or one
        per channel): the sensors' resolution. Raises `min_covar` per channel to
        ``(noise_floor / scale) ** 2`` where that is larger (see `revertive.models._scaling`).
    n_init_states : int or None
        States of the k-means initialisation (None: `n_max_states`).
    n_laps, n_batches, tol : int, int, float
        Maximum laps, memoized batches, and convergence threshold on the bound per sample.
    moves : tuple of {"birth", "merge", "delete"}
    random_state : None, int or numpy Generator

    Attributes
    ----------
    n_states_, n_features_ : int
    startprob_ (K,), transmat_ (K, K) : posterior means of the start and transition weights.
    means_ (K, D), covars_ (K, D, D) : Gaussian emissions (raw units), or for autoregressive
        models ar_intercepts_ (K, D), ar_coefs_ (K, D, r D), covars_ (noise), init_means_,
        init_covars_ (the first r samples).
    elbo_history_ : (n_laps_,) the bound after each lap (never decreasing).
    state_weights_ (K,) : expected number of samples per state.
    scaler_mean_, scaler_scale_ (D,) : the standardisation applied during fitting.
    move_counts_ : dict, accepted moves by kind.
    """

    _fitted_attributes = (
        "n_states_", "n_features_", "startprob_", "transmat_", "means_", "covars_",
        "ar_intercepts_", "ar_coefs_", "init_means_", "init_covars_", "elbo_history_",
        "state_weights_", "scaler_mean_", "scaler_scale_", "beta_", "n_laps_", "move_counts_",
        "converged_", "n_move_passes_",
    )

    def __init__(
        self,
        observation: str = "gaussian",
        n_max_states: int = 20,
        ar_order: int = 1,
        alpha: float = 1.0,
        gamma: float = 1.0,
        kappa: float = 10.0,
        kappa0: float = 1e-2,
        prior_cov: float | str = "auto",
        nu0: float | None = None,
        ar_precision: float = 1.0,
        min_covar: float = 1e-4,
        noise_floor: float | tuple[float, ...] | None = None,
        n_init_states: int | None = None,
        n_laps: int = 100,
        n_batches: int = 1,
        tol: float = 1e-5,
        moves: tuple[str, ...] = ("birth", "merge", "delete"),
        random_state: None | int | np.random.Generator = None,
    ):
        self.observation = observation
        self.n_max_states = n_max_states
        self.ar_order = ar_order
        self.alpha = alpha
        self.gamma = gamma
        self.kappa = kappa
        self.kappa0 = kappa0
        self.prior_cov = prior_cov
        self.nu0 = nu0
        self.ar_precision = ar_precision
        self.min_covar = min_covar
        self.noise_floor = noise_floor
        self.n_init_states = n_init_states
        self.n_laps = n_laps
        self.n_batches = n_batches
        self.tol = tol
        self.moves = moves
        self.random_state = random_state

    # ---------------------------------------------------------------- checks
    def _order(self) -> int:
        return self.ar_order if self.observation == "autoregressive" else 0

    def _min_length(self) -> int:
        if self.observation == "autoregressive" and isinstance(self.ar_order, int):
            return self.ar_order + 1
        return 1

    def _check_params(self, D: int) -> None:
        if self.observation not in _OBSERVATIONS:
            raise ParameterError(
                f"observation must be one of {_OBSERVATIONS}, got {self.observation!r}"
            )
        check_scalar(self.n_max_states, "n_max_states", kind=int, min_val=1)
        check_scalar(self.ar_order, "ar_order", kind=int, min_val=1)
        for name in ("alpha", "gamma", "kappa0", "ar_precision"):
            check_scalar(getattr(self, name), name, min_val=0.0, include_min=False)
        if self.prior_cov != "auto":
            check_scalar(self.prior_cov, "prior_cov", min_val=0.0, include_min=False)
        check_scalar(self.kappa, "kappa", min_val=0.0)
        check_scalar(self.min_covar, "min_covar", min_val=0.0)
        if self.nu0 is not None:
            check_scalar(self.nu0, "nu0", min_val=D + 1.0, include_min=False)
        if self.n_init_states is not None:
            check_scalar(self.n_init_states, "n_init_states", kind=int, min_val=1,
                         max_val=self.n_max_states)
        check_scalar(self.n_laps, "n_laps", kind=int, min_val=1)
        check_scalar(self.n_batches, "n_batches", kind=int, min_val=1)
        check_scalar(self.tol, "tol", min_val=0.0)
        moves = tuple(self.moves)
        bad = [m for m in moves if m not in _MOVES]
        if bad:
            raise ParameterError(f"unknown moves {bad}; expected a subset of {_MOVES}")

    # ---------------------------------------------------------------- fitting
    def _fit(self, seqs: list[np.ndarray]) -> None:
        D = seqs[0].shape[1]
        self._check_params(D)
        rng = check_random_state(self.random_state)
        r = self._order()
        for i, s in enumerate(seqs):
            if s.shape[0] <= r:
                raise ValidationError(
                    f"sequence {i} has shape {s.shape}: an autoregressive model of order {r} "
                    f"needs at least {r + 1} samples"
                )
        # fit in standardised units; `_set_fitted` maps the parameters back (see `_scaling`)
        mean, scale = fit_scaler(seqs)
        Z = standardise(seqs, mean, scale)
        floor = variance_floor(self.min_covar, self.noise_floor, scale)
        vb = _VB(self, Z, rng, floor)
        total, g, history, counts, converged = self._run(vb)
        self._set_fitted(vb, total, g, mean, scale, history, counts, converged)

    def _init_labels(self, vb: _VB, K: int) -> list[np.ndarray]:
        """k-means++ on short windows: window means (and lag-1 products for AR emissions)."""
        from sklearn.cluster import KMeans
        from sklearn.exceptions import ConvergenceWarning

        feats, owners = [], []
        for i, z in enumerate(vb.Z):
            T = z.shape[0]
            w = int(max(2, min(10, T // 4)))
            n_win = max(1, T // w)
            for n in range(n_win):
                lo, hi = n * w, T if n == n_win - 1 else (n + 1) * w
                seg = z[lo:hi]
                f = [seg.mean(0)]
                if vb.r > 0 and seg.shape[0] > 1:
                    c = seg - seg.mean(0)
                    f.append((c[1:] * c[:-1]).mean(0) / np.maximum(c.var(0), 1e-6))
                elif vb.r > 0:
                    f.append(np.zeros(vb.D))
                feats.append(np.concatenate(f))
                owners.append((i, lo, hi))
        F = np.asarray(feats)
        K = min(K, F.shape[0])
        km = KMeans(n_clusters=K, n_init=1, random_state=int(vb.rng.integers(2**31 - 1)))
        with warnings.catch_warnings():
            # fewer distinct windows than clusters (repeated samples): the empty states are deleted
            warnings.simplefilter("ignore", ConvergenceWarning)
            win_labels = km.fit_predict(F)
        # order states by size: the GEM prior expects the largest first
        sizes = np.bincount(win_labels, minlength=K)
        rank = np.empty(K, dtype=np.int64)
        rank[np.argsort(-sizes, kind="stable")] = np.arange(K)
        labels = [np.zeros(z.shape[0], dtype=np.int64) for z in vb.Z]
        for (i, lo, hi), lab in zip(owners, win_labels, strict=True):
            labels[i][lo:hi] = rank[lab]
        return labels

    def _caches_from_labels(self, vb: _VB, labels: list[np.ndarray], K: int) -> list[_Cache]:
        caches = []
        for b in vb.batches:
            resps = [np.eye(K)[labels[i]] for i in b]
            caches.append(vb.cache_from_resp(b, resps))
        return caches

    def _run(self, vb: _VB):
        K0 = self.n_init_states or self.n_max_states
        K0 = int(min(K0, max(1, vb.n_total // max(2 * vb.D, 10))))
        labels = self._init_labels(vb, K0)
        K = int(max(lab.max() for lab in labels) + 1)
        caches = self._caches_from_labels(vb, labels, K)
        total = _Cache.total(caches)
        sizes = vb.main.counts(total.S_main) + 1.0
        beta = np.concatenate([0.99 * sizes / sizes.sum(), [0.01]])
        g = vb.global_step(total, beta)
        history: list[float] = []
        counts = {m: 0 for m in _MOVES}
        converged = False
        stale = 0
        for lap in range(self.n_laps):
            for b_idx, b in enumerate(vb.batches):
                caches[b_idx] = vb.local_step(b, g, vb.elog_pi(g, total))
                total = _Cache.total(caches)
                g = vb.global_step(total, g.beta)
            elbo = vb.bound(total, g)
            accepted = 0
            caches, total, g, elbo, accepted = self._moves(vb, caches, total, g, elbo, lap, counts)
            if history and elbo < history[-1] - 1e-9 * abs(elbo):  # beyond round-off
                logger.warning("bound decreased by %.3g at lap %d", history[-1] - elbo, lap)
            gain = (elbo - history[-1]) / vb.n_total if history else np.inf
            history.append(elbo)
            stale = stale + 1 if (gain < self.tol and accepted == 0) else 0
            if stale >= 2:
                converged = True
                break
        return total, g, history, counts, converged

    # ---------------------------------------------------------------- moves
    def _evaluate_proposal(self, vb: _VB, total: _Cache, beta: np.ndarray, n_passes: int = 1):
        """`_evaluate`, with a bound of -inf (so the move is rejected) for a proposal under which
        some sequence has no probability left or a NaN likelihood (a degenerate proposed state;
        the same in the accepted model is an error)."""
        try:
            return self._evaluate(vb, total, beta, n_passes)
        except (ImpossibleSequenceError, FloatingPointError):
            return None, None, None, -np.inf

    def _evaluate(self, vb: _VB, total: _Cache, beta: np.ndarray, n_passes: int = 1):
        """Exact bound of a proposal: global step, full local step(s), global step."""
        g = vb.global_step(total, beta)
        caches = None
        for _ in range(n_passes):
            caches = vb.full_pass(g, total)
            total = _Cache.total(caches)
            g = vb.global_step(total, g.beta)
        return caches, total, g, vb.bound(total, g)

    def _moves(self, vb: _VB, caches, total, g, elbo, lap, counts):
        """Birth, merge and delete proposals of one lap, each kept only if it raises the ELBO
        (one function: every proposal shares and updates the same accepted state via `attempt`)."""
        moves = tuple(self.moves)
        accepted = 0
        labels_backup = [lab.copy() for lab in vb.labels]

        def attempt(cand_total, cand_beta, kind, n_passes=1):
            nonlocal caches, total, g, elbo, accepted, labels_backup
            c_caches, c_total, c_g, c_elbo = self._evaluate_proposal(vb, cand_total, cand_beta,
                                                                     n_passes)
            if c_elbo > elbo + 1e-9 * abs(elbo):
                caches, total, g, elbo = c_caches, c_total, c_g, c_elbo
                labels_backup = [lab.copy() for lab in vb.labels]
                counts[kind] += 1
                accepted += 1
                return True
            vb.labels = [lab.copy() for lab in labels_backup]
            return False

        if "delete" in moves and g.K > 1:
            # numerically empty states change the bound by ~0 (Dirichlet aggregation): drop them
            # together in one proposal, then try the small ones one at a time, smallest first
            n_k = vb.main.counts(total.S_main)
            empty = np.flatnonzero(n_k < 1e-3)
            if 0 < empty.size < g.K:
                cand = _delete_states(total, g.beta, empty)
                c_caches, c_total, c_g, c_elbo = self._evaluate_proposal(vb, *cand)
                if c_elbo >= elbo:
                    caches, total, g, elbo = c_caches, c_total, c_g, c_elbo
                    labels_backup = [lab.copy() for lab in vb.labels]
                    counts["delete"] += int(empty.size)
                    accepted += 1
                else:
                    vb.labels = [lab.copy() for lab in labels_backup]
            for _ in range(3):
                n_k = vb.main.counts(total.S_main)
                k = int(np.argmin(n_k))
                if g.K <= 1 or n_k[k] >= max(1.0, 0.02 * vb.n_total / g.K):
                    break
                if not attempt(*_delete_states(total, g.beta, [k]), "delete"):
                    break
        if "merge" in moves and g.K > 1 and lap >= 2:
            rejected = 0
            tried: set[tuple[int, int]] = set()
            while g.K > 1 and rejected < 2:
                gain = vb.main.merge_gain(total.S_main)
                # heuristic pruning (saves a full pass per hopeless pair): skip pairs whose data-term
                # loss is far beyond what the allocation terms recover in practice (~K log N nats)
                n_k = vb.main.counts(total.S_main)
                floor = -(10.0 * g.K + 0.01 * (n_k[:, None] + n_k[None, :]))
                gain = np.where(gain > floor, gain, -np.inf)
                order = np.argsort(gain, axis=None)[::-1]
                pair = None
                for flat in order:
                    j, k = np.unravel_index(flat, gain.shape)
                    if not np.isfinite(gain[j, k]):
                        break
                    if (int(j), int(k)) not in tried:
                        pair = (int(j), int(k))
                        break
                if pair is None:
                    break
                tried.add(pair)
                if attempt(*_merge_states(total, g.beta, *pair), "merge"):
                    tried.clear()
                    rejected = 0
                else:
                    rejected += 1
        if "birth" in moves and g.K < self.n_max_states and lap >= 1:
            # one proposal per lap, alternating between the two largest states
            n_k = vb.main.counts(total.S_main)
            k = int(np.argsort(-n_k)[min(lap % 2, g.K - 1)])
            proposal = self._birth_proposal(vb, total, g, k)
            if proposal is not None:
                attempt(*proposal, "birth", n_passes=2)
        return caches, total, g, elbo, accepted

    def _birth_proposal(self, vb: _VB, total: _Cache, g: _Globals, k: int):
        """Split state k in two by 2-means on features of its contiguous runs."""
        runs = []
        for i, lab in enumerate(vb.labels):
            mask = np.concatenate([[0], (lab == k).astype(np.int8), [0]])
            edges = np.flatnonzero(np.diff(mask))
            for lo, hi in zip(edges[::2], edges[1::2], strict=True):
                if hi - lo >= 2:
                    runs.append((i, lo, hi))
        if len(runs) < 2:
            return None
        feats = []
        for i, lo, hi in runs:
            seg = vb.Z[i][lo:hi]
            f = [seg.mean(0)]
            if vb.r > 0:
                c = seg - seg.mean(0)
                f.append((c[1:] * c[:-1]).mean(0) / np.maximum(c.var(0), 1e-6))
            feats.append(np.concatenate(f))
        split = _two_means(np.asarray(feats), vb.rng)
        if split is None:
            return None
        K = g.K
        labels = [lab.copy() for lab in vb.labels]
        for (i, lo, hi), s in zip(runs, split, strict=True):
            if s == 1:
                labels[i][lo:hi] = K
        caches = []
        for b in vb.batches:
            resps = [np.eye(K + 1)[labels[i]] for i in b]
            caches.append(vb.cache_from_resp(b, resps))
        cand = _Cache.total(caches)
        beta = np.concatenate([g.beta[:K], [0.5 * g.beta[k]], [g.beta[K]]])
        beta[k] *= 0.5
        return cand, beta

    # ---------------------------------------------------------------- results
    def _set_fitted(self, vb: _VB, total: _Cache, g: _Globals, mean, scale, history, counts,
                    converged) -> None:
        est = self
        K, D, r = g.K, vb.D, vb.r
        A = est.alpha * g.beta
        th = np.tile(A, (K, 1))
        th[np.arange(K), np.arange(K)] += est.kappa
        th[:, :K] += total.trans
        th = th[:, :K]
        th_s = A[:K] + total.start
        self.n_states_ = int(K)
        self.n_features_ = int(D)
        self.startprob_ = th_s / th_s.sum()
        self.transmat_ = th / th.sum(axis=1, keepdims=True)
        W, cov = vb.main.point_estimates(g.post_main)
        if r == 0:
            self.means_, self.covars_ = gaussian_to_raw(W[:, :, 0], cov, mean, scale)
        else:
            self.ar_intercepts_, self.ar_coefs_, self.covars_ = autoregressive_to_raw(
                W, cov, mean, scale, r
            )
            W0, cov0 = vb.init.point_estimates(g.post_init)
            self.init_means_, self.init_covars_ = gaussian_to_raw(W0[:, :, 0], cov0, mean, scale)
        self.elbo_history_ = np.asarray(history)
        self.state_weights_ = vb.main.counts(total.S_main) + (
            0.0 if total.S_init is None else vb.init.counts(total.S_init)
        )
        self.scaler_mean_ = mean
        self.scaler_scale_ = scale
        self.beta_ = g.beta
        self.n_laps_ = len(history)
        self.move_counts_ = dict(counts)
        self.n_move_passes_ = int(vb.n_passes)
        self.converged_ = bool(converged)


def _two_means(F: np.ndarray, rng: np.random.Generator, n_iter: int = 20):
    """Labels (0/1) of a 2-means clustering of the rows of F (k-means++ seeding), None if trivial.

    A few rows only (the runs of one state): plain Lloyd iterations beat sklearn's overhead.
    """
    n = F.shape[0]
    F = (F - F.mean(0)) / np.maximum(F.std(0), 1e-12)
    first = F[rng.integers(n)]
    d2 = np.sum((F - first) ** 2, axis=1)
    if d2.sum() <= 0.0:
        return None
    centres = np.stack([first, F[rng.choice(n, p=d2 / d2.sum())]])
    labels = np.zeros(n, dtype=np.int64)
    for _ in range(n_iter):
        dist = ((F[:, None, :] - centres[None]) ** 2).sum(axis=2)
        new = np.argmin(dist, axis=1)
        if new.min() == new.max():
            return None
        if np.array_equal(new, labels):
            break
        labels = new
        centres = np.stack([F[labels == c].mean(0) for c in (0, 1)])
    return labels


def _merge_states(total: _Cache, beta: np.ndarray, j: int, k: int):
    """Proposal: state k's statistics added to state j's, k removed."""
    keep = [i for i in range(total.start.shape[0]) if i != k]

    def fold(a, axis):
        a = a.copy()
        idx = [slice(None)] * a.ndim
        src, dst = list(idx), list(idx)
        src[axis], dst[axis] = k, j
        a[tuple(dst)] += a[tuple(src)]
        return np.take(a, keep, axis=axis)

    trans = fold(fold(total.trans, 0), 1)
    cand = _Cache(
        fold(total.S_main, 0), None if total.S_init is None else fold(total.S_init, 0),
        fold(total.start, 0), trans, total.entropy,
    )
    b = beta.copy()
    b[j] += b[k]
    return cand, np.delete(b, k)


def _delete_states(total: _Cache, beta: np.ndarray, states):
    """Proposal: `states` removed (their data is reassigned by the local step)."""
    K = total.start.shape[0]
    drop = set(int(k) for k in states)
    keep = [i for i in range(K) if i not in drop]
    cand = _Cache(
        total.S_main[keep], None if total.S_init is None else total.S_init[keep],
        total.start[keep], total.trans[np.ix_(keep, keep)], total.entropy,
    )
    b = np.concatenate([beta[keep], [beta[-1] + beta[sorted(drop)].sum()]])
    return cand, b
