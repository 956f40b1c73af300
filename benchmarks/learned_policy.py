"""Learned revert targets when the given dependency chart is wrong.

Scenario (FakeRobot, pick-and-place): in every episode a push early in `pre_place` knocks the
object out of the hand. The chart handed to the policies is wrong: it says `pre_place` is stable
on its own (no dependency), so reverting there carries nothing to the place zone and the task
fails. Reverting to `pick` fails too (the gripper is still closed on nothing; only `pre_pick` opens
it again), so `pre_pick` is the one target that recovers: the policy has to find it.

Printed: the recovery rate (episode success after the revert) per window of episodes, the
median over independent repeats, for the chart policy (constant), and the learned policy with
the wrong chart as prior and with no prior. Also the final posterior means for `pre_place`.

    .venv/bin/python benchmarks/learned_policy.py [--episodes 60] [--repeats 5] [--window 10]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "task"))
from _task_helpers import (  # noqa: E402  (test scaffolding: world, monitor, scenario)
    WrenchMonitor,
    knocked_out_in_transport_robot,
    wrong_chart_pick_and_place,
)

from revertive.task import Executor, LearnedRevertPolicy, RevertPolicy, TaskGraph  # noqa: E402


def run_episodes(task: TaskGraph, policy, n: int, seed: int) -> np.ndarray:
    ok = np.zeros(n, dtype=bool)
    executor = Executor(max_recoveries_per_node=2)
    for i, rng in enumerate(map(np.random.default_rng, np.random.SeedSequence(seed).spawn(n))):
        robot = knocked_out_in_transport_robot(rng)
        ep = executor.run(task, robot, WrenchMonitor(), policy, rng)
        if hasattr(policy, "update"):
            policy.update(ep)
        ok[i] = ep.success
    return ok


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=60)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--window", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    task = wrong_chart_pick_and_place()
    # The same scenario with the correct chart (pre_place depends on pre_pick_again, conditional).
    right = TaskGraph(task.name, [replace(n, depends_on="pre_pick_again") if n.name == "pre_place" else n
                                  for n in task], task.start)
    makers = {
        "chart (wrong)": lambda: RevertPolicy(),
        "chart (correct)": None,
        "learned, prior=wrong chart": lambda: LearnedRevertPolicy(prior="chart", prior_strength=2.0),
        "learned, no prior": lambda: LearnedRevertPolicy(prior="none"),
    }
    n_windows = args.episodes // args.window
    print(f"recovery rate per window of {args.window} episodes, median of {args.repeats} repeats")
    header = " ".join(f"{f'{w * args.window}-{(w + 1) * args.window}':>7}" for w in range(n_windows))
    print(f"{'policy':<28} {header}  overall")
    t0 = time.perf_counter()
    posteriors = {}
    for name, make in makers.items():
        rates = []
        for r in range(args.repeats):
            seed = args.seed * 1000 + r
            if make is None:
                ok = run_episodes(right, RevertPolicy(), args.episodes, seed)
            else:
                pol = make()
                ok = run_episodes(task, pol, args.episodes, seed)
                if isinstance(pol, LearnedRevertPolicy):
                    posteriors.setdefault(name, []).append(pol.expected("pre_place"))
            rates.append(ok[: n_windows * args.window].reshape(n_windows, args.window).mean(axis=1))
        med = np.median(np.array(rates), axis=0)
        cells = " ".join(f"{v:7.2f}" for v in med)
        print(f"{name:<28} {cells}  {np.median([r.mean() for r in rates]):7.2f}")
    print("\nposterior mean recovery probability of each target for an anomaly in pre_place "
          "(median over repeats):")
    for name, post in posteriors.items():
        targets = post[0].keys()
        print(f"  {name}: " + ", ".join(f"{t}={np.median([p[t] for p in post]):.2f}" for t in targets))
    print(f"\n{args.repeats * len(makers) * args.episodes} episodes in {time.perf_counter() - t0:.1f} s wall")


if __name__ == "__main__":
    main()
