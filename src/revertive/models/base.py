"""The interface shared by every introspection model, and its scoring machinery.

A fitted model is an HMM given by `startprob_` (K,), `transmat_` (K, K) and per-state emissions:

- Gaussian models: `means_` (K, D) and `covars_` (K, D, D) (full matrices, every covariance type);
- autoregressive models of order r: `ar_intercepts_` (K, D), `ar_coefs_` (K, D, r D) (lag-1 block
  first), noise `covars_` (K, D, D), and for the first r samples of a sequence, which have no full
  history, a per-state Gaussian `init_means_` (K, D), `init_covars_` (K, D, D).

Every scoring method (`score`, `score_samples`, `cumulative_log_likelihood`, `decode`, `filter`, the
batched `BatchFilter`) runs through the compiled kernels of `revertive.models._kernels`, one forward
recursion for batch and online use. Model files (`save` / `load_model`) are a single `.npz` of
arrays with a JSON metadata entry, read with ``allow_pickle=False``.
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from collections.abc import Sequence
from typing import Any, ClassVar, NamedTuple

import numpy as np
from scipy import linalg

from revertive._estimator import BaseEstimator, Registry
from revertive._parallel import one_thread
from revertive._persist import atomic_savez, check_header, header
from revertive._validation import check_is_fitted, check_sample, check_sequences
from revertive.exceptions import FileFormatError, ImpossibleSequenceError, ValidationError
from revertive.models import _kernels

FORMAT_NAME = "revertive.model"
FORMAT_VERSION = 1
_META_KEY = "__meta__"

#: The model kinds ("hmm", "shdp"); `load_model` only builds registered classes (files name them
#: by class).
MODELS = Registry("model")


class FilterStep(NamedTuple):
    """Result of one online update: log p(x_t | x_<t), L_t = log p(x_1..x_t), p(z_t | x_1..x_t)."""

    log_lik: float
    cum_log_lik: float
    posterior: np.ndarray


class _ScoringParams(NamedTuple):
    """Kernel form of a fitted model (see `revertive.models._kernels`), arrays state-last."""

    order: int
    n_states: int
    W: np.ndarray  # (D, 1 + r D, K)
    U: np.ndarray  # (D, D, K) upper-triangular precision Cholesky factors
    logc: np.ndarray  # (K,)
    W0: np.ndarray  # (D, 1, K)
    U0: np.ndarray
    logc0: np.ndarray
    startprob: np.ndarray
    transmat: np.ndarray


def state_last(a: np.ndarray) -> np.ndarray:
    """(K, ...) -> (..., K), C-contiguous: the kernels' layout."""
    return np.ascontiguousarray(np.moveaxis(a, 0, -1), dtype=np.float64)


def precision_cholesky(covars: np.ndarray, what: str = "covars_") -> tuple[np.ndarray, np.ndarray]:
    """Per state: upper-triangular U with inv(cov) = U U^T, logc = sum log diag U - D/2 log 2 pi."""
    n_states, n_features, _ = covars.shape
    U = np.empty_like(covars)
    logc = np.empty(n_states)
    eye = np.eye(n_features)
    for k in range(n_states):
        try:
            chol = linalg.cholesky(covars[k], lower=True)
        except linalg.LinAlgError:
            raise ValidationError(
                f"{what}[{k}] is not symmetric positive definite"
            ) from None
        U[k] = linalg.solve_triangular(chol, eye, lower=True).T
        logc[k] = np.sum(np.log(np.diag(U[k]))) - 0.5 * n_features * math.log(2.0 * math.pi)
    return U, logc


def check_log_z(log_z: float, sequence: str, under: str) -> None:
    """Raise for a forward-backward log Z that is NaN (`FloatingPointError`) or -inf
    (`ImpossibleSequenceError`: `sequence` has no probability under `under`)."""
    if np.isnan(log_z):
        raise FloatingPointError(f"{sequence}: NaN log-likelihood under {under}")
    if log_z == -np.inf:
        raise ImpossibleSequenceError(
            f"{sequence} has no probability under {under} (every path through its states has "
            "weight 0, e.g. a sample whose density underflows to 0)")


