"""Scoring campaign trials against the injectors' ground truth, in the paper's Table I terms.

A trial record's `result` holds `success` (the simulator's physical check at the end), the fired
`disturbances` (ground truth: onset `t`, `node`, ...) and the monitor's `flags` (`t`, `node`).
Flags are matched to onsets by `revertive.introspection.metrics` (a flag within
[onset, onset + tolerance] is a true positive). Per-node scores group each onset by the node it
hit; a flag that matches an onset counts for that onset's node, any other flag for the node that
was running when it fired. "Recovery rate" is the fraction of disturbed trials whose task
succeeded physically; it is what the paper reports as F in Table I.

Cells are per (task, disturbance, condition, model, policy). Trials of one spec index run under
every policy on the same seed stream, so each is paired with its counterfactual twin, the trial of
policy "none" (the executor never acts): the rescue rate is the success rate among the trials
whose twin failed, the harm rate the failure rate among those whose twin succeeded. Every rate
comes with a 95 % Wilson interval (`wilson_interval`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from revertive.experiments.conditions import COUNTERFACTUAL_POLICY, STOP_POLICY
from revertive.introspection.metrics import false_alarms_per_minute, score_detections

DEFAULT_TOLERANCE_S = 1.0
#: The two-sided 95 % normal quantile of the Wilson intervals.
_Z95 = 1.959963984540054


def wilson_interval(k: int, n: int, z: float = _Z95) -> tuple[float, float]:
    """The Wilson score interval of a proportion k / n ((nan, nan) when n is 0)."""
    if n == 0:
        return (float("nan"), float("nan"))
    p, z2 = k / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    # at k = 0 and k = n the bounds are exactly 0 and 1 (rounding would leave them a hair inside)
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return (lo, hi)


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
    policy: str = "revert"
    recovery_ci: tuple[float, float] = (float("nan"), float("nan"))
    #: Trials whose counterfactual twin (policy "none") failed / succeeded (None: no twins).
    n_would_fail: int | None = None
    n_would_succeed: int | None = None
    rescue_rate: float = float("nan")
    rescue_ci: tuple[float, float] = (float("nan"), float("nan"))
    harm_rate: float = float("nan")
    harm_ci: tuple[float, float] = (float("nan"), float("nan"))
    median_completion_s: float = float("nan")
    reverts_per_trial: float = float("nan")
    #: Executions the monitor left wholly unjudged, their total time, and the disturbances whose
    #: onset fell in unjudged time, by reason (warmup included).
    n_unjudged_executions: int = 0
    unjudged_s: float = 0.0
    disturbances_unjudged: dict = field(default_factory=dict)

    def as_row(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in self.__dict__.items()}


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


def _paired_rates(records: list[dict], twins: dict | None) -> dict:
    """Rescue and harm against each record's counterfactual twin (`twins[pair key] -> success`)."""
    if twins is None:
        return {}
    fail, ok = [], []
    for rec in records:
        twin = twins.get(_pair_key(rec["spec"]))
        if twin is not None:
            (ok if twin else fail).append(bool(rec["result"].get("success")))
    rescued, harmed = sum(fail), len(ok) - sum(ok)
    return {
        "n_would_fail": len(fail), "n_would_succeed": len(ok),
        "rescue_rate": rescued / len(fail) if fail else float("nan"),
        "rescue_ci": wilson_interval(rescued, len(fail)),
        "harm_rate": harmed / len(ok) if ok else float("nan"),
        "harm_ci": wilson_interval(harmed, len(ok)),
    }


def _unjudged_counts(records: list[dict]) -> dict:
    n_exec, seconds, onsets = 0, 0.0, {}
    for rec in records:
        res = rec["result"]
        for span in res.get("unjudged", []):
            if span["reason"] != "warmup":
                n_exec += 1
                seconds += float(span["duration_s"])
        for d in res.get("disturbances", []):
            if d.get("unjudged"):
                onsets[d["unjudged"]] = onsets.get(d["unjudged"], 0) + 1
    return {"n_unjudged_executions": n_exec, "unjudged_s": seconds,
            "disturbances_unjudged": dict(sorted(onsets.items()))}


def spec_policy(spec: dict) -> str:
    """A record's policy; records made before policies were paired ran the chart, or stopped."""
    return spec.get("policy") or (STOP_POLICY if spec["condition"] == "no_recovery" else "revert")


def _pair_key(spec: dict) -> tuple:
    return (spec["task"], spec["disturbance"], spec["condition"], spec["model"], spec["index"])


def score_cell(records: list[dict], tolerance: float = DEFAULT_TOLERANCE_S,
               twins: dict | None = None) -> CellScores:
    """Scores of the trial records of one cell (same task/disturbance/condition/model/policy).

    `twins`: the success of each spec's counterfactual trial (policy "none"), by `_pair_key`;
    without it the rescue and harm rates are nan.
    """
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
        # a follow-up disturbance (hard regime) is tied to a time, not a node: no node row
        for node in {d["node"] for d in res.get("disturbances", []) if d.get("node")}:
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
    completion = [float(r["result"].get("duration_s", np.nan)) for r in records
                  if r["result"].get("success")]
    extra = {
        "policy": spec_policy(spec),
        "recovery_ci": wilson_interval(sum(successes), len(successes)),
        "median_completion_s": float(np.median(completion)) if completion else float("nan"),
        "reverts_per_trial": float(np.mean([len(r["result"].get("reverts", [])) for r in records])),
        **_paired_rates(records, twins), **_unjudged_counts(records),
    }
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
        **extra,
    )


def score_campaign(
    records: Iterable[dict], tolerance: float = DEFAULT_TOLERANCE_S
) -> list[CellScores]:
    """One `CellScores` per (task, disturbance, condition, model, policy) in the records.

    Cells whose specs have counterfactual twins (policy "none") get rescue and harm rates.
    """
    cells: dict[tuple, list[dict]] = {}
    twins: dict[tuple, bool] = {}
    for rec in records:
        if rec.get("status") != "ok":
            continue
        s = rec["spec"]
        policy = spec_policy(s)
        cells.setdefault((s["task"], s["disturbance"], s["condition"], s["model"], policy),
                         []).append(rec)
        if policy == COUNTERFACTUAL_POLICY:
            twins[_pair_key(s)] = bool(rec["result"].get("success"))
    out = []
    for _, recs in sorted(cells.items()):
        has_twins = any(_pair_key(r["spec"]) in twins for r in recs)
        out.append(score_cell(recs, tolerance, twins if has_twins else None))
    return out
