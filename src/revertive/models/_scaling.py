"""Per-channel standardisation shared by the estimators (one scaler, one mapping back to raw units).

Robot signals mix scales: positions in metres, near-constant quaternion components and wrenches in
newtons differ by orders of magnitude, which makes EM and variational updates ill-conditioned in raw
units. Every estimator therefore fits in standardised units ``z = (x - mean) / scale`` and maps its
emission parameters back to raw units before storing them. A Gaussian ``N(mu_z, S_z)`` in z is, in
raw units, ``N(mean + scale * mu_z, diag(scale) S_z diag(scale))``, whose log-density is the z one
plus the log-Jacobian ``log |dz/dx| = -sum(log scale)`` per sample (`log_jacobian`). Scores are thus
reported in raw units whatever the scaling: models fitted to the same data in other units, or by
other estimators, are comparable.

A covariance floor in standardised units is a fraction of each channel's spread over the training
data, which says nothing about the sensor: simulated or repeatable executions make some channels
(the quaternion of a tool held level, a lateral position) vary by a fraction of a millimetre or a
degree, and a model that believes that precision flags the first grasp that sits 0.2 degrees
differently. `noise_floor` (raw units, the sensors' resolution) raises the floor of each channel to
at least ``(noise_floor / scale) ** 2`` (`variance_floor`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from revertive.exceptions import ValidationError

#: a channel whose standard deviation is below this fraction of max(1, |mean|) is constant (float
#: round-off at most): it keeps unit scale instead of having its noise blown up by ~1e12
CONSTANT_RTOL = 1e-12


def fit_scaler(seqs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel (mean, scale) of all samples; constant channels get scale 1 (see module doc)."""
    X = np.concatenate(seqs)
    mean = X.mean(axis=0)
    scale = X.std(axis=0)
    scale = np.where(scale > CONSTANT_RTOL * np.maximum(1.0, np.abs(mean)), scale, 1.0)
    return mean, scale


def standardise(seqs: list[np.ndarray], mean: np.ndarray, scale: np.ndarray) -> list[np.ndarray]:
    """The sequences in standardised units (new arrays)."""
    return [(s - mean) / scale for s in seqs]


def log_jacobian(scale: np.ndarray) -> float:
    """log |dz/dx| per sample: raw-unit log-density = standardised log-density + this."""
    return -float(np.sum(np.log(scale)))


def gaussian_to_raw(
    means: np.ndarray, covars: np.ndarray, mean: np.ndarray, scale: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Standardised Gaussian parameters means (K, D), covars (K, D, D) -> raw units."""
    outer = scale[:, None] * scale[None, :]
    return mean + scale * means, covars * outer[None]


def autoregressive_to_raw(
    W: np.ndarray, covars: np.ndarray, mean: np.ndarray, scale: np.ndarray, order: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Standardised VAR(r) parameters -> raw (intercepts (K, D), coefs (K, D, r D), covars).

    W (K, D, 1 + r D) holds the intercept in column 0 and the lag blocks (lag 1 first) after it.
    """
    D = mean.shape[0]
    coefs = W[:, :, 1:] * scale[None, :, None] / np.tile(scale, order)[None, None, :]
    lag_sum = sum(coefs[:, :, lag * D : (lag + 1) * D] for lag in range(order))
    intercepts = mean + scale * W[:, :, 0] - lag_sum @ mean
    outer = scale[:, None] * scale[None, :]
    return intercepts, coefs, covars * outer[None]


def check_noise_floor(noise_floor: float | Sequence[float] | None, n_features: int) -> np.ndarray:
    """`noise_floor` as a (D,) array of finite, non-negative raw-unit standard deviations."""
    if noise_floor is None:
        return np.zeros(n_features)
    try:
        floor = np.asarray(noise_floor, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValidationError(f"noise_floor must be a number or {n_features} numbers, got "
                              f"{noise_floor!r}") from exc
    if floor.ndim == 0:
        floor = np.full(n_features, float(floor))
    if floor.shape != (n_features,):
        raise ValidationError(
            f"noise_floor has shape {floor.shape}, expected one number or ({n_features},) "
            "(one per channel)"
        )
    if not np.all(np.isfinite(floor)) or np.any(floor < 0):
        raise ValidationError(f"noise_floor must be finite and >= 0, got {floor.tolist()}")
    return floor


def variance_floor(min_covar: float, noise_floor: float | Sequence[float] | None,
                   scale: np.ndarray) -> np.ndarray:
    """Per-channel covariance floor (D,) in standardised units: `min_covar`, raised where the
    raw-unit `noise_floor` (a standard deviation; checked) is larger (see module doc)."""
    floor = check_noise_floor(noise_floor, scale.shape[0])
    return np.maximum(float(min_covar), (floor / scale) ** 2)
