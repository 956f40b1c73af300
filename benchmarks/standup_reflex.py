"""Stand-ups in the hard regime's simulator: success, reflexes and the wrench peak of each leg.

The cylinder is laid on its side 0-5 cm from where it stood, at a random yaw, rolling at up to
5 cm/s; the executor (no monitor, policy revert) stands it up with the task file's plan
(`--plan task`) or the hard regime's (`--plan hard`, `Regime.adapt_task`: fingertips kept off
the table). Prints one JSON line per seed and the counts (docs/hard_regime.md, "Stand-ups and
the reflex"). Diagnosis seeds only: e.g. `python benchmarks/standup_reflex.py 9800 9812 --plan hard`.
"""

from __future__ import annotations

import argparse
import json

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

import revertive.sim as sim
from revertive.experiments.regimes import get_regime, trial_settings
from revertive.skills import MotionLibrary
from revertive.task import Executor, load_task


def learned(task: str = "pick_and_place", n: int = 3):
    demos = [sim.make(task, seed=seed).demonstrate() for seed in range(100, 100 + n)]
    base = load_task(task)
    return base.with_motions(MotionLibrary.from_recordings(demos, kinds={n.name: n.motion for n in base}))


def knock_over(env, rng: np.random.Generator) -> None:
    m, d = env.model, env.data
    a = m.joint("object_free").qposadr[0]
    yaw, top = rng.uniform(-np.pi, np.pi), rng.choice([-1, 1])
    r = env.drawn_physics["object_radius"]
    q = (Rotation.from_euler("z", yaw) * Rotation.from_euler("y", top * np.pi / 2)).as_quat()
    d.qpos[a:a + 2] += rng.uniform(-0.05, 0.05, 2)
    d.qpos[a + 2] = r
    d.qpos[a + 3:a + 7] = [q[3], q[0], q[1], q[2]]
    dof = m.jnt_dofadr[m.joint("object_free").id]
    axis = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    v = rng.uniform(-0.05, 0.05)
    d.qvel[dof:dof + 3] = v * np.array([-axis[1], axis[0], 0.0])
    d.qvel[dof + 3:dof + 6] = v / r * axis
    mujoco.mj_forward(m, d)


def leg_peaks(ep) -> list[float]:
    t = np.asarray(ep.t)
    force = np.linalg.norm(np.vstack(ep.X)[:, 7:10], axis=1)
    starts = [e["t"] for e in ep.events if e["type"] in ("stand_up_start", "stand_up_leg")]
    ends = starts[1:] + [t[-1]]
    return [round(float(force[(t >= a) & (t < b)].max()), 1) for a, b in zip(starts, ends, strict=True)
            if ((t >= a) & (t < b)).any()]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("first", type=int)
    ap.add_argument("stop", type=int)
    ap.add_argument("--plan", choices=("task", "hard"), default="hard")
    args = ap.parse_args()
    regime, options = trial_settings({"regime": "hard"})
    graph = learned()
    if args.plan == "hard":
        graph = regime.adapt_task(graph)
    rows = []
    for seed in range(args.first, args.stop):
        env = sim.make("pick_and_place", seed=seed, **options)
        env.reset(np.random.default_rng(seed))
        knock_over(env, np.random.default_rng(seed + 12345))
        ep = Executor(reset=False, max_duration=90.0).run(graph, env, None, None, np.random.default_rng(seed))
        kinds = [e["type"] for e in ep.events]
        rows.append({"seed": seed, "outcome": ep.outcome, "success": bool(env.success()),
                     "stand_ups": kinds.count("stand_up_start"),
                     "reflexes": [(round(r["t"], 2), round(r["force"], 1)) for r in env.reflex_log()],
                     "leg_peaks_N": leg_peaks(ep),
                     "radius": round(env.drawn_physics["object_radius"], 4)})
        print(json.dumps(rows[-1]), flush=True)
    print(f"plan {args.plan}: success {sum(r['success'] for r in rows)}/{len(rows)}, episodes with a "
          f"reflex {sum(bool(r['reflexes']) for r in rows)}/{len(rows)}")


if __name__ == "__main__":
    get_regime("hard")  # fail early on a broken install
    main()
