"""Detectors on cumulative log-likelihood curves: F1, F2 (the paper's) and the gradient rule.

Every detector here is fitted on the nominal *training* L-curves of one skill (L_t = log p(x_0..x_t)
under that skill's model, t = sample index since the skill started) and turns each new L_t into an
anomaly *score* (higher = more anomalous) compared with a scalar `threshold_`:

- `F1Threshold`: score = (mean_t - L_t) / std_t, threshold k: flags L_t < F1_t = mean_t - k std_t.
- `F2Threshold`: score = |d|L - F1|/dt| (the paper's F2, derivative over `window` samples).
- `GradientThreshold`: score = -dL/dt: flags a per-sample log-likelihood below a constant.

Training curves of different lengths: each curve shorter than the longest is continued with its
own mean slope over its last `tail` samples before the per-index mean and std are taken, so the
band does not jump where a training execution ends. Past the longest training curve
(`n_support_` samples) the band is extrapolated: `mean_` continues with the average slope of its
last `tail` samples and `std_` stays at its last value. A skill that runs longer than every
training execution is therefore judged against a straight continuation of the mean curve, never
against a frozen value.

`threshold_` starts as the constructor value (or, if that is None, from the training curves
themselves) and is replaced by `calibrate_threshold` from held-out (leave-one-out) curves; see
`revertive.introspection.calibration`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.stats import nct, norm

from revertive._validation import check_is_fitted, check_scalar, check_sequences
from revertive.exceptions import FileFormatError, ValidationError
from revertive.introspection.detector import DETECTORS, Detector

__all__ = [
    "F1Threshold",
    "F2Threshold",
    "GradientThreshold",
    "aligned_stats",
    "threshold_for_false_alarm",
]


def aligned_stats(
    sequences: Sequence[np.ndarray], *, min_std: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-index mean, standard deviation and count of sequences aligned at their first sample.

    Parameters
    ----------
    sequences : list of arrays of shape (n_i, n_features)
    min_std : floor applied to the standard deviation.

    Returns
    -------
    mean, std : arrays of shape (max n_i, n_features); std uses ddof=1 where >= 2 sequences
        cover an index (0 where only one does, before the floor).
    count : array of shape (max n_i,), how many sequences cover each index.
    """
    n_max = max(s.shape[0] for s in sequences)
    n_features = sequences[0].shape[1]
    total = np.zeros((n_max, n_features))
    total_sq = np.zeros((n_max, n_features))
    count = np.zeros(n_max, dtype=int)
    for s in sequences:
        n = s.shape[0]
        total[:n] += s
        count[:n] += 1
    mean = total / count[:, None]
    for s in sequences:
        n = s.shape[0]
        total_sq[:n] += (s - mean[:n]) ** 2
    dof = np.maximum(count - 1, 1)[:, None]
    std = np.sqrt(total_sq / dof)
    std[count < 2] = 0.0
    return mean, np.maximum(std, min_std), count


def threshold_for_false_alarm(peaks: np.ndarray, target_false_alarm: float,
                              confidence: float | None = None) -> float:
    """Threshold on per-sequence peak scores for a target per-sequence false-alarm rate.

    With few nominal sequences the empirical quantile is the maximum and says nothing about the
    tail, so the rule is the largest of: the empirical (1 - target) quantile; the same quantile of
    a normal distribution fitted to the peaks (mean + z std); and, when every peak is positive,
    that of a log-normal fit (peaks of F2 and of the envelope are positive and right-skewed, and a
    normal fit underestimates their tail). A sequence raises a false alarm iff its peak exceeds
    the threshold.

    `confidence` (e.g. 0.95): the fits give a one-sided tolerance bound instead of the point
    estimate, i.e. a threshold that the (1 - target) quantile stays below with this probability
    (the normal tolerance factor k = t'_{confidence}(n - 1, z sqrt(n)) / sqrt(n) replaces z;
    k = 3.75 for 12 peaks at 1 % and 0.95, against z = 2.33): with a dozen training executions the
    estimated tail is itself uncertain. None: the point estimate.
    """
    peaks = np.asarray(peaks, dtype=float).reshape(-1)
    if peaks.size == 0:
        raise ValidationError("no held-out peak scores to calibrate a threshold from")
    if not np.all(np.isfinite(peaks)):
        bad = int(np.flatnonzero(~np.isfinite(peaks))[0])
        raise ValidationError(f"held-out peak score {bad} is not finite ({peaks[bad]})")
    check_scalar(target_false_alarm, "target_false_alarm", min_val=0.0, max_val=1.0,
                 include_min=False, include_max=False)
    if confidence is not None:
        check_scalar(confidence, "confidence", min_val=0.0, max_val=1.0, include_min=False,
                     include_max=False)
    z = float(norm.ppf(1.0 - target_false_alarm))
    candidates = [float(np.quantile(peaks, 1.0 - target_false_alarm, method="higher"))]
    if peaks.size > 1:
        n = peaks.size
        k = z if confidence is None else float(nct.ppf(confidence, n - 1, z * np.sqrt(n)) / np.sqrt(n))
        candidates.append(float(np.mean(peaks) + k * np.std(peaks, ddof=1)))
        if np.all(peaks > 0):
            logs = np.log(peaks)
            candidates.append(float(np.exp(np.mean(logs) + k * np.std(logs, ddof=1))))
    return max(candidates)


