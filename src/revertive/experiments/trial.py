"""One simulated trial of a campaign: disturbances by condition, the executor, ground truth.

Disturbance schedules per condition (section VII of the paper):
- "nominal": none;
- "one_per_node" and "no_recovery": one disturbance in every node, at a random time within it;
- "many_per_node": `anomalies_per_node` (default 5) disturbances on one node, the node chosen
  round-robin by trial index; each fires the next time that node runs (after each recovery), so
  the robot is hit several times in a row.
With "no_recovery" the executor stops at the first anomaly (the paper's baseline (ii), policy
"stop"). Every other trial runs under its spec's `policy`; trials of one index share their seed
stream whatever the policy: the layout, the physics and every disturbance's random fields are drawn
from it before the first action (the simulator resolves them at reset), so two policies see the
same trial until their actions differ.

The record keeps the time the monitor left unjudged (`unjudged`): executions it did not judge
(outside the training coverage, no model, revert motions unmonitored) and the warmup at the start
of each judged execution, each with its reason and duration; every disturbance says whether its
onset fell in such time (`unjudged`: the reason, or None when it was judged).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from revertive.exceptions import ValidationError
from revertive.experiments.campaign import TrialSpec
from revertive.experiments.pipeline import DEFAULT_MONITOR_PARAMS
from revertive.experiments.scoring import DEFAULT_TOLERANCE_S
from revertive.introspection import SkillLibrary
from revertive.introspection.metrics import match_trial
from revertive.skills.library import MotionLibrary
from revertive.task import Executor, load_task

#: Reasons the executor logs for an execution the monitor does not judge -> the record's name.
_UNJUDGED_REASONS = {"outside_coverage": "outside_coverage",
                     "monitor_reverts=False": "revert_unmonitored",
                     "no model for this skill": "no_model"}
#: Physics parameters a trial spec may carry and the values this build simulates.
PHYSICS_PARAMS = {"regime": ("paper",), "wrench": ("ft",)}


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


def unjudged_time(events: list[dict], timeline: list[dict], warmup_s: float) -> list[dict]:
    """Spans of an episode that the monitor did not judge: whole executions, and warmups.

    An execution the executor logged as "introspection_unavailable" is unjudged from that event to
    the end of its timeline segment; every other execution is unjudged for its first `warmup_s`.
    """
    spans, whole = [], set()
    for e in events:
        if e["type"] != "introspection_unavailable":
            continue
        t = float(e["t"])
        seg = next((i for i, s in enumerate(timeline) if s["t_start"] <= t <= s["t_end"]), None)
        t_end = timeline[seg]["t_end"] if seg is not None else t
        whole.add(seg)
        reason = _UNJUDGED_REASONS.get(str(e.get("error")), "introspection_error")
        span = {"node": e.get("skill") or e["node"], "reason": reason, "t_start": t,
                "t_end": float(t_end), "duration_s": float(t_end) - t}
        for key in ("start_distance", "goal_distance"):
            if key in e:
                span[key] = e[key]
        spans.append(span)
    for i, s in enumerate(timeline):
        if i not in whole and warmup_s > 0:
            t_end = min(s["t_start"] + warmup_s, s["t_end"])
            spans.append({"node": s["node"], "reason": "warmup", "t_start": s["t_start"],
                          "t_end": t_end, "duration_s": t_end - s["t_start"]})
    return sorted(spans, key=lambda x: (x["t_start"], x["reason"]))


def _unjudged_reason(t: float, spans: list[dict], timeline: list[dict]) -> str | None:
    """Why the moment `t` went unjudged (None: the monitor judged it)."""
    for s in spans:
        if s["t_start"] <= t < s["t_end"] or (s["reason"] != "warmup" and t == s["t_end"]):
            return s["reason"]
    if not any(s["t_start"] <= t <= s["t_end"] for s in timeline):
        return "between_executions"  # a hold, a settle or a stand-up: no monitored motion runs
    return None


def _check_physics(spec: TrialSpec) -> None:
    for key, allowed in PHYSICS_PARAMS.items():
        value = spec.params.get(key, allowed[0])
        if value not in allowed:
            raise ValidationError(f"trial {spec.trial_id}: {key} {value!r} is not simulated by "
                                  f"this build; allowed values: {', '.join(allowed)}")


def simulated_trial(spec: TrialSpec, context: dict) -> dict:
    """Run one campaign trial in the simulator; `context["prepared"][task]` from `prepare_task`."""
    from revertive.sim import make
    from revertive.task.policies import make_policy

    _check_physics(spec)
    prepared = context["prepared"][spec.task]
    graph = _graph(spec.task, str(prepared["motions"]))
    rng = spec.rng()
    env = make(spec.task, seed=spec.seed())
    nodes = [n.name for n in graph]
    env.set_disturbances(disturbance_schedule(spec, nodes, rng))
    library = _library(str(prepared["libraries"][spec.model]))
    monitor_params = context.get("monitor_params", DEFAULT_MONITOR_PARAMS)
    monitor = library.monitor(**monitor_params, coverage=spec.params.get("coverage"))
    n_per_node = int(spec.params.get("anomalies_per_node", 5))
    executor = Executor(
        max_recoveries_per_node=max(5, 2 * n_per_node),
        max_recoveries=max(20, 4 * n_per_node),
        recovery=spec.condition != "no_recovery" and spec.policy != "stop",
        max_duration=float(context.get("max_duration", 120.0)),
        monitor_reverts=bool(spec.params.get("monitor_reverts", False)),
        escalate_after=spec.params.get("escalate_after"),
    )
    episode = executor.run(graph, env, monitor, make_policy(spec.policy), rng)
    t_end = float(episode.t[-1]) if episode.t else 0.0
    timeline = _timeline(episode.events, t_end)
    unjudged = unjudged_time(episode.events, timeline,
                             int(monitor_params.get("warmup", 0)) / float(env.rate_hz))
    truth = [
        {"t": float(d["onset"]), "node": d["node"], "kind": d["kind"],
         "magnitude": float(d["magnitude"]), "link": d.get("link"), "duration": float(d["duration"]),
         "unjudged": _unjudged_reason(float(d["onset"]), unjudged, timeline)}
        for d in env.disturbance_log()
    ]
    flags = [{"t": float(a["t"]), "node": a["node"], "skill": a.get("skill", a["node"])}
             for a in episode.anomalies if a.get("reason") != "skill_failed"]
    tol = float(context.get("tolerance", DEFAULT_TOLERANCE_S))
    match = match_trial([d["t"] for d in truth], [f["t"] for f in flags], tol)
    return {
        "success": bool(env.success()),
        "policy": spec.policy,
        "outcome": episode.outcome,
        "reason": episode.reason,
        "disturbances": truth,
        "flags": flags,
        "skill_failures": [a for a in episode.anomalies if a.get("reason") == "skill_failed"],
        "reverts": [{k: r.get(k) for k in ("t", "node", "target", "outcome")} for r in episode.reverts],
        "detections": list(match.delays),
        "duration_s": t_end,
        "timeline": timeline,
        "unjudged": unjudged,
        "physical": env.outcome(),
    }
