"""How often the monitor's training coverage leaves an execution unjudged, and what it costs.

Re-runs trials of a results directory written by `revertive reproduce` (same specs, seeds and
artefacts; the code on the path), keeps each episode, and counts per cell: executions the
monitor left unmonitored ("outside_coverage"), the disturbances whose onset fell inside one
(detections given up), and whether the trial recovered. Compare with `--coverage 0` (the same
trials, every execution judged) for the false alarms the gate removes:

    .venv/bin/python benchmarks/coverage_gating.py results/full --cell pick_and_place/tool/one_per_node
"""

from __future__ import annotations

import argparse
import collections
import json
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path


def _run(path: str, coverage: float | None) -> dict:
    import revertive.task.executor as executor_module
    from revertive.experiments.campaign import TrialSpec
    from revertive.experiments.trial import simulated_trial

    record = json.loads(Path(path).read_text())
    spec = TrialSpec(**{**record["spec"], "seed_key": tuple(record["spec"]["seed_key"])})
    spec = TrialSpec(**{**spec.__dict__, "params": {**spec.params, "coverage": coverage}})
    root = Path(path).parent.parent
    prepared = {spec.task: json.loads((root / "artefacts" / spec.task / "prepared.json").read_text())}
    episodes = []
    original = executor_module.Executor.run

    def run(self, *args, **kwargs):
        episodes.append(original(self, *args, **kwargs))
        return episodes[-1]

    executor_module.Executor.run = run
    try:
        result = simulated_trial(spec, {"prepared": prepared})
    finally:
        executor_module.Executor.run = original
    events = episodes[-1].events
    gated = []
    for i, e in enumerate(events):
        if e["type"] == "introspection_unavailable" and e.get("error") == "outside_coverage":
            end = next((f["t"] for f in events[i + 1:] if f["type"] in ("anomaly", "node_done", "end")), e["t"])
            start = max(f["t"] for f in events[:i] if f["type"] == "node_start")
            gated.append((start, end, e["node"], e.get("start_distance")))
    onsets = [d["t"] for d in result["disturbances"]]
    missed = sum(1 for t in onsets if any(a <= t <= b for a, b, _, _ in gated))
    false_alarms = sum(1 for f in result["flags"] if not any(t <= f["t"] <= t + 1.0 for t in onsets))
    return {"cell": "/".join(spec.trial_id.split("/")[:4]), "trial": spec.trial_id, "gated": gated,
            "in_gated": missed, "false_alarms": false_alarms, "success": result["success"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path)
    ap.add_argument("--cell", action="append", required=True,
                    help="task/disturbance/condition (repeatable), e.g. pick_and_place/tool/one_per_node")
    ap.add_argument("--model", action="append", default=None, help="default: hmm and shdp")
    ap.add_argument("--coverage", type=float, default=3.0, help="0: judge every execution")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    models = args.model or ["hmm", "shdp"]
    paths = []
    for cell in args.cell:
        for model in models:
            paths += sorted((args.results / "trials").glob(cell.replace("/", "__") + f"__{model}__*.json"))
    if not paths:
        raise SystemExit(f"no trial records for {args.cell} x {models} under {args.results / 'trials'}")
    with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn")) as pool:
        rows = list(pool.map(_run, [str(p) for p in paths], [args.coverage or None] * len(paths)))
    cells: dict[str, list[dict]] = collections.defaultdict(list)
    for r in rows:
        cells[r["cell"]].append(r)
    print(f"coverage={args.coverage or None}")
    for cell, rs in cells.items():
        n_gated = sum(len(r["gated"]) for r in rs)
        print(f"{cell}: {len(rs)} trials, {sum(r['success'] for r in rs)} recovered, "
              f"{sum(r['false_alarms'] for r in rs)} false alarms, {n_gated} executions unjudged "
              f"in {sum(1 for r in rs if r['gated'])} trials, {sum(r['in_gated'] for r in rs)} "
              "disturbances began in one")
        for r in rs:
            for start, end, node, dist in r["gated"]:
                print(f"    {r['trial']}: {node} {start:.1f}-{end:.1f} s, start {dist:.3f} m from training")


if __name__ == "__main__":
    main()
