"""Synthetic introspection benchmark (issues 3 and 8).

Seeded skill-like 13-D executions (`revertive.introspection.synthetic`); per skill, a library is
trained on nominal executions (models calibrated by leave-one-out for a 1 % target false-alarm
rate) and tested on held-out nominal and disturbed executions (wrench burst + pose shift at a random
onset). A detection is the *first* flag of an execution (the executor reverts on it); it is a true
positive if it lies in [onset, onset + tolerance]. Rows: HMM and sHDP-HMM with F1, F2 and gradient
detectors, and the model-free envelope detector. AUROC: peak score of each nominal execution
against the peak score inside each disturbance's window.

    python benchmarks/introspection.py            # >= 100 nominal + 100 disturbed test executions
    python benchmarks/introspection.py --quick    # a smaller, faster run
    python benchmarks/introspection.py --models hmm --analysis  # issue 8's sweeps, docs/figures

Timing rows: median over repeats of one `OnlineMonitor.update`, as a ratio to the bare model
filter update measured in the same process.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from revertive.introspection import SkillLibrary
from revertive.introspection.metrics import auroc, false_alarms_per_minute, score_detections
from revertive.introspection.synthetic import SyntheticSkills

RATE_HZ = 100.0  # synthetic sample rate, for false alarms per minute
TOLERANCE = 20  # samples after the onset in which a flag counts as a detection
DETECTORS = ("f1", "f2", "gradient")
WEAK = 0.2  # a second, harder table: 2-4 N bursts and 2-4 mm shifts
MODEL_PARAMS = {
    # 3 states: with 5, hmmlearn's full covariances of sparsely visited states often come out
    # singular on 6-8 short executions (unit quaternions are rank-deficient)
    "hmm": {"n_states": 3, "covariance_type": "full", "n_iter": 30},
    "shdp": {"n_max_states": 10, "n_laps": 20},
}


def make_data(gen: SyntheticSkills, n_train: int, n_test: int, rng: np.random.Generator,
              strength: float | tuple[float, float] = 1.0) -> dict:
    """Train, nominal and disturbed executions; a (lo, hi) strength is drawn per execution."""
    train = {s: gen.nominal(s, n_train, rng) for s in gen.skills}
    nominal = {s: gen.nominal(s, n_test, rng) for s in gen.skills}
    if np.ndim(strength) == 0:
        disturbed = {s: gen.disturbed(s, n_test, rng, strength=strength) for s in gen.skills}
    else:
        disturbed = {}
        for s in gen.skills:
            pairs = [gen.disturb(X, rng, strength=float(rng.uniform(*strength)))
                     for X in gen.nominal(s, n_test, rng)]
            disturbed[s] = ([X for X, _ in pairs], [d for _, d in pairs])
    return {"train": train, "nominal": nominal, "disturbed": disturbed}


def _first_flag(flags: np.ndarray) -> list[float]:
    hits = np.flatnonzero(flags)
    return [float(hits[0])] if hits.size else []


def evaluate_library(lib: SkillLibrary, data: dict, tolerance: int = TOLERANCE) -> dict:
    """Score one fitted library on held-out nominal and disturbed executions."""
    trials, groups, neg, pos = [], [], [], []
    n_clean, n_nominal, nominal_samples = 0, 0, 0
    raw = lib.detector == "envelope"
    for skill in lib.skills:
        det, model = lib.detectors_[skill], lib.models_[skill]

        def scores(X, det=det, model=model):
            return det.score_curve(X if raw else model.cumulative_log_likelihood(X))

        for X in data["nominal"][skill]:
            s = scores(X)
            flags = s > det.threshold_
            trials.append(([], _first_flag(flags)))
            groups.append(skill)
            neg.append(float(s.max()))
            n_clean += not flags.any()
            n_nominal += 1
            nominal_samples += len(X)
        for X, d in zip(*data["disturbed"][skill], strict=True):
            s = scores(X)
            trials.append(([float(d.onset)], _first_flag(s > det.threshold_)))
            groups.append(skill)
            pos.append(float(s[d.onset: d.onset + tolerance + 1].max()))
    report = score_detections(trials, tolerance, groups)
    n_fp_nominal = n_nominal - n_clean
    return {
        "precision": report.micro.precision, "recall": report.micro.recall, "f": report.micro.f,
        "macro_f": report.macro_f, "delay": report.micro.median_delay,
        "auroc": auroc(neg, pos), "clean": n_clean / n_nominal,
        "fa_per_min": false_alarms_per_minute(n_fp_nominal, nominal_samples / RATE_HZ),
        "n_nominal": n_nominal, "n_disturbed": len(pos),
        "loo_fa": float(np.mean([c["loo_false_alarm_rate"] for c in lib.calibration_.values()])),
    }


def fit_libraries(data: dict, models: list[str], seed: int, jobs: int, cache: str | None,
                  envelope_params: dict | None = None, model_params: dict | None = None
                  ) -> dict[tuple[str, str], SkillLibrary]:
    params = MODEL_PARAMS if model_params is None else model_params
    libs = {}
    for model in models:
        for detector in DETECTORS:
            t0 = time.perf_counter()
            libs[(model, detector)] = SkillLibrary(
                model=model, detector=detector, random_state=seed,
                model_params=params[model], n_jobs=jobs, cache_dir=cache,
                min_executions=2,  # --n-train 2 measures below the library's minimum of 3
            ).fit(data["train"])
            print(f"  fitted {model}/{detector} in {time.perf_counter() - t0:.1f} s",
                  file=sys.stderr, flush=True)
    # the envelope row is model-free (its model only serves identification)
    libs[("-", "envelope")] = SkillLibrary(
        model="hmm", detector="envelope", random_state=seed, model_params=params["hmm"],
        detector_params=envelope_params, cache_dir=cache, min_executions=2,
    ).fit(data["train"])
    return libs


def print_table(rows: dict[tuple[str, str], dict], title: str) -> None:
    print(f"\n{title}")
    head = (f"{'model':6} {'detector':9} {'prec':>6} {'recall':>6} {'F':>6} {'delay':>6} "
            f"{'AUROC':>6} {'clean%':>7} {'FA/min':>7} {'LOO FA':>6}")
    print(head)
    print("-" * len(head))
    for (model, detector), r in rows.items():
        print(f"{model:6} {detector:9} {r['precision']:6.3f} {r['recall']:6.3f} {r['f']:6.3f} "
              f"{r['delay']:6.1f} {r['auroc']:6.3f} {100 * r['clean']:7.1f} "
              f"{r['fa_per_min']:7.3f} {r['loo_fa']:6.3f}")


def timing(lib: SkillLibrary, X: np.ndarray, repeats: int = 5) -> tuple[float, float]:
    """(median s per monitor update, ratio to the bare filter update)."""
    skill = lib.skills[0]
    monitor, filt = lib.monitor(), lib.models_[skill].filter()

    def run_monitor() -> float:
        monitor.start(skill)
        t0 = time.perf_counter()
        for x in X:
            monitor.update(x)
        return (time.perf_counter() - t0) / len(X)

    def run_filter() -> float:
        filt.reset()
        t0 = time.perf_counter()
        for x in X:
            filt.update(x)
        return (time.perf_counter() - t0) / len(X)

    mon = float(np.median([run_monitor() for _ in range(repeats)]))
    base = float(np.median([run_filter() for _ in range(repeats)]))
    return mon, mon / base


# the analysis figures in docs/ were produced with 50 EM iterations (cached fits reused)
ANALYSIS_MODEL_PARAMS = {**MODEL_PARAMS, "hmm": {**MODEL_PARAMS["hmm"], "n_iter": 50}}


def _condition(label: str, gen: SyntheticSkills, args, models: list[str], n_train: int,
               n_test: int, rng: np.random.Generator) -> dict:
    data = make_data(gen, n_train, n_test, rng)
    libs = fit_libraries(data, models, args.seed, args.jobs, args.cache,
                         model_params=ANALYSIS_MODEL_PARAMS)
    rows = {key: evaluate_library(lib, data) for key, lib in libs.items()}
    print_table(rows, label)
    return {"data": data, "libs": libs, "rows": rows}


def run_analysis(args, models: list[str], figures: Path) -> None:
    """Issue 8: where each detector wins: time warp, extra variation, disturbance strength."""
    from revertive.introspection import F1Threshold
    from revertive.introspection.figures import (
        plot_confusion,
        plot_curves,
        plot_identification,
        plot_l_curves,
        plot_metric,
    )

    figures.mkdir(parents=True, exist_ok=True)
    n_train, n_test, n_samples, n_skills = 8, 12, 100, 3
    rng = np.random.default_rng(args.seed + 1)

    def key_name(key: tuple[str, str]) -> str:
        return key[1] if key[0] == "-" else f"{key[0]}+{key[1]}"

    # 1. time warping (executions slower / faster than in training)
    warps = [0.0, 0.15, 0.3]
    warp_rows = []
    for w in warps:
        gen = SyntheticSkills(n_skills, n_samples, time_warp=w, random_state=args.seed)
        warp_rows.append(_condition(f"time warp +-{w:.0%}", gen, args, models, n_train, n_test,
                                    rng)["rows"])
    # 2. extra variation (object placement) and multimodal executions
    variations = [("placement x1", 1.0, 1), ("placement x3", 3.0, 1), ("2 modes", 1.0, 2)]
    var_rows = []
    for label, extra, modes in variations:
        gen = SyntheticSkills(n_skills, n_samples, extra_variation=extra, n_modes=modes,
                              random_state=args.seed)
        cond = _condition(label, gen, args, models, n_train, n_test, rng)
        var_rows.append(cond["rows"])
        if label == "placement x1":
            base = cond
            base_gen = gen
    keys = list(warp_rows[0])
    plot_curves([100 * w for w in warps], {key_name(k): [100 * r[k]["clean"] for r in warp_rows]
                                           for k in keys},
                xlabel="time warp (+- % of the duration)",
                ylabel="% nominal executions without false alarm",
                title="false alarms under time warping", path=figures / "analysis_time_warp.png")
    plot_curves([100 * w for w in warps], {key_name(k): [r[k]["recall"] for r in warp_rows]
                                           for k in keys},
                xlabel="time warp (+- % of the duration)", ylabel="recall",
                title="recall under time warping", path=figures / "analysis_time_warp_recall.png")
    plot_curves(list(range(len(variations))),
                {key_name(k): [100 * r[k]["clean"] for r in var_rows] for k in keys},
                xlabel="0: placement x1, 1: placement x3, 2: two modes",
                ylabel="% nominal executions without false alarm",
                title="false alarms under extra variation",
                path=figures / "analysis_variation.png")
    plot_curves(list(range(len(variations))),
                {key_name(k): [r[k]["recall"] for r in var_rows] for k in keys},
                xlabel="0: placement x1, 1: placement x3, 2: two modes", ylabel="recall",
                title="recall under extra variation",
                path=figures / "analysis_variation_recall.png")
    # 3. recall versus disturbance strength (libraries of the base condition)
    strengths = [0.03, 0.06, 0.1, 0.2, 0.4, 0.7, 1.0]
    recall = {key_name(k): [] for k in keys}
    print("\nrecall versus disturbance strength (base condition)")
    print("strength " + " ".join(f"{key_name(k):>14}" for k in keys))
    for st in strengths:
        sub = {"nominal": base["data"]["nominal"],
               "disturbed": {s: base_gen.disturbed(s, n_test, rng, strength=st)
                             for s in base_gen.skills}}
        vals = [evaluate_library(base["libs"][k], sub)["recall"] for k in keys]
        for k, v in zip(keys, vals, strict=True):
            recall[key_name(k)].append(v)
        print(f"{st:8.2f} " + " ".join(f"{v:14.3f}" for v in vals))
    plot_curves(strengths, recall, xlabel="disturbance strength (1 = 10-20 N burst, 1-2 cm shift)",
                ylabel="recall", title="recall versus disturbance strength",
                path=figures / "analysis_strength.png")
    # paper-style figures on the base condition
    skill = base_gen.skills[0]
    model_key = (models[-1], "f2")
    lib = base["libs"][model_key]
    model = lib.models_[skill]
    curves = [model.cumulative_log_likelihood(X) for X in base["data"]["train"][skill]]
    plot_l_curves(curves, F1Threshold().fit(curves),
                  title=f"{models[-1]}: training L-curves of {skill} and F1 (k = 3)",
                  path=figures / "l_curves_f1.png")
    disturbed_X, disturbances = base["data"]["disturbed"][skill]
    Xd, dist = disturbed_X[0], disturbances[0]
    det = lib.detectors_[skill]
    plot_metric(det.score_curve(model.cumulative_log_likelihood(Xd)), det.threshold_,
                onset=dist.onset, label="F2 = |d|L - F1|/dt|",
                title=f"{models[-1]}: F2 on a disturbed execution of {skill}",
                path=figures / "f2_flags.png")
    ident = lib.identifier()
    plot_identification(ident.curves(base["data"]["nominal"][skill][0]), ident.labels,
                        true_skill=skill, title=f"{models[-1]}: L under every skill model",
                        path=figures / "identification_curves.png")
    rep = ident.evaluate(base["data"]["nominal"])
    plot_confusion(rep.confusion, rep.labels,
                   title=f"{models[-1]}: identification, accuracy {rep.accuracy:.2f}",
                   path=figures / "confusion.png")
    print(f"\nfigures written to {figures}/")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small run (fewer, shorter executions)")
    ap.add_argument("--models", default="hmm,shdp", help="comma-separated: hmm, shdp")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=1, help="processes for leave-one-out refits")
    ap.add_argument("--cache", default=None, help="directory caching leave-one-out folds")
    ap.add_argument("--analysis", action="store_true",
                    help="only issue 8's sweeps (time warp, variation, strength) and figures")
    ap.add_argument("--figures", default="docs/figures", help="where --analysis writes PNGs")
    ap.add_argument("--n-train", type=int, default=None, help="training executions per skill")
    ap.add_argument("--n-test", type=int, default=None,
                    help="nominal and disturbed test executions per skill")
    ap.add_argument("--strength", default="1.0",
                    help="disturbance strength, or lo,hi drawn uniformly per execution")
    args = ap.parse_args(argv)
    models = [m for m in args.models.split(",") if m]
    if args.analysis:  # the sweeps only (they print their own tables)
        run_analysis(args, models, Path(args.figures))
        return 0
    n_train, n_test, n_samples = (6, 8, 80) if args.quick else (10, 34, 100)
    n_train = args.n_train or n_train
    n_test = args.n_test or n_test
    strength = tuple(float(v) for v in args.strength.split(","))
    strength = strength[0] if len(strength) == 1 else strength
    rng = np.random.default_rng(args.seed)
    gen = SyntheticSkills(n_skills=3 if not args.quick else 4, n_samples=n_samples,
                          random_state=args.seed)
    data = make_data(gen, n_train, n_test, rng, strength)
    print(f"synthetic (seed {args.seed}): {len(gen.skills)} skills, {n_train} training executions "
          f"per skill, {n_test * len(gen.skills)} nominal + {n_test * len(gen.skills)} disturbed "
          f"test executions, ~{n_samples} samples each, strength {args.strength}; tolerance "
          f"{TOLERANCE} samples; target false-alarm rate 0.01 (leave-one-out)")
    t0 = time.perf_counter()
    libs = fit_libraries(data, models, args.seed, args.jobs, args.cache)
    rows = {key: evaluate_library(lib, data) for key, lib in libs.items()}
    print_table(rows, f"detection (first flag per execution), disturbance strength {args.strength}")
    for key, r in rows.items():
        print(f"  {key[0]}/{key[1]}: {round(r['clean'] * r['n_nominal'])} of {r['n_nominal']} "
              f"nominal executions clean")
    weak = {"nominal": data["nominal"],
            "disturbed": {s: gen.disturbed(s, n_test, rng, strength=WEAK) for s in gen.skills}}
    print_table({key: evaluate_library(lib, weak) for key, lib in libs.items()},
                f"same libraries, weaker disturbances (strength {WEAK})")
    print("\nidentification (held-out nominal executions, whole-execution log-likelihood)")
    for model in models:
        rep = libs[(model, "f2")].identifier().evaluate(data["nominal"])
        print(f"  {model:5} accuracy {rep.accuracy:.3f}, mean time to correct identification "
              f"{rep.mean_time():.1f} samples")
    print("\nper-sample cost of OnlineMonitor.update (median of 5 runs; ratio to the bare filter)")
    X = data["nominal"][gen.skills[0]][0]
    for key, lib in libs.items():
        sec, ratio = timing(lib, X)
        print(f"  {key[0]:5} {key[1]:9} {1e6 * sec:8.1f} us  x{ratio:.2f}")
    print(f"\ntotal {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
