"""Sensor hygiene shared by import, training, the online monitor and the stream.

Quaternion sign continuity: q and -q are the same orientation, and drivers flip between them (a
Baxter's endpoint quaternion sits near (0, 1, 0, 0), where either sign is as likely). A model of
the raw components sees a flip as a jump of 2 in every component. `continuous_quaternions` picks,
for each sample, the sign closest to the previous sample's; the first sample of a recording (or
stream) takes the sign that makes its largest-magnitude component positive, so separate
recordings of one skill land in the same hemisphere. `QuaternionContinuity` applies the same rule
one sample at a time.

Force-torque tare: an unzeroed wrist sensor carries a bias of a few newtons that drifts between
sessions (the Baxter recordings: 2-5 N). With `n_samples` given, each execution's wrench is taken
relative to the mean wrench of its first `n_samples` samples; the mean is causal (sample i uses the
first min(i + 1, n_samples) samples; a dropout passes unchanged and does not count), so the batch
form (training) and the online form (`WrenchTare`, the monitor) give the same values sample for
sample.

Start-wrench allowance: a motion that starts wherever a collision left the arm (a revert) starts
with the wrench of whatever the collision left it touching (the hand pressed on the table, the
carried object resting on it, a finger against the object), which goes as the motion moves away.
With `n_samples` and a skill's `reference` wrench, each channel's deviation from the reference is
shrunk towards it by the execution's start deviation (the causal mean over its first `n_samples`
samples, as the tare): a start offset that persists or fades leaves the reference, a force that
grows beyond it (a new collision) remains. Unlike a tare, an offset that goes away (lift-off) does
not turn into a deviation of the opposite sign.
"""

from __future__ import annotations

import numpy as np

from revertive._validation import check_scalar
from revertive.exceptions import ValidationError
from revertive.robot import CHANNELS

__all__ = [
    "FORCE_TORQUE",
    "QUATERNION",
    "QuaternionContinuity",
    "WrenchAllowance",
    "WrenchTare",
    "allow_start_wrench",
    "continuous_quaternions",
    "quaternion_columns",
    "tare_wrench",
]

#: Column slices of the 13-D sample.
QUATERNION = slice(3, 7)
FORCE_TORQUE = slice(7, 13)


def quaternion_columns(channels: tuple[str, ...]) -> list[int] | None:
    """Indices of qx, qy, qz, qw among `channels`, or None when any is missing."""
    names = CHANNELS[QUATERNION]
    if not all(n in channels for n in names):
        return None
    return [channels.index(n) for n in names]


def _first_sign(q: np.ndarray) -> float:
    return -1.0 if q[int(np.argmax(np.abs(q)))] < 0 else 1.0


def _continuity_sign(q: np.ndarray, last: np.ndarray | None) -> float:
    """The sign that puts q in the hemisphere of `last` (the canonical sign when there is none)."""
    return _first_sign(q) if last is None else (-1.0 if float(q @ last) < 0 else 1.0)


def continuous_quaternions(Q: np.ndarray, previous: np.ndarray | None = None
                           ) -> tuple[np.ndarray, int]:
    """Quaternions (n, 4) with signs chosen for continuity, and how many samples were flipped.

    `previous` (4,): the last quaternion before these (a stream's), else the first sample's sign
    is the canonical one (see the module docstring). Non-finite rows keep their values and do not
    break the chain.
    """
    Q = np.array(Q, dtype=float, copy=True)
    if Q.ndim != 2 or Q.shape[1] != 4:
        raise ValidationError(f"quaternions have shape {Q.shape}, expected (n, 4)")
    last = None if previous is None else np.asarray(previous, dtype=float).reshape(4)
    n_flipped = 0
    for i in range(Q.shape[0]):  # a loop: the sign of each sample depends on the previous choice
        q = Q[i]
        if not np.all(np.isfinite(q)):
            continue
        if _continuity_sign(q, last) < 0:
            Q[i] = -q
            n_flipped += 1
        last = Q[i]
    return Q, n_flipped


class QuaternionContinuity:
    """The online form of `continuous_quaternions` on 13-D samples: `update(x)` -> x (a copy when
    its quaternion was flipped); `reset()` forgets the previous sample."""

    def __init__(self) -> None:
        self._last: np.ndarray | None = None
        self.n_flipped = 0

    def reset(self) -> None:
        self._last = None
        self.n_flipped = 0

    def update(self, x: np.ndarray) -> np.ndarray:
        q = x[QUATERNION]
        if not np.all(np.isfinite(q)):
            return x
        if _continuity_sign(q, self._last) < 0:
            x = x.copy()
            x[QUATERNION] = -q
            self.n_flipped += 1
        self._last = x[QUATERNION].copy()
        return x


