"""Detection recall of pushes on each arm link, per wrench source, at the same false-alarm rate.

Sources: the wrist F/T site ("ft") and the external wrench estimated from joint torques
("joint_torque", `SimEnv(wrench_source=...)`). For each source, on the same seeds and layouts:
a time-aligned envelope (`EnvelopeDetector`) of the 6 wrench channels only is fitted per node on
scripted-expert demonstrations; one threshold, on every node's score, is set so that a fraction
`--false-alarm` of held-out nominal node executions raise an alarm; then every test run gets one
push (`HumanCollision` with the campaigns' random force 20-150 N, duration 0.1-0.5 s, direction
and time, on a node taken in turn) on a link of the group, and counts as detected when the score
passes the threshold within 1 s of the push's onset. Both sources see the very same pushes.

    PYTHONPATH=src .venv/bin/python benchmarks/wrench_sources.py --task pick_and_place

`--detector library`: the campaigns' own introspection instead. Per source, a campaign-style
sHDP-HMM + F2 `SkillLibrary` is prepared (`prepare_task` with the wrench source and the
`CampaignPlan` defaults: 10 demonstrations, 5 calibration folds, 0.95 tolerance bounds, outlier
ratio 10, every training execution); test episodes run through the executor and the library's
monitor as campaign trials do (`simulate_episode`, policy `none`: the arm carries on, each push
is judged once), one push per episode (`--force-range`, horizontal, `AT_RANGE` within its node,
0.1-0.5 s) on a link of each group, the same pushes for both sources; a push is detected when
the monitor flags within 1 s of its onset (the campaigns' matching tolerance). False alarms:
flags in held-out nominal episodes, and flags before the push's onset in the test episodes.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from revertive.experiments.scoring import wilson_interval
from revertive.introspection.envelope import EnvelopeDetector

LINK_GROUPS = {
    "hand": ("hand",),
    "forearm": ("panda0_link5", "panda0_link6"),
    "elbow": ("panda0_link4",),
    "upper_arm": ("panda0_link3",),
}
DETECTION_WINDOW_S = 1.0


def demonstrations(task: str, source: str, seeds, disturbances=None):
    from revertive.sim import make

    out = []
    for seed in seeds:
        env = make(task, seed=seed, wrench_source=source)
        dist = disturbances(seed) if disturbances else None
        rec = env.demonstrate(dist)
        out.append((rec, env.disturbance_log(), env.success()))
    return out


def score_timeline(detectors: dict[str, EnvelopeDetector], rec) -> np.ndarray:
    """The envelope score of every sample under its node's detector (0 outside known nodes)."""
    scores = np.zeros(len(rec.t))
    for name, a, b in rec.segments():
        if name in detectors:
            scores[a:b] = detectors[name].score_curve(rec.X[a:b, 7:])
    return scores


def run_source(task: str, source: str, args) -> dict:
    from revertive.sim.disturbances import HumanCollision
    from revertive.taskspec import load_task_spec

    nodes = list(load_task_spec(task).nodes)
    train = [r for r, _, ok in demonstrations(task, source, range(args.seed, args.seed + args.n_train)) if ok]
    groups: dict[str, list[np.ndarray]] = {}
    for rec in train:
        for name, X, _ in rec.executions():
            groups.setdefault(name, []).append(X[:, 7:])
    detectors = {name: EnvelopeDetector().fit(seqs) for name, seqs in groups.items()}
    calib_seeds = range(args.seed + 1000, args.seed + 1000 + args.n_calib)
    peaks = []
    for rec, _, _ in demonstrations(task, source, calib_seeds):
        scores = score_timeline(detectors, rec)
        peaks += [scores[a:b].max() for name, a, b in rec.segments() if name in detectors]
    threshold = float(np.quantile(peaks, 1.0 - args.false_alarm))
    achieved = float(np.mean(np.array(peaks) > threshold))
    recall = {}
    for gi, (group, links) in enumerate(LINK_GROUPS.items()):
        hits = total = 0
        for i in range(args.n_test):
            seed = args.seed + 2000 + 100 * gi + i
            push = HumanCollision(node=nodes[i % len(nodes)], link=links[i % len(links)],
                                  force=args.force)
            ((rec, log, _),) = demonstrations(task, source, [seed], lambda s, p=push: [p])
            if not log:
                continue
            onset = log[0]["onset"]
            scores = score_timeline(detectors, rec)
            window = (rec.t >= onset) & (rec.t <= onset + DETECTION_WINDOW_S)
            total += 1
            hits += bool(np.any(scores[window] > threshold))
        recall[group] = (hits, total)
    return {"threshold": threshold, "false_alarm": achieved, "n_calib": len(peaks), "recall": recall}


