"""Compare the trials and scores of two results directories, policy by policy.

    python benchmarks/compare_campaigns.py BEFORE AFTER [--policy revert]

Trials are matched by (task, disturbance, condition, model, index) among AFTER's trials of
`--policy` (condition (ii): "stop"; BEFORE's trials without a policy count as "revert"). Fields
AFTER added (`unjudged`, a disturbance's `unjudged`) are left out; every other field of each
trial's result, and every Table I score of each cell, must be equal. Prints the differences.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from revertive.experiments.campaign import load_records
from revertive.experiments.scoring import score_campaign

NEW_FIELDS = ("unjudged",)
SCORES = ("n_trials", "recovery_rate", "detection_f", "micro_recall", "micro_precision",
          "macro_recall", "macro_precision", "n_tp", "n_fp", "n_fn", "median_delay_s",
          "trials_without_false_alarm", "false_alarms_per_minute", "per_node_recovery",
          "per_node_recall")


def _key(spec: dict) -> tuple:
    return (spec["task"], spec["disturbance"], spec["condition"], spec["model"], spec["index"])


def _policy_of(spec: dict, policy: str) -> str:
    return "stop" if spec["condition"] == "no_recovery" and policy == "revert" else policy


def _strip(result: dict) -> dict:
    out = {k: v for k, v in result.items() if k not in NEW_FIELDS}
    out["disturbances"] = [{k: v for k, v in d.items() if k not in NEW_FIELDS}
                           for d in result.get("disturbances", [])]
    return out


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    ap.add_argument("--policy", default="revert")
    args = ap.parse_args()
    before = {_key(r["spec"]): r for r in load_records(args.before)}
    after = {_key(r["spec"]): r for r in load_records(args.after)
             if r["spec"].get("policy", "revert") == _policy_of(r["spec"], args.policy)}
    n_diff = 0
    for key in sorted(set(before) | set(after)):
        if key not in before or key not in after:
            print("only in", "after" if key in after else "before", key)
            n_diff += 1
        elif _strip(before[key]["result"]) != _strip(after[key]["result"]):
            print("result differs", key)
            n_diff += 1
    print(f"trials compared: {len(set(before) & set(after))}, differing or unmatched: {n_diff}")
    cells_b = {(c.task, c.disturbance, c.condition, c.model): c
               for c in score_campaign(before.values())}
    cells_a = {(c.task, c.disturbance, c.condition, c.model): c
               for c in score_campaign(after.values())}
    n_cell_diff = 0
    for key in sorted(set(cells_a) | set(cells_b)):
        a, b = cells_a.get(key), cells_b.get(key)
        bad = [f for f in SCORES if a is None or b is None
               or not _same(getattr(a, f), getattr(b, f))]
        if bad:
            n_cell_diff += 1
            print("scores differ", key, bad)
    print(f"cells compared: {len(set(cells_a) & set(cells_b))}, differing: {n_cell_diff}")


if __name__ == "__main__":
    main()
