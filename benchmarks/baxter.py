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

A session of many bags (`--data DIR`, e.g. the lab's 15 nominal trials of 2017-09-18): libraries
with a preset (`--preset`, default real-robot; `--set key=json` overrides a parameter) trained on
the first N bags by name (`--train 3,5,10`; `--reverse` sorts descending) and tested on the last
`--held-out` (5): held-out trials with any false alarm, flag events, and the pulses above fixed
in seconds (0.2-0.6 s bursts at every `--step`, detected within 0.8 s). `--collision BAG CSV`
adds a recording with real collisions, their onsets in a CSV with `.stamp.secs` and
`.stamp.nsecs` columns (the lab's `*-anomaly_timestamp.csv`): collisions flagged within 1 s,
flags before the first collision, flags matched to none.

    python benchmarks/baxter.py --data DIR --models shdp,hmm --detectors f2,envelope

`<shared>` is `$REVERTIVE_SHARED`, else `../shared` next to the repository, else /work/shared.
"""

from __future__ import annotations

import argparse
import json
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
#: --data mode: pulses and tolerance are those of the three-bag mode at this step (0.2-0.6 s
#: bursts, 0.8 s), stretched in samples at finer steps so they last as long in seconds
PULSE_STEP = 4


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
    return [_one_execution_per_skill(folder / name, step) for name in BAGS]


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
                # the envelope's tolerance-bound threshold with 2 executions is ~16 times the
                # point estimate's: these rows keep the point estimate they were measured with
                lib = SkillLibrary(model=model.split("-")[0], detector=detector,
                                   random_state=seed,
                                   model_params=MODEL_PARAMS[model], cache_dir=cache,
                                   detector_params=({"calibration_confidence": None}
                                                    if detector == "envelope" else None),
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


# ------------------------------------------------------------------ a session of many recordings
def read_onsets(csv_path: Path, t0_unix_ns: int) -> np.ndarray:
    """Collision onsets (s since the recording's first sample) from a CSV with `.stamp.secs` and
    `.stamp.nsecs` columns (one row per collision: the lab's `*-anomaly_timestamp.csv`)."""
    import csv

    with open(csv_path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    for col in (".stamp.secs", ".stamp.nsecs"):
        if not rows or col not in rows[0]:
            raise ValueError(f"{csv_path}: expected a column {col!r} and at least one row, "
                             f"found columns {list(rows[0]) if rows else []}")
    ns = []
    for i, r in enumerate(rows, start=2):  # line 1 is the header
        try:
            ns.append(int(r[".stamp.secs"]) * 10**9 + int(r[".stamp.nsecs"]))
        except (TypeError, ValueError):
            raise ValueError(f"{csv_path}, line {i}: .stamp.secs {r['.stamp.secs']!r} and "
                             f".stamp.nsecs {r['.stamp.nsecs']!r} must be integers") from None
    return np.sort((np.asarray(ns, dtype=np.int64) - t0_unix_ns) * 1e-9)


def _one_execution_per_skill(bag: Path, step: int) -> dict[str, np.ndarray]:
    """{skill: X} of one nominal bag; a skill that runs twice is an error, not a silent drop."""
    from revertive.io import read_bag

    rec, _ = read_bag(bag, "baxter_tag_multimodal")
    out: dict[str, np.ndarray] = {}
    for skill, a, b in rec.segments():
        if skill in out:
            raise ValueError(f"{bag}: skill {skill!r} runs twice (a nominal trial runs each once)")
        out[skill] = rec.X[a:b:step]
    return out


def _session_library(preset: str, model: str, detector: str, seed: int, n_train: int,
                     cache: str | None, overrides: dict | None = None) -> SkillLibrary:
    from revertive.introspection.presets import get_preset

    params = get_preset(preset).library_params(model=model.split("-")[0], detector=detector)
    for key, val in (overrides or {}).items():  # parameter dicts merge key by key
        if key in ("model_params", "detector_params", "monitor_params") and isinstance(val, dict):
            params[key] = {**(params.get(key) or {}), **val}
        else:
            params[key] = val
    if model == "shdp-ar":
        params["model_params"] = {**(params["model_params"] or {}),
                                  "observation": "autoregressive"}
    # fewer executions than the library's minimum are allowed here to measure 2-demo libraries
    return SkillLibrary(**params, random_state=seed, cache_dir=cache,
                        min_executions=min(n_train, 3))


def run_session(folder: Path, models: list[str], detectors: tuple[str, ...],
                train_sizes: tuple[int, ...], n_held_out: int = 5, step: int = 1,
                seed: int = 0, preset: str = "real-robot", cache: str | None = None,
                collision: tuple[Path, Path] | None = None, tolerance_s: float = 1.0,
                overrides: dict | None = None, reverse: bool = False,
                test_folder: Path | None = None) -> dict:
    """Train on the first N nominal bags of `folder` (sorted by name, descending with
    `reverse`), test on its last `n_held_out`; optionally on a recording with labelled
    collisions (bag, onsets CSV). With `test_folder`, the held-out trials are its bags instead."""
    from revertive.io import read_bag

    if n_held_out < 1 or not train_sizes or min(train_sizes) < 2:
        raise ValueError(f"need --held-out >= 1 and training sizes >= 2, got {n_held_out} and "
                         f"{list(train_sizes)}")
    if not detectors or not models:
        raise ValueError("no model or no detector to run")
    bags = sorted(folder.glob("*.bag"), reverse=reverse)
    if test_folder is not None:  # held out: every bag of another folder (another session)
        n_held_out = len(tests := sorted(test_folder.glob("*.bag")))
        if not tests:
            raise ValueError(f"{test_folder}: no .bag files")
        bags = bags + tests
    if len(bags) < n_held_out + max(train_sizes):
        raise ValueError(f"{folder}: {len(bags) - (n_held_out if test_folder else 0)} bags, "
                         f"need {'' if test_folder else f'{n_held_out} held out + '}"
                         f"{max(train_sizes)} for training")
    trials = [_one_execution_per_skill(b, step) for b in bags]
    held_out, pool = trials[-n_held_out:], trials[:-n_held_out]
    names = [b.stem for b in bags]
    skills = list(pool[0])
    for name, trial in zip(names, trials, strict=True):
        if set(trial) != set(skills):
            raise ValueError(f"{name}: skills {sorted(trial)}, expected those of {names[0]}: "
                             f"{sorted(skills)}")
    hit_rec = None
    if collision is not None:
        hit_rec = read_bag(collision[0], "baxter_tag_multimodal")[0]
        onsets = read_onsets(collision[1], int(hit_rec.metadata["t0_unix_ns"]))
    pulses = SyntheticSkills(n_skills=1)
    rows = []
    for n_train in train_sizes:
        train = pool[:n_train]
        data = {s: [t[s] for t in train] for s in skills}
        for model in models:
            for detector in detectors:
                if detector == "envelope" and model != models[0]:
                    continue  # model-free: one row is enough
                lib = _session_library(preset, model, detector, seed, n_train, cache,
                                       overrides).fit(data)
                monitor = lib.monitor()
                rng = np.random.default_rng(seed)  # the same pulses for every row
                trials_fa, events, n_hit, n_early, n_exec = 0, 0, 0, 0, 0
                by_skill = dict.fromkeys(skills, 0)
                for trial in held_out:
                    n = 0
                    for s in skills:
                        ev = flag_times([v.anomalous for v in monitor.run(s, trial[s])])
                        n += len(ev)
                        by_skill[s] += len(ev) > 0
                        Xd, dist = pulses.disturb(trial[s], rng, strength=1.0,
                                                  time_scale=PULSE_STEP / step)
                        fl = flag_times([v.anomalous for v in monitor.run(s, Xd)])
                        n_early += bool(fl.size and fl[0] < dist.onset)
                        n_hit += bool(fl.size and dist.onset <= fl[0]
                                      <= dist.onset + TOLERANCE * PULSE_STEP / step)
                        n_exec += 1
                    events += n
                    trials_fa += n > 0
                row = {"n_train": n_train, "model": model, "detector": detector,
                       "held_out_trials_with_fa": trials_fa, "n_held_out": len(held_out),
                       "false_alarms": events, "pulses_detected": n_hit,
                       "flagged_before_pulse": n_early, "n_exec": n_exec,
                       "executions_with_fa": by_skill}
                if hit_rec is not None:
                    row.update(_collision_scores(lib, hit_rec, onsets, step, tolerance_s))
                rows.append(row)
                print(f"  N={n_train} {model}/{detector} done", file=sys.stderr, flush=True)
    return {"rows": rows, "train_names": names[:-n_held_out],
            "held_out_names": names[-n_held_out:], "step": step, "preset": preset}


def _collision_scores(lib: SkillLibrary, rec, onsets: np.ndarray, step: int,
                      tolerance_s: float) -> dict:
    """Collisions with a flag within `tolerance_s` after their onset, flags before the first
    collision, and flags matched to no collision, over every skill execution of `rec`."""
    from revertive.introspection.metrics import match_trial

    monitor = lib.monitor()
    flags, unmonitored = [], 0.0
    for skill, a, b in rec.segments():
        if skill not in lib.skills_:  # untagged samples or a skill without a model
            unmonitored += float(rec.t[b - 1] - rec.t[a])
            continue
        idx = np.arange(a, b, step)
        flags += flag_times([v.anomalous for v in monitor.run(skill, rec.X[idx])],
                            rec.t[idx]).tolist()
    flags_arr = np.asarray(sorted(flags))
    m = match_trial(onsets, flags_arr, tolerance_s)  # one flag per collision at most
    return {"collisions_detected": m.n_tp, "n_collisions": int(onsets.size),
            "flags_before_first_collision": int(np.sum(flags_arr < onsets[0])),
            "unmatched_flags": m.n_fp, "delays_s": list(m.delays),
            "unmonitored_s": unmonitored}


def print_session(out: dict) -> None:
    print(f"Baxter: train on the first N of {out['train_names']}, test on "
          f"{out['held_out_names']}; preset {out['preset']}; every {out['step']} sample(s)")
    coll = "collisions_detected" in out["rows"][0]
    head = (f"{'N':>3} {'model':7} {'detector':9} {'held-out trials w/ FA':>21} {'FA events':>9} "
            f"{'pulses hit':>10} {'early':>6}")
    print(head + (f" {'collisions hit':>14} {'before 1st':>10} {'unmatched':>9} "
                  f"{'delay s':>7}" if coll else ""))
    for r in out["rows"]:
        line = (f"{r['n_train']:3d} {r['model']:7} {r['detector']:9} "
                f"{r['held_out_trials_with_fa']:>17d}/{r['n_held_out']:<3d} "
                f"{r['false_alarms']:9d} {r['pulses_detected']:>7d}/{r['n_exec']:<2d} "
                f"{r['flagged_before_pulse']:6d}")
        if coll:
            delay = float(np.median(r["delays_s"])) if r["delays_s"] else float("nan")
            line += (f" {r['collisions_detected']:>11d}/{r['n_collisions']:<2d} "
                     f"{r['flags_before_first_collision']:10d} {r['unmatched_flags']:9d} "
                     f"{delay:7.2f}")
            if r["unmonitored_s"] > 0:
                line += f"  ({r['unmonitored_s']:.1f} s of the recording unmonitored)"
        print(line)
        if any(r["executions_with_fa"].values()):
            print("      held-out executions with a false alarm: " + ", ".join(
                f"{s} {n}" for s, n in r["executions_with_fa"].items() if n))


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
    ap.add_argument("--data", type=Path, default=None,
                    help="a folder of nominal bags of one session (instead of the shipped three): "
                         "train on the first N (sorted by name), test on the last --held-out")
    ap.add_argument("--train", default="3,5,10", help="with --data: training sizes N")
    ap.add_argument("--held-out", type=int, default=5, help="with --data: bags held out")
    ap.add_argument("--preset", default="real-robot", help="with --data: library preset")
    ap.add_argument("--collision", nargs=2, type=Path, metavar=("BAG", "CSV"), default=None,
                    help="with --data: a recording with collisions and its onsets CSV "
                         "(.stamp.secs, .stamp.nsecs columns)")
    ap.add_argument("--test-data", type=Path, default=None,
                    help="with --data: hold out every bag of this folder (another session) "
                         "instead of the last --held-out of --data")
    ap.add_argument("--reverse", action="store_true",
                    help="with --data: sort the bags by name descending (the other split)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=JSON",
                    help="with --data: a SkillLibrary parameter over the preset's, e.g. "
                         "outlier_ratio=10 or tare_samples=null")
    args = ap.parse_args(argv)
    detectors = tuple(d for d in args.detectors.split(",") if d)
    models = args.models.split(",") if args.models else (["hmm"] if args.quick else
                                                          ["hmm", "shdp"])
    step = args.step or (2 if args.quick else 1)
    t0 = time.perf_counter()
    if args.data is not None:
        sizes = tuple(int(n) for n in args.train.split(",") if n)
        out = run_session(args.data, models, detectors, sizes, n_held_out=args.held_out,
                          step=step, seed=args.seed, preset=args.preset, cache=args.cache,
                          collision=args.collision, reverse=args.reverse,
                          test_folder=args.test_data,
                          overrides={k: json.loads(v) for k, v in
                                     (kv.split("=", 1) for kv in args.set)})
        print_session(out)
        print(f"\ntotal {time.perf_counter() - t0:.0f} s", file=sys.stderr)
        return 0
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
