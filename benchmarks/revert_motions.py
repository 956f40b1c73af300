"""Revert-motion models on held-out reverts (issue 20, item 4): false alarms and second collisions.

Every revert execution ("revert:..." segments) of a campaign's training runs (`TRAINING`: the
`artefacts/<task>/training` dataset of a results directory of another seed) is run through the
revert models of each library (`LIBRARY` directories, trained with `--monitor-reverts` on another
seed, in whatever frame), with the campaign's monitor settings:

- as recorded (nominal reverts after scripted flags and real pushes): does it raise a false alarm?
- with an injected force pulse, a second collision during the revert: a half-sine of 20-60 N in a
  random direction lasting 0.1-0.3 s, its onset at 20-80 % of the execution (the same pulses for
  every library, drawn from `--seed`). Detected: a flag after the onset and within 0.5 s of the
  pulse's end, none before it. Seconds become samples at each recording's own rate
  (`Recording.sample_rate`), which must be the rate a library was trained at when it records one.

`--revert-warmup N` gives the reverts' monitors a warmup of N samples (`skill_warmup`, campaigns'
`--revert-warmup`, whose default it takes; 0: the nodes'); the table then also counts the pulses
whose onset falls in it. `--warmup-factor F` flags the crossings of F x the threshold during it
(`warmup_factor`, campaigns' `--revert-warmup-factor`, default likewise; 0: none). `--onset LO HI`
draws the onsets at LO-HI of the execution instead (e.g. `0 0.2`: a collision early in the revert,
what a warmup can miss).

    python benchmarks/revert_motions.py RESULTS_9100/artefacts/pick_and_place/training \
        RESULTS_5_GOAL/artefacts/pick_and_place/libraries/shdp-f2-goal-c... \
        RESULTS_5_PATH/artefacts/pick_and_place/libraries/shdp-f2-goal-c...
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from revertive.events import REVERT_PREFIX
from revertive.exceptions import ValidationError
from revertive.experiments.conditions import CampaignPlan
from revertive.experiments.pipeline import DEFAULT_MONITOR_PARAMS
from revertive.experiments.scoring import wilson_interval
from revertive.introspection import SkillLibrary
from revertive.io import Dataset

#: Relative difference between an execution's rate and its library's training rate tolerated.
RATE_TOLERANCE = 0.01


def revert_executions(training: Path) -> list[tuple[str, np.ndarray, np.ndarray, float]]:
    """(skill, samples, goal, sample rate in Hz) of every revert execution in `training`, the
    rate read from the execution's recording (to 1e-6 Hz: the inverse of a median interval of
    float times is 199.99999999999 Hz, which would cost pulses a sample)."""
    ds = Dataset.open(training)
    out = []
    for name in ds.names:
        rec = ds.load(name)
        reverts = [(s, X, g) for s, X, g in rec.executions() if s.startswith(REVERT_PREFIX)]
        rate = rec.sample_rate()
        if reverts and rate is None:
            raise ValidationError(f"{training}/{name}: fewer than 2 samples, no sample rate")
        out += [(skill, X, goal, round(rate, 6)) for skill, X, goal in reverts]
    return out


def pulses(n: int, seed: int, onset: tuple[float, float] = (0.2, 0.8)
           ) -> list[tuple[float, float, float, np.ndarray]]:
    """(onset fraction, peak force N, duration s, unit direction) per execution."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        d = rng.normal(size=3)
        out.append((rng.uniform(*onset), rng.uniform(20, 60), rng.uniform(0.1, 0.3),
                    d / np.linalg.norm(d)))
    return out


def with_pulse(X: np.ndarray, pulse: tuple[float, float, float, np.ndarray],
               rate_hz: float) -> tuple[np.ndarray, int, int]:
    """`X` with the force pulse added (its duration in samples at `rate_hz`), its first and end
    sample."""
    at, magnitude, duration_s, direction = pulse
    duration = int(duration_s * rate_hz)
    i0 = int(at * len(X))
    i1 = min(len(X), i0 + duration)
    Y = X.copy()
    Y[i0:i1, 7:10] += magnitude * np.sin(np.linspace(0, np.pi, duration))[: i1 - i0, None] * direction
    return Y, i0, i1


def _check_rate(library: SkillLibrary, rate_hz: float, skill: str) -> None:
    trained = library.sample_rate_hz
    if trained is not None and abs(rate_hz / trained - 1) > RATE_TOLERANCE:
        raise ValidationError(f"a {skill} execution is sampled at {rate_hz:.1f} Hz, its library at "
                              f"{trained:.1f} Hz: the monitor's sample counts would mean other times")


