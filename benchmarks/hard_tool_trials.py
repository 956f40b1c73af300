"""Hard-regime pick-and-place tool-strike trials (one per node), sHDP-HMM, on a diagnosis seed.

usage: python benchmarks/hard_tool_trials.py SEED N OUT [POLICIES] [FIRST]

The quick plan's preparation for SEED (made once under OUT/prep-SEED and reused), then trials
FIRST..N-1 of the cell under each policy (default none,revert). Writes OUT/SEED/<trial>.json
(the campaign record plus the executor's events, which campaign records leave out) and prints one
line a trial: outcome, stand-ups, reflexes (docs/hard_regime.md, "Stand-ups and the reflex").
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

import revertive.experiments.trial as trial_mod
from revertive.experiments.conditions import quick_plan
from revertive.experiments.reproduce import _prepare


def main() -> None:
    seed, n, out = int(sys.argv[1]), int(sys.argv[2]), Path(sys.argv[3])
    policies = tuple(sys.argv[4].split(",")) if len(sys.argv) > 4 else ("none", "revert")
    first = int(sys.argv[5]) if len(sys.argv) > 5 else 0
    plan = quick_plan(seed=seed, tasks=("pick_and_place",), models=("shdp",), policies=policies,
                      regime="hard")
    plan = replace(plan, trials={("pick_and_place", "tool", "one_per_node"): n})
    prep_file = out / f"prep-{seed}.json"
    if prep_file.is_file():
        prepared = json.loads(prep_file.read_text())
    else:
        prepared = _prepare("pick_and_place", out / f"prep-{seed}", plan, plan.n_demos, 1,
                            lambda *a: None).to_dict()
        prep_file.write_text(json.dumps(prepared, default=str))
    captured: dict = {}
    result = trial_mod.trial_result

    def keep_events(episode, env, *a, **k):
        captured["events"] = episode.events
        return result(episode, env, *a, **k)

    trial_mod.trial_result = keep_events
    (out / str(seed)).mkdir(parents=True, exist_ok=True)
    for spec in (s for s in plan.specs() if s.index >= first):
        rec = trial_mod.simulated_trial(spec, {"prepared": {"pick_and_place": prepared}})
        events = captured.pop("events")
        rec["events"] = [e for e in events if e["type"] not in ("node_start", "node_done")]
        path = out / str(seed) / (spec.trial_id.replace("/", "__") + ".json")
        path.write_text(json.dumps({"spec": spec.to_dict(), "result": rec}, default=str))
        kinds = [e["type"] for e in events]
        print(spec.policy, spec.index, rec["success"], rec["outcome"],
              "stand_ups", kinds.count("stand_up_start"),
              "stand-up reflexes", sum(e["type"] == "anomaly" and e.get("reason") == "reflex"
                                       and e.get("skill") == "" for e in events),
              "reflexes", [(round(r["t"], 1), round(r["force"])) for r in rec["reflexes"]], flush=True)


if __name__ == "__main__":
    main()