# --- --detector library: the campaigns' sHDP-HMM + F2 library and monitor --------------------

#: The campaigns' library settings (`CampaignPlan` defaults, `reproduce._prepare`).
CAMPAIGN_LIBRARY = {"models": ("shdp",), "max_sequences_per_skill": None, "cv_folds": 5,
                    "threshold_confidence": 0.95, "outlier_ratio": 10.0}
#: The campaigns' coverage gate (`CampaignPlan.coverage`).
CAMPAIGN_COVERAGE = 3.0


def prepare_library(task: str, source: str, args):
    from revertive.experiments.pipeline import prepare_task
    from revertive.experiments.trial import cache_dir

    root = Path(args.root) if args.root else cache_dir() / "wrench_sources"
    return prepare_task(task, root, n_demos=args.n_demos, seed=args.seed, n_jobs=1,
                        target_false_alarm=args.target_false_alarm, wrench=source,
                        **CAMPAIGN_LIBRARY)


def library_pushes(task: str, args) -> dict[str, list]:
    """Per link group, the test pushes (every field drawn here, from the episode's seed, so both
    sources meet the very same pushes): node in turn, horizontal direction, force in
    `--force-range`, duration 0.1-0.5 s, onset within `AT_RANGE` of the node's duration."""
    from revertive.sim.disturbances import AT_RANGE, DURATION_RANGE, HumanCollision
    from revertive.taskspec import load_task_spec

    nodes = load_task_spec(task).nodes
    names = list(nodes)
    pushes: dict[str, list] = {}
    for gi, (group, links) in enumerate(LINK_GROUPS.items()):
        pushes[group] = []
        for i in range(args.n_test):
            seed = args.seed + 300 + 100 * gi + i
            rng = np.random.default_rng(seed)
            node = names[i % len(names)]
            azimuth = rng.uniform(-np.pi, np.pi)
            push = HumanCollision(
                node=node, at=float(rng.uniform(*AT_RANGE) * nodes[node].duration),
                force=float(rng.uniform(*args.force_range)),
                duration=float(rng.uniform(*DURATION_RANGE)), link=links[i % len(links)],
                direction=(float(np.cos(azimuth)), float(np.sin(azimuth)), 0.0))
            pushes[group].append((seed, push))
    return pushes


def library_episode(prepared, source: str, seed: int, disturbances: list, max_duration: float):
    """One campaign-style trial (policy `none`) of `prepared`'s task; its `trial_result` record."""
    from revertive.experiments.pipeline import DEFAULT_MONITOR_PARAMS
    from revertive.experiments.regimes import trial_settings
    from revertive.experiments.trial import simulate_episode, trial_result
    from revertive.introspection import SkillLibrary
    from revertive.task import Executor
    from revertive.task.policies import make_policy

    _, env_options = trial_settings({"wrench": source})
    library = SkillLibrary.load(prepared.libraries["shdp"])
    monitor = library.monitor(**DEFAULT_MONITOR_PARAMS, coverage=CAMPAIGN_COVERAGE)
    executor = Executor(max_recoveries_per_node=10, max_recoveries=20, max_duration=max_duration,
                        monitor_reverts=False, escalate_after=2)
    episode, env = simulate_episode(prepared.graph(), prepared.task, seed, disturbances, monitor,
                                    make_policy("none"), executor, np.random.default_rng(seed),
                                    env_options)
    return trial_result(episode, env, int(DEFAULT_MONITOR_PARAMS.get("warmup", 0)),
                        DETECTION_WINDOW_S)


