"""Detection metrics on plain lists of anomaly onsets and flag times.

Matching rule (per trial or node execution): each anomaly onset o is matched to the earliest
unused flag f with o <= f <= o + tolerance; a matched flag is a true positive (TP) with detection
delay f - o. Other flags inside some anomaly's window [o, o + tolerance] are duplicates of a
detection (counted in `n_duplicates`, neither TP nor FP). A flag outside every window is a false
positive (FP); an onset with no flag in its window is a false negative (FN). Times may be seconds or
sample indices, as long as onsets, flags and the tolerance use the same unit.

Precision = TP / (TP + FP), recall = TP / (TP + FN), F = their harmonic mean; a ratio with a zero
denominator is NaN. Micro averages pool the counts of all groups; macro averages are the mean of
the per-group values (NaNs ignored).
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence
from dataclasses import dataclass, field

import numpy as np

from revertive.exceptions import ValidationError

__all__ = [
    "DetectionReport",
    "GroupScores",
    "TrialMatch",
    "auroc",
    "false_alarm_mask",
    "false_alarms_per_minute",
    "flag_times",
    "match_trial",
    "prf",
    "roc_curve",
    "score_detections",
]


@dataclass(frozen=True)
class TrialMatch:
    """Outcome of matching one trial's flags to its anomaly onsets."""

    n_tp: int
    n_fp: int
    n_fn: int
    n_duplicates: int
    delays: tuple[float, ...]


