"""Revert-motion models on held-out reverts (issue 20, item 4): false alarms and second collisions.

Every revert execution ("revert:..." segments) of a campaign's training runs (`TRAINING`: the
`artefacts/<task>/training` dataset of a results directory of another seed) is run through the
revert models of each library (`LIBRARY` directories, trained with `--monitor-reverts` on another
seed, in whatever frame), with the campaign's monitor settings:

- as recorded (nominal reverts after scripted flags and real pushes): does it raise a false alarm?
- with an injected force pulse, a second collision during the revert: a half-sine of 20-60 N in a
  random direction lasting 0.1-0.3 s, its onset at 20-80 % of the execution (the same pulses for
  every library, drawn from `--seed`). Detected: a flag after the onset and within 0.5 s of the
  pulse's end, none before it.

    python benchmarks/revert_motions.py RESULTS_9100/artefacts/pick_and_place/training \
        RESULTS_5_GOAL/artefacts/pick_and_place/libraries/shdp-f2-goal-c... \
        RESULTS_5_PATH/artefacts/pick_and_place/libraries/shdp-f2-goal-c...
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from revertive.experiments.pipeline import DEFAULT_MONITOR_PARAMS
from revertive.experiments.scoring import wilson_interval
from revertive.introspection import SkillLibrary
from revertive.io import Dataset
from revertive.task.recovery import REVERT_PREFIX

RATE_HZ = 200.0


def revert_executions(training: Path) -> list[tuple[str, np.ndarray, np.ndarray]]:
    ds = Dataset.open(training)
    return [(skill, X, goal) for name in ds.names for skill, X, goal in ds.load(name).executions()
            if skill.startswith(REVERT_PREFIX)]


def pulses(n: int, seed: int) -> list[tuple[float, float, int, np.ndarray]]:
    """(onset fraction, peak force N, duration in samples, unit direction) per execution."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        d = rng.normal(size=3)
        out.append((rng.uniform(0.2, 0.8), rng.uniform(20, 60),
                    int(rng.uniform(0.1, 0.3) * RATE_HZ), d / np.linalg.norm(d)))
    return out


def with_pulse(X: np.ndarray, pulse: tuple[float, float, int, np.ndarray]) -> tuple[np.ndarray, int, int]:
    at, magnitude, duration, direction = pulse
    i0 = int(at * len(X))
    i1 = min(len(X), i0 + duration)
    Y = X.copy()
    Y[i0:i1, 7:10] += magnitude * np.sin(np.linspace(0, np.pi, duration))[: i1 - i0, None] * direction
    return Y, i0, i1


def score(library: SkillLibrary, executions, drawn) -> dict:
    monitor = library.monitor(**DEFAULT_MONITOR_PARAMS)
    n = false_alarms = detected = 0
    delays = []
    for (skill, X, goal), pulse in zip(executions, drawn, strict=True):
        if skill not in library:
            continue
        n += 1
        false_alarms += any(v.anomalous for v in monitor.run(skill, X, goal))
        Y, i0, i1 = with_pulse(X, pulse)
        flags = [i for i, v in enumerate(monitor.run(skill, Y, goal)) if v.anomalous]
        if flags and flags[0] >= i0 and flags[0] < i1 + int(0.5 * RATE_HZ):
            detected += 1
            delays.append((flags[0] - i0) / RATE_HZ)
    return {"n": n, "false_alarms": false_alarms, "detected": detected,
            "median_delay_s": float(np.median(delays)) if delays else float("nan")}


def _ci(k: int, n: int) -> str:
    lo, hi = wilson_interval(k, n)
    return f"{k}/{n} [{lo:.2f}-{hi:.2f}]"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("training", type=Path)
    ap.add_argument("libraries", type=Path, nargs="+")
    ap.add_argument("--seed", type=int, default=2024)
    args = ap.parse_args()
    executions = revert_executions(args.training)
    drawn = pulses(len(executions), args.seed)
    print("| library | revert frame | held-out reverts with a false alarm | pulses detected | "
          "median delay (s) |\n|---|---|---|---|---|")
    for path in args.libraries:
        lib = SkillLibrary.load(path)
        r = score(lib, executions, drawn)
        print(f"| {path.name} | {lib.frame_of(REVERT_PREFIX)} | {_ci(r['false_alarms'], r['n'])} | "
              f"{_ci(r['detected'], r['n'])} | {r['median_delay_s']:.3f} |")


if __name__ == "__main__":
    main()