def score(library: SkillLibrary, executions, drawn, revert_warmup: int | None = None,
          warmup_factor: float | None = None) -> dict:
    params = dict(DEFAULT_MONITOR_PARAMS)
    if revert_warmup is not None:
        params["skill_warmup"] = {REVERT_PREFIX: revert_warmup}
    if warmup_factor is not None:
        params["warmup_factor"] = warmup_factor
    monitor = library.monitor(**params)
    n = false_alarms = detected = in_warmup = in_warmup_detected = 0
    delays = []
    for (skill, X, goal, rate), pulse in zip(executions, drawn, strict=True):
        if skill not in library:
            continue
        _check_rate(library, rate, skill)
        n += 1
        false_alarms += any(v.anomalous for v in monitor.run(skill, X, goal))
        Y, i0, i1 = with_pulse(X, pulse, rate)
        flags = [i for i, v in enumerate(monitor.run(skill, Y, goal)) if v.anomalous]
        early = i0 < monitor.warmup_of(skill)  # its onset inside the warmup
        in_warmup += early
        if flags and flags[0] >= i0 and flags[0] < i1 + int(0.5 * rate):
            detected += 1
            in_warmup_detected += early
            delays.append((flags[0] - i0) / rate)
    return {"n": n, "false_alarms": false_alarms, "detected": detected,
            "in_warmup": in_warmup, "in_warmup_detected": in_warmup_detected,
            "median_delay_s": float(np.median(delays)) if delays else float("nan")}


def _ci(k: int, n: int) -> str:
    lo, hi = wilson_interval(k, n)
    return f"{k}/{n} [{lo:.2f}-{hi:.2f}]"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("training", type=Path)
    ap.add_argument("libraries", type=Path, nargs="+")
    ap.add_argument("--seed", type=int, default=2024)
    campaign = CampaignPlan(monitor_reverts=True)
    ap.add_argument("--revert-warmup", type=int, default=campaign.revert_warmup,
                    help="the reverts' monitor warmup in samples (default: the campaigns', "
                         f"{campaign.revert_warmup}; 0: the nodes')")
    ap.add_argument("--warmup-factor", type=float, default=campaign.revert_warmup_factor,
                    help="during the warmup, flag crossings of this many times the threshold "
                         f"(default: the campaigns', {campaign.revert_warmup_factor:g}; 0: none)")
    ap.add_argument("--onset", type=float, nargs=2, default=(0.2, 0.8), metavar=("LO", "HI"),
                    help="pulse onsets drawn at LO-HI of the execution (default 0.2 0.8)")
    args = ap.parse_args()
    if args.revert_warmup < 0:
        raise ValidationError(f"--revert-warmup must be >= 0, got {args.revert_warmup}")
    if args.warmup_factor != 0 and args.warmup_factor <= 1:
        raise ValidationError(f"--warmup-factor must be 0 or > 1, got {args.warmup_factor}")
    args.revert_warmup = args.revert_warmup or None  # as in campaigns: 0 is the nodes' warmup
    args.warmup_factor = (args.warmup_factor or None) if args.revert_warmup else None
    if not 0.0 <= args.onset[0] < args.onset[1] <= 1.0:
        raise ValidationError(f"--onset needs 0 <= LO < HI <= 1, got {args.onset}")
    executions = revert_executions(args.training)
    drawn = pulses(len(executions), args.seed, tuple(args.onset))
    lengths = np.array([len(X) for _, X, _, _ in executions])
    print(f"{len(executions)} held-out reverts, {int(np.min(lengths))}-{int(np.max(lengths))} "
          f"samples (median {int(np.median(lengths))}); pulse onsets at "
          f"{args.onset[0]:.2f}-{args.onset[1]:.2f}; revert warmup "
          f"{'the nodes' if args.revert_warmup is None else args.revert_warmup}"
          f"{'' if args.warmup_factor is None else f', flags in it above {args.warmup_factor:g} x the threshold'}")
    print("| library | revert frame | held-out reverts with a false alarm | pulses detected | "
          "onsets in the warmup (of them detected) | median delay (s) |\n|---|---|---|---|---|---|")
    for path in args.libraries:
        lib = SkillLibrary.load(path)
        r = score(lib, executions, drawn, args.revert_warmup, args.warmup_factor)
        print(f"| {path.name} | {lib.frame_of(REVERT_PREFIX)} | {_ci(r['false_alarms'], r['n'])} | "
              f"{_ci(r['detected'], r['n'])} | {r['in_warmup']} ({r['in_warmup_detected']}) | "
              f"{r['median_delay_s']:.3f} |")


if __name__ == "__main__":
    main()
