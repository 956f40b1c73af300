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
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.stats import norm

from revertive.introspection.envelope import EnvelopeDetector

LINK_GROUPS = {
    "hand": ("hand",),
    "forearm": ("panda0_link5", "panda0_link6"),
    "elbow": ("panda0_link4",),
    "upper_arm": ("panda0_link3",),
}
DETECTION_WINDOW_S = 1.0


def wilson(k: int, n: int, z: float = float(norm.ppf(0.975))) -> tuple[float, float]:
    if n == 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="pick_and_place")
    ap.add_argument("--n-train", type=int, default=10)
    ap.add_argument("--n-calib", type=int, default=10)
    ap.add_argument("--n-test", type=int, default=20, help="pushes per link group")
    ap.add_argument("--force", type=float, default=None,
                    help="peak push force (N); default: the campaigns' random 20-150 N")
    ap.add_argument("--false-alarm", type=float, default=0.05,
                    help="fraction of held-out nominal node executions with an alarm")
    ap.add_argument("--seed", type=int, default=9300, help="first seed (>= 9000: never the campaigns')")
    args = ap.parse_args()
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
            lo, hi = wilson(k, n)
            cells.append(f"{k:>3d}/{n:<3d}= {k / max(n, 1):5.2f} [{lo:.2f}, {hi:.2f}]")
        print(f"{group:>12} " + "".join(f"{c:>28}" for c in cells))


if __name__ == "__main__":
    main()
