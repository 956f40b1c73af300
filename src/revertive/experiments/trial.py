"""One simulated trial of a campaign: disturbances by condition, the executor, ground truth.

Disturbance schedules per condition (section VII of the paper):
- "nominal": none;
- "one_per_node" and "no_recovery": one disturbance in every node, at a random time within it;
- "many_per_node": `anomalies_per_node` (default 5) disturbances on one node, the node chosen
  round-robin by trial index; each fires the next time that node runs (after each recovery), so
  the robot is hit several times in a row.
With "no_recovery" the executor stops at the first anomaly (the paper's baseline (ii)).
`TrialSpec.params["regime"]` = "hard" replaces these schedules and the simulator's physics
(`revertive.experiments.regimes`); `params["wrench"]` chooses the wrench source.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from revertive.experiments.campaign import TrialSpec
from revertive.experiments.pipeline import DEFAULT_MONITOR_PARAMS
from revertive.experiments.regimes import hard_schedule, trial_settings
from revertive.experiments.scoring import DEFAULT_TOLERANCE_S
from revertive.introspection import SkillLibrary
from revertive.introspection.metrics import match_trial
from revertive.skills.library import MotionLibrary
from revertive.task import Executor, RevertPolicy, load_task


@lru_cache(maxsize=8)
def _library(path: str) -> SkillLibrary:
    # Read-only artefacts loaded once per worker process.
    return SkillLibrary.load(Path(path))


@lru_cache(maxsize=4)
def _graph(task: str, motions: str):
    return load_task(task).with_motions(MotionLibrary.load(Path(motions)))


def disturbance_schedule(spec: TrialSpec, nodes: list[str], rng: np.random.Generator) -> list:
    """The disturbances of a trial (their random fields are drawn by the simulator)."""
    from revertive.sim.disturbances import HumanCollision, ToolCollision

    if spec.condition == "nominal":
        return []
    make = HumanCollision if spec.disturbance == "human" else ToolCollision
    if spec.condition in ("one_per_node", "no_recovery"):
        return [make(node=n) for n in nodes]
    if spec.condition == "many_per_node":
        node = nodes[spec.index % len(nodes)]
        return [make(node=node) for _ in range(int(spec.params.get("anomalies_per_node", 5)))]
    raise ValueError(f"unknown condition {spec.condition!r}")


def _timeline(events: list[dict], t_end: float) -> list[dict]:
    segs, open_seg = [], None
    for e in events:
        if e["type"] in ("node_start", "revert_start"):
            if open_seg is not None:
                open_seg["t_end"] = e["t"]
                segs.append(open_seg)
            kind = "skill" if e["type"] == "node_start" else "revert"
            name = e["node"] if kind == "skill" else f"revert:{e.get('target', e['node'])}"
            open_seg = {"node": name, "t_start": e["t"], "kind": kind}
        elif e["type"] in ("node_done", "revert_done", "anomaly") and open_seg is not None:
            open_seg["t_end"] = e["t"]
            segs.append(open_seg)
            open_seg = None
    if open_seg is not None:
        open_seg["t_end"] = t_end
        segs.append(open_seg)
    return segs


def simulated_trial(spec: TrialSpec, context: dict) -> dict:
    """Run one campaign trial in the simulator; `context["prepared"][task]` from `prepare_task`."""
    from revertive.sim import make

    prepared = context["prepared"][spec.task]
    graph = _graph(spec.task, str(prepared["motions"]))
    rng = spec.rng()
    regime, env_options = trial_settings(spec.params)
    env = make(spec.task, seed=spec.seed(), **env_options)
    env.set_disturbances(_schedule(spec, regime.uses_hard_schedule, graph, rng))
    library = _library(str(prepared["libraries"][spec.model]))
    monitor = library.monitor(**context.get("monitor_params", DEFAULT_MONITOR_PARAMS),
                              coverage=spec.params.get("coverage"))
    n_per_node = int(spec.params.get("anomalies_per_node", 5))
    executor = Executor(
        max_recoveries_per_node=max(5, 2 * n_per_node),
        max_recoveries=max(20, 4 * n_per_node),
        recovery=spec.condition != "no_recovery",
        max_duration=float(context.get("max_duration", 120.0)),
        monitor_reverts=bool(spec.params.get("monitor_reverts", False)),
        escalate_after=spec.params.get("escalate_after"),
    )
    episode = executor.run(graph, env, monitor, RevertPolicy(), rng)
    truth = [
        {"t": float(d["onset"]), "node": d["node"], "kind": d["kind"],
         "magnitude": float(d["magnitude"]), "link": d.get("link"), "duration": float(d["duration"])}
        for d in env.disturbance_log()
    ]
    flags = [{"t": float(a["t"]), "node": a["node"], "skill": a.get("skill", a["node"])}
             for a in episode.anomalies if a.get("reason") != "skill_failed"]
    tol = float(context.get("tolerance", DEFAULT_TOLERANCE_S))
    match = match_trial([d["t"] for d in truth], [f["t"] for f in flags], tol)
    t_end = float(episode.t[-1]) if episode.t else 0.0
    record = {
        "success": bool(env.success()),
        "outcome": episode.outcome,
        "reason": episode.reason,
        "disturbances": truth,
        "flags": flags,
        "skill_failures": [a for a in episode.anomalies if a.get("reason") == "skill_failed"],
        "reverts": [{k: r.get(k) for k in ("t", "node", "target", "outcome")} for r in episode.reverts],
        "detections": list(match.delays),
        "duration_s": t_end,
        "timeline": _timeline(episode.events, t_end),
        "physical": env.outcome(),
    }
    if regime.uses_hard_schedule:
        record["physics"] = env.drawn_physics
        record["reflexes"] = env.reflex_log()
    return record


def _schedule(spec: TrialSpec, hard: bool, graph, rng: np.random.Generator) -> list:
    nodes = [n.name for n in graph]
    if not hard:
        return disturbance_schedule(spec, nodes, rng)
    # Its own stream (a child key of the trial's): the executor's draws stay as they were.
    draws = np.random.default_rng(
        np.random.SeedSequence(spec.campaign_seed, spawn_key=(*spec.seed_key, 17)))
    return hard_schedule(spec.task, spec.condition, spec.disturbance, spec.index,
                         int(spec.params.get("anomalies_per_node", 5)),
                         {n.name: n.duration for n in graph}, draws)