def push_outcome(record: dict) -> str:
    """"detected", "missed", "unjudged" (missed, its onset in time the monitor did not judge),
    "cut" (the episode ended within the window) or "not_fired" (left out of the recall)."""
    if not record["disturbances"]:
        return "not_fired"
    push = record["disturbances"][0]
    onset = push["t"]
    if any(onset <= f["t"] <= onset + DETECTION_WINDOW_S for f in record["flags"]):
        return "detected"
    if push["unjudged"] is not None:
        return "unjudged"
    if record["duration_s"] < onset + DETECTION_WINDOW_S:
        return "cut"
    return "missed"


def _episode_budget(task: str, node: str) -> float:
    """Simulated seconds a push episode needs: to its node's nominal end (with slack for holds
    and settles, measured 11.6 s for a 9.5 s pick-and-place) plus the detection window."""
    from revertive.taskspec import load_task_spec

    durations = [(n, s.duration) for n, s in load_task_spec(task).nodes.items()]
    end = sum(d for _, d in durations[: [n for n, _ in durations].index(node) + 1])
    return 1.3 * end + 2.0 + DETECTION_WINDOW_S


def run_library_source(task: str, source: str, args, pushes: dict[str, list]) -> dict:
    t0 = time.perf_counter()
    prepared = prepare_library(task, source, args)
    t_prep = time.perf_counter() - t0
    nominal = []
    for i in range(args.n_nominal):
        rec = library_episode(prepared, source, args.seed + 200 + i, [], 120.0)
        n_exec = sum(1 for s in rec["timeline"] if s["kind"] == "skill")
        nominal.append((len(rec["flags"]), n_exec, rec["success"]))
    outcomes: dict[str, list[str]] = {}
    delays: dict[str, list[float]] = {group: [] for group in pushes}
    early = 0
    for group, items in pushes.items():
        outcomes[group] = []
        for seed, push in items:
            rec = library_episode(prepared, source, seed, [push], _episode_budget(task, push.node))
            outcomes[group].append(push_outcome(rec))
            delays[group] += rec["detections"]
            onset = rec["disturbances"][0]["t"] if rec["disturbances"] else np.inf
            early += any(f["t"] < onset for f in rec["flags"])
    return {"prepare_s": t_prep, "nominal": nominal, "outcomes": outcomes, "delays": delays,
            "early_flags": early,
            "n_push_episodes": sum(len(v) for v in pushes.values()),
            "wall_s": time.perf_counter() - t0}


