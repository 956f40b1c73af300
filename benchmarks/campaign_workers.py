"""Campaign trial throughput: trials limited to one BLAS thread against threaded BLAS.

usage: python benchmarks/campaign_workers.py SEED N REPEATS OUT [MODELS]

Prepares the quick hard plan of pick-and-place for SEED once (under OUT/prep-SEED, reused), then
runs the first N trials of the several-per-node push cell under `revert` through `run_campaign`
with two workers, REPEATS times each way, alternating: as campaigns run them (one BLAS / OpenMP
thread a trial, `revertive._parallel.single_threaded`) and with BLAS allowed every core. Prints the
wall time of every run, the medians and their ratio, and checks that both ways wrote the same
records. Run it on an otherwise idle machine.
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

from threadpoolctl import threadpool_limits

import revertive.experiments.campaign as campaign
from revertive.experiments.conditions import quick_plan
from revertive.experiments.reproduce import _prepare
from revertive.experiments.trial import simulated_trial


def threaded_trial(spec, context):
    """A trial with BLAS and OpenMP allowed every core (inside the campaign's one-thread limit)."""
    with threadpool_limits(limits=os.cpu_count()):
        return simulated_trial(spec, context)


def _records(root: Path) -> dict:
    return {p.name: json.loads(p.read_text())["result"] for p in sorted((root / "trials").glob("*.json"))}


def main() -> None:
    seed, n, repeats, out = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), Path(sys.argv[4])
    models = tuple(sys.argv[5].split(",")) if len(sys.argv) > 5 else ("shdp", "hmm", "envelope")
    plan = quick_plan(seed=seed, tasks=("pick_and_place",), models=models, policies=("revert",),
                      regime="hard")
    prep_file = out / f"prep-{seed}.json"
    if prep_file.is_file():
        prepared = json.loads(prep_file.read_text())
    else:
        prepared = _prepare("pick_and_place", out / f"prep-{seed}", plan, plan.n_demos, None,
                            lambda *a: None).to_dict()
        prep_file.write_text(json.dumps(prepared, default=str))
    cell = ("pick_and_place", "human", "many_per_node")
    plan = replace(plan, trials={cell: n})
    specs = [s for s in plan.specs() if s.condition == "many_per_node"]
    context = {"prepared": {"pick_and_place": prepared}}
    walls: dict[str, list[float]] = {"one thread": [], "unlimited": []}
    records: dict[str, dict] = {}
    for r in range(repeats):
        for way, trial_fn in (("one thread", simulated_trial), ("unlimited", threaded_trial)):
            root = out / f"run-{way.replace(' ', '-')}"
            shutil.rmtree(root, ignore_errors=True)
            start = time.perf_counter()
            campaign.run_campaign(specs, trial_fn, root, context=context, n_workers=2,
                                  progress=False)
            walls[way].append(time.perf_counter() - start)
            records[way] = _records(root)
            print(f"repeat {r}: {way:10s} {walls[way][-1]:7.1f} s ({len(specs)} trials)", flush=True)
    med = {way: statistics.median(w) for way, w in walls.items()}
    print(f"median: one thread {med['one thread']:.1f} s, unlimited {med['unlimited']:.1f} s, "
          f"ratio unlimited / one thread {med['unlimited'] / med['one thread']:.2f}")
    same = records["one thread"] == records["unlimited"]
    print("records identical both ways:", same)


if __name__ == "__main__":
    main()
