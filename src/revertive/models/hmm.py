"""`GaussianHMM`: the paper's baseline, fitted by hmmlearn (EM), scored by revertive's kernels.

Real robot data breaks a plain hmmlearn fit: pose and wrench channels differ in scale by orders of
magnitude and quaternion components are nearly constant, so covariances become singular (hmmlearn
floors them only at initialisation) and states that lose all their weight get 0/0 parameters. The
estimator therefore fits in standardised units (`revertive.models._scaling`, shared with
`StickyHDPHMM`; scores stay in raw units), floors every covariance at `min_covar` (standardised
units) after each M-step, keeps the previous parameters of states with no weight, and if a fit still
yields a non positive definite or non-finite model, retries with a new k-means initialisation drawn
from the same generator (deterministic under a seed).
"""

from __future__ import annotations

import functools
import logging
import warnings

import numpy as np

from revertive._validation import check_random_state, check_scalar
from revertive.exceptions import ParameterError, ValidationError
from revertive.models._scaling import (
    fit_scaler,
    gaussian_to_raw,
    standardise,
    variance_floor,
)
from revertive.models.base import BaseHMM, precision_cholesky, register_model

logger = logging.getLogger(__name__)

_COVARIANCE_TYPES = ("full", "diag", "spherical", "tied")

#: states whose expected sample count falls below this keep their previous emission parameters
#: (hmmlearn would divide ~0 by ~0)
_EMPTY_STATE_WEIGHT = 1e-3

#: initial self-transition weight (plus its share of the uniform rest): states last ~10 samples
_INIT_SELF_TRANSITION = 0.9


@functools.cache
def _floored_hmmlearn_class():
    """hmmlearn's GaussianHMM with a covariance floor in every M-step (imported lazily)."""
    from hmmlearn import hmm

    class _FlooredGaussianHMM(hmm.GaussianHMM):
        """`hmmlearn.hmm.GaussianHMM` whose M-step adds `covar_floor` (D,) to the covariance
        diagonals (`min_covar`, raised per channel by the noise floor).

        hmmlearn adds `min_covar` only to the initial covariances; afterwards a state on a
        (near-)constant channel or a few repeated samples gets a singular covariance. States with
        almost no weight keep their previous means and covariances instead of 0/0 estimates.
        """

        def _do_mstep(self, stats):
            means, covars = self.means_.copy(), self._covars_.copy()
            with np.errstate(divide="ignore", invalid="ignore"):
                super()._do_mstep(stats)
            empty = stats["post"] < _EMPTY_STATE_WEIGHT
            self.means_[empty] = means[empty]
            cov = self._covars_
            if self.covariance_type in ("full", "tied"):
                cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))  # round-off asymmetry
                idx = np.arange(self.n_features)
                cov[..., idx, idx] += self.covar_floor
            elif self.covariance_type == "spherical":  # (K,): one variance per state
                cov = np.maximum(cov, 0.0) + self.covar_floor.max()
            else:  # (K, D) variances; round-off can take them below 0
                cov = np.maximum(cov, 0.0) + self.covar_floor
            if self.covariance_type != "tied":
                cov[empty] = covars[empty]  # already floored
            self._covars_ = cov

    return _FlooredGaussianHMM


class _FitFailure(Exception):
    """One EM attempt gave an unusable model (reason in the message)."""