def _check_curves(curves: Sequence[np.ndarray] | np.ndarray, name: str = "curves"
                  ) -> list[np.ndarray]:
    if isinstance(curves, np.ndarray) and curves.ndim == 1:
        curves = [curves]
    reshaped = []
    for i, c in enumerate(curves):
        a = np.asarray(c, dtype=float)
        if a.ndim != 1:
            raise ValidationError(f"{name}[{i}] has shape {a.shape}, expected a 1-D L-curve (n,)")
        reshaped.append(a[:, None])
    return [s[:, 0] for s in check_sequences(reshaped, n_features=1, name=name)]


def _extend_curve(curve: np.ndarray, n: int, tail: int) -> np.ndarray:
    """Continue an L-curve to length n with its mean slope over its last `tail` samples."""
    m = curve.shape[0]
    if m >= n:
        return curve
    lag = min(tail, m - 1)
    slope = (curve[-1] - curve[-1 - lag]) / lag if lag > 0 else curve[-1]
    return np.concatenate([curve, curve[-1] + slope * np.arange(1, n - m + 1)])


def _derivative(y: np.ndarray, window: int, from_first: bool = False) -> np.ndarray:
    """(y_t - y_{t-w}) / w with shorter windows at the start.

    y_{-1} = 0 (the cumulative log-likelihood before any sample), or y_{-1} = y_0 when
    `from_first` (a quantity such as |L - F1| that has no meaningful value before the skill
    starts: its first derivative is then 0 rather than the gap itself).
    """
    padded = np.concatenate([[y[0] if from_first and y.size else 0.0], y])  # padded[j] = y_{j-1}
    t = np.arange(y.shape[0])
    lag_index = np.maximum(t - window, -1)
    return (y - padded[lag_index + 1]) / (t - lag_index)


class _RingDerivative:
    """Online twin of `_derivative`: constant time per sample."""

    def __init__(self, window: int, from_first: bool = False) -> None:
        self.window = window
        self.from_first = from_first
        self.reset()

    def reset(self) -> None:
        self._buffer = np.zeros(self.window + 1)  # y_{-1} = 0 sits at slot 0
        self._n = 0  # samples seen

    def update(self, y: float) -> float:
        t = self._n
        if t == 0 and self.from_first:
            self._buffer[0] = y
        lag = max(t - self.window, -1)
        y_lag = self._buffer[(lag + 1) % (self.window + 1)]
        self._buffer[(t + 1) % (self.window + 1)] = y
        self._n += 1
        return (y - y_lag) / (t - lag)


