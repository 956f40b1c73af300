"""The time-aligned envelope detector (issue 8): a model-free yardstick for introspection.

Nominal executions of a skill are aligned by sample index from the skill start; the detector keeps
the per-index mean and spread of every channel. A sample x_t is scored by its largest normalised
deviation max_c |x_c - mean_{s,c}| / spread_{s,c}, minimised over the indices s within +-`max_shift`
of t (the best match, which tolerates small time shifts). It flags when that score exceeds
`threshold_` (initially `k`; leave-one-out calibration replaces it). Cost per sample:
(2 max_shift + 1) * n_channels operations, whatever the sample index.

Executions shorter than the longest are held at their last sample before the statistics are
taken; past the longest training execution (`n_support_` samples) the last mean and spread are
held: the robot is expected to stay where the skill ended.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from revertive._validation import check_is_fitted, check_scalar, check_sequences
from revertive.exceptions import FileFormatError
from revertive.introspection.detector import DETECTORS, Detector
from revertive.introspection.thresholds import aligned_stats

__all__ = ["EnvelopeDetector"]


@DETECTORS.register("envelope")
class EnvelopeDetector(Detector):
    """Per-time-step, per-channel envelope of nominal executions.

    Parameters
    ----------
    k : float, default 4.0
        Threshold on the normalised deviation before calibration.
    max_shift : int, default 5
        The best match is searched within +-max_shift samples of the current index.
    relative_floor : float, default 0.25
        The spread of a channel is floored at this fraction of its median spread over time, so
        indices where all executions agree exactly do not make the detector fire on sensor noise.
    min_spread : float, default 1e-6
        Absolute floor on the spread (channel units).

    Attributes
    ----------
    mean_, spread_ : arrays of shape (n_support_, n_channels)
    threshold_ : float
    """

    reads = "samples"
    metric_name = "deviation"
    _arrays = ("mean_", "spread_")
    _scalars = {"n_sequences_": int}

    def __init__(
        self,
        k: float = 4.0,
        *,
        max_shift: int = 5,
        relative_floor: float = 0.25,
        min_spread: float = 1e-6,
    ) -> None:
        self.k = k
        self.max_shift = max_shift
        self.relative_floor = relative_floor
        self.min_spread = min_spread

    @property
    def threshold(self) -> float:
        return self.k

    def fit(self, sequences: Sequence[np.ndarray], lengths: Sequence[int] | None = None
            ) -> EnvelopeDetector:
        """Fit the envelope on nominal executions ((n_i, n_channels) arrays). Returns self."""
        check_scalar(self.k, "k", min_val=0.0)
        check_scalar(self.max_shift, "max_shift", kind=int, min_val=0)
        check_scalar(self.relative_floor, "relative_floor", min_val=0.0)
        check_scalar(self.min_spread, "min_spread", min_val=0.0, include_min=False)
        seqs = check_sequences(sequences, lengths)
        support = max(s.shape[0] for s in seqs)
        # shorter executions are held at their last sample (the robot rests where the skill
        # ended), so the envelope does not jump where an execution ends
        held = [np.concatenate([s, np.repeat(s[-1:], support - s.shape[0], axis=0)]) for s in seqs]
        mean, std, _ = aligned_stats(held)
        floor = np.maximum(self.relative_floor * np.median(std, axis=0), self.min_spread)
        self.mean_ = mean
        self.spread_ = np.maximum(std, floor)
        self.n_support_ = support
        self.n_features_in_ = mean.shape[1]
        self.n_sequences_ = len(seqs)
        self.threshold_ = float(self.k)
        self.calibrated_ = False
        return self

    def _check_X(self, X: np.ndarray) -> np.ndarray:
        return check_sequences([X], n_features=self.n_features_in_, name="X")[0]

    def score_curve(self, X: np.ndarray) -> np.ndarray:
        """Best-match normalised deviation of every sample of one execution, shape (n,)."""
        check_is_fitted(self, "mean_")
        X = self._check_X(X)
        n = X.shape[0]
        best = np.full(n, np.inf)
        t = np.arange(n)
        for shift in range(-self.max_shift, self.max_shift + 1):
            idx = np.clip(t + shift, 0, self.n_support_ - 1)
            dev = np.max(np.abs(X - self.mean_[idx]) / self.spread_[idx], axis=1)
            best = np.minimum(best, dev)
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
        self.n_features_in_ = self.mean_.shape[1]


class _EnvelopeStream:
    def __init__(self, detector: EnvelopeDetector) -> None:
        self.detector = detector
        self._offsets = np.arange(-detector.max_shift, detector.max_shift + 1)
        self.reset()

    def reset(self) -> None:
        self.t = 0

    def update(self, x: np.ndarray) -> tuple[float, float, float]:
        det = self.detector
        idx = np.clip(self.t + self._offsets, 0, det.n_support_ - 1)
        dev = np.abs(x - det.mean_[idx]) / det.spread_[idx]  # (2 shift + 1, n_channels)
        score = float(np.min(np.max(dev, axis=1)))
        self.t += 1
        return score, score, det.threshold_
