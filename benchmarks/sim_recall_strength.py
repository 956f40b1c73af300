"""Detection recall against push strength, on the simulator, with a campaign's libraries.

One human push per trial, on one node, with a fixed peak force (the rest drawn at random: time,
link, direction, duration); the executor runs with recovery off, so a trial ends at the first
flag. A push counts as detected when a flag comes within 1 s of its onset. Every force level
sees the same seeds, layouts and nodes, for each introspection variant of the campaign.

    .venv/bin/python benchmarks/sim_recall_strength.py results/full --task pick_and_place
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from revertive.experiments.pipeline import DEFAULT_MONITOR_PARAMS
from revertive.introspection import SkillLibrary
from revertive.skills.library import MotionLibrary
from revertive.task import Executor, load_task

FORCES = (5.0, 10.0, 20.0, 40.0, 80.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path)
    ap.add_argument("--task", default="pick_and_place")
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--seed", type=int, default=100, help="first simulator seed (unseen layouts)")
    args = ap.parse_args()
    from revertive.sim import make
    from revertive.sim.disturbances import HumanCollision

    prepared = json.loads((args.results / "artefacts" / args.task / "prepared.json").read_text())
    graph = load_task(args.task).with_motions(MotionLibrary.load(Path(prepared["motions"])))
    nodes = [n.name for n in graph]
    print(f"{args.task}: {len(nodes)} nodes x {args.seeds} seeds per force; recall (detected / pushes)")
    print("model      " + "".join(f"{f:>9.0f} N" for f in FORCES))
    for model, path in prepared["libraries"].items():
        library = SkillLibrary.load(Path(path))
        row = []
        for force in FORCES:
            hits = total = 0
            for s in range(args.seeds):
                for k, node in enumerate(nodes):
                    seed = args.seed + 97 * s + k
                    env = make(args.task, seed=seed)
                    env.set_disturbances([HumanCollision(node=node, force=force)])
                    episode = Executor(recovery=False, max_duration=60.0).run(
                        graph, env, library.monitor(**DEFAULT_MONITOR_PARAMS), None,
                        np.random.default_rng(seed))
                    onsets = [d["onset"] for d in env.disturbance_log()]
                    if not onsets:
                        continue  # the run ended (a false alarm) before the push came
                    total += 1
                    hits += any(0.0 <= a["t"] - onsets[0] <= 1.0 for a in episode.anomalies)
            row.append(f"{hits:>4d}/{total:<3d}={hits / max(total, 1):4.0%}")
        print(f"{model:10s} " + " ".join(row))


if __name__ == "__main__":
    main()
