"""A stream's sample rate against the library's: measured at the start, refused or resampled.

`RateGuard` holds the first `n_check` timed samples, measures the rate from the median interval
between them (robust to a late or dropped message), and then either passes the stream through
(within `tolerance` of the library's rate), refuses it (`StreamRateError`, naming both rates), or,
when asked, resamples it onto the library's rate: positions and wrenches linearly, orientations by
slerp, a sample with a missing value making the samples interpolated from it missing too. A
resampled sample takes the skill (and goal) in force at the later of the two input samples it
lies between, so a skill switch moves to the first output time at or after it.

Samples without a time ("t" absent) cannot be measured: they pass unchecked.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from revertive.exceptions import ValidationError

__all__ = ["RateGuard", "StreamRateError", "measured_rate"]


class StreamRateError(ValidationError):
    """A stream at another sample rate than the library's, not asked to be resampled."""


def measured_rate(times: list[float] | np.ndarray) -> float:
    """Sample rate (Hz) from the median interval between consecutive times; NaN if it cannot
    be measured (fewer than two samples, or times that do not increase)."""
    dt = np.diff(np.asarray(times, dtype=float))
    dt = dt[dt > 0]
    return float(1.0 / np.median(dt)) if dt.size else math.nan


def _interpolate(x0: np.ndarray, x1: np.ndarray, u: float) -> np.ndarray:
    """Sample between x0 (u=0) and x1 (u=1): linear, slerp on the quaternion (x[3:7])."""
    u = 0.0 if u < 1e-9 else 1.0 if u > 1.0 - 1e-9 else u  # on a sample: that sample, exactly
    out = (1.0 - u) * x0 + u * x1
    q0, q1 = x0[3:7], x1[3:7]
    if np.all(np.isfinite(q0)) and np.all(np.isfinite(q1)) and u not in (0.0, 1.0):
        out[3:7] = Slerp([0.0, 1.0], Rotation.from_quat([q0, q1]))(u).as_quat()
    elif u == 1.0:
        out[3:7] = q1
    elif u == 0.0:
        out[3:7] = q0
    return out


class RateGuard:
    """Checks (and optionally resamples) a stream of `StreamSample`s against a sample rate.

    Parameters
    ----------
    rate_hz : float or None
        The library's sample rate; None passes everything through unchecked.
    resample : bool
        Resample a stream at another rate onto `rate_hz` instead of refusing it.
    n_check : int
        Timed samples held at the start to measure the stream's rate.
    tolerance : float
        Relative difference of the rates accepted as the same rate.
    """

    def __init__(self, rate_hz: float | None, *, resample: bool = False, n_check: int = 10,
                 tolerance: float = 0.1) -> None:
        if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValidationError(f"the library's sample rate must be a positive number of Hz, "
                                  f"got {rate_hz!r}")
        self.rate_hz = rate_hz
        self.resample = resample
        self.n_check = n_check
        self.tolerance = tolerance
        self.stream_rate_hz: float | None = None  # measured, once known
        self.resampling = False
        self._held: list = []
        self._prev = None          # last input sample (resampling)
        self._next_t = math.nan    # next output time (resampling)

    def push(self, sample) -> list:
        """One input sample; returns the samples to monitor now (none while still measuring)."""
        if self.rate_hz is None or (self.stream_rate_hz is None and sample.t is None
                                    and not self._held):
            return [sample]
        if self.stream_rate_hz is None:
            self._held.append(sample)
            if len(self._held) < self.n_check:
                return []
            return self._decide()
        return self._resampled(sample) if self.resampling else [sample]

    def flush(self) -> list:
        """At the end of the stream: the samples still held (checked if at least three)."""
        if self.stream_rate_hz is None and self._held:
            if len(self._held) >= 3:
                return self._decide()
            held, self._held = self._held, []
            return held
        return []

    def _decide(self) -> list:
        held, self._held = self._held, []
        times = [s.t for s in held if s.t is not None]
        rate = measured_rate(times)
        self.stream_rate_hz = rate
        if math.isnan(rate) or abs(rate / self.rate_hz - 1.0) <= self.tolerance:
            return held
        if not self.resample:
            raise StreamRateError(
                f"the stream runs at {rate:.4g} Hz (median interval of its first {len(held)} "
                f"samples) but the library was trained at {self.rate_hz:.4g} Hz; resample the "
                f"stream to {self.rate_hz:.4g} Hz (--resample) or use a library trained at "
                f"{rate:.4g} Hz"
            )
        self.resampling = True
        out = []
        for s in held:
            out.extend(self._resampled(s))
        return out

    def _resampled(self, sample) -> list:
        if sample.t is None:
            raise ValidationError("a resampled stream needs 't' on every sample")
        prev, self._prev = self._prev, sample
        if prev is None:
            self._next_t = sample.t
            prev = sample
        if sample.t <= prev.t and prev is not sample:
            raise ValidationError(f"'t' went from {prev.t} to {sample.t}: a resampled stream "
                                  "needs increasing times")
        out = []
        step = 1.0 / self.rate_hz
        while self._next_t <= sample.t + 1e-12:
            span = sample.t - prev.t
            u = 1.0 if span <= 0 else (self._next_t - prev.t) / span
            out.append(replace(sample, t=self._next_t, x=_interpolate(prev.x, sample.x, u)))
            self._next_t = self._next_t + step
        return out
