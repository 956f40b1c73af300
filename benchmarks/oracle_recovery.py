"""Recovery with perfect detection: the campaign's trials with flags at the true onsets.

Runs the same trial specs (same seeds, layouts, disturbances) as `revertive reproduce`, but the
monitor is `GroundTruthMonitor` (a flag at each disturbance's onset, read from the simulator),
so what fails is physics and the revert strategy, not introspection. Needs a results directory
whose artefacts were prepared by `revertive reproduce`:

    .venv/bin/python benchmarks/oracle_recovery.py results/full [--seed 0]
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

from revertive.experiments import trial as trial_module
from revertive.experiments.conditions import PAPER_TRIALS, CampaignPlan
from revertive.experiments.pipeline import GroundTruthMonitor


class _OracleLibrary:
    """Stands in for a SkillLibrary in `simulated_trial`: its monitor reads the ground truth."""

    def __init__(self, envs: list) -> None:
        self._envs = envs

    def monitor(self, **_: object) -> _OracleMonitor:
        return _OracleMonitor(self._envs)


class _OracleMonitor:
    def __init__(self, envs: list) -> None:
        self._envs, self._inner = envs, None

    def start(self, skill: str) -> None:
        if self._inner is None:  # the trial's simulator exists by the first start
            self._inner = GroundTruthMonitor(self._envs[-1])
        self._inner.start(skill)

    def update(self, obs):
        return self._inner.update(obs)

    def stop(self) -> None:
        self._inner.stop()


def failure_kind(result: dict) -> str:
    if result["success"]:
        return "success"
    phys = result["physical"]
    if result["outcome"] == "goal_unreachable" or phys.get("height", 0.0) < -0.1:
        return "object out of reach"
    if result["outcome"] == "precondition_failed" or phys.get("tilt", 0.0) > 1.0:
        return "object on its side"
    return result["outcome"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    tasks = [t for t in ("pick_and_place", "drawer")
             if (args.results / "artefacts" / t / "prepared.json").is_file()]
    prepared = {t: json.loads((args.results / "artefacts" / t / "prepared.json").read_text())
                for t in tasks}
    cells = {k: n for k, n in PAPER_TRIALS.items()
             if k[0] in tasks and k[2] in ("one_per_node", "many_per_node")}
    plan = CampaignPlan(tasks=tuple(tasks), models=("hmm",), trials=cells, seed=args.seed,
                        policies=("revert",))

    import revertive.sim as sim

    envs: list = []
    make = sim.make

    def tracking_make(*a, **k):
        envs.append(make(*a, **k))
        return envs[-1]

    sim.make = tracking_make
    trial_module._library = lambda _path: _OracleLibrary(envs)
    outcomes: dict[tuple, collections.Counter] = collections.defaultdict(collections.Counter)
    for spec in plan.specs():
        result = trial_module.simulated_trial(spec, {"prepared": prepared})
        outcomes[(spec.task, spec.disturbance, spec.condition)][failure_kind(result)] += 1
        envs.clear()
    for cell, counts in sorted(outcomes.items()):
        n = sum(counts.values())
        print(f"{'/'.join(cell):40s} recovery {counts['success']}/{n} = {counts['success'] / n:.1%}  "
              + ", ".join(f"{k}: {v}" for k, v in counts.items() if k != "success"))


if __name__ == "__main__":
    main()
