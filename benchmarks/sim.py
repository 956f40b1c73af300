"""Simulation speed per task: physics steps per second and real-time factor, controller in the loop.

    .venv/bin/python benchmarks/sim.py [--repeats 3]

For each task, one scripted-expert trial (grasp contacts, wrist sensing at 200 Hz, Cartesian
impedance control at every physics step) is timed `repeats` times; the median is printed next to
bare `mj_step` on the same model in the same process (the baseline: what MuJoCo alone costs).
"""

from __future__ import annotations

import argparse
import statistics

from revertive.sim import TASKS, make
from revertive.sim.bench import bare_steps_per_second, trial_speed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(f"{'task':16s} {'timestep':>8s} {'bare steps/s':>13s} {'loop steps/s':>13s} "
          f"{'ratio':>6s} {'real-time x':>11s}")
    for task in TASKS:
        env = make(task, seed=0)
        bare = statistics.median(bare_steps_per_second(env) for _ in range(args.repeats))
        runs = [trial_speed(env, seed) for seed in range(args.repeats)]
        steps = statistics.median(r[0] for r in runs)
        rtf = statistics.median(r[1] for r in runs)
        print(f"{task:16s} {env.timestep * 1e3:6.2f}ms {bare:13.0f} {steps:13.0f} "
              f"{steps / bare:6.2f} {rtf:11.1f}")


if __name__ == "__main__":
    main()
