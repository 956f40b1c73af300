"""Evaluate a fitted `SkillLibrary` on a `Dataset` (what `revertive evaluate` calls).

Every labelled execution (contiguous run of one skill label) of a skill the library knows is
replayed through a fresh `OnlineMonitor` sample by sample. A flag is a rising edge of
`Verdict.anomalous` (`revertive.introspection.metrics.flag_times`). In a trial without anomaly
events every flag is a false alarm; in a trial with anomaly events, an execution's onsets are the
anomalies starting inside it and flags are matched to them with
`revertive.introspection.metrics.score_detections` (window `tolerance` seconds after an onset).
Executions of skills the library does not know are counted as unmonitored, never dropped silently.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any, NamedTuple

import numpy as np

from revertive.exceptions import ValidationError
from revertive.io.dataset import Dataset, anomaly_labels


def _onset(event: dict) -> float:
    return float(event.get("onset", event["t"]))


def _pooled(rows: list[dict]) -> dict:
    """False-alarm counts of the nominal executions among `rows`."""
    nominal = [r for r in rows if r["nominal"]]
    n_fa = sum(r["n_flags"] for r in nominal)
    seconds = sum(r["stop"] - r["start"] for r in nominal)
    return {
        "n_executions": len(rows),
        "n_nominal_executions": len(nominal),
        "n_false_alarms": n_fa,
        "n_executions_with_false_alarm": sum(r["n_flags"] > 0 for r in nominal),
        "nominal_seconds": seconds,
        "false_alarms_per_minute": 60.0 * n_fa / seconds if seconds > 0 else None,
    }


def _summary(rows: list[dict], tolerance: float) -> dict:
    """`_pooled` plus detection scores of the labelled executions among `rows`."""
    from revertive.introspection.metrics import score_detections

    labelled = [r for r in rows if not r["nominal"]]
    out = _pooled(rows)
    if labelled:
        rep = score_detections([(r["onsets"], r["flags"]) for r in labelled], tolerance)
        m = rep.micro
        out.update(
            n_tp=m.n_tp,
            n_fp=m.n_fp,
            n_fn=m.n_fn,
            precision=m.precision,
            recall=m.recall,
            f=m.f,
            median_delay=None if np.isnan(m.median_delay) else m.median_delay,
        )
    else:
        out.update(
            n_tp=0, n_fp=0, n_fn=0, precision=None, recall=None, f=None, median_delay=None
        )
    return out


class ReplayedExecution(NamedTuple):
    """One execution replayed through a monitor: its trial, skill, times (n,), verdicts, the
    labelled anomaly onsets inside it, and whether its trial has no anomaly labels at all."""

    trial: str
    skill: str
    t: np.ndarray
    verdicts: list
    onsets: list[float]
    nominal_trial: bool


def replay_executions(library: Any, dataset: Dataset, names: Sequence[str], monitor: Any,
                      unmonitored: dict[str, int] | None = None) -> Iterator[ReplayedExecution]:
    """Every execution in trials `names` of a skill the library knows, replayed through
    `monitor`, in the dataset's order. The executions of other skills are counted per skill in
    `unmonitored`; no execution at all is an error (raised once the trials are exhausted)."""
    n_replayed = 0
    for name in names:
        rec = dataset.load(name)
        onsets = [_onset(e) for e in anomaly_labels(rec)]
        for (skill, a, b), goal in zip(rec.segments(), rec.segment_goals(), strict=True):
            if skill not in library:
                if unmonitored is not None:
                    unmonitored[skill] = unmonitored.get(skill, 0) + 1
                continue
            verdicts = monitor.run(skill, rec.X[a:b], goal if monitor.uses_goal else None)
            t = np.asarray(rec.t[a:b], dtype=float)
            n_replayed += 1
            yield ReplayedExecution(name, skill, t, verdicts,
                                    [o for o in onsets if t[0] <= o <= t[-1]], not onsets)
    if not n_replayed:
        raise ValidationError(
            f"no execution of a skill the library knows ({list(library)}) in "
            f"trials {list(names)}; skills there: {dataset.skills(list(names))}"
        )


def _replay(library: Any, monitor: Any, dataset: Dataset, chosen: list[str]
            ) -> tuple[list[dict], dict[str, int]]:
    """Every execution of `chosen` replayed through `monitor`: one row each (flags, onsets), and
    the executions of skills the library does not know, counted per skill."""
    from revertive.introspection.metrics import flag_times

    executions, unmonitored = [], {}
    for ex in replay_executions(library, dataset, chosen, monitor, unmonitored):
        flags = flag_times([v.anomalous for v in ex.verdicts], ex.t)
        executions.append(
            {
                "trial": ex.trial,
                "skill": ex.skill,
                "start": float(ex.t[0]),
                "stop": float(ex.t[-1]),
                "nominal": ex.nominal_trial,
                "n_samples": int(ex.t.size),
                "n_flags": int(len(flags)),
                "first_flag_t": float(flags[0]) if len(flags) else None,
                "flags": [float(f) for f in flags],
                "onsets": ex.onsets,
            }
        )
    return executions, unmonitored


def evaluate_library(
    library: Any,
    dataset: Dataset,
    names: Sequence[str] | None = None,
    *,
    tolerance: float = 1.0,
    debounce: int | None = None,
    warmup: int | None = None,
) -> dict:
    """False alarms on nominal trials and detection on labelled anomalous ones, per skill.

    `debounce` and `warmup` left None take the library's monitor settings (a preset's), so the
    evaluation replays the monitor that `library.monitor()` deploys.

    Returns a JSON-ready dict: "per_skill" {skill: {n_executions, n_nominal_executions,
    n_false_alarms, n_executions_with_false_alarm, nominal_seconds, false_alarms_per_minute,
    n_tp, n_fp, n_fn, precision, recall, f, median_delay}}, "overall" (the same, pooled),
    "unmonitored" {skill: executions}, "trials" (per execution: trial, skill, start, stop,
    n_flags, first_flag_t, onsets).
    """
    if tolerance <= 0:
        raise ValidationError(f"tolerance must be > 0 seconds, got {tolerance!r}")
    chosen = dataset.names if names is None else list(names)
    monitor = library.monitor(debounce=debounce, warmup=warmup)
    executions, unmonitored = _replay(library, monitor, dataset, chosen)
    skills = list(dict.fromkeys(r["skill"] for r in executions))
    return {
        "per_skill": {s: _summary([r for r in executions if r["skill"] == s], tolerance)
                      for s in skills},
        "overall": _summary(executions, tolerance),
        "unmonitored": unmonitored,
        "trials": executions,
        "tolerance": tolerance,
    }


def leave_one_out_evaluation(
    dataset: Dataset,
    names: Sequence[str] | None = None,
    progress: Callable[[str], None] | None = None,
    **library_params: Any,
) -> dict:
    """For every trial: fit a `SkillLibrary(**library_params)` on the *nominal* trials among the
    others and evaluate it on that trial (trials with anomaly labels are never trained on).
    `progress` is called with each test trial's name after its fold.

    Returns {"folds": [{"test", "train", "result"}], "overall": counts pooled over the folds}.
    """
    from revertive.introspection import SkillLibrary

    folds, rows = [], []
    for split in dataset.leave_one_out(names):
        train = [n for n in split.train if not dataset.info(n).has_anomalies]
        if not train:
            raise ValidationError(f"fold {split.test!r}: no nominal trial left to train on")
        # Recordings, not arrays: they carry the goals a goal-frame library needs
        library = SkillLibrary(**library_params).fit([dataset.load(n) for n in train],
                                                     trial_names=train)
        result = evaluate_library(library, dataset, [split.test])
        folds.append({"test": split.test, "train": train, "result": result})
        rows += result["trials"]
        if progress is not None:
            progress(split.test)
    return {"folds": folds, "overall": _pooled(rows)}


def format_evaluation(result: dict) -> str:
    """Text table of `evaluate_library`'s result."""
    lines = [
        f"{'skill':<20} {'runs':>5} {'nominal':>7} {'FA':>5} {'runs w/ FA':>10} "
        f"{'FA/min':>8} {'TP':>4} {'FN':>4} {'recall':>7} {'delay s':>8}"
    ]
    rows = list(result["per_skill"].items()) + [("(all)", result["overall"])]
    for skill, s in rows:
        fpm = s["false_alarms_per_minute"]
        rec = s["recall"]
        delay = s["median_delay"]
        lines.append(
            f"{skill:<20} {s['n_executions']:>5} {s['n_nominal_executions']:>7} "
            f"{s['n_false_alarms']:>5} {s['n_executions_with_false_alarm']:>10} "
            f"{'-' if fpm is None else f'{fpm:.2f}':>8} {s['n_tp']:>4} {s['n_fn']:>4} "
            f"{'-' if rec is None or np.isnan(rec) else f'{rec:.2f}':>7} "
            f"{'-' if delay is None else f'{delay:.3f}':>8}"
        )
    if result["unmonitored"]:
        lines.append(f"unmonitored (skill not in the library): {result['unmonitored']}")
    return "\n".join(lines)
