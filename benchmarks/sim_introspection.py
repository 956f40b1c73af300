"""Introspection on the simulator's signals (issues 6 and 8): per-skill models and detectors.

For each task: N nominal expert executions for training, N_test fresh nominal ones and M disturbed
ones per disturbance kind (human push, tool strike), every trial seeded from one base seed
(`SeedSequence(seed).spawn`). A disturbed trial has one disturbance in one node (nodes taken in
turn) at a random time, and the expert stops after that node (`demonstrate(until=node)`): on a
detection the executor would revert there, so what the arm does afterwards is not scored. The
nodes before it are more nominal test executions.

A `SkillLibrary` is fitted for every (model, detector), with the campaign's defaults
(`revertive.experiments.pipeline.DEFAULT_MODEL_PARAMS` etc.), and its `OnlineMonitor` is run on
every labelled skill segment of the test recordings. The first flag of a segment is its detection
(the executor reverts on it): a true positive if it lies in [onset, onset + 1 s] of that segment's
disturbance, neutral if it lies in the window of a disturbance of an earlier segment (late
detection of a push that started just before the node ended), otherwise a false positive. A tool
strike whose `peak_contact_force` is 0 missed the arm: it is no disturbance.

    python benchmarks/sim_introspection.py                 # 10 training, 10 nominal test and
                                                           # 10 + 10 disturbed trials per task
    python benchmarks/sim_introspection.py --quick         # smaller, F2 and envelope only
    python benchmarks/sim_introspection.py --seed 7 --json out.json
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from revertive.experiments.pipeline import (
    DEFAULT_DETECTOR_PARAMS,
    DEFAULT_MODEL_PARAMS,
    DEFAULT_MONITOR_PARAMS,
)
from revertive.introspection import SkillLibrary
from revertive.introspection.metrics import match_trial, prf
from revertive.recording import Recording

TOLERANCE_S = 1.0
KINDS = ("human", "tool")


def _seeds(seq: np.random.SeedSequence, n: int) -> list[int]:
    return [int(s.generate_state(1)[0]) for s in seq.spawn(n)]


def record_nominal(task: str, seeds: list[int]) -> list[Recording]:
    """Successful undisturbed expert executions (a failed one is replaced by the next seed)."""
    from revertive.sim import make

    recs = []
    for s in seeds:
        env = make(task, seed=s)
        rec = env.demonstrate()
        if env.success():
            recs.append(rec)
    return recs


def record_disturbed(task: str, kind: str, seeds: list[int]) -> list[tuple[Recording, list]]:
    """One disturbance per trial, node i % n_nodes, the trial stopped after that node."""
    from revertive.sim import HumanCollision, ToolCollision, make

    cls = HumanCollision if kind == "human" else ToolCollision
    out = []
    for i, s in enumerate(seeds):
        env = make(task, seed=s)
        nodes = list(env.spec.nodes)
        node = nodes[i % len(nodes)]
        rec = env.demonstrate(disturbances=[cls(node=node)], until=node)
        out.append((rec, env.disturbance_log()))
    return out


def real_onsets(log: list[dict]) -> list[tuple[str, float]]:
    """(node, onset) of the disturbances that touched the arm (a tool that missed does not)."""
    return [(e["node"], float(e["onset"])) for e in log
            if e["kind"] != "tool_collision" or float(e.get("peak_contact_force", 0.0)) > 0.0]


def first_flags(monitor, rec: Recording) -> list[tuple[str, int, int, float | None]]:
    """(skill, start, stop, time of first flag or None) for every monitored segment of rec."""
    out = []
    for name, a, b in rec.segments():
        if name not in monitor.library:
            continue
        verdicts = monitor.run(name, rec.X[a:b])
        hit = next((i for i, v in enumerate(verdicts) if v.anomalous), None)
        out.append((name, a, b, None if hit is None else float(rec.t[a + hit])))
    return out


def evaluate(lib: SkillLibrary, nominal: list[Recording],
             disturbed: dict[str, list[tuple[Recording, list]]],
             monitor_params: dict) -> dict:
    """Scores of one fitted library on the test recordings (see the module docstring)."""
    monitor = lib.monitor(**monitor_params)
    n_clean, n_seg, n_seg_alarm = 0, 0, 0
    alarms_by_skill: dict[str, int] = {}
    for rec in nominal:
        flags = first_flags(monitor, rec)
        n_seg += len(flags)
        n_seg_alarm += sum(f is not None for *_, f in flags)
        n_clean += all(f is None for *_, f in flags)
        for name, *_, f in flags:
            alarms_by_skill[name] = alarms_by_skill.get(name, 0) + (f is not None)
    out: dict = {"nominal_trials": len(nominal), "nominal_clean": n_clean,
                 "nominal_segments": n_seg, "nominal_segment_alarms": n_seg_alarm,
                 "nominal_alarms_by_skill": alarms_by_skill}
    total = np.zeros(3, dtype=int)
    all_delays: list[float] = []
    for kind, trials in disturbed.items():
        tp = fp = fn = n_missed_tool = 0
        delays: list[float] = []
        for rec, log in trials:
            n_missed_tool += len(log) - len(real_onsets(log))
            onsets = real_onsets(log)
            for name, a, b, flag in first_flags(monitor, rec):
                t0, t1 = float(rec.t[a]), float(rec.t[b - 1])
                own = [o for node, o in onsets if node == name and t0 <= o <= t1]
                m = match_trial(own, [] if flag is None else [flag], TOLERANCE_S)
                late = m.n_fp and any(o <= flag <= o + TOLERANCE_S for _, o in onsets)
                tp += m.n_tp
                fn += m.n_fn
                fp += 0 if late else m.n_fp
                delays += m.delays
        p, r, f = prf(tp, fp, fn)
        out[kind] = {"tp": tp, "fp": fp, "fn": fn, "precision": p, "recall": r, "f": f,
                     "median_delay_s": float(np.median(delays)) if delays else float("nan"),
                     "tool_misses": n_missed_tool}
        total += (tp, fp, fn)
        all_delays += delays
    p, r, f = prf(*map(int, total))
    out["micro"] = {"tp": int(total[0]), "fp": int(total[1]), "fn": int(total[2]),
                    "precision": p, "recall": r, "f": f,
                    "median_delay_s": float(np.median(all_delays)) if all_delays else float("nan")}
    return out


def run_task(task: str, args: argparse.Namespace, configs: list[tuple[str, str]],
             cache_dir: Path) -> list[dict]:
    root = np.random.SeedSequence([args.seed, sum(task.encode())])
    s_train, s_nominal, s_human, s_tool = root.spawn(4)
    t0 = time.perf_counter()
    train = record_nominal(task, _seeds(s_train, args.n_train))
    nominal = record_nominal(task, _seeds(s_nominal, args.n_test))
    disturbed = {"human": record_disturbed(task, "human", _seeds(s_human, args.n_disturbed)),
                 "tool": record_disturbed(task, "tool", _seeds(s_tool, args.n_disturbed))}
    print(f"\n## {task}: {len(train)} training, {len(nominal)} nominal test, "
          f"{args.n_disturbed} + {args.n_disturbed} disturbed trials "
          f"(recorded in {time.perf_counter() - t0:.0f} s)", flush=True)
    rows = []
    fitted: set[str] = set()
    for model, detector in configs:
        # the curve detectors of one model share its leave-one-out refits (cached in cache_dir):
        # only the first detector of each model pays for them
        cached = model in fitted and detector != "envelope"
        fitted.add(model)
        t0 = time.perf_counter()
        lib = SkillLibrary(
            model=model, detector=detector, target_false_alarm=args.target_false_alarm,
            random_state=args.seed, model_params=DEFAULT_MODEL_PARAMS.get(model) or None,
            detector_params=DEFAULT_DETECTOR_PARAMS.get(detector) or None, n_jobs=args.n_jobs,
            cache_dir=cache_dir / task / model,
        ).fit(train)
        fit_s = time.perf_counter() - t0
        scores = evaluate(lib, nominal, disturbed, DEFAULT_MONITOR_PARAMS)
        row = {"task": task, "model": model, "detector": detector, "fit_s": fit_s,
               "fit_cached": cached,
               "calibration": lib.calibration_, **scores}
        rows.append(row)
        _print_row(row)
    return rows


def _print_row(row: dict) -> None:
    cal = row["calibration"]
    loo = max(c["loo_false_alarm_rate"] for c in cal.values())
    th = ", ".join(f"{k}={c['threshold']:.3g}" for k, c in cal.items())
    h, tl, mi = row["human"], row["tool"], row["micro"]
    fit = "cached" if row.get("fit_cached") else f"{row['fit_s']:6.1f} s"
    print(f"{row['model']:>4} {row['detector']:>8} | fit {fit:>8} | nominal clean "
          f"{row['nominal_clean']}/{row['nominal_trials']} (segment alarms "
          f"{row['nominal_segment_alarms']}/{row['nominal_segments']}) | human P {h['precision']:.3f}"
          f" R {h['recall']:.3f} | tool P {tl['precision']:.3f} R {tl['recall']:.3f} "
          f"(misses {tl['tool_misses']}) | micro P {mi['precision']:.3f} R {mi['recall']:.3f} "
          f"F {mi['f']:.3f} | delay {mi['median_delay_s']:.3f} s", flush=True)
    print(f"{'':14}max LOO false-alarm rate {loo:.2f}; thresholds: {th}", flush=True)
    by_skill = {k: v for k, v in row["nominal_alarms_by_skill"].items() if v}
    if by_skill:
        print(f"{'':14}nominal alarms by skill: {by_skill}", flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["pick_and_place", "drawer"])
    parser.add_argument("--n-train", type=int, default=10)
    parser.add_argument("--n-test", type=int, default=10)
    parser.add_argument("--n-disturbed", type=int, default=10, help="per disturbance kind")
    parser.add_argument("--models", nargs="+", default=["shdp", "hmm"])
    parser.add_argument("--detectors", nargs="+", default=["f2", "f1", "gradient"])
    parser.add_argument("--target-false-alarm", type=float, default=0.01)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-jobs", type=int, default=1)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--json", type=Path, default=None, help="write all rows to this file")
    args = parser.parse_args(argv)
    if args.quick:
        args.n_train, args.n_test, args.n_disturbed = 6, 5, 5
        args.detectors = ["f2"]
    configs = [(m, d) for m in args.models for d in args.detectors]
    # the envelope needs no model, but SkillLibrary fits one anyway: one row, with the cheap HMM
    configs.append(("hmm", "envelope"))
    rows = []
    with tempfile.TemporaryDirectory(prefix="sim-introspection-") as cache:
        for task in args.tasks:
            rows += run_task(task, args, configs, Path(cache))
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
