"""The `Detector` interface every anomaly detector implements, and the registry of their kinds.

A detector is fitted on nominal executions of one skill and turns each new input into an anomaly
score compared with a scalar `threshold_`. What it reads is declared by `reads`: "curves" (the
cumulative log-likelihood curves of the skill's model: F1, F2, gradient) or "samples" (the raw
13-D samples: the envelope). Calibration, the library and the online monitor go by `reads`,
never by the detector's type. Storage is shared: a detector lists its fitted arrays and scalars
and `to_arrays` / `from_arrays` write and check them, with the calibration results.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from revertive._estimator import BaseEstimator, Registry
from revertive._validation import check_is_fitted
from revertive.exceptions import FileFormatError

__all__ = ["DETECTORS", "READS", "Detector"]

#: Detector kinds ("f1", "f2", "gradient", "envelope"), filled where each class is defined.
DETECTORS = Registry("detector")
#: What a detector can read.
READS = ("curves", "samples")

_LOO_FIELDS = ("loo_false_alarm_rate_", "margin_")


class Detector(BaseEstimator):
    """Base of the anomaly detectors: fit on nominal inputs, score, stream, store.

    Subclasses set `reads`, `metric_name` (what the Verdict's `metric` means), `_arrays` (fitted
    array attributes; `_optional_arrays` may be missing from older files) and `_scalars` (fitted
    scalar attributes -> type), and implement `fit`, `score_curve` and `stream`; `_check_loaded`
    checks the arrays of a file (and fills in what older files lack).
    """

    kind: ClassVar[str] = ""
    reads: ClassVar[str] = "curves"
    metric_name: ClassVar[str] = "score"
    _arrays: ClassVar[tuple[str, ...]] = ()
    _optional_arrays: ClassVar[tuple[str, ...]] = ()  # absent from older files
    _scalars: ClassVar[dict[str, type]] = {}

    def fit(self, data: Any) -> Detector:
        raise NotImplementedError

    def score_curve(self, x: np.ndarray) -> np.ndarray:
        """Anomaly score (higher = more anomalous) at every index of one input, shape (n,)."""
        raise NotImplementedError

    def stream(self) -> Any:
        """An online scorer: `reset()`, `update(value) -> (score, metric, metric_threshold)`."""
        raise NotImplementedError

    def decision_curve(self, x: np.ndarray) -> np.ndarray:
        """Boolean flags (score > threshold_) for one input, shape (n,)."""
        check_is_fitted(self, "threshold_")
        return self.score_curve(x) > self.threshold_

    # -- storage ---------------------------------------------------------------------------------
    def to_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """(JSON-able description, arrays) for pickle-free storage."""
        check_is_fitted(self, self._arrays[0])
        meta: dict[str, Any] = {"threshold_": self.threshold_, "n_support_": self.n_support_,
                                "calibrated_": self.calibrated_}
        meta.update({name: getattr(self, name) for name in _LOO_FIELDS if hasattr(self, name)})
        arrays = {"loo_peaks_": self.loo_peaks_} if hasattr(self, "loo_peaks_") else {}
        meta.update(kind=self.kind, params=self.get_params(deep=False))
        meta.update({name: getattr(self, name) for name in self._scalars})
        arrays.update({name: getattr(self, name) for name in self._arrays})
        arrays.update({name: getattr(self, name) for name in self._optional_arrays
                       if hasattr(self, name)})
        return meta, arrays

    @classmethod
    def from_arrays(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Detector:
        """Inverse of `to_arrays`; `FileFormatError` names a missing field or a bad shape."""
        scalars = {"n_support_": int, "threshold_": float, "calibrated_": bool, **cls._scalars}
        try:
            det = cls(**meta["params"])
            for name in cls._arrays + tuple(n for n in cls._optional_arrays if n in arrays):
                setattr(det, name, np.asarray(arrays[name], dtype=float))
            for name, kind in scalars.items():
                setattr(det, name, kind(meta[name]))
        except (KeyError, TypeError) as exc:
            raise FileFormatError(
                f"{cls.__name__} record is missing or has a bad field: {exc}"
            ) from None
        det._check_loaded()
        for name in _LOO_FIELDS:
            if name in meta:
                setattr(det, name, float(meta[name]))
        if "loo_peaks_" in arrays:
            det.loo_peaks_ = np.asarray(arrays["loo_peaks_"], dtype=float)
        return det

    def _check_loaded(self) -> None:
        """Raise `FileFormatError` unless the loaded arrays fit together (and set derived state)."""
