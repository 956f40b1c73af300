"""Cross-validated calibration of detector thresholds for a target false-alarm rate.

The nominal training executions of a skill are split into folds (leave-one-out by default, the
paper's; k folds for many executions, where k refits cost far less than one per execution). For
each fold the skill model is refitted on the other executions; the fold yields their in-sample
L-curves (which define the fold's F1 band) and the held-out L-curves of its own executions. The
fold's detector, fitted on the in-sample curves, scores each held-out curve; its peak score is
what a new nominal execution would look like to the final detector. The threshold is chosen from
those held-out peaks, one per execution (`threshold_for_false_alarm`): a held-out execution
counts as a false alarm iff its peak exceeds the threshold. Reported: the held-out false-alarm
rate (`loo_false_alarm_rate_`) and the margin (`margin_` = threshold - largest held-out peak, in
score units; negative means some held-out execution would have raised an alarm).

Refits run in a process pool (`n_jobs`) and are deterministic: fold f's model gets the seed
`SeedSequence([random_state, f])`, whatever the pool's scheduling. Finished folds are cached on
disk (`cache_dir`) as .npz files keyed by a hash of the data, the model and its parameters.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from revertive._parallel import effective_n_jobs, process_map
from revertive._persist import atomic_savez
from revertive._validation import check_scalar
from revertive.exceptions import FileFormatError, ParameterError, ValidationError
from revertive.introspection.detector import Detector
from revertive.introspection.thresholds import threshold_for_false_alarm

logger = logging.getLogger(__name__)

__all__ = [
    "Fold",
    "fit_and_calibrate",
    "calibrate_curve_detector",
    "calibrate_envelope",
    "calibration_statistics",
    "cross_validation_folds",
    "fit_skill_model",
    "fold_indices",
    "fold_seed",
    "heldout_outliers",
    "set_calibrated_threshold",
]


@dataclass(frozen=True)
class Fold:
    """One fold: in-sample L-curves of its training executions, L-curves of its held-out ones."""

    heldout: tuple[int, ...]
    train_curves: tuple[np.ndarray, ...]
    heldout_curves: tuple[np.ndarray, ...]


def fold_indices(n: int, n_folds: int | None = None) -> list[np.ndarray]:
    """Held-out execution indices of each fold: execution i in fold i mod k (None: one per fold).

    Interleaved, not contiguous: executions usually come grouped by how they were recorded
    (nominal runs, then runs with reverts), and every fold should hold out some of each.
    """
    if n < 2:
        raise ValidationError(f"cross-validated calibration needs at least 2 nominal executions, got {n}")
    if n_folds is not None:
        check_scalar(n_folds, "n_folds", kind=int, min_val=2)
    k = n if n_folds is None else min(n_folds, n)
    return [np.arange(f, n, k) for f in range(k)]


def fold_seed(random_state: int, fold: int) -> int:
    """The model seed of one fold, independent of scheduling."""
    return int(np.random.SeedSequence([int(random_state), int(fold)]).generate_state(1)[0])


def fit_skill_model(model: str, params: dict, seed: int, sequences: list[np.ndarray],
                    n_attempts: int = 3, cache_dir: str | os.PathLike | None = None
                    ) -> tuple[Any, list[np.ndarray]]:
    """Fit `make_model(model, **params)` and return it with its in-sample L-curves.

    With `cache_dir`, the fitted model is stored there as a model file keyed by a hash of the
    data, the model, its parameters and the seed, and loaded instead of refitted next time.

    EM or variational fits occasionally end in a degenerate state (a covariance that is not
    positive definite, NaN weights) for an unlucky initialisation; such a fit is retried with the
    next derived seed (`SeedSequence([seed, attempt])`, deterministic) up to `n_attempts` times,
    with a logged warning. The last error is raised if every attempt fails.
    """
    from revertive.models import load_model, make_model

    path = None
    if cache_dir is not None:
        Path(cache_dir).mkdir(parents=True, exist_ok=True)
        key = _fold_key(model, params, seed, sequences[:-1], sequences[-1:])
        path = Path(cache_dir) / f"model-{key}.npz"
        if path.exists():
            try:
                est = load_model(path)
                return est, [np.asarray(est.cumulative_log_likelihood(X), dtype=float)
                             for X in sequences]
            except (FileFormatError, ValidationError):  # a bad cache entry is refitted
                pass
    last: Exception | None = None
    for attempt in range(n_attempts):
        s = seed if attempt == 0 else fold_seed(seed, attempt)
        try:
            est = make_model(model, random_state=s, **params).fit(sequences)
            curves = [np.asarray(est.cumulative_log_likelihood(X), dtype=float) for X in sequences]
        except (ValidationError, FloatingPointError, np.linalg.LinAlgError) as exc:
            if isinstance(exc, ParameterError) or "bad parameters" in str(exc):
                raise  # a user error, not an unlucky start: the same on every attempt
            logger.warning("%s fit failed with seed %d (%s); retrying", model, s, exc)
            last = exc
            continue
        if all(np.all(np.isfinite(c)) for c in curves):
            if path is not None:
                est.save(path)  # atomic: a crashed run never leaves a half-written entry
            return est, curves
        last = ValidationError(f"{model} fit with seed {s} gives non-finite training L-curves")
        logger.warning("%s; retrying", last)
    raise ValidationError(f"{model} fit failed {n_attempts} times; last error: {last}")


def _fit_fold(model: str, params: dict, seed: int, train: list[np.ndarray],
              heldout: list[np.ndarray]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    est, curves = fit_skill_model(model, params, seed, train)
    return curves, [np.asarray(est.cumulative_log_likelihood(X), dtype=float) for X in heldout]


def _fold_key(model: str, params: dict, seed: int, train: list[np.ndarray],
              heldout: list[np.ndarray]) -> str:
    h = hashlib.sha256()
    h.update(json.dumps({"model": model, "params": params, "seed": seed}, sort_keys=True,
                        default=str).encode())
    for X in [*train, *heldout]:
        h.update(str(X.shape).encode())
        h.update(np.ascontiguousarray(X, dtype=np.float64).tobytes())
    return h.hexdigest()[:32]


def _load_cached(path: Path, n_train: int, n_heldout: int
                 ) -> tuple[list[np.ndarray], list[np.ndarray]] | None:
    try:
        with np.load(path) as f:
            curves = [f[f"train_{j}"] for j in range(n_train)]
            return curves, [f[f"heldout_{j}"] for j in range(n_heldout)]
    except (OSError, KeyError, ValueError):  # unreadable or partial cache entry: recompute
        return None


def _run_folds(jobs: list[tuple[int, tuple]], n_jobs: int
               ) -> dict[int, tuple[list[np.ndarray], list[np.ndarray]]]:
    """`_fit_fold` of every (fold, arguments) job, in this process or `n_jobs` processes."""
    results = process_map(_fit_fold, [args for _, args in jobs], n_jobs)
    return {f: r for (f, _), r in zip(jobs, results, strict=True)}


def cross_validation_folds(
    sequences: Sequence[np.ndarray],
    model: str,
    model_params: dict[str, Any] | None = None,
    *,
    n_folds: int | None = None,
    random_state: int = 0,
    n_jobs: int | None = 1,
    cache_dir: str | os.PathLike | None = None,
) -> list[Fold]:
    """Refit `make_model(model, **model_params)` once per fold, without the fold's executions.

    Parameters
    ----------
    sequences : list of (n_i, n_features) arrays, at least 2.
    model, model_params : passed to `revertive.models.make_model`.
    n_folds : int >= 2 or None (leave-one-out); folds as in `fold_indices`.
    random_state : int, base seed of the folds.
    n_jobs : processes for the refits (1 = in this process, None or -1 = all CPUs).
    cache_dir : directory for cached folds (created if needed), or None.

    Returns
    -------
    list of `Fold`, in fold order.
    """
    seqs = list(sequences)
    folds = fold_indices(len(seqs), n_folds)
    params = dict(model_params or {})
    n_jobs = effective_n_jobs(n_jobs)
    cache = Path(cache_dir) if cache_dir is not None else None
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)

    jobs = []
    results: dict[int, tuple[list[np.ndarray], list[np.ndarray]]] = {}
    paths: dict[int, Path] = {}
    for f, idx in enumerate(folds):
        out = set(idx.tolist())
        train = [X for j, X in enumerate(seqs) if j not in out]
        heldout = [seqs[j] for j in idx]
        seed = fold_seed(random_state, f)
        if cache is not None:
            paths[f] = cache / f"fold-{_fold_key(model, params, seed, train, heldout)}.npz"
            hit = _load_cached(paths[f], len(train), len(heldout)) if paths[f].exists() else None
            if hit is not None:
                results[f] = hit
                continue
        jobs.append((f, (model, params, seed, train, heldout)))

    results.update(_run_folds(jobs, n_jobs))
    if cache is not None:
        for f, _ in jobs:
            curves, held = results[f]
            atomic_savez(paths[f], **{f"heldout_{j}": c for j, c in enumerate(held)},
                         **{f"train_{j}": c for j, c in enumerate(curves)})
    return [Fold(tuple(idx.tolist()), tuple(results[f][0]), tuple(results[f][1]))
            for f, idx in enumerate(folds)]


def set_calibrated_threshold(detector: Any, peaks: np.ndarray, target_false_alarm: float,
                             confidence: float | None = None) -> Any:
    """Set `threshold_`, `loo_peaks_`, `loo_false_alarm_rate_`, `margin_` from held-out peaks."""
    peaks = np.asarray(peaks, dtype=float)
    detector.threshold_ = threshold_for_false_alarm(peaks, target_false_alarm, confidence)
    detector.loo_peaks_ = peaks
    detector.loo_false_alarm_rate_ = float(np.mean(peaks > detector.threshold_))
    detector.margin_ = float(detector.threshold_ - np.max(peaks))
    detector.calibrated_ = True
    return detector


def heldout_outliers(peaks: np.ndarray, ratio: float) -> np.ndarray:
    """Indices of held-out peaks above `ratio` times the median peak (non-finite ones too).

    Such an execution is unlike every other one (in the simulator's training runs: a revert that
    ran the hand into the drawer, a pull dragged against the end stop), and one of them sets a
    tail-fitted threshold orders of magnitude above the typical peak. None are returned when the
    median is not positive (no scale to compare with) or when they would be half the peaks or
    more (then they are the norm, not outliers).
    """
    peaks = np.asarray(peaks, dtype=float)
    finite = peaks[np.isfinite(peaks)]
    if finite.size == 0:
        return np.arange(0)
    med = float(np.median(finite))
    if med <= 0:
        return np.flatnonzero(~np.isfinite(peaks))
    out = np.flatnonzero(~np.isfinite(peaks) | (peaks > ratio * med))
    return out if 2 * out.size < peaks.size else np.arange(0)


#: A threshold more than this multiple of the largest held-out peak is "far outside" the peaks.
FAR_THRESHOLD_RATIO = 10.0


def calibration_statistics(detector: Any, n_executions: int, n_folds: int | None,
                           target_false_alarm: float) -> dict[str, Any]:
    """A calibrated detector's held-out peaks, its folds and warnings about what they can tell.

    Warned: a false-alarm estimate that is zero by construction (fewer held-out peaks than one
    over the target: the threshold is at least the largest peak, so no held-out execution can
    exceed it); folds that train on a single execution (no spread to learn from); a threshold
    more than `FAR_THRESHOLD_RATIO` times the largest held-out peak.
    """
    peaks = np.asarray(detector.loo_peaks_, dtype=float)
    folds = fold_indices(n_executions, n_folds)
    train_sizes = [n_executions - len(idx) for idx in folds]
    warnings = []
    if n_executions * target_false_alarm < 1:
        warnings.append(
            f"held-out false-alarm rate {detector.loo_false_alarm_rate_:.3f} is zero by "
            f"construction: {n_executions} held-out peaks cannot resolve a target of "
            f"{target_false_alarm:g} (needs {int(np.ceil(1 / target_false_alarm))}); the "
            "threshold extrapolates the peaks' tail")
    if min(train_sizes) < 2:
        warnings.append(f"{sum(s < 2 for s in train_sizes)} of {len(folds)} calibration folds "
                        "train on a single execution")
    top = float(np.max(peaks))
    if top > 0 and detector.threshold_ > FAR_THRESHOLD_RATIO * top:
        warnings.append(f"threshold {detector.threshold_:.4g} is {detector.threshold_ / top:.0f} "
                        f"times the largest held-out peak ({top:.4g}): the peaks vary so much "
                        "that anomalies far above nominal may pass unflagged")
    return {"n_folds": len(folds), "fold_train_sizes": train_sizes,
            "heldout_peaks": peaks.tolist(), "warnings": warnings}


def calibrate_curve_detector(detector: Any, folds: Sequence[Fold], target_false_alarm: float,
                             confidence: float | None = None) -> Any:
    """Calibrate a fitted F1/F2/gradient detector on cross-validation folds (in place; returns it).

    `loo_peaks_[i]` is execution i's held-out peak (the folds together hold out each execution once).
    """
    n = sum(len(fold.heldout) for fold in folds)
    peaks = np.full(n, np.nan)
    for fold in folds:
        fold_detector = detector.clone().fit(list(fold.train_curves))
        for i, curve in zip(fold.heldout, fold.heldout_curves, strict=True):
            peaks[i] = float(np.max(fold_detector.score_curve(curve)))
    return set_calibrated_threshold(detector, peaks, target_false_alarm, confidence)


def calibrate_envelope(detector: Detector, sequences: Sequence[np.ndarray],
                       target_false_alarm: float, confidence: float | None = None,
                       n_folds: int | None = None) -> Detector:
    """Calibrate a fitted detector that reads samples (the envelope) by cross-validation on the
    raw executions (no model). `confidence` None takes the detector's own
    `calibration_confidence`, if it has one."""
    if confidence is None:
        confidence = getattr(detector, "calibration_confidence", None)
    seqs = list(sequences)
    peaks = np.full(len(seqs), np.nan)
    for idx in fold_indices(len(seqs), n_folds):
        out = set(idx.tolist())
        fold_detector = detector.clone().fit([X for j, X in enumerate(seqs) if j not in out])
        for i in idx:
            peaks[i] = float(np.max(fold_detector.score_curve(seqs[i])))
    return set_calibrated_threshold(detector, peaks, target_false_alarm, confidence)


def fit_and_calibrate(detector: Detector, sequences: Sequence[np.ndarray],
                      curves: Sequence[np.ndarray], folds: Callable[[], Sequence[Fold]],
                      target_false_alarm: float, confidence: float | None = None,
                      n_folds: int | None = None) -> Detector:
    """Fit `detector` on what it reads (`Detector.reads`: the executions' samples, or the skill
    model's in-sample L-curves) and calibrate it by cross-validation (in place; returns it).

    `folds()` builds the model refits the curve detectors are calibrated on; it is called only
    for those (a detector of samples needs no model refits).
    """
    if detector.reads == "samples":
        detector.fit(list(sequences))
        return calibrate_envelope(detector, sequences, target_false_alarm, confidence, n_folds)
    detector.fit(list(curves))
    return calibrate_curve_detector(detector, folds(), target_false_alarm, confidence)
