"""Real Baxter pick-and-place recordings: false alarms and skill identification (issue 3).

The three nominal bags in `<shared>/data/baxter_pick_and_place/` are imported with
`revertive.io.read_bag` (mapping "baxter_tag_multimodal": pose + Robotiq wrench, skill from the
tag). Three rotations: per-skill libraries are trained on two trials (thresholds calibrated by
leave-one-out on those two, target false-alarm rate 1 %) and tested on the third. Reported per
model and detector: false alarms on the held-out nominal skill executions (flag events = rising
edges of the per-sample verdict, and the share of executions with none), and identification
accuracy (whole execution, all five skill models) with the mean time to correct identification.

The bags hold no collision. Injected collisions (issue 20): every held-out execution is also
tested once with a pulse added by `SyntheticSkills.disturb` (strength 1): a half-sine force
burst of 10-20 N (random direction) and 0.5-1.5 N m torque lasting 5-15 samples (0.05-0.15 s at
step 1, 0.2-0.6 s at step 4), with a 1-2 cm pose offset that ramps in during the burst and decays
to 30 %, at an onset uniform in 15-75 % of the execution. Reported: pulses flagged within
`TOLERANCE` samples of the onset, and disturbed executions flagged before the onset.

    python benchmarks/baxter.py            # HMM and sHDP-HMM, F1/F2/gradient + envelope
    python benchmarks/baxter.py --quick    # HMM only, every 2nd sample
    python benchmarks/baxter.py --models hmm --detectors f2,envelope --step 4

`<shared>` is `$REVERTIVE_SHARED`, else `../shared` next to the repository, else /work/shared.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from revertive.introspection import SkillLibrary
from revertive.introspection.metrics import flag_times
from revertive.introspection.synthetic import SyntheticSkills

DETECTORS = ("f1", "f2", "gradient", "envelope")
MODEL_PARAMS = {
    # "tied": a fold trains on ONE real trial, where hmmlearn's per-state full covariances come
    # out singular (stale repeated poses, unit quaternions) and diagonal ones can lose a state
    "hmm": {"n_states": 5, "covariance_type": "tied", "n_iter": 50},
    "shdp": {"n_max_states": 10, "n_laps": 30},
    "shdp-ar": {"n_max_states": 10, "n_laps": 30, "observation": "autoregressive"},
}
BAGS = ("S04.bag", "S05.bag", "S06.bag")
TOLERANCE = 20  # samples after an injected pulse's onset in which a flag counts as detection


def data_dir() -> Path:
    """The Baxter data folder (see the module docstring for the search order)."""
    candidates = []
    if os.environ.get("REVERTIVE_SHARED"):
        candidates.append(Path(os.environ["REVERTIVE_SHARED"]))
    candidates += [Path(__file__).resolve().parents[1].parent / "shared", Path("/work/shared")]
    for root in candidates:
        folder = root / "data" / "baxter_pick_and_place"
        if all((folder / b).is_file() for b in BAGS):
            return folder
    raise FileNotFoundError(
        "Baxter bags not found; looked in " + ", ".join(str(c / "data") for c in candidates)
        + " (set REVERTIVE_SHARED)"
    )


def load_trials(folder: Path, step: int = 1) -> list[dict[str, np.ndarray]]:
    """One {skill: X (n, 13)} per bag, in bag order; `step` > 1 keeps every step-th sample."""
    from revertive.io import read_bag

    trials = []
    for name in BAGS:
        rec, _ = read_bag(folder / name, "baxter_tag_multimodal")
        segments = {}
        for skill, a, b in rec.segments():
            if skill in segments:  # one execution per skill per trial in these bags
                raise ValueError(f"{name}: skill {skill!r} runs twice")
            segments[skill] = rec.X[a:b:step]
        trials.append(segments)
    return trials


def run(models: list[str], step: int = 1, seed: int = 0, cache: str | None = None,
        detectors: tuple[str, ...] = DETECTORS) -> dict:
    """Three rotations; returns {(model, detector): {...}} plus identification per model."""
    trials = load_trials(data_dir(), step)
    skills = list(trials[0])
    results: dict = {}
    ident: dict = {}
    pulses = SyntheticSkills(n_skills=1)
    for model in models:
        for detector in detectors:
            n_flags, n_clean, n_exec, seconds = 0, 0, 0, 0.0
            n_hit, n_early = 0, 0
            rng = np.random.default_rng(seed)  # the same pulses for every model and detector
            for test in range(3):
                train = {s: [trials[i][s] for i in range(3) if i != test] for s in skills}
                # two executions per skill: below the library's minimum of 3, allowed here to
                # measure leave-one-trial-out on the only three bags there are
                lib = SkillLibrary(model=model.split("-")[0], detector=detector,
                                   random_state=seed,
                                   model_params=MODEL_PARAMS[model], cache_dir=cache,
                                   min_executions=2).fit(train)
                monitor = lib.monitor()
                for s in skills:
                    verdicts = monitor.run(s, trials[test][s])
                    events = flag_times([v.anomalous for v in verdicts])
                    n_flags += len(events)
                    n_clean += len(events) == 0
                    n_exec += 1
                    seconds += len(verdicts) * step / 100.0  # bags are ~100 Hz
                    Xd, dist = pulses.disturb(trials[test][s], rng, strength=1.0)
                    flags = flag_times([v.anomalous for v in monitor.run(s, Xd)])
                    n_early += bool(flags.size and flags[0] < dist.onset)
                    n_hit += bool(flags.size and dist.onset <= flags[0] <= dist.onset + TOLERANCE)
                if detector == "f2":
                    rep = lib.identifier().evaluate({s: [trials[test][s]] for s in skills})
                    acc, times = ident.get(model, (0, []))
                    ident[model] = (acc + int(np.trace(rep.confusion)),
                                    times + [t for ts in rep.times.values() for t in ts])
            results[(model, detector)] = {
                "false_alarms": n_flags, "clean": n_clean / n_exec, "n_exec": n_exec,
                "fa_per_min": 60.0 * n_flags / seconds, "pulses_detected": n_hit,
                "flagged_before_pulse": n_early,
            }
            print(f"  {model}/{detector} done", file=sys.stderr, flush=True)
    identification = {
        m: {"accuracy": correct / (3 * len(skills)),
            "mean_time": float(np.nanmean(t)) if np.any(np.isfinite(t)) else float("nan")}
        for m, (correct, t) in ident.items()
    }
    return {"detection": results, "identification": identification, "skills": skills,
            "step": step}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="HMM only, every 2nd sample")
    ap.add_argument("--models", default=None,
                    help="comma-separated: hmm, shdp, shdp-ar (autoregressive sHDP-HMM)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--step", type=int, default=None,
                    help="keep every step-th sample (default 1, --quick 2)")
    ap.add_argument("--cache", default=None, help="directory caching fitted models and folds")
    ap.add_argument("--detectors", default=",".join(DETECTORS),
                    help=f"comma-separated subset of {DETECTORS}")
    args = ap.parse_args(argv)
    detectors = tuple(d for d in args.detectors.split(",") if d)
    models = args.models.split(",") if args.models else (["hmm"] if args.quick else
                                                          ["hmm", "shdp"])
    step = args.step or (2 if args.quick else 1)
    t0 = time.perf_counter()
    out = run(models, step=step, seed=args.seed, cache=args.cache, detectors=detectors)
    print(f"Baxter pick-and-place, 3 nominal trials, train on 2 / test on 1, 3 rotations; "
          f"skills {out['skills']}; every {step} sample(s)")
    print(f"\n{'model':6} {'detector':9} {'false alarms':>12} {'clean %':>8} {'FA/min':>7} "
          f"{'pulses hit':>10} {'early':>6}")
    for (model, detector), r in out["detection"].items():
        print(f"{model:6} {detector:9} {r['false_alarms']:12d} {100 * r['clean']:8.1f} "
              f"{r['fa_per_min']:7.2f} {r['pulses_detected']:>7d}/{r['n_exec']:<2d} "
              f"{r['flagged_before_pulse']:6d}")
    print("\nidentification (15 held-out skill executions per model)")
    for model, r in out["identification"].items():
        print(f"  {model:5} accuracy {r['accuracy']:.3f}, mean time to correct identification "
              f"{r['mean_time']:.1f} samples")
    print(f"\ntotal {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