class BaseHMM(BaseEstimator):
    """Common estimator interface: hmmlearn-style `fit(X, lengths)`, scoring, filtering, files.

    Subclasses implement `_fit(sequences, rng)` setting the fitted attributes, and list them in
    `_fitted_attributes` (saved to and loaded from model files).
    """

    _fitted_attributes: ClassVar[tuple[str, ...]] = ()

    # ---------------------------------------------------------------- fitting
    def _min_length(self) -> int:
        return 1

    def fit(self, X: np.ndarray | Sequence[np.ndarray], lengths: Sequence[int] | None = None):
        """Fit the model to one or several sequences; returns self.

        Parameters
        ----------
        X : array, shape (n_samples, n_features), or list of arrays (n_i, n_features)
        lengths : sequence of int, optional
            Lengths of the sequences concatenated in `X` (hmmlearn convention).
        """
        seqs = check_sequences(X, lengths, min_length=self._min_length())
        for name in self._fitted_attributes:
            if hasattr(self, name):
                delattr(self, name)
        # the fits do many small (D ~ 13) BLAS and OpenMP calls: with several threads on a shared
        # machine each call waits for busy cores, ~10x slower than one thread (measured: hmmlearn
        # EM 2.3 s -> 0.23 s CPU for 20 iterations, K=5, D=13, 2k samples, load 7 on 2 cores)
        with one_thread():
            self._fit(seqs)
        return self

    def _fit(self, seqs: list[np.ndarray]) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    # ---------------------------------------------------------------- checks
    def _check_fitted(self) -> None:
        check_is_fitted(self, "transmat_")

    def _ar_order(self) -> int:
        """Autoregressive order of the fitted emissions (0 for Gaussian models)."""
        coefs = getattr(self, "ar_coefs_", None)
        if coefs is None:
            return 0
        return coefs.shape[2] // coefs.shape[1]

    def _check_X(self, X, lengths=None) -> list[np.ndarray]:
        # any length can be scored: the first r samples of an AR model use init_means_/covars_
        self._check_fitted()
        return check_sequences(X, lengths, n_features=self.n_features_, min_length=1)

    def _scoring_params(self) -> _ScoringParams:
        """Kernel arrays from the fitted attributes (recomputed: attributes may be edited)."""
        self._check_fitted()
        startprob = np.ascontiguousarray(self.startprob_, dtype=np.float64)
        transmat = np.ascontiguousarray(self.transmat_, dtype=np.float64)
        n_states = startprob.shape[0]
        if transmat.shape != (n_states, n_states):
            raise ValidationError(
                f"transmat_ has shape {transmat.shape}, expected ({n_states}, {n_states})"
            )
        row_sums = transmat.sum(axis=1)
        if not np.allclose(row_sums, 1.0, atol=1e-6) or not np.isclose(startprob.sum(), 1.0):
            raise ValidationError(
                f"startprob_ must sum to 1 (got {startprob.sum():.6g}) and transmat_ rows too "
                f"(got {np.array2string(row_sums, precision=6)})"
            )
        order = self._ar_order()
        covars = np.asarray(self.covars_, dtype=np.float64)
        U, logc = precision_cholesky(covars, "covars_")
        if order == 0:
            W = state_last(np.asarray(self.means_, dtype=np.float64)[:, :, None])
            U = state_last(U)
            W0, U0, logc0 = W, U, logc
        else:
            W = state_last(np.concatenate([self.ar_intercepts_[:, :, None], self.ar_coefs_], 2))
            U = state_last(U)
            W0 = state_last(np.asarray(self.init_means_, dtype=np.float64)[:, :, None])
            U0, logc0 = precision_cholesky(np.asarray(self.init_covars_, float), "init_covars_")
            U0 = state_last(U0)
        return _ScoringParams(order, n_states, W, U, logc, W0, U0, logc0, startprob, transmat)

    # ---------------------------------------------------------------- scoring
    def score_samples(self, X, lengths=None) -> np.ndarray:
        """Conditional log-likelihood log p(x_t | x_<t) of every sample, shape (n_samples,).

        Within each sequence the cumulative sum is the L-curve (`cumulative_log_likelihood`).
        """
        seqs = self._check_X(X, lengths)
        p = self._scoring_params()
        out = [
            _kernels._forward_sequence(
                s, p.order, p.n_states, p.W, p.U, p.logc, p.W0, p.U0, p.logc0,
                p.startprob, p.transmat,
            )[0]
            for s in seqs
        ]
        return np.concatenate(out)

    def score(self, X, lengths=None) -> float:
        """Total log-likelihood of all sequences, sum of log p(x_1..x_T) (float)."""
        return float(np.sum(self.score_samples(X, lengths)))

    def cumulative_log_likelihood(self, X: np.ndarray) -> np.ndarray:
        """L_t = log p(x_1..x_t) of ONE sequence `X` (T, D), shape (T,): the paper's L-curve."""
        (seq,) = self._check_X(X)
        p = self._scoring_params()
        ll, _ = _kernels._forward_sequence(
            seq, p.order, p.n_states, p.W, p.U, p.logc, p.W0, p.U0, p.logc0,
            p.startprob, p.transmat,
        )
        return np.cumsum(ll)

    def _frame_loglik(self, seq: np.ndarray, p: _ScoringParams) -> np.ndarray:
        return _kernels._frame_loglik(
            seq, p.order, p.n_states, p.W, p.U, p.logc, p.W0, p.U0, p.logc0
        )

    def decode(self, X, lengths=None) -> tuple[float, np.ndarray]:
        """Viterbi: (log-probability of the best path, states (n_samples,)) over all sequences."""
        seqs = self._check_X(X, lengths)
        p = self._scoring_params()
        with np.errstate(divide="ignore"):
            log_start = np.log(p.startprob)
            log_trans = np.log(p.transmat)
        total = 0.0
        paths = []
        for s in seqs:
            lp, path = _kernels._viterbi(log_start, log_trans, self._frame_loglik(s, p))
            total += lp
            paths.append(path)
        return float(total), np.concatenate(paths)

    def predict(self, X, lengths=None) -> np.ndarray:
        """Most likely state of every sample (Viterbi), shape (n_samples,)."""
        return self.decode(X, lengths)[1]

    def predict_proba(self, X, lengths=None) -> np.ndarray:
        """Smoothed state posteriors p(z_t | x_1..x_T), shape (n_samples, n_states)."""
        seqs = self._check_X(X, lengths)
        p = self._scoring_params()
        out = []
        for i, s in enumerate(seqs):
            log_z, resp, _ = _kernels._forward_backward(p.startprob, p.transmat,
                                                        self._frame_loglik(s, p))
            check_log_z(log_z, f"sequence {i} ({len(s)} samples)", "the model")
            out.append(resp)
        return np.concatenate(out)

    # ---------------------------------------------------------------- online
    def filter(self) -> OnlineFilter:
        """A new online filter (its own state; the model is never mutated)."""
        return OnlineFilter(self)

    # ---------------------------------------------------------------- files
    def to_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """(metadata, arrays): JSON metadata (class, hyperparameters, format) and fitted arrays.

        Used by `save` and by containers (a skill library) that store models their own way.
        """
        self._check_fitted()
        params = {}
        for name, value in self.get_params().items():
            if isinstance(value, np.random.Generator | np.random.SeedSequence):
                value = None  # a generator is not a hyperparameter worth storing
            if isinstance(value, tuple):
                value = list(value)
            params[name] = value
        try:
            json.dumps(params)
        except TypeError as exc:
            raise ValidationError(f"hyperparameters of {type(self).__name__} are not JSON: {exc}") \
                from None
        arrays = {}
        scalars = {}
        for name in self._fitted_attributes:
            value = getattr(self, name, None)
            if value is None:
                continue
            if isinstance(value, np.ndarray):
                arrays[name] = value
            else:
                scalars[name] = value.item() if isinstance(value, np.generic) else value
        meta = {
            **header(FORMAT_NAME, FORMAT_VERSION),
            "class": type(self).__name__,
            "params": params,
            "scalars": scalars,
            "arrays": sorted(arrays),
        }
        return meta, arrays

    @classmethod
    def from_arrays(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> BaseHMM:
        """Inverse of `to_arrays`; raises `FileFormatError` on anything inconsistent."""
        _check_meta(meta)
        if meta["class"] != cls.__name__:
            raise FileFormatError(f"metadata describes a {meta['class']}, not a {cls.__name__}")
        params = dict(meta.get("params", {}))
        unknown = set(params) - set(cls._get_param_names())
        if unknown:
            raise FileFormatError(f"unknown hyperparameters for {cls.__name__}: {sorted(unknown)}")
        for name, value in params.items():
            if isinstance(value, list):
                params[name] = tuple(value)
        model = cls(**params)
        for name in meta.get("arrays", []):
            if name not in arrays:
                raise FileFormatError(f"array {name!r} listed in the metadata is missing")
            if name not in cls._fitted_attributes:
                raise FileFormatError(f"unexpected array {name!r} for {cls.__name__}")
            setattr(model, name, np.asarray(arrays[name]))
        for name, value in meta.get("scalars", {}).items():
            if name not in cls._fitted_attributes:
                raise FileFormatError(f"unexpected attribute {name!r} for {cls.__name__}")
            setattr(model, name, value)
        try:
            model._check_loaded()
        except (ValidationError, AttributeError, IndexError, ValueError, TypeError) as exc:
            raise FileFormatError(f"inconsistent {cls.__name__} parameters: {exc}") from None
        return model

    def _check_loaded(self) -> None:
        """Shapes and values of the fitted attributes (called after loading)."""
        if getattr(self, "transmat_", None) is None:
            raise ValidationError("transmat_ is missing")
        K, D = self.n_states_, self.n_features_
        expect = {"startprob_": (K,), "transmat_": (K, K), "covars_": (K, D, D)}
        if self._ar_order() == 0:
            expect["means_"] = (K, D)
        else:
            r = self._ar_order()
            expect.update(
                {"ar_intercepts_": (K, D), "ar_coefs_": (K, D, r * D), "init_means_": (K, D),
                 "init_covars_": (K, D, D)}
            )
        for name, shape in expect.items():
            value = getattr(self, name, None)
            if value is None:
                raise ValidationError(f"{name} is missing")
            if value.shape != shape:
                raise ValidationError(f"{name} has shape {value.shape}, expected {shape}")
            if not np.all(np.isfinite(value)):
                raise ValidationError(f"{name} has non-finite values")
        # the fitting scaler (models that standardise): informative only, but must be sane
        for name in ("scaler_mean_", "scaler_scale_"):
            value = getattr(self, name, None)
            if value is None:
                continue
            if value.shape != (D,) or not np.all(np.isfinite(value)):
                raise ValidationError(f"{name} must be {D} finite values, got shape {value.shape}")
        scale = getattr(self, "scaler_scale_", None)
        if scale is not None and np.any(scale <= 0):
            raise ValidationError("scaler_scale_ must be positive")
        self._scoring_params()

    def save(self, path: str | os.PathLike) -> None:
        """Write the fitted model to `path` (a single .npz: arrays + JSON metadata, no pickle)."""
        meta, arrays = self.to_arrays()
        payload = dict(arrays)
        payload[_META_KEY] = np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8)
        atomic_savez(path, **payload)