class _CurveDetector(Detector):
    """Shared machinery of the L-curve detectors: band statistics, extrapolation, streaming."""

    reads = "curves"
    #: Whether the streamed derivative starts at the first sample (F2's gap curve) or waits for
    #: a full window.
    _derivative_from_first = False
    _arrays = ("mean_", "std_")
    _scalars = {"tail_slope_": float, "n_curves_": int}

    @property
    def _derivative_window(self) -> int:
        """Samples the streamed derivative spans: the detector's `window`."""
        return self.window

    def _validate_params(self) -> None:
        check_scalar(self.min_std, "min_std", min_val=0.0)
        check_scalar(self.tail, "tail", kind=int, min_val=1)
        if self.threshold is not None:
            check_scalar(self.threshold, "threshold")

    # -- fitting ---------------------------------------------------------------------------------
    def fit(self, curves: Sequence[np.ndarray]) -> _CurveDetector:
        """Fit the band on nominal training L-curves (list of (n_i,) arrays). Returns self."""
        self._validate_params()
        curves = _check_curves(curves)
        n_max = max(c.shape[0] for c in curves)
        # Curves shorter than the longest are continued with their own final slope before
        # averaging: otherwise the mean jumps wherever a curve ends, and F2 (a derivative) fires.
        extended = [_extend_curve(c, n_max, self.tail)[:, None] for c in curves]
        mean, std, _ = aligned_stats(extended, min_std=self.min_std)
        self.mean_ = mean[:, 0]
        self.std_ = std[:, 0]
        self.n_support_ = n_max
        self.n_curves_ = len(curves)
        lag = min(self.tail, n_max - 1)
        self.tail_slope_ = (
            float((self.mean_[-1] - self.mean_[-1 - lag]) / lag) if lag > 0 else 0.0
        )
        if self.threshold is not None:
            self.threshold_ = float(self.threshold)
        else:  # provisional, from the training curves; calibrate() replaces it
            peaks = [float(np.max(self.score_curve(c))) for c in curves]
            self.threshold_ = threshold_for_false_alarm(np.array(peaks), 0.01)
        self.calibrated_ = False
        return self

    def band(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Mean and std of L for indices 0..n-1, extrapolated past `n_support_`."""
        check_is_fitted(self, "mean_")
        idx = np.arange(n)
        mean = np.empty(n)
        std = np.empty(n)
        inside = idx < self.n_support_
        mean[inside] = self.mean_[idx[inside]]
        std[inside] = self.std_[idx[inside]]
        beyond = idx[~inside]
        mean[~inside] = self.mean_[-1] + self.tail_slope_ * (beyond - (self.n_support_ - 1))
        std[~inside] = self.std_[-1]
        return mean, std

    def _band_at(self, t: int) -> tuple[float, float]:
        if t < self.n_support_:
            return float(self.mean_[t]), float(self.std_[t])
        return (float(self.mean_[-1] + self.tail_slope_ * (t - (self.n_support_ - 1))),
                float(self.std_[-1]))

    # -- scoring ---------------------------------------------------------------------------------
    def score_curve(self, curve: np.ndarray) -> np.ndarray:
        """Anomaly score (higher = more anomalous) at every index of one L-curve, shape (n,)."""
        raise NotImplementedError

    def stream(self) -> _CurveStream:
        """An online scorer: `update(L_t) -> (score, metric, metric_threshold)`, constant time."""
        check_is_fitted(self, "mean_")
        return _CurveStream(self)

    def _natural(self, score: float, t: int, L: float) -> tuple[float, float]:
        """(metric, threshold) in the detector's own units, for the Verdict."""
        return score, self.threshold_

    def _check_loaded(self) -> None:
        if self.mean_.shape != (self.n_support_,) or self.std_.shape != (self.n_support_,):
            raise FileFormatError(
                f"{type(self).__name__} arrays have shapes {self.mean_.shape}, {self.std_.shape}, "
                f"expected ({self.n_support_},)"
            )


class _CurveStream:
    """Online scoring of one L-curve for a fitted `_CurveDetector`."""

    def __init__(self, detector: _CurveDetector) -> None:
        self.detector = detector
        self._deriv = _RingDerivative(detector._derivative_window,
                                      from_first=detector._derivative_from_first)
        self.reset()

    def reset(self) -> None:
        self.t = 0
        self._deriv.reset()

    def update(self, L: float) -> tuple[float, float, float]:
        det = self.detector
        t = self.t
        score = det._score_online(self, t, float(L))
        self.t += 1
        metric, threshold = det._natural(score, t, float(L))
        return score, metric, threshold


@DETECTORS.register("f1")
class F1Threshold(_CurveDetector):
    """The paper's F1: flag when L_t < mean_t - k std_t of the training L-curves.

    Parameters
    ----------
    k : float, default 3.0
        Width of the band in standard deviations (the threshold before calibration; calibration
        replaces it by `threshold_`, the k that meets the target false-alarm rate).
    min_std : float, default 1e-3
        Floor on `std_` (nats), so that indices where all training curves agree do not divide by 0.
    tail : int, default 20
        Samples used for the slope of the mean past the longest training curve.

    Attributes
    ----------
    mean_, std_ : arrays of shape (n_support_,)
    threshold_ : float, the k in use. The Verdict's `metric` is L_t and its `threshold` F1_t.
    """

    metric_name = "log_lik"
    _derivative_window = 1  # F1 scores L itself: its stream's derivative is never read

    def __init__(self, k: float = 3.0, *, min_std: float = 1e-3, tail: int = 20) -> None:
        self.k = k
        self.min_std = min_std
        self.tail = tail

    @property
    def threshold(self) -> float:  # the constructor's k is the initial threshold in score units
        return self.k

    def _validate_params(self) -> None:
        check_scalar(self.k, "k", min_val=0.0)
        super()._validate_params()

    def score_curve(self, curve: np.ndarray) -> np.ndarray:
        L = _check_curves([curve], "curve")[0]
        mean, std = self.band(L.shape[0])
        return (mean - L) / std

    def _score_online(self, stream: _CurveStream, t: int, L: float) -> float:
        mean, std = self._band_at(t)
        return (mean - L) / std

    def _natural(self, score: float, t: int, L: float) -> tuple[float, float]:
        mean, std = self._band_at(t)
        return L, mean - self.threshold_ * std

    def f1_curve(self, n: int) -> np.ndarray:
        """F1_t = mean_t - threshold_ * std_t for t = 0..n-1."""
        mean, std = self.band(n)
        return mean - self.threshold_ * std


@DETECTORS.register("f2")
class F2Threshold(_CurveDetector):
    """The paper's F2 = d|L - F1|/dt against an empirical threshold.

    The derivative is taken over `window` samples and its absolute value is the score: a sudden
    drop of L moves L toward (or through) F1, so |L - F1| changes fast in either direction; on
    nominal data it only drifts with the slowly growing band.

    Parameters
    ----------
    k : float, default 3.0
        Width of the F1 band that defines F1 (fixed; F2's own threshold is `threshold`).
    threshold : float or None, default None
        Initial threshold on the score (nats per sample); None derives one from the training
        curves. Calibration replaces it.
    window : int, default 1
        Samples over which the derivative is taken (larger = smoother, slower).
    min_std, tail : as in `F1Threshold`.
    """

    metric_name = "f2"
    _derivative_from_first = True

    def __init__(
        self,
        k: float = 3.0,
        threshold: float | None = None,
        *,
        window: int = 1,
        min_std: float = 1e-3,
        tail: int = 20,
    ) -> None:
        self.k = k
        self.threshold = threshold
        self.window = window
        self.min_std = min_std
        self.tail = tail

    def _validate_params(self) -> None:
        check_scalar(self.k, "k", min_val=0.0)
        check_scalar(self.window, "window", kind=int, min_val=1)
        super()._validate_params()

    def score_curve(self, curve: np.ndarray) -> np.ndarray:
        L = _check_curves([curve], "curve")[0]
        mean, std = self.band(L.shape[0])
        gap = np.abs(L - (mean - self.k * std))
        return np.abs(_derivative(gap, self.window, from_first=True))

    def _score_online(self, stream: _CurveStream, t: int, L: float) -> float:
        mean, std = self._band_at(t)
        return abs(stream._deriv.update(abs(L - (mean - self.k * std))))


@DETECTORS.register("gradient")
class GradientThreshold(_CurveDetector):
    """dL/dt below a constant (what the original implementation shipped).

    The score is -dL/dt over `window` samples; the Verdict's `metric` is dL/dt and its `threshold`
    the constant (-threshold_). The band is fitted only for plots and extrapolation; the rule does
    not depend on the sample index, which makes it immune to time warping but blind to a slow drift.
    """

    metric_name = "dlogl_dt"

    def __init__(
        self,
        threshold: float | None = None,
        *,
        window: int = 1,
        min_std: float = 1e-3,
        tail: int = 20,
    ) -> None:
        self.threshold = threshold
        self.window = window
        self.min_std = min_std
        self.tail = tail

    def _validate_params(self) -> None:
        check_scalar(self.window, "window", kind=int, min_val=1)
        super()._validate_params()

    def score_curve(self, curve: np.ndarray) -> np.ndarray:
        check_is_fitted(self, "mean_")
        L = _check_curves([curve], "curve")[0]
        return -_derivative(L, self.window)

    def _score_online(self, stream: _CurveStream, t: int, L: float) -> float:
        return -stream._deriv.update(L)

    def _natural(self, score: float, t: int, L: float) -> tuple[float, float]:
        return -score, -self.threshold_
