"""The time-aligned envelope detector (issues 8 and 20): a model-free yardstick for introspection.

Fit, on nominal executions of a skill (shorter ones held at their last sample up to the longest):

1. alignment: each execution is shifted by the whole-execution offset within +-`align_shift`
   samples (and, with `time_tolerance` > 0, read at a rate within 1 +- time_tolerance) that best
   matches the current mean (squared deviation in units of each channel's overall standard
   deviation; ends held), and the mean is recomputed, twice. Executions that start a little early
   or late then share one template instead of widening it;
2. spread: the per-index variance over the aligned executions is pooled over the +-`spread_window`
   neighbouring indices and shrunk towards the channel's global (time-averaged) variance with
   `shrinkage` pseudo-executions, var = ((n - 1) local + shrinkage global) / (n - 1 + shrinkage),
   then floored at `relative_floor` times the global spread and at `min_spread`. With shrinkage
   and few executions the global spread dominates, so 2 or 3 demonstrations give a usable
   envelope. One execution has no spread between executions: its own sample-to-sample noise
   (`single_execution_spread`) stands in, constant over time.

A sample x_t is scored by its largest normalised deviation max_c |x_c - mean_{s,c}| / spread_{s,c},
minimised over the indices s within +-(`max_shift` + time_tolerance min(t, n_support_)) of t
(the best match, which tolerates the timing
differences the alignment leaves). It flags when that score exceeds `threshold_` (initially `k`;
cross-validated calibration, `calibrate_envelope`, replaces it like the other detectors').
Cost per sample: (2 max_shift + 1) * n_channels operations, whatever the sample index. Past the
longest training execution (`n_support_` samples) the last mean and spread are held: the robot is
expected to stay where the skill ended.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from revertive._validation import check_is_fitted, check_scalar, check_sequences
from revertive.exceptions import FileFormatError
from revertive.introspection.detector import DETECTORS, Detector
from revertive.introspection.thresholds import aligned_stats

__all__ = ["EnvelopeDetector"]


def _warp_index(n_support: int, length: int, rate: float, shift: int) -> np.ndarray:
    """Indices of an execution of `length` samples read at `rate` from `shift` (ends held)."""
    idx = np.rint(rate * np.arange(n_support) + shift).astype(np.int64)
    return np.clip(idx, 0, length - 1)


def align_executions(seqs: list[np.ndarray], n_support: int, max_shift: int,
                     time_tolerance: float, n_rounds: int = 2
                     ) -> tuple[list[np.ndarray], np.ndarray]:
    """Warp executions onto their mean by a bounded offset and rate (t -> rate t + shift).

    Rates span 1 +- time_tolerance (9 values), offsets +-max_shift samples; each execution takes
    the pair of least squared deviation from the current mean, in units of each channel's overall
    standard deviation (so no channel dominates by its units). Returns the warped executions, all
    of `n_support` samples, and the (rate, shift) pairs, shape (n, 2).
    """
    pooled = np.concatenate(seqs)
    scale = np.maximum(pooled.std(axis=0), 1e-12)
    rates = np.linspace(1.0 - time_tolerance, 1.0 + time_tolerance, 9) if time_tolerance else [1.0]
    grid = [(float(a), s) for a in rates for s in range(-max_shift, max_shift + 1)]
    warps = np.array([[1.0, 0.0]] * len(seqs))
    aligned = [X[_warp_index(n_support, X.shape[0], 1.0, 0)] for X in seqs]
    for _ in range(n_rounds if len(grid) > 1 else 0):
        mean = np.mean(aligned, axis=0) / scale
        for i, X in enumerate(seqs):
            Xs = X / scale
            costs = [np.mean((Xs[_warp_index(n_support, X.shape[0], a, s)] - mean) ** 2)
                     for a, s in grid]
            warps[i] = grid[int(np.argmin(costs))]
            aligned[i] = X[_warp_index(n_support, X.shape[0], *grid[int(np.argmin(costs))])]
    return aligned, warps


def pooled_shrunk_spread(std: np.ndarray, n_sequences: int, window: int, shrinkage: float,
                         relative_floor: float, min_spread: float) -> np.ndarray:
    """Per-index spread pooled over +-`window` indices and shrunk towards the global spread.

    `std` (n_support, n_channels) is the per-index standard deviation over `n_sequences` aligned
    executions; see the module docstring for the formula.
    """
    var = std**2
    n_support = var.shape[0]
    kernel = np.ones(2 * window + 1)
    total = np.stack([np.convolve(var[:, c], kernel, mode="same") for c in range(var.shape[1])],
                     axis=1)
    counts = np.convolve(np.ones(n_support), kernel, mode="same")[:, None]
    local = total / counts
    global_var = var.mean(axis=0)
    dof = n_sequences - 1.0
    shrunk = (dof * local + shrinkage * global_var) / (dof + shrinkage)
    floor = np.maximum(relative_floor * np.sqrt(global_var), min_spread)
    return np.maximum(np.sqrt(shrunk), floor)


def single_execution_spread(X: np.ndarray) -> np.ndarray:
    """Per-channel sample-to-sample noise of one execution, std(diff) / sqrt(2), shape (D,).

    One execution shows no variation between executions; its own noise is a lower bound of the
    spread, and calibration on held-out executions then scales the threshold to the rest.
    """
    if X.shape[0] < 2:
        return np.zeros(X.shape[1])
    return np.diff(X, axis=0).std(axis=0) / np.sqrt(2.0)


@DETECTORS.register("envelope")
class EnvelopeDetector(Detector):
    """Per-time-step, per-channel envelope of aligned nominal executions.

    Parameters
    ----------
    k : float, default 4.0
        Threshold on the normalised deviation before calibration.
    max_shift : int, default 5
        The best match of sample t is searched within +-(max_shift + time_tolerance min(t, n))
        indices (n: the support), a band that widens as timing differences accumulate.
    align_shift : int, default 15
        Largest whole-execution offset (samples) of the training alignment.
    time_tolerance : float, default 0.0
        Relative speed differences tolerated: training rates span 1 +- time_tolerance, and the
        search band grows by this fraction of the elapsed samples (0: offsets only).
    spread_window : int, default 0
        The per-index variance is pooled over +-spread_window neighbouring indices (0: none).
    shrinkage : float, default 0.0
        Weight of the channel's global variance, in executions (0: none; with 2 or 3
        executions a value of 1-2 keeps one lucky index from setting a tiny spread).
    The defaults are the combination measured best with 10 executions
    (docs/introspection.md); the band, pooling and shrinkage each cost false alarms there.
    relative_floor : float, default 0.25
        The spread of a channel is floored at this fraction of its global spread, so indices
        where all executions agree exactly do not make the detector fire on sensor noise.
    min_spread : float, default 1e-6
        Absolute floor on the spread (channel units).
    calibration_confidence : float or None, default 0.95
        The confidence of the tolerance bound its cross-validated threshold is (see
        `threshold_for_false_alarm`) when the library sets no `threshold_confidence`; None: the
        point estimate. The envelope's peaks (a maximum over every sample and channel) have a
        heavier tail than ten held-out peaks show (docs/introspection.md); with 3-5 executions
        the bound is very wide, and the real-robot preset sets None.

    Attributes
    ----------
    mean_, spread_ : arrays of shape (n_support_, n_channels)
    warps_ : array of shape (n_sequences_, 2), the training executions' (rate, offset)
    threshold_ : float
    """

    reads = "samples"
    metric_name = "deviation"
    _arrays = ("mean_", "spread_")
    #: records written before the alignment (issue 20) have no warps: all were (1, 0)
    _optional_arrays = ("warps_",)
    _scalars = {"n_sequences_": int}

    def __init__(
        self,
        k: float = 4.0,
        *,
        max_shift: int = 5,
        align_shift: int = 15,
        time_tolerance: float = 0.0,
        spread_window: int = 0,
        shrinkage: float = 0.0,
        relative_floor: float = 0.25,
        min_spread: float = 1e-6,
        calibration_confidence: float | None = 0.95,
    ) -> None:
        self.k = k
        self.max_shift = max_shift
        self.align_shift = align_shift
        self.time_tolerance = time_tolerance
        self.spread_window = spread_window
        self.shrinkage = shrinkage
        self.relative_floor = relative_floor
        self.min_spread = min_spread
        self.calibration_confidence = calibration_confidence

    @classmethod
    def from_arrays(cls, meta: dict, arrays: dict[str, np.ndarray]) -> EnvelopeDetector:
        # records written before `calibration_confidence` existed were calibrated without one
        if isinstance(meta.get("params"), dict):
            meta = {**meta, "params": {"calibration_confidence": None, **meta["params"]}}
        return super().from_arrays(meta, arrays)

    @property
    def threshold(self) -> float:
        return self.k

    def _check_params(self) -> None:
        check_scalar(self.k, "k", min_val=0.0)
        for name in ("max_shift", "align_shift", "spread_window"):
            check_scalar(getattr(self, name), name, kind=int, min_val=0)
        check_scalar(self.shrinkage, "shrinkage", min_val=0.0)
        check_scalar(self.time_tolerance, "time_tolerance", min_val=0.0, max_val=0.5)
        check_scalar(self.relative_floor, "relative_floor", min_val=0.0)
        check_scalar(self.min_spread, "min_spread", min_val=0.0, include_min=False)
        if self.calibration_confidence is not None:
            check_scalar(self.calibration_confidence, "calibration_confidence", min_val=0.0,
                         max_val=1.0, include_min=False, include_max=False)

    def fit(self, sequences: Sequence[np.ndarray], lengths: Sequence[int] | None = None
            ) -> EnvelopeDetector:
        """Fit the envelope on nominal executions ((n_i, n_channels) arrays). Returns self."""
        self._check_params()
        seqs = check_sequences(sequences, lengths)
        support = max(s.shape[0] for s in seqs)
        # shorter executions are held at their last sample (the robot rests where the skill
        # ended), so the envelope does not jump where an execution ends; see `align_executions`
        aligned, warps = align_executions(seqs, support, min(self.align_shift, support - 1),
                                          self.time_tolerance)
        mean, std, _ = aligned_stats(aligned)
        self.mean_ = mean
        if len(seqs) == 1:
            self.spread_ = np.broadcast_to(
                np.maximum(single_execution_spread(seqs[0]), self.min_spread), mean.shape).copy()
        else:
            self.spread_ = pooled_shrunk_spread(std, len(seqs), self.spread_window,
                                                self.shrinkage, self.relative_floor,
                                                self.min_spread)
        self.warps_ = warps
        self.n_support_ = support
        self.n_features_in_ = mean.shape[1]
        self.n_sequences_ = len(seqs)
        self.threshold_ = float(self.k)
        self.calibrated_ = False
        return self

    def _check_X(self, X: np.ndarray) -> np.ndarray:
        return check_sequences([X], n_features=self.n_features_in_, name="X")[0]

    def _half_widths(self, t: np.ndarray) -> np.ndarray:
        """Half-width of the search band at sample indices t."""
        return self.max_shift + np.floor(self.time_tolerance * np.minimum(t, self.n_support_))

    def score_curve(self, X: np.ndarray) -> np.ndarray:
        """Best-match normalised deviation of every sample of one execution, shape (n,)."""
        check_is_fitted(self, "mean_")
        X = self._check_X(X)
        n = X.shape[0]
        best = np.full(n, np.inf)
        t = np.arange(n)
        half = self._half_widths(t)
        widest = int(self._half_widths(np.array([self.n_support_]))[0])
        for shift in range(-widest, widest + 1):
            idx = np.clip(t + shift, 0, self.n_support_ - 1)
            dev = np.max(np.abs(X - self.mean_[idx]) / self.spread_[idx], axis=1)
            best = np.minimum(best, np.where(abs(shift) <= half, dev, np.inf))
        return best

    def stream(self) -> _EnvelopeStream:
        """Online scorer: `update(x) -> (score, metric, threshold)`, constant time per sample."""
        check_is_fitted(self, "mean_")
        return _EnvelopeStream(self)

    def _check_loaded(self) -> None:
        if self.mean_.ndim != 2 or self.mean_.shape != self.spread_.shape \
                or self.mean_.shape[0] != self.n_support_:
            raise FileFormatError(
                f"EnvelopeDetector arrays have shapes {self.mean_.shape}, {self.spread_.shape}, "
                f"expected ({self.n_support_}, n_channels) each"
            )
        if not hasattr(self, "warps_"):
            self.warps_ = np.tile([1.0, 0.0], (self.n_sequences_, 1))
        self.n_features_in_ = self.mean_.shape[1]


class _EnvelopeStream:
    def __init__(self, detector: EnvelopeDetector) -> None:
        self.detector = detector
        self.reset()

    def reset(self) -> None:
        self.t = 0

    def update(self, x: np.ndarray) -> tuple[float, float, float]:
        det = self.detector
        half = det.max_shift + int(det.time_tolerance * min(self.t, det.n_support_))
        idx = np.clip(self.t + np.arange(-half, half + 1), 0, det.n_support_ - 1)
        dev = np.abs(x - det.mean_[idx]) / det.spread_[idx]  # (2 half + 1, n_channels)
        score = float(np.min(np.max(dev, axis=1)))
        self.t += 1
        return score, score, det.threshold_
