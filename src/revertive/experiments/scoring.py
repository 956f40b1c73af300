"""Scoring campaign trials against the injectors' ground truth, in the paper's Table I terms.

A trial record's `result` holds `success` (the simulator's physical check at the end), the fired
`disturbances` (ground truth: onset `t`, `node`, ...) and the monitor's `flags` (`t`, `node`).
Flags are matched to onsets by `revertive.introspection.metrics` (a flag within
[onset, onset + tolerance] is a true positive). Per-node scores group each onset by the node it
hit; a flag that matches an onset counts for that onset's node, any other flag for the node that
was running when it fired. "Recovery rate" is the fraction of disturbed trials whose task
succeeded physically; it is what the paper reports as F in Table I.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from revertive.introspection.metrics import false_alarms_per_minute, score_detections

DEFAULT_TOLERANCE_S = 1.0


@dataclass(frozen=True)
class CellScores:
    """Scores of one (task, disturbance, condition, model) cell."""

    task: str
    disturbance: str
    condition: str
    model: str
    n_trials: int
    recovery_rate: float
    detection_f: float
    micro_recall: float
    micro_precision: float
    macro_recall: float
    macro_precision: float
    n_disturbances: int
    n_tp: int
    n_fp: int
    n_fn: int
    median_delay_s: float
    trials_without_false_alarm: float
    false_alarms_per_minute: float
    per_node_recovery: dict
    per_node_recall: dict

    def as_row(self) -> dict:
        return dict(self.__dict__)


def _node_pairs(result: dict, tolerance: float) -> dict[str, tuple[list[float], list[float]]]:
    onsets = [(float(d["t"]), str(d["node"])) for d in result.get("disturbances", [])]
    pairs: dict[str, tuple[list[float], list[float]]] = {}
    for t, node in onsets:
        pairs.setdefault(node, ([], []))[0].append(t)
    for flag in result.get("flags", []):
        ft, node = float(flag["t"]), str(flag["node"])
        owner = [n for t, n in onsets if t <= ft <= t + tolerance]
        pairs.setdefault(owner[-1] if owner else node, ([], []))[1].append(ft)
    return pairs


def score_cell(records: list[dict], tolerance: float = DEFAULT_TOLERANCE_S) -> CellScores:
    """Scores of the trial records of one cell (all with the same task/disturbance/condition/model)."""
    spec = records[0]["spec"]
    pairs, groups = [], []
    no_fa, fa_total, nominal_s = 0, 0, 0.0
    node_success: dict[str, list[bool]] = {}
    for rec in records:
        res = rec["result"]
        node_pairs = _node_pairs(res, tolerance)
        for node, (on, fl) in node_pairs.items():
            pairs.append((on, fl))
            groups.append(node)
        trial = score_detections(list(node_pairs.values()) or [([], [])], tolerance)
        no_fa += int(trial.micro.n_fp == 0)
        if not res.get("disturbances"):
            fa_total += trial.micro.n_fp
            nominal_s += float(res.get("duration_s", 0.0))
        for node in {d["node"] for d in res.get("disturbances", [])}:
            node_success.setdefault(node, []).append(bool(res.get("success")))
    rep = score_detections(pairs or [([], [])], tolerance, groups or ["all"])
    per_node_recall = {str(g): s.recall for g, s in rep.groups.items() if s.n_tp + s.n_fn > 0}
    with np.errstate(all="ignore"):
        macro_r = (
            float(np.nanmean(list(per_node_recall.values()))) if per_node_recall else float("nan")
        )
        precisions = [s.precision for s in rep.groups.values()]
        macro_p = float(np.nanmean(precisions)) if np.any(np.isfinite(precisions)) else float("nan")
    successes = [bool(r["result"].get("success")) for r in records]
    return CellScores(
        task=spec["task"],
        disturbance=spec["disturbance"],
        condition=spec["condition"],
        model=spec["model"],
        n_trials=len(records),
        recovery_rate=float(np.mean(successes)) if successes else float("nan"),
        detection_f=rep.micro.f,
        micro_recall=rep.micro.recall,
        micro_precision=rep.micro.precision,
        macro_recall=macro_r,
        macro_precision=macro_p,
        n_disturbances=rep.micro.n_tp + rep.micro.n_fn,
        n_tp=rep.micro.n_tp,
        n_fp=rep.micro.n_fp,
        n_fn=rep.micro.n_fn,
        median_delay_s=rep.micro.median_delay,
        trials_without_false_alarm=no_fa / len(records),
        false_alarms_per_minute=(
            false_alarms_per_minute(fa_total, nominal_s) if nominal_s > 0 else float("nan")
        ),
        per_node_recovery={n: float(np.mean(v)) for n, v in sorted(node_success.items())},
        per_node_recall=per_node_recall,
    )


def score_campaign(
    records: Iterable[dict], tolerance: float = DEFAULT_TOLERANCE_S
) -> list[CellScores]:
    """One `CellScores` per (task, disturbance, condition, model) present in the records."""
    cells: dict[tuple, list[dict]] = {}
    for rec in records:
        if rec.get("status") != "ok":
            continue
        s = rec["spec"]
        cells.setdefault((s["task"], s["disturbance"], s["condition"], s["model"]), []).append(rec)
    return [score_cell(recs, tolerance) for _, recs in sorted(cells.items())]