@register_model
class GaussianHMM(BaseHMM):
    """Hidden Markov model with Gaussian emissions and a fixed number of states.

    The data are standardised per channel inside `fit` (the scaler is stored in the model file);
    every fitted attribute and every score is in raw units.

    Parameters
    ----------
    n_states : int
        Number of hidden states K.
    covariance_type : {"full", "diag", "spherical", "tied"}
        Passed to `hmmlearn.hmm.GaussianHMM`; `covars_` is always stored as full (K, D, D).
    n_iter : int
        Maximum EM iterations.
    tol : float
        Convergence threshold on the gain of the training log-likelihood per sample, in nats
        (hmmlearn's threshold on the total is `tol` times the number of samples). 1e-4 stops
        after 10-50 iterations on robot skills and the issue-2 sets; 1e-3 stopped too early on the
        VAR set (held-out -12.39 vs -12.31 nats/sample, 4 seeds).
    min_covar : float
        Floor added to the covariance diagonals after every M-step, in standardised units (a
        fraction of each channel's variance over all training data).
    noise_floor : None, float or sequence of D floats
        Smallest standard deviation of any emission, in raw units (one for all channels or one
        per channel): the sensors' resolution. Raises the floor per channel to
        ``(noise_floor / scale) ** 2`` where that is larger than `min_covar` (a spherical
        covariance takes the largest).
    max_attempts : int
        EM runs, each from a new k-means initialisation, before giving up on a fit whose model is
        not positive definite or not finite.
    random_state : None, int or numpy Generator
        Seeds hmmlearn's k-means initialisations.

    Attributes
    ----------
    n_states_, n_features_ : int
    startprob_ : (K,), transmat_ : (K, K), means_ : (K, D), covars_ : (K, D, D)
    scaler_mean_, scaler_scale_ : (D,)
        The standardisation applied during fitting.
    monitor_converged_ : bool, n_iter_ : int
        Whether EM converged and the iterations it used (in the successful attempt).
    n_attempts_ : int
        EM runs used (1 unless a run failed).
    """

    _fitted_attributes = (
        "n_states_", "n_features_", "startprob_", "transmat_", "means_", "covars_",
        "scaler_mean_", "scaler_scale_", "monitor_converged_", "n_iter_", "n_attempts_",
    )

    def __init__(
        self,
        n_states: int = 5,
        covariance_type: str = "full",
        n_iter: int = 100,
        tol: float = 1e-4,
        min_covar: float = 1e-3,
        noise_floor: float | tuple[float, ...] | None = None,
        max_attempts: int = 3,
        random_state: None | int | np.random.Generator = None,
    ):
        self.n_states = n_states
        self.covariance_type = covariance_type
        self.n_iter = n_iter
        self.tol = tol
        self.min_covar = min_covar
        self.noise_floor = noise_floor
        self.max_attempts = max_attempts
        self.random_state = random_state

    def _check_params(self, n_total: int) -> None:
        check_scalar(self.n_states, "n_states", kind=int, min_val=1)
        check_scalar(self.n_iter, "n_iter", kind=int, min_val=1)
        check_scalar(self.tol, "tol", min_val=0.0)
        check_scalar(self.min_covar, "min_covar", min_val=0.0, include_min=False)
        check_scalar(self.max_attempts, "max_attempts", kind=int, min_val=1)
        if self.covariance_type not in _COVARIANCE_TYPES:
            raise ParameterError(
                f"covariance_type must be one of {_COVARIANCE_TYPES}, got {self.covariance_type!r}"
            )
        if n_total < self.n_states:
            raise ValidationError(
                f"{n_total} samples cannot fit n_states={self.n_states} states"
            )

    def _fit(self, seqs: list[np.ndarray]) -> None:
        lengths = [len(s) for s in seqs]
        n_total = sum(lengths)
        self._check_params(n_total)
        rng = check_random_state(self.random_state)
        mean, scale = fit_scaler(seqs)
        Z = np.concatenate(standardise(seqs, mean, scale))
        floor = variance_floor(self.min_covar, self.noise_floor, scale)
        failures = []
        for attempt in range(self.max_attempts):
            # hmmlearn wants a legacy seed; draw it from our generator so one seed drives everything
            seed = int(rng.integers(2**31 - 1))
            try:
                est = self._run_em(Z, lengths, seed, floor)
                params = self._raw_params(est, mean, scale)
            except (_FitFailure, ValueError, np.linalg.LinAlgError) as exc:
                failures.append(f"attempt {attempt + 1} (seed {seed}): {exc}")
                logger.info("GaussianHMM: EM attempt %d failed: %s", attempt + 1, exc)
                continue
            break
        else:
            raise ValidationError(
                f"GaussianHMM(n_states={self.n_states}, covariance_type={self.covariance_type!r}) "
                f"failed on {len(seqs)} sequences ({n_total} samples, {Z.shape[1]} features) in "
                f"all {self.max_attempts} attempts: " + "; ".join(failures)
                + ". Try a larger min_covar or fewer n_states."
            )
        self.n_features_ = Z.shape[1]
        self.n_states_ = self.n_states
        self.startprob_, self.transmat_, self.means_, self.covars_ = params
        self.scaler_mean_ = mean
        self.scaler_scale_ = scale
        self.monitor_converged_ = bool(est.monitor_.converged)
        self.n_iter_ = int(est.monitor_.iter)
        self.n_attempts_ = attempt + 1

    def _run_em(self, Z: np.ndarray, lengths: list[int], seed: int, floor: np.ndarray):
        from sklearn.exceptions import ConvergenceWarning

        est = _floored_hmmlearn_class()(
            n_components=self.n_states,
            covariance_type=self.covariance_type,
            n_iter=self.n_iter,
            tol=self.tol * Z.shape[0],
            min_covar=self.min_covar,
            random_state=seed,
            init_params="mc",
        )
        est.covar_floor = floor
        # hmmlearn 0.3 draws the initial start and transition rows from Dirichlet(1/K): rows
        # near one-hot, e.g. a transmat that alternates two states, which EM cannot leave (zero
        # entries stay zero). Start instead from uniform start weights and sticky transitions.
        K = self.n_states
        est.startprob_ = np.full(K, 1.0 / K)
        est.transmat_ = _INIT_SELF_TRANSITION * np.eye(K) + (1.0 - _INIT_SELF_TRANSITION) / K
        hmm_logger = logging.getLogger("hmmlearn.base")
        level = hmm_logger.level
        hmm_logger.setLevel(logging.ERROR)  # its "not converging" chatter; we keep monitor_ state
        try:
            with warnings.catch_warnings(), np.errstate(divide="ignore", invalid="ignore"):
                # repeated samples (sample-and-hold channels) can leave fewer distinct k-means
                # centres than states: duplicate states are harmless, EM separates or keeps them
                warnings.simplefilter("ignore", ConvergenceWarning)
                est.fit(Z, lengths)
        finally:
            hmm_logger.setLevel(level)
        return est

    def _raw_params(self, est, mean: np.ndarray, scale: np.ndarray):
        """(startprob, transmat, means, covars) in raw units; `_FitFailure` if unusable."""
        startprob = np.asarray(est.startprob_, dtype=float)
        transmat = np.array(est.transmat_, dtype=float)
        means_z = np.asarray(est.means_, dtype=float)
        covars_z = np.asarray(est.covars_, dtype=float)  # full (K, D, D) for every type
        for name, value in (("startprob_", startprob), ("transmat_", transmat),
                            ("means_", means_z), ("covars_", covars_z)):
            if not np.all(np.isfinite(value)):
                raise _FitFailure(f"EM gave non-finite {name}")
        # states hmmlearn never visits can keep all-zero rows; make them valid self-loops
        bad = ~np.isclose(transmat.sum(axis=1), 1.0)
        if np.any(bad):
            logger.warning("GaussianHMM: %d unused states get self-loop rows", int(bad.sum()))
            transmat[bad] = np.eye(self.n_states)[bad]
        if not np.isclose(startprob.sum(), 1.0):
            raise _FitFailure(f"EM gave startprob_ summing to {startprob.sum():.6g}")
        means, covars = gaussian_to_raw(means_z, covars_z, mean, scale)
        try:
            precision_cholesky(covars, "covars_")  # the check scoring will make
        except ValidationError as exc:
            raise _FitFailure(str(exc)) from None
        return startprob, transmat, means, covars