def print_library_results(results: dict) -> None:
    for source, r in results.items():
        flagged = sum(f > 0 for f, _, _ in r["nominal"])
        n_flags = sum(f for f, _, _ in r["nominal"])
        n_exec = sum(e for _, e, _ in r["nominal"])
        lo, hi = wilson_interval(flagged, len(r["nominal"]))
        print(f"{source:>13}: nominal episodes with a flag {flagged}/{len(r['nominal'])} "
              f"[{lo:.2f}, {hi:.2f}] ({n_flags} flags in {n_exec} node executions; "
              f"{sum(ok for _, _, ok in r['nominal'])} succeeded); push episodes with a flag "
              f"before the push {r['early_flags']}/{r['n_push_episodes']}; prepared in "
              f"{r['prepare_s']:.0f} s, {r['wall_s']:.0f} s in all")
    print(f"{'link group':>12} " + "".join(f"{s:>30}" for s in results) + "   (not judged; median delay)")
    for group in LINK_GROUPS:
        cells, other = [], []
        for source, r in results.items():
            out = r["outcomes"][group]
            k = out.count("detected")
            n = k + out.count("missed") + out.count("unjudged")
            lo, hi = wilson_interval(k, n)
            cells.append(f"{k:>3d}/{n:<3d}= {k / max(n, 1):5.2f} [{lo:.2f}, {hi:.2f}]")
            rest = {o: out.count(o) for o in ("unjudged", "cut", "not_fired") if o in out}
            if r["delays"][group]:
                rest["median delay s"] = round(float(np.median(r["delays"][group])), 2)
            other.append(f"{source}: {rest}" if rest else "")
        print(f"{group:>12} " + "".join(f"{c:>30}" for c in cells) + "   " + " ".join(other))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="pick_and_place")
    ap.add_argument("--detector", choices=("envelope", "library"), default="envelope",
                    help="envelope: wrench-only EnvelopeDetector on expert demonstrations; "
                         "library: the campaigns' sHDP-HMM + F2 library and monitor")
    ap.add_argument("--n-train", type=int, default=10)
    ap.add_argument("--n-calib", type=int, default=10)
    ap.add_argument("--n-test", type=int, default=20, help="pushes per link group")
    ap.add_argument("--force", type=float, default=None,
                    help="peak push force (N); default: the campaigns' random 20-150 N")
    ap.add_argument("--false-alarm", type=float, default=0.05,
                    help="fraction of held-out nominal node executions with an alarm")
    ap.add_argument("--seed", type=int, default=9300, help="first seed (>= 9000: never the campaigns')")
    lib = ap.add_argument_group("--detector library")
    lib.add_argument("--n-demos", type=int, default=10, help="demonstrations (campaigns: 10)")
    lib.add_argument("--n-nominal", type=int, default=20, help="held-out nominal episodes")
    lib.add_argument("--force-range", type=float, nargs=2, default=(20.0, 60.0),
                     help="peak force range (N) of the library mode's pushes")
    lib.add_argument("--target-false-alarm", type=float, default=0.01,
                     help="the libraries' calibration target (campaigns: 0.01)")
    lib.add_argument("--sources", default="ft,joint_torque", help="wrench sources, comma-separated")
    lib.add_argument("--root", default=None,
                     help="where libraries are prepared (default $REVERTIVE_CACHE/wrench_sources)")
    args = ap.parse_args()
    if args.detector == "library":
        return library_main(args)
    print(f"{args.task}: {args.n_train} training, {args.n_calib} calibration demonstrations, "
          f"{args.n_test} pushes per link group"
          f" ({'20-150' if args.force is None else f'{args.force:g}'} N);"
          f" alarm within {DETECTION_WINDOW_S:g} s of onset")
    results = {}
    for source in ("ft", "joint_torque"):
        t0 = time.perf_counter()
        results[source] = run_source(args.task, source, args)
        r = results[source]
        print(f"{source:>13}: threshold {r['threshold']:.2f} (false alarms {r['false_alarm']:.1%} "
              f"of {r['n_calib']} nominal executions), {time.perf_counter() - t0:.0f} s")
    print(f"{'link group':>12} " + "".join(f"{s:>28}" for s in results))
    for group in LINK_GROUPS:
        cells = []
        for r in results.values():
            k, n = r["recall"][group]
            lo, hi = wilson_interval(k, n)
            cells.append(f"{k:>3d}/{n:<3d}= {k / max(n, 1):5.2f} [{lo:.2f}, {hi:.2f}]")
        print(f"{group:>12} " + "".join(f"{c:>28}" for c in cells))



def library_main(args) -> None:
    lo, hi = args.force_range
    print(f"{args.task}: campaign sHDP-HMM libraries ({args.n_demos} demonstrations, seed "
          f"{args.seed}), {args.n_nominal} nominal episodes, {args.n_test} pushes per link group "
          f"({lo:g}-{hi:g} N, horizontal), policy none; flag within {DETECTION_WINDOW_S:g} s of onset")
    pushes = library_pushes(args.task, args)
    results = {source: run_library_source(args.task, source, args, pushes)
               for source in args.sources.split(",")}
    print_library_results(results)


if __name__ == "__main__":
    main()
