"""Cost of re-targeting a learned motion (`DMPMotion.configure`) per integration step.

Every node execution and re-execution re-targets its DMP and integrates the open loop over the
whole motion; with movement_primitives' default 1 ms internal step that was a fifth of the
simulator's preparation time. This compares the default internal step with integrating at the
motion's own `dt` (what `DMPMotion` does), on motions learned from scripted-expert
demonstrations of each task, re-targeted to starts and goals moved by 3 cm: median time per
`configure` over `--repeats` runs, the ratio, and the largest difference of the plans.

    PYTHONPATH=src .venv/bin/python benchmarks/dmp_open_loop.py
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from revertive.sim import make
from revertive.skills.library import MotionLibrary
from revertive.skills.motion import DMPMotion
from revertive.task import load_task


def _internal_step(motion: DMPMotion, int_dt: float = 0.001):
    """`motion._new_dmp` with movement_primitives' default internal step instead of `dt`."""
    from movement_primitives.dmp import CartesianDMP

    return lambda execution_time: CartesianDMP(
        execution_time=execution_time, dt=motion.dt, n_weights_per_dim=motion.n_weights_per_dim,
        alpha_y=motion.alpha_y, beta_y=motion.beta_y, int_dt=int_dt)


def _median_time(motion, start, goal, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        motion.configure(start=start, goal=goal)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--demos", type=int, default=3)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    print(f"{'task/node':28s} {'samples':>7s} {'1 ms (ms)':>10s} {'dt (ms)':>8s} {'ratio':>6s} "
          f"{'max |dq|':>9s} {'max |dp| (mm)':>13s}")
    for task in ("pick_and_place", "drawer"):
        base = load_task(task)
        demos = [make(task, seed=seed).demonstrate() for seed in range(args.demos)]
        library = MotionLibrary.from_recordings(demos, kinds={n.name: n.motion for n in base})
        for node, motion in library.items():
            if not isinstance(motion, DMPMotion):
                continue
            start, goal = motion.demo_start_.copy(), motion.demo_goal_.copy()
            start[:3] += rng.normal(0.0, 0.03, 3)
            goal[:3] += rng.normal(0.0, 0.03, 3)
            t_dt = _median_time(motion, start, goal, args.repeats)
            plan = motion.Y_.copy()
            motion._new_dmp = _internal_step(motion)
            t_1ms = _median_time(motion, start, goal, args.repeats)
            d = plan - motion.Y_
            print(f"{task + '/' + node:28s} {len(plan):7d} {t_1ms * 1e3:10.1f} "
                  f"{t_dt * 1e3:8.1f} {t_1ms / t_dt:6.2f} {np.abs(d[:, 3:]).max():9.2e} "
                  f"{np.abs(d[:, :3]).max() * 1e3:13.4f}")


if __name__ == "__main__":
    main()