def _times(values: Sequence[float] | np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(values, dtype=float).reshape(-1)
    if not np.all(np.isfinite(a)):
        bad = int(np.argmax(~np.isfinite(a)))
        raise ValidationError(f"{name} has a non-finite time at index {bad}")
    return np.sort(a)


def flag_times(anomalous: Sequence[bool] | np.ndarray, t: Sequence[float] | np.ndarray | None = None
               ) -> np.ndarray:
    """Times of the rising edges of a boolean flag signal (a run of flags is one flag).

    `t` gives the time of each sample (default: the sample index).
    """
    a = np.asarray(anomalous, dtype=bool).reshape(-1)
    times = np.arange(a.size, dtype=float) if t is None else np.asarray(t, dtype=float).reshape(-1)
    if times.shape != a.shape:
        raise ValidationError(f"t has shape {times.shape} but the flags have shape {a.shape}")
    rising = a & ~np.concatenate([[False], a[:-1]])
    return times[rising]


def match_trial(onsets: Sequence[float], flags: Sequence[float], tolerance: float) -> TrialMatch:
    """Match one trial's flags to its anomaly onsets (see the module docstring for the rule)."""
    if not np.isfinite(tolerance) or tolerance < 0:
        raise ValidationError(f"tolerance must be a finite number >= 0, got {tolerance!r}")
    onsets_a = _times(onsets, "onsets")
    flags_a = _times(flags, "flags")
    used = np.zeros(flags_a.size, dtype=bool)
    delays = []
    n_fn = 0
    for o in onsets_a:
        candidates = np.flatnonzero(~used & (flags_a >= o) & (flags_a <= o + tolerance))
        if candidates.size:
            used[candidates[0]] = True
            delays.append(float(flags_a[candidates[0]] - o))
        else:
            n_fn += 1
    in_window = ~false_alarm_mask(onsets_a, flags_a, tolerance)
    n_dup = int(np.sum(in_window & ~used))
    n_fp = int(np.sum(~in_window))
    return TrialMatch(len(delays), n_fp, n_fn, n_dup, tuple(delays))


def false_alarm_mask(onsets: Sequence[float], flags: Sequence[float], tolerance: float
                     ) -> np.ndarray:
    """Which `flags` (in their order) are false alarms: outside [onset, onset + tolerance] of
    every onset."""
    onsets_a = np.asarray(onsets, dtype=float).reshape(-1)
    flags_a = np.asarray(flags, dtype=float).reshape(-1)
    in_window = np.zeros(flags_a.size, dtype=bool)
    for o in onsets_a:
        in_window |= (flags_a >= o) & (flags_a <= o + tolerance)
    return ~in_window


def prf(n_tp: int, n_fp: int, n_fn: int) -> tuple[float, float, float]:
    """(precision, recall, F) from counts; NaN where a denominator is zero."""
    precision = n_tp / (n_tp + n_fp) if n_tp + n_fp else float("nan")
    recall = n_tp / (n_tp + n_fn) if n_tp + n_fn else float("nan")
    if np.isnan(precision) or np.isnan(recall) or precision + recall == 0:
        f = 0.0 if precision == 0 or recall == 0 else float("nan")
    else:
        f = 2 * precision * recall / (precision + recall)
    return float(precision), float(recall), float(f)


@dataclass(frozen=True)
class GroupScores:
    """Counts and rates of one group (a skill or node), or of everything pooled (micro)."""

    n_trials: int
    n_tp: int
    n_fp: int
    n_fn: int
    n_duplicates: int
    precision: float
    recall: float
    f: float
    delays: tuple[float, ...]

    @property
    def median_delay(self) -> float:
        return float(np.median(self.delays)) if self.delays else float("nan")

    @property
    def mean_delay(self) -> float:
        return float(np.mean(self.delays)) if self.delays else float("nan")


def _group(matches: list[TrialMatch]) -> GroupScores:
    tp = sum(m.n_tp for m in matches)
    fp = sum(m.n_fp for m in matches)
    fn = sum(m.n_fn for m in matches)
    dup = sum(m.n_duplicates for m in matches)
    delays = tuple(d for m in matches for d in m.delays)
    return GroupScores(len(matches), tp, fp, fn, dup, *prf(tp, fp, fn), delays)


@dataclass(frozen=True)
class DetectionReport:
    """Per-group scores plus micro and macro averages."""

    groups: dict[Hashable, GroupScores]
    micro: GroupScores
    macro_precision: float
    macro_recall: float
    macro_f: float
    trials: tuple[TrialMatch, ...] = field(repr=False, default=())


def score_detections(
    trials: Sequence[tuple[Sequence[float], Sequence[float]]],
    tolerance: float,
    groups: Sequence[Hashable] | None = None,
) -> DetectionReport:
    """Score many trials at once.

    Parameters
    ----------
    trials : list of (onsets, flags) pairs, one per trial or node execution; each a list of times.
    tolerance : the matching window length after an onset (same unit as the times).
    groups : optional label per trial (e.g. the skill); default: one group "all".

    Returns
    -------
    DetectionReport
    """
    if groups is None:
        groups = ["all"] * len(trials)
    if len(groups) != len(trials):
        raise ValidationError(f"{len(groups)} group labels for {len(trials)} trials")
    matches = []
    for i, pair in enumerate(trials):
        if len(pair) != 2:
            raise ValidationError(f"trial {i} must be an (onsets, flags) pair, got {pair!r}")
        matches.append(match_trial(pair[0], pair[1], tolerance))
    by_group: dict[Hashable, list[TrialMatch]] = {}
    for g, m in zip(groups, matches, strict=True):
        by_group.setdefault(g, []).append(m)
    scores = {g: _group(ms) for g, ms in by_group.items()}
    with np.errstate(all="ignore"):
        def macro(attr: str) -> float:
            vals = np.array([getattr(s, attr) for s in scores.values()], dtype=float)
            return float(np.nanmean(vals)) if np.any(np.isfinite(vals)) else float("nan")

        return DetectionReport(scores, _group(matches), macro("precision"), macro("recall"),
                               macro("f"), tuple(matches))


def false_alarms_per_minute(n_false_alarms: int, nominal_seconds: float) -> float:
    """False alarms per minute of nominal execution."""
    if not nominal_seconds > 0:
        raise ValidationError(f"nominal_seconds must be > 0, got {nominal_seconds!r}")
    return 60.0 * n_false_alarms / nominal_seconds


def roc_curve(negative_scores: Sequence[float], positive_scores: Sequence[float]
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ROC from a threshold sweep: a case is flagged when its score is >= the threshold.

    Parameters
    ----------
    negative_scores : peak scores of nominal cases (e.g. one per nominal execution).
    positive_scores : peak scores of anomalous cases (e.g. within each anomaly's window).

    Returns
    -------
    fpr, tpr, thresholds : arrays, from the strictest threshold (+inf, nothing flagged) down to
        the loosest (everything flagged).
    """
    neg = np.asarray(negative_scores, dtype=float).reshape(-1)
    pos = np.asarray(positive_scores, dtype=float).reshape(-1)
    if neg.size == 0 or pos.size == 0:
        raise ValidationError(
            f"ROC needs negative and positive cases, got {neg.size} and {pos.size}"
        )
    for name, a in (("negative_scores", neg), ("positive_scores", pos)):
        if np.any(np.isnan(a)):
            raise ValidationError(f"{name} has NaN at index {int(np.argmax(np.isnan(a)))}")
    thresholds = np.concatenate([[np.inf], np.unique(np.concatenate([neg, pos]))[::-1]])
    fpr = np.array([np.mean(neg >= th) for th in thresholds])
    tpr = np.array([np.mean(pos >= th) for th in thresholds])
    return fpr, tpr, thresholds


def auroc(negative_scores: Sequence[float], positive_scores: Sequence[float]) -> float:
    """Area under the ROC curve (trapezoid over the sweep; ties count one half)."""
    fpr, tpr, _ = roc_curve(negative_scores, positive_scores)
    return float(np.trapezoid(tpr, fpr))