def _check_meta(meta: Any) -> None:
    check_header(meta, "model metadata", FORMAT_NAME, FORMAT_VERSION, "a revertive model")
    if MODELS.class_named(str(meta.get("class"))) is None:
        known = sorted(c.__name__ for c in MODELS.classes().values())
        raise FileFormatError(f"unknown model class {meta.get('class')!r}; known: {known}")


def model_from_arrays(meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> BaseHMM:
    """Build a model of the class named in `meta` (see `BaseHMM.to_arrays`)."""
    _check_meta(meta)
    return MODELS.class_named(meta["class"]).from_arrays(meta, arrays)


def load_model(path: str | os.PathLike) -> BaseHMM:
    """Read a model written by `save`; `FileFormatError` if the file is not a valid model file."""
    try:
        with np.load(path, allow_pickle=False) as data:
            if _META_KEY not in data.files:
                raise FileFormatError(f"{os.fspath(path)}: no {_META_KEY} entry, not a model file")
            raw = data[_META_KEY]
            arrays = {name: data[name] for name in data.files if name != _META_KEY}
    except FileFormatError:
        raise
    except FileNotFoundError:
        raise
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, KeyError) as exc:
        raise FileFormatError(
            f"{os.fspath(path)}: cannot be read as a model file (corrupted or truncated?): {exc}"
        ) from None
    try:
        meta = json.loads(raw.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FileFormatError(f"{os.fspath(path)}: model metadata is not valid JSON: {exc}") \
            from None
    try:
        return model_from_arrays(meta, arrays)
    except FileFormatError as exc:
        raise FileFormatError(f"{os.fspath(path)}: {exc}") from None


_update_kernel = _kernels._filter_update


class BatchFilter:
    """Online filters of several fitted models fed the same stream, updated in one compiled call.

    `update(x)` returns (log_lik (M,), cum_log_lik (M,)) arrays in the order of `models`; the
    models must share `n_features_`. Memory is constant; the models are not mutated.
    """

    def __init__(self, models: Sequence[BaseHMM]):
        models = list(models)
        if not models:
            raise ValidationError("BatchFilter needs at least one model")
        params = []
        for i, m in enumerate(models):
            if not isinstance(m, BaseHMM):
                raise ValidationError(f"model {i} is a {type(m).__name__}, not a revertive model")
            params.append(m._scoring_params())
        n_features = {m.n_features_ for m in models}
        if len(n_features) != 1:
            raise ValidationError(
                "models have different n_features_: "
                + ", ".join(f"model {i}: {m.n_features_}" for i, m in enumerate(models))
            )
        D = n_features.pop()
        M = len(models)
        k_max = max(p.n_states for p in params)
        r_max = max(p.order for p in params)
        p_max = 1 + r_max * D
        self.n_models = M
        self.n_features = D
        # padded, state-last, stacked into few arrays (see `_kernels._filter_update`); padded
        # states have zero start and transition weight
        self._W = np.zeros((2, M, D, p_max, k_max))
        self._U = np.zeros((2, M, D, D, k_max))
        self._vecs = np.zeros((3, M, k_max))
        self._transmat = np.zeros((M, k_max, k_max))
        for m, p in enumerate(params):
            K, P = p.n_states, p.W.shape[1]
            self._W[0, m, :, :P, :K] = p.W
            self._W[1, m, :, :1, :K] = p.W0
            self._U[0, m, :, :, :K] = p.U
            self._U[1, m, :, :, :K] = p.U0
            self._vecs[0, m, :K] = p.logc
            self._vecs[1, m, :K] = p.logc0
            self._vecs[2, m, :K] = p.startprob
            self._transmat[m, :K, :K] = p.transmat
        self._ints = np.concatenate(
            [[0], [p.order for p in params], [p.n_states for p in params]]
        ).astype(np.int64)
        self._n_states = self._ints[1 + M :]
        self._phi = np.zeros(p_max)
        self._post = np.zeros((M, k_max))
        self._acc = np.zeros((2, M))
        self._step, self._cum = self._acc[0], self._acc[1]
        self._shape = (D,)
        self._args = (
            self._phi, self._ints, self._W, self._U, self._vecs, self._transmat, self._post,
            self._acc, np.empty((D + 1, k_max)), np.empty((2, k_max)),
        )
        self.reset()

    def reset(self) -> None:
        """Forget the stream: the next sample is the first of a new sequence."""
        self._phi[:] = 0.0
        self._phi[0] = 1.0
        self._post[:] = 0.0
        self._acc[:] = 0.0
        self._ints[0] = 0

    @property
    def n_seen(self) -> int:
        """Number of samples since the last reset."""
        return int(self._ints[0])

    def _checked(self, x) -> np.ndarray:
        x = check_sample(x, self.n_features, allow_nonfinite=True)
        return np.ascontiguousarray(x, dtype=np.float64)

    def _reject(self, x: np.ndarray) -> None:
        check_sample(x, self.n_features)  # raises, naming the non-finite entry
        raise ValidationError("sample is not finite")  # pragma: no cover

    def update(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Add one sample (D,); returns copies of (log_lik (M,), cum_log_lik (M,)).

        A non-finite sample raises `ValidationError` and leaves the filters unchanged.
        """
        # the fast path costs a few attribute reads: this runs at the sensor rate for every skill
        if type(x) is not np.ndarray or x.dtype != np.float64 or x.shape != self._shape:
            x = self._checked(x)
        if not _update_kernel(x, *self._args):
            self._reject(x)
        return self._step.copy(), self._cum.copy()

    def posteriors(self) -> list[np.ndarray]:
        """Current filtering posteriors p(z_t | x_1..x_t), one (K_m,) array per model."""
        return [self._post[m, :k].copy() for m, k in enumerate(self._n_states)]


class OnlineFilter(BatchFilter):
    """Online filter of one model: `update(x)` -> `FilterStep(log_lik, cum_log_lik, posterior)`.

    Constant memory and O(K^2 + K D^2) work per sample; equal to `cumulative_log_likelihood`.
    For autoregressive models the first r samples after `reset()` are scored under the per-state
    Gaussians `init_means_` / `init_covars_`, exactly as in batch scoring.
    """

    def __init__(self, model: BaseHMM):
        super().__init__([model])
        self.n_states = int(self._n_states[0])
        self._post0 = self._post[0]

    def update(self, x: np.ndarray) -> FilterStep:  # type: ignore[override]
        """Add one sample (D,) and return the step's log-likelihoods and filtering posterior.

        A non-finite sample raises `ValidationError` and leaves the filter unchanged.
        """
        if type(x) is not np.ndarray or x.dtype != np.float64 or x.shape != self._shape:
            x = self._checked(x)
        if not _update_kernel(x, *self._args):
            self._reject(x)
        return FilterStep(self._acc.item(0), self._acc.item(1), self._post0.copy())

    @property
    def cum_log_lik(self) -> float:
        """L_t since the last reset."""
        return float(self._cum[0])
