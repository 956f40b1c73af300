"""`revertive train` time on 10 recordings of 5 skills: the default preset against today's defaults.

Issue 18's target: at most 30 s on 2 cores, calibration included. There are three real Baxter
bags (`<shared>/data/baxter_pick_and_place/`), so the 10 recordings are the three bags and seven
copies of them with seeded sensor-scale noise added (position 0.5 mm, quaternion components
0.002, force 0.3 N, torque 0.01 N m; every 3rd copy of each bag): the data size and the
signal shapes of 10 real recordings, not 10 independent sessions.

Both runs go through the command line in this process (typer's runner): `revertive train DATASET`
(the default preset, "real-robot") and `revertive train DATASET --preset paper` (the settings
`train` used before presets: sHDP-HMM defaults, F2, leave-one-out). Median of repeats, and the
ratio.

With `--held-out`, also: trained by the default preset on S04, S05 and two noisy copies of each,
`revertive evaluate` on the untouched S06 (false alarms per skill) and on S06 with a synthetic
30 N, 0.5 s push added to fx in the middle of every skill (detections within 1 s). Two real
sessions and injected pushes, so this is a first look, not the issue's targets.

    python benchmarks/train_time.py                  # 3 repeats of the preset, 1 of the baseline
    python benchmarks/train_time.py --repeats 1 --held-out

`<shared>` is `$REVERTIVE_SHARED`, else /work/shared.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from revertive.cli import app
from revertive.io import Dataset, read_bag
from revertive.recording import Recording

BAGS = ("S04", "S05", "S06")
NOISE = np.array([5e-4] * 3 + [2e-3] * 4 + [0.3] * 3 + [0.01] * 3)


def _bags() -> dict[str, Recording]:
    root = Path(os.environ.get("REVERTIVE_SHARED", "/work/shared")) / "data/baxter_pick_and_place"
    if not root.is_dir():
        sys.exit(f"no Baxter bags at {root} (set REVERTIVE_SHARED)")
    return {b: read_bag(root / f"{b}.bag", "baxter_tag_multimodal")[0] for b in BAGS}


def _noisy(rec: Recording, seed: int) -> Recording:
    rng = np.random.default_rng(seed)
    X = rec.X + rng.normal(size=rec.X.shape) * NOISE
    X[:, 3:7] /= np.linalg.norm(X[:, 3:7], axis=1, keepdims=True)
    return Recording(rec.t, X, rec.skill, [], {**rec.metadata, "augmented_from_seed": seed},
                     rec.channels)


PUSH_N, PUSH_S = 30.0, 0.5


def _pushed(rec: Recording) -> Recording:
    """`rec` with a synthetic push (PUSH_N on fx for PUSH_S) in the middle of every skill, each
    labelled as an anomaly: a real signal with a known, injected anomaly."""
    from revertive.io import anomaly_event

    X, events = rec.X.copy(), []
    for _, a, b in rec.segments():
        onset = rec.t[(a + b) // 2]
        inside = (rec.t >= onset) & (rec.t < onset + PUSH_S)
        X[inside, 7] += PUSH_N
        events.append(anomaly_event(float(onset), float(onset + PUSH_S), "push"))
    return Recording(rec.t, X, rec.skill, events, dict(rec.metadata), rec.channels)


def _dataset(path: Path, recs: dict[str, Recording]) -> Path:
    ds = Dataset.create(path)
    for name, rec in recs.items():
        ds.add(rec, name=name)
    return path


def _train(runner: CliRunner, dataset: Path, out: Path, *extra: str) -> tuple[float, float]:
    """(wall s, CPU s of this process): on a shared machine the CPU time is the steadier one."""
    t0, c0 = time.perf_counter(), time.process_time()
    res = runner.invoke(app, ["-q", "train", str(dataset), "--out", str(out), *extra])
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    if res.exit_code != 0:
        sys.exit(f"train failed: {res.output}")
    return elapsed, cpu


def _line(label: str, runs: list[tuple[float, float]]) -> tuple[float, float]:
    wall = statistics.median(w for w, _ in runs)
    cpu = statistics.median(c for _, c in runs)
    print(f"  {label}: median {wall:.1f} s wall, {cpu:.1f} s CPU over {len(runs)} runs "
          f"(wall {[round(w, 1) for w, _ in runs]})")
    return wall, cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="repeats of the default preset")
    ap.add_argument("--baseline-repeats", type=int, default=1, help="repeats of today's defaults")
    ap.add_argument("--held-out", action="store_true", help="also evaluate on held-out S06")
    args = ap.parse_args()
    bags = _bags()
    ten = dict(bags)
    for k in range(7):
        ten[f"{BAGS[k % 3]}_noisy{k}"] = _noisy(bags[BAGS[k % 3]], seed=100 + k)
    runner = CliRunner()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        data = _dataset(tmp / "ten", ten)
        new = [_train(runner, data, tmp / f"new{i}") for i in range(args.repeats)]
        old = [_train(runner, data, tmp / f"old{i}", "--preset", "paper")
               for i in range(args.baseline_repeats)]
        print(f"10 recordings of 5 skills ({sum(len(r) for r in ten.values())} samples), "
              f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}, {os.cpu_count()} cores, "
              f"load average {os.getloadavg()[0]:.1f}")
        w_new, c_new = _line("revertive train (preset real-robot)", new)
        if old:  # --baseline-repeats 0 skips today's defaults (about 20 times slower)
            w_old, c_old = _line("revertive train --preset paper (today's defaults)", old)
            print(f"  ratio {w_old / w_new:.1f}x wall, {c_old / c_new:.1f}x CPU")
        if args.held_out:
            _held_out(runner, bags, tmp)


def _held_out(runner: CliRunner, bags: dict[str, Recording], tmp: Path) -> None:
    train = {"S04": bags["S04"], "S05": bags["S05"]}
    for k in range(4):
        train[f"{BAGS[k % 2]}_noisy{k}"] = _noisy(bags[BAGS[k % 2]], seed=200 + k)
    data = _dataset(tmp / "train", train)
    _train(runner, data, tmp / "lib")
    test = _dataset(tmp / "test", {"S06": bags["S06"], "S06_pushed": _pushed(bags["S06"])})
    res = runner.invoke(app, ["evaluate", str(tmp / "lib"), str(test), "--json"])
    if res.exit_code != 0:
        sys.exit(f"evaluate failed: {res.output}")
    result = json.loads(res.stdout)
    print("held-out S06, trained on S04, S05 and two noisy copies of each (default preset):")
    for skill, s in result["per_skill"].items():
        print(f"  {skill:<16} false alarms {s['n_false_alarms']}")
    o = result["overall"]
    print(f"  all: {o['n_false_alarms']} false alarms in {o['n_executions_with_false_alarm']}/"
          f"{o['n_nominal_executions']} executions")
    print(f"S06_pushed (a {PUSH_N:g} N push of {PUSH_S:g} s added to fx in the middle of each "
          "skill): detections within 1 s")
    for skill, s in result["per_skill"].items():
        delay = "-" if s["median_delay"] is None else f"{s['median_delay']:.3f} s"
        print(f"  {skill:<16} detected {s['n_tp']}, missed {s['n_fn']}, other flags "
              f"{s['n_fp']}, median delay {delay}")
    print(f"  all: {o['n_tp']} of {o['n_tp'] + o['n_fn']} detected")


if __name__ == "__main__":
    main()
