"""`GaussianHMM`: the paper's baseline, fitted by hmmlearn (EM), scored by revertive's kernels."""

from __future__ import annotations

import logging

import numpy as np

from revertive._validation import check_random_state, check_scalar
from revertive.exceptions import ValidationError
from revertive.models.base import BaseHMM, register_model

logger = logging.getLogger(__name__)

_COVARIANCE_TYPES = ("full", "diag", "spherical", "tied")


@register_model
class GaussianHMM(BaseHMM):
    """Hidden Markov model with Gaussian emissions and a fixed number of states.

    Parameters
    ----------
    n_states : int
        Number of hidden states K.
    covariance_type : {"full", "diag", "spherical", "tied"}
        Passed to `hmmlearn.hmm.GaussianHMM`; `covars_` is always stored as full (K, D, D).
    n_iter, tol : int, float
        EM iterations and convergence threshold (hmmlearn's).
    min_covar : float
        Floor added to the covariance diagonals by hmmlearn.
    random_state : None, int or numpy Generator
        Seeds hmmlearn's k-means initialisation.

    Attributes
    ----------
    n_states_, n_features_ : int
    startprob_ : (K,), transmat_ : (K, K), means_ : (K, D), covars_ : (K, D, D)
    monitor_converged_ : bool, n_iter_ : int
        Whether EM converged and the iterations it used.
    """

    _fitted_attributes = (
        "n_states_", "n_features_", "startprob_", "transmat_", "means_", "covars_",
        "monitor_converged_", "n_iter_",
    )

    def __init__(
        self,
        n_states: int = 5,
        covariance_type: str = "full",
        n_iter: int = 100,
        tol: float = 1e-2,
        min_covar: float = 1e-3,
        random_state: None | int | np.random.Generator = None,
    ):
        self.n_states = n_states
        self.covariance_type = covariance_type
        self.n_iter = n_iter
        self.tol = tol
        self.min_covar = min_covar
        self.random_state = random_state

    def _fit(self, seqs: list[np.ndarray]) -> None:
        from hmmlearn import hmm

        check_scalar(self.n_states, "n_states", kind=int, min_val=1)
        check_scalar(self.n_iter, "n_iter", kind=int, min_val=1)
        check_scalar(self.tol, "tol", min_val=0.0)
        check_scalar(self.min_covar, "min_covar", min_val=0.0)
        if self.covariance_type not in _COVARIANCE_TYPES:
            raise ValidationError(
                f"covariance_type must be one of {_COVARIANCE_TYPES}, got {self.covariance_type!r}"
            )
        n_total = sum(len(s) for s in seqs)
        if n_total < self.n_states:
            raise ValidationError(
                f"{n_total} samples cannot fit n_states={self.n_states} states"
            )
        rng = check_random_state(self.random_state)
        # hmmlearn wants a legacy seed; draw it from our generator so one seed drives everything
        seed = int(rng.integers(2**31 - 1))
        est = hmm.GaussianHMM(
            n_components=self.n_states,
            covariance_type=self.covariance_type,
            n_iter=self.n_iter,
            tol=self.tol,
            min_covar=self.min_covar,
            random_state=seed,
        )
        X = np.concatenate(seqs)
        lengths = [len(s) for s in seqs]
        hmm_logger = logging.getLogger("hmmlearn.base")
        level = hmm_logger.level
        hmm_logger.setLevel(logging.ERROR)  # its "not converging" chatter; we keep monitor_ state
        try:
            est.fit(X, lengths)
        finally:
            hmm_logger.setLevel(level)
        self.n_features_ = X.shape[1]
        self.n_states_ = self.n_states
        self.startprob_ = np.asarray(est.startprob_, dtype=float)
        self.transmat_ = np.asarray(est.transmat_, dtype=float)
        # states hmmlearn never visits can keep all-zero rows; make them valid self-loops
        bad = ~np.isclose(self.transmat_.sum(axis=1), 1.0)
        if np.any(bad):
            logger.warning("GaussianHMM: %d unused states get self-loop rows", int(bad.sum()))
            self.transmat_[bad] = np.eye(self.n_states)[bad]
        self.means_ = np.asarray(est.means_, dtype=float)
        self.covars_ = np.asarray(est.covars_, dtype=float)  # full (K, D, D) for every type
        self.monitor_converged_ = bool(est.monitor_.converged)
        self.n_iter_ = int(est.monitor_.iter)