def _check_tare(n_samples: int) -> None:
    check_scalar(n_samples, "tare_samples", kind=(int, np.integer), min_val=1)


def _causal_start_means(W: np.ndarray, n_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """(rows, means): the rows of `W` (n, 6) with every value finite, and for each the mean of
    the first min(k, n_samples) such rows, k counting it (what the online forms keep: a dropout
    passes unchanged and does not count)."""
    rows = np.flatnonzero(np.all(np.isfinite(W), axis=1))
    first = W[rows[:n_samples]]
    means = np.cumsum(first, axis=0) / np.arange(1, len(first) + 1)[:, None]
    return rows, means[np.minimum(np.arange(len(rows)), len(first) - 1)]


def tare_wrench(X: np.ndarray, n_samples: int) -> np.ndarray:
    """A copy of one execution `X` (n, 13) with its wrench taken relative to its start (causal
    mean of the first `n_samples` samples, see the module docstring)."""
    _check_tare(n_samples)
    out = np.array(X, dtype=float, copy=True)
    rows, offsets = _causal_start_means(out[:, FORCE_TORQUE], n_samples)
    out[rows, FORCE_TORQUE] -= offsets
    return out


class _StartMean:
    """The online causal mean of a motion's first `n_samples` (6,) vectors (the batch form is
    `_causal_start_means`): `add(v)` counts `v` while fewer than `n_samples` are in."""

    def __init__(self, n_samples: int) -> None:
        self.n_samples = n_samples
        self.reset()

    def reset(self) -> None:
        self._sum = np.zeros(6)
        self._count = 0
        self.mean = np.zeros(6)  # zeros before any sample

    def add(self, v: np.ndarray) -> np.ndarray:
        if self._count < self.n_samples:  # once full, the mean stays as it is
            self._sum = self._sum + v
            self._count += 1
            self.mean = self._sum / self._count
        return self.mean


class WrenchTare:
    """The online form of `tare_wrench`: `reset()` at a skill's start, `update(x)` -> tared copy.

    Non-finite samples (dropouts) pass unchanged and do not count towards the tare.
    """

    def __init__(self, n_samples: int) -> None:
        _check_tare(n_samples)
        self.n_samples = n_samples
        self._start = _StartMean(n_samples)

    def reset(self) -> None:
        self._start.reset()

    @property
    def offset(self) -> np.ndarray:
        """The wrench subtracted from the latest sample (zeros before any)."""
        return self._start.mean

    def update(self, x: np.ndarray) -> np.ndarray:
        w = x[FORCE_TORQUE]
        if not np.all(np.isfinite(w)):
            return x
        out = np.array(x, dtype=float, copy=True)
        out[FORCE_TORQUE] = w - self._start.add(w)
        return out


def _check_allowance(n_samples: int, reference: np.ndarray) -> np.ndarray:
    check_scalar(n_samples, "n_samples", kind=(int, np.integer), min_val=1)
    ref = np.asarray(reference, dtype=float)
    if ref.shape != (6,) or not np.all(np.isfinite(ref)):
        raise ValidationError(f"the reference wrench must be 6 finite numbers, got {reference!r}")
    return ref


def _shrink(deviation: np.ndarray, allowance: np.ndarray) -> np.ndarray:
    return np.sign(deviation) * np.maximum(np.abs(deviation) - allowance, 0.0)


def allow_start_wrench(X: np.ndarray, n_samples: int, reference: np.ndarray) -> np.ndarray:
    """A copy of one execution `X` (n, 13) whose wrench deviations from `reference` (6,) are
    shrunk by its start deviation (see the module docstring)."""
    ref = _check_allowance(n_samples, reference)
    out = np.array(X, dtype=float, copy=True)
    D = out[:, FORCE_TORQUE] - ref
    rows, start = _causal_start_means(D, n_samples)
    out[rows, FORCE_TORQUE] = ref + _shrink(D[rows], np.abs(start))
    return out


class WrenchAllowance:
    """The online form of `allow_start_wrench`: `reset()` at a skill's start, `update(x)` ->
    a copy with the allowance applied. Non-finite samples (dropouts) pass unchanged and do not
    count towards the start deviation."""

    def __init__(self, n_samples: int, reference: np.ndarray) -> None:
        self.reference = _check_allowance(n_samples, reference)
        self.n_samples = n_samples
        self._start = _StartMean(n_samples)

    def reset(self) -> None:
        self._start.reset()

    def update(self, x: np.ndarray) -> np.ndarray:
        w = x[FORCE_TORQUE]
        if not np.all(np.isfinite(w)):
            return x
        d = w - self.reference
        out = np.array(x, dtype=float, copy=True)
        out[FORCE_TORQUE] = self.reference + _shrink(d, np.abs(self._start.add(d)))
        return out
