"""Input validation at the public boundary: one helper, errors that name the problem."""

from __future__ import annotations

from collections.abc import Sequence
from numbers import Real

import numpy as np

from revertive.exceptions import NotFittedError, ParameterError, ValidationError


def _describe_nonfinite(a: np.ndarray) -> str:
    bad = np.argwhere(~np.isfinite(a))[0]
    where = f"row {bad[0]}, column {bad[1]}" if a.ndim == 2 else f"index {bad[0]}"
    return f"a non-finite value ({a[tuple(bad)]}) at {where}"


def check_sequences(
    X: np.ndarray | Sequence[np.ndarray],
    lengths: Sequence[int] | np.ndarray | None = None,
    *,
    n_features: int | None = None,
    min_length: int = 1,
    name: str = "X",
) -> list[np.ndarray]:
    """Split and check observation sequences (hmmlearn convention or a list of arrays).

    Returns a list of C-contiguous float64 arrays of shape (n_i, n_features). Raises
    `ValidationError` naming the sequence index, its shape and the problem.
    """
    if isinstance(X, np.ndarray) or not isinstance(X, Sequence):
        try:
            arr = np.asarray(X, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValidationError(f"{name} cannot be read as a float array: {exc}") from None
        if arr.ndim != 2:
            raise ValidationError(
                f"{name} has shape {arr.shape}, expected a 2-D array (n_samples, n_features)"
            )
        if lengths is None:
            seqs = [arr]
        else:
            lens = np.asarray(lengths)
            if lens.ndim != 1 or lens.size == 0 or not np.issubdtype(lens.dtype, np.integer):
                raise ValidationError(f"lengths must be a non-empty 1-D list of integers, got {lengths!r}")
            if np.any(lens < 0):
                raise ValidationError(f"lengths must be non-negative, got {lens.tolist()}")
            if int(lens.sum()) != arr.shape[0]:
                raise ValidationError(
                    f"lengths sum to {int(lens.sum())} but {name} has {arr.shape[0]} samples"
                )
            seqs = np.split(arr, np.cumsum(lens)[:-1])
    else:
        if lengths is not None:
            raise ValidationError("lengths must be None when X is a list of sequences")
        if len(X) == 0:
            raise ValidationError(f"{name} is an empty list of sequences")
        seqs = []
        for i, s in enumerate(X):
            try:
                seqs.append(np.asarray(s, dtype=float))
            except (TypeError, ValueError) as exc:
                raise ValidationError(f"sequence {i} cannot be read as a float array: {exc}") from None
    if n_features is None:
        n_features = seqs[0].shape[1] if seqs[0].ndim == 2 else -1
    out = []
    for i, s in enumerate(seqs):
        if s.ndim != 2 or s.shape[1] != n_features:
            raise ValidationError(
                f"sequence {i} has shape {s.shape}, expected (n, {n_features})"
            )
        if s.shape[0] < min_length:
            raise ValidationError(
                f"sequence {i} has shape {s.shape}: at least {min_length} samples are needed"
            )
        if not np.all(np.isfinite(s)):
            raise ValidationError(f"sequence {i} (shape {s.shape}) has {_describe_nonfinite(s)}")
        out.append(np.ascontiguousarray(s, dtype=np.float64))
    return out


def check_sample(x: np.ndarray, n_features: int, *, allow_nonfinite: bool = False) -> np.ndarray:
    """Check one sample of shape (n_features,)."""
    a = np.asarray(x, dtype=float)
    if a.shape != (n_features,):
        raise ValidationError(f"sample has shape {a.shape}, expected ({n_features},)")
    if not allow_nonfinite and not np.all(np.isfinite(a)):
        raise ValidationError(f"sample has {_describe_nonfinite(a)}")
    return a


def check_scalar(
    value: object,
    name: str,
    *,
    kind: type | tuple[type, ...] = Real,
    min_val: float | None = None,
    max_val: float | None = None,
    include_min: bool = True,
    include_max: bool = True,
) -> None:
    """Check a hyperparameter's type and range; the `ParameterError` names the parameter and the
    bound."""
    if isinstance(value, bool) or not isinstance(value, kind):
        kinds = kind if isinstance(kind, tuple) else (kind,)
        names = " or ".join(getattr(k, "__name__", str(k)) for k in kinds)
        raise ParameterError(f"{name} must be {'a number' if kind is Real else names}, got "
                             f"{value!r} ({type(value).__name__})")
    v = float(value)  # type: ignore[arg-type]
    if not np.isfinite(v):
        raise ParameterError(f"{name} must be finite, got {value!r}")
    if min_val is not None and (v < min_val or (v == min_val and not include_min)):
        op = ">=" if include_min else ">"
        raise ParameterError(f"{name} must be {op} {min_val}, got {value!r}")
    if max_val is not None and (v > max_val or (v == max_val and not include_max)):
        op = "<=" if include_max else "<"
        raise ParameterError(f"{name} must be {op} {max_val}, got {value!r}")


def check_is_fitted(estimator: object, attribute: str) -> None:
    """Raise `NotFittedError` unless `estimator` has the fitted attribute `attribute`."""
    if getattr(estimator, attribute, None) is None:
        raise NotFittedError(
            f"this {type(estimator).__name__} is not fitted yet: call fit() (or load a saved one) first"
        )


def check_random_state(seed: None | int | np.random.Generator) -> np.random.Generator:
    """Turn a seed (None, int, SeedSequence or Generator) into a Generator."""
    if isinstance(seed, np.random.Generator):
        return seed
    if seed is None or isinstance(seed, (int, np.integer, np.random.SeedSequence)):
        return np.random.default_rng(seed)
    raise ValidationError(f"random_state must be None, an int or a numpy Generator, got {seed!r}")
