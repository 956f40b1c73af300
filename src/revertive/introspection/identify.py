"""`SkillIdentifier`: which skill is running? (the paper's nominal classification).

The stream is scored under every skill model at once (`revertive.models.BatchFilter`); the
identified skill is the one with the highest cumulative log-likelihood since the last `reset()`.
`evaluate` measures, on held-out nominal executions, the confusion matrix (final decision per
execution) and the time to correct identification: the first sample index from which the correct
model stays the best until the end of the execution (undefined, NaN, when the final decision is
wrong).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from revertive._validation import check_sample, check_sequences
from revertive.exceptions import ValidationError

__all__ = ["IdentificationReport", "SkillIdentifier", "time_to_identification"]


def time_to_identification(curves: np.ndarray, correct: int) -> float:
    """First index from which column `correct` of L-curves (n, n_models) stays the row maximum."""
    curves = np.asarray(curves, dtype=float)
    best = np.argmax(curves, axis=1) == correct
    if not best[-1]:
        return float("nan")
    wrong = np.flatnonzero(~best)
    return float(wrong[-1] + 1) if wrong.size else 0.0


@dataclass(frozen=True)
class IdentificationReport:
    """Confusion matrix (rows: true skill, columns: identified) and identification times."""

    labels: tuple[str, ...]
    confusion: np.ndarray
    times: dict[str, tuple[float, ...]]  # per true skill, samples to correct identification

    @property
    def accuracy(self) -> float:
        total = self.confusion.sum()
        return float(np.trace(self.confusion) / total) if total else float("nan")

    def mean_time(self, skill: str | None = None) -> float:
        """Mean time to correct identification (samples) over correctly identified executions."""
        vals = [t for s, ts in self.times.items() if skill in (None, s) for t in ts]
        vals = [t for t in vals if np.isfinite(t)]
        return float(np.mean(vals)) if vals else float("nan")


class SkillIdentifier:
    """Online and batch skill identification from a set of fitted models.

    Parameters
    ----------
    models : mapping skill -> fitted model (same n_features_)
    prepare : mapping skill -> callable, optional
        Each skill's whole execution as its model sees it (`SkillLibrary.prepare`: frame,
        quaternion signs, wrench tare), applied in `curves`, `identify` and `evaluate`. The
        online `update` scores one raw stream under every model, so it refuses a `prepare`.
    """

    def __init__(self, models: Mapping[str, object],
                 prepare: Mapping[str, Callable[[np.ndarray], np.ndarray]] | None = None) -> None:
        from revertive.models import BatchFilter

        if not models:
            raise ValidationError("SkillIdentifier needs at least one model")
        if prepare is not None and set(prepare) != set(models):
            raise ValidationError(f"prepare must have one callable per skill {sorted(models)}, "
                                  f"got {sorted(prepare)}")
        self.prepare = None if prepare is None else dict(prepare)
        self.models = dict(models)
        self.labels = tuple(self.models)
        self._filter = BatchFilter([self.models[s] for s in self.labels])
        self.n_features = self._filter.n_features
        self.cum_log_lik = np.zeros(len(self.labels))

    def reset(self) -> None:
        """Forget the stream (call at every skill start)."""
        self._filter.reset()
        self.cum_log_lik = np.zeros(len(self.labels))

    def update(self, x: np.ndarray) -> str:
        """Add one finite sample (n_features,); returns the currently identified skill."""
        if self.prepare is not None:
            raise ValidationError("online identification scores one raw stream under every "
                                  "model; these models see prepared executions (a frame, tare "
                                  "or quaternion signs per skill): use identify or curves on "
                                  "the whole execution")
        x = check_sample(x, self.n_features)
        _, self.cum_log_lik = self._filter.update(x)
        return self.labels[int(np.argmax(self.cum_log_lik))]

    @property
    def best(self) -> str:
        """The currently identified skill."""
        return self.labels[int(np.argmax(self.cum_log_lik))]

    def curves(self, X: np.ndarray) -> np.ndarray:
        """L-curves of one execution under every model, shape (n, n_models)."""
        (X,) = check_sequences([X], n_features=self.n_features, name="X")
        prepared = {s: X if self.prepare is None else self.prepare[s](X) for s in self.labels}
        return np.stack([self.models[s].cumulative_log_likelihood(prepared[s])
                         for s in self.labels], axis=1)

    def identify(self, X: np.ndarray) -> str:
        """The skill with the highest log-likelihood of the whole execution."""
        return self.labels[int(np.argmax(self.curves(X)[-1]))]

    def evaluate(self, data: Mapping[str, Sequence[np.ndarray]]) -> IdentificationReport:
        """Confusion matrix and time to correct identification on labelled executions."""
        index = {s: i for i, s in enumerate(self.labels)}
        unknown = [s for s in data if s not in index]
        if unknown:
            raise ValidationError(f"skills {unknown} have no model; known: {list(self.labels)}")
        confusion = np.zeros((len(self.labels), len(self.labels)), dtype=int)
        times: dict[str, tuple[float, ...]] = {}
        for skill, seqs in data.items():
            ts = []
            for X in seqs:
                curves = self.curves(X)
                confusion[index[skill], int(np.argmax(curves[-1]))] += 1
                ts.append(time_to_identification(curves, index[skill]))
            times[skill] = tuple(ts)
        return IdentificationReport(self.labels, confusion, times)
