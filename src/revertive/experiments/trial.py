"""Simulated trials: one campaign trial (`simulated_trial`) and one trial from the command line
(`run_trial`, what `revertive run` calls), both built by `simulate_episode`.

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
same trial until their actions differ. A campaign's "learned" policy starts from its prior in
every trial (a trial is a function of its spec alone).
`TrialSpec.params["regime"]` = "hard" replaces these schedules and the simulator's physics
(`revertive.experiments.regimes`); `params["wrench"]` chooses the wrench source.

The record keeps the time the monitor left unjudged (`unjudged`): executions it did not judge
(outside the training coverage, no model, revert motions unmonitored) and the warmup at the start
of each judged execution, each with its reason and duration; every disturbance says whether its
onset fell in such time (`unjudged`: the reason, or None when it was judged).

`run_trial` without a library directory has the experiments pipeline (`prepare_task`) record
demonstrations with the scripted expert, learn the motions, record nominal training runs (revert
motions included) and train and calibrate a library, all cached under ``$REVERTIVE_CACHE``
(default ``~/.cache/revertive``) so the next run starts at once.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path

import numpy as np

from revertive.events import Event
from revertive.exceptions import ValidationError
from revertive.experiments.campaign import TrialSpec
from revertive.experiments.pipeline import (
    DEFAULT_MONITOR_PARAMS,
    prepare_task,
    record_demonstrations,
)
from revertive.experiments.regimes import WRENCH_SOURCES, hard_schedule, trial_settings
from revertive.experiments.scoring import DEFAULT_TOLERANCE_S
from revertive.introspection import SkillLibrary
from revertive.introspection.metrics import match_trial
from revertive.introspection.presets import revert_monitor_params
from revertive.skills.library import MotionLibrary
from revertive.task import Episode, Executor, LearnedRevertPolicy, load_task
from revertive.task.policies import POLICIES, make_policy

__all__ = ["PREPARE_SEED", "cache_dir", "disturbance_schedule", "parse_disturbance",
           "run_trial", "simulate_episode", "simulated_trial", "unjudged_time"]

_KINDS = ("human", "tool")
#: Seed of the artefacts `run_trial` trains and caches: fixed, so every trial seed reuses them.
PREPARE_SEED = 0
#: Reasons the executor logs for an execution the monitor does not judge -> the record's name.
_UNJUDGED_REASONS = {"outside_coverage": "outside_coverage",
                     "monitor_reverts=False": "revert_unmonitored",
                     "no model for this skill": "no_model"}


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
        if e["type"] in (Event.NODE_START, Event.REVERT_START):
            if open_seg is not None:
                open_seg["t_end"] = e["t"]
                segs.append(open_seg)
            kind = "skill" if e["type"] == Event.NODE_START else "revert"
            name = e["node"] if kind == "skill" else f"revert:{e.get('target', e['node'])}"
            open_seg = {"node": name, "t_start": e["t"], "kind": kind}
        elif e["type"] in (Event.NODE_DONE, Event.REVERT_DONE, Event.ANOMALY) and open_seg is not None:
            open_seg["t_end"] = e["t"]
            segs.append(open_seg)
            open_seg = None
    if open_seg is not None:
        open_seg["t_end"] = t_end
        segs.append(open_seg)
    return segs


def unjudged_time(events: list[dict], timeline: list[dict], warmup_s: float,
                  revert_warmup_s: float | None = None) -> list[dict]:
    """Spans of an episode that the monitor did not judge: whole executions, and warmups.

    An execution the executor logged as "introspection_unavailable" is unjudged from that event to
    the end of its timeline segment; every other execution is unjudged for its first `warmup_s`
    (revert segments: `revert_warmup_s`, when given, and then also from each later leg's start).
    """
    spans, whole = [], set()
    for e in events:
        if e["type"] != Event.INTROSPECTION_UNAVAILABLE:
            continue
        t = float(e["t"])
        seg = _segment_at(timeline, t)
        t_end = timeline[seg]["t_end"] if seg is not None else t
        whole.add(seg)
        span = {"node": e.get("skill") or e["node"],
                "reason": _UNJUDGED_REASONS.get(str(e.get("error")), "introspection_error"),
                "t_start": t, "t_end": float(t_end), "duration_s": float(t_end) - t}
        span.update({k: e[k] for k in ("start_distance", "goal_distance") if k in e})
        spans.append(span)
    for i, s in enumerate(timeline):
        w = (revert_warmup_s if revert_warmup_s is not None and s.get("kind") == "revert"
             else warmup_s)
        if i not in whole and w > 0:
            spans.append(_warmup_span(s, s["t_start"], w))
    if revert_warmup_s:
        # the monitor restarts at every later leg of a revert (a retrace), and so does its
        # warmup; counted only with a revert warmup, so that records without one stay as they were
        for e in events:
            seg = _segment_at(timeline, float(e["t"])) if e["type"] == Event.REVERT_LEG else None
            if seg is not None and seg not in whole:
                spans.append(_warmup_span(timeline[seg], float(e["t"]), revert_warmup_s))
    return sorted(spans, key=lambda x: (x["t_start"], x["reason"]))


def _segment_at(timeline: list[dict], t: float) -> int | None:
    """The last timeline segment holding `t` (an execution's event comes at its start, which is
    its predecessor's end), None if none does."""
    return next((i for i in reversed(range(len(timeline)))
                 if timeline[i]["t_start"] <= t <= timeline[i]["t_end"]), None)


def _warmup_span(segment: dict, t_start: float, warmup_s: float) -> dict:
    """The unjudged warmup from `t_start` in `segment`, at most to the segment's end."""
    t_end = min(t_start + warmup_s, segment["t_end"])
    return {"node": segment["node"], "reason": "warmup", "t_start": t_start, "t_end": t_end,
            "duration_s": t_end - t_start}


def _unjudged_reason(t: float, spans: list[dict], timeline: list[dict]) -> str | None:
    """Why the moment `t` went unjudged (None: the monitor judged it)."""
    for s in spans:
        if s["t_start"] <= t < s["t_end"] or (s["reason"] != "warmup" and t == s["t_end"]):
            return s["reason"]
    if not any(s["t_start"] <= t <= s["t_end"] for s in timeline):
        return "between_executions"  # a hold, a settle or a stand-up: no monitored motion runs
    return None


def simulate_episode(graph, task: str, seed: int, disturbances: list, monitor, policy,
                     executor: Executor, rng: np.random.Generator,
                     env_options: dict | None = None, on_scene=None) -> tuple[Episode, object]:
    """The one trial builder: a fresh simulated `task` scene of `seed` (`env_options` go to
    `revertive.sim.make`) with `disturbances` scheduled, run through `executor` along `graph`;
    returns the episode and the scene (for its ground truth and physical outcome).
    `on_scene(env)` is called before the run (to watch it, e.g. `env.add_sample_callback`)."""
    from revertive.sim import make

    env = make(task, seed=seed, **(env_options or {}))
    env.set_disturbances(disturbances)
    if on_scene is not None:
        on_scene(env)
    return executor.run(graph, env, monitor, policy, rng), env


def simulated_trial(spec: TrialSpec, context: dict) -> dict:
    """Run one campaign trial in the simulator; `context["prepared"][task]` from `prepare_task`;
    `context["on_scene"]`, if given, is called with the scene before the run (in-process
    diagnosis, e.g. `benchmarks/false_alarm_contacts.py`)."""
    regime, env_options = trial_settings(spec.params)
    prepared = context["prepared"][spec.task]
    graph = regime.adapt_task(_graph(spec.task, str(prepared["motions"])))
    rng = spec.rng()
    schedule = _schedule(spec, regime.uses_hard_schedule, graph, rng)
    library = _library(str(prepared["libraries"][spec.model]))
    monitor_params = dict(context.get("monitor_params", DEFAULT_MONITOR_PARAMS))
    revert_warmup = spec.params.get("revert_warmup")
    if revert_warmup is not None:  # (--revert-warmup, --revert-warmup-factor)
        revert = revert_monitor_params(int(revert_warmup), spec.params.get("revert_warmup_factor"))
        monitor_params["skill_warmup"] = {**monitor_params.get("skill_warmup", {}),
                                          **revert.pop("skill_warmup")}
        monitor_params.update(revert)
    monitor = library.monitor(**monitor_params, coverage=spec.params.get("coverage"))
    n_per_node = int(spec.params.get("anomalies_per_node", 5))
    executor = Executor(
        max_recoveries_per_node=max(5, 2 * n_per_node),
        max_recoveries=max(20, 4 * n_per_node),
        recovery=spec.condition != "no_recovery",
        max_duration=float(context.get("max_duration", 120.0)),
        monitor_reverts=bool(spec.params.get("monitor_reverts", False)),
        escalate_after=spec.params.get("escalate_after"),
        still_speed=spec.params.get("still_speed"),
        still_for=spec.params.get("still_for") or 0.0,
    )
    episode, env = simulate_episode(graph, spec.task, spec.seed(), schedule, monitor,
                                    make_policy(spec.policy), executor, rng, env_options,
                                    on_scene=context.get("on_scene"))
    record = trial_result(episode, env, int(monitor_params.get("warmup", 0)),
                          float(context.get("tolerance", DEFAULT_TOLERANCE_S)),
                          revert_warmup=revert_warmup)
    if regime.uses_hard_schedule:
        record["physics"] = env.drawn_physics
        record["reflexes"] = env.reflex_log()
        record["unstable_steps"] = env.n_unstable_steps()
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


def trial_result(episode: Episode, env, warmup: int, tolerance: float,
                 revert_warmup: int | None = None) -> dict:
    """A campaign trial's record: outcome, ground truth, flags, reverts, timeline, unjudged time
    (`warmup`, `revert_warmup`: the monitor's warmups in samples, nodes' and reverts')."""
    t_end = float(episode.t[-1]) if episode.t else 0.0
    timeline = _timeline(episode.events, t_end)
    rate = float(env.rate_hz)
    unjudged = unjudged_time(episode.events, timeline, warmup / rate,
                             None if revert_warmup is None else revert_warmup / rate)
    truth = [
        {"t": float(d["onset"]), "node": d["node"], "kind": d["kind"],
         "magnitude": float(d["magnitude"]), "link": d.get("link"), "duration": float(d["duration"]),
         "unjudged": _unjudged_reason(float(d["onset"]), unjudged, timeline)}
        for d in env.disturbance_log()
    ]
    flags = [{"t": float(a["t"]), "node": a["node"], "skill": a.get("skill", a["node"])}
             for a in episode.anomalies if a.get("reason") != "skill_failed"]
    match = match_trial([d["t"] for d in truth], [f["t"] for f in flags], tolerance)
    return {
        "success": bool(env.success()),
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


def cache_dir() -> Path:
    """Where `run_trial` caches trained artefacts: $REVERTIVE_CACHE or ~/.cache/revertive."""
    return Path(os.environ.get("REVERTIVE_CACHE") or Path.home() / ".cache" / "revertive")


#: `--disturb` kinds -> the simulator's disturbance class names (`revertive.sim.disturbances`).
_DISTURBANCE_CLASSES = {"human": "HumanCollision", "tool": "ToolCollision"}


def parse_disturbance(text: str, nodes: Sequence[str]):
    """Parse "NODE:KIND[:field=value,...]" into a `HumanCollision` or `ToolCollision`.

    KIND is "human" (fields at, force, duration, link, direction as x/y/z, follows) or "tool"
    (at, speed, link, follows); the fields are those of the simulator's classes, and those left
    out are drawn by the simulator. The error names the bad part and the
    allowed values.
    """
    from revertive.sim import disturbances as dist

    node, sep, rest = text.partition(":")
    kind, _, fields_text = rest.partition(":")
    if not sep or kind not in _DISTURBANCE_CLASSES:
        raise ValidationError(f"disturbance {text!r}: expected NODE:KIND[:field=value,...] with "
                              f"KIND one of {', '.join(_DISTURBANCE_CLASSES)}")
    if node not in nodes:
        raise ValidationError(f"disturbance {text!r}: unknown node {node!r} (nodes: {list(nodes)})")
    cls = getattr(dist, _DISTURBANCE_CLASSES[kind])
    allowed = [f.name for f in dataclasses.fields(cls) if f.name != "node"]
    values = {}
    for item in filter(None, (s.strip() for s in fields_text.split(","))):
        key, eq, raw = item.partition("=")
        if not eq or key not in allowed:
            raise ValidationError(f"disturbance {text!r}: unknown field {key!r} for a {kind} "
                                  f"disturbance; allowed fields: {', '.join(allowed)}")
        values[key] = _disturbance_value(text, key, raw.strip())
    try:
        return cls(node=node, **values)
    except ValidationError as exc:
        raise ValidationError(f"disturbance {text!r}: {exc}") from None


def _disturbance_value(text: str, key: str, raw: str):
    from revertive.sim.disturbances import TARGETS

    if key == "link":
        link = raw if raw in TARGETS else f"panda0_{raw}"
        if link not in TARGETS:
            raise ValidationError(f"disturbance {text!r}: link {raw!r} is not an arm body or the "
                                  f"object; allowed values: {', '.join(TARGETS)}")
        return link
    try:
        numbers = tuple(float(v) for v in raw.split("/"))
    except ValueError:
        what = "three numbers x/y/z" if key == "direction" else "a number"
        raise ValidationError(f"disturbance {text!r}: field {key!r} must be {what}, "
                              f"got {raw!r}") from None
    if key == "direction":
        return numbers
    if len(numbers) != 1:
        raise ValidationError(f"disturbance {text!r}: field {key!r} must be a number, got {raw!r}")
    return numbers[0]


def _trial_artefacts(task: str, base, root: Path, library, model: str, detector: str,
                     n_demos: int, wrench: str) -> tuple[Path, Path]:
    """(library, motions) paths for `run_trial`: trained (on readings of `wrench`) and cached
    under `root` when missing."""
    if library is None:
        prepared = prepare_task(task, root, models=(model,), n_demos=n_demos, seed=PREPARE_SEED,
                                detector=detector, wrench=wrench)
        return prepared.libraries[model], prepared.motions
    # The motions come from the demonstrations cached for this task (recorded if missing).
    motions = root / task / "motions.json"
    if not motions.is_file():
        demos = record_demonstrations(task, root / task / "demos", n_demos, PREPARE_SEED)
        motions.parent.mkdir(parents=True, exist_ok=True)
        MotionLibrary.from_recordings(demos, kinds={n.name: n.motion for n in base}).save(motions)
    return Path(library), motions


def _check_run_choices(policy: str, wrench: str) -> None:
    if policy not in POLICIES:
        make_policy(policy)  # the error names the allowed policies
    if wrench not in WRENCH_SOURCES:
        raise ValidationError(f"wrench: {wrench!r} is not allowed; allowed values: "
                              f"{', '.join(WRENCH_SOURCES)}")


def run_trial(
    task: str,
    *,
    library: str | Path | None = None,
    seed: int = 0,
    disturb: Sequence[str] = (),
    policy: str = "revert",
    wrench: str = "ft",
    model: str = "hmm",
    detector: str = "f2",
    n_demos: int = 6,
    recovery: bool = True,
    max_recoveries_per_node: int = 5,
    max_recoveries: int = 20,
    monitor_params: dict | None = None,
    monitor_reverts: bool = True,
    still_speed: float | None = None,
    still_for: float = 0.0,
    escalate_after: int | None = None,
    wrap_monitor=None,
    cache: str | Path | None = None,
) -> Episode:
    """Run one episode of `task` in the simulator and return its `Episode`.

    Parameters
    ----------
    library : path, optional
        A saved `SkillLibrary` directory; default: the cached one (trained on first use).
    seed : int
        Trial seed (scene layout, noise, disturbance fields, policy sampling).
    disturb : list of "NODE:KIND[:field=value,...]"
        One collision each (`parse_disturbance`), e.g. "pre_place:human:force=150,link=hand,
        at=0.4,duration=0.4" or "pick:tool:speed=0.9,link=hand"; fields left out are drawn by
        the simulator (`revertive.sim.disturbances`); repeat a node for several.
    policy : one of `revertive.task.policies.POLICIES`
        none, stop, retry, restart, revert or learned; "learned" loads and saves its beliefs in
        the cache (it learns across runs).
    wrench : {"ft", "joint_torque"}
        The scene's wrench source: the wrist F/T site, or the estimate from joint torques.
    model, detector, n_demos : training settings of the cached library (ignored with `library`).
    monitor_params : dict, optional
        Passed to `SkillLibrary.monitor()` (debounce, warmup, max_dropouts, ...; None values
        are left out), over the library's `monitor_params`, else over the campaigns'
        (`DEFAULT_MONITOR_PARAMS`: a library trained for `run_trial` or a campaign has none).
    monitor_reverts, still_speed, still_for, escalate_after :
        The `Executor`'s (introspect the revert motions too; wait for a hand still for
        `still_for` s before each revert; escalate after this many anomalies in a row in one
        node).

    The episode's metadata holds the seed, the artefacts' paths, the disturbances as given, the
    ground truth of those that fired and the physical outcome.
    wrap_monitor : callable, optional
        Called with the monitor; the executor gets what it returns (e.g. an
        `revertive.io.mcap_log.ObservedMonitor` that keeps the verdicts for an episode log).
    """
    _check_run_choices(policy, wrench)
    root = Path(cache) if cache is not None else cache_dir()
    base = load_task(task)
    schedule = [parse_disturbance(d, [n.name for n in base]) for d in disturb]
    if library is not None and not Path(library).is_dir():
        raise ValidationError(f"library directory {library} does not exist")
    library_path, motions_path = _trial_artefacts(task, base, root, library, model, detector, n_demos,
                                                   wrench)
    graph = base.with_motions(MotionLibrary.load(motions_path))
    loaded = SkillLibrary.load(library_path)
    given = {k: v for k, v in (monitor_params or {}).items() if v is not None}
    monitor = loaded.monitor(**{**({} if loaded.monitor_params else DEFAULT_MONITOR_PARAMS),
                                **given})
    if wrap_monitor is not None:
        monitor = wrap_monitor(monitor)
    policy_path = root / task / "learned_policy.json"
    if policy == "learned":
        chosen = LearnedRevertPolicy.load(policy_path) if policy_path.is_file() else LearnedRevertPolicy()
    else:
        chosen = make_policy(policy)
    executor = Executor(max_recoveries_per_node=max_recoveries_per_node, max_recoveries=max_recoveries,
                        recovery=recovery, monitor_reverts=monitor_reverts,
                        still_speed=still_speed, still_for=still_for,
                        escalate_after=escalate_after)
    episode, env = simulate_episode(graph, task, seed, schedule, monitor, chosen, executor,
                                    np.random.default_rng(seed),
                                    {} if wrench == "ft" else {"wrench_source": wrench})
    episode.metadata.update({
        "seed": seed, "library": str(library_path), "motions": str(motions_path),
        "disturbances": list(disturb), "wrench": wrench,
        "ground_truth": env.disturbance_log(), "physical": env.outcome(),
    })
    if policy == "learned":
        chosen.update(episode)
        policy_path.parent.mkdir(parents=True, exist_ok=True)
        chosen.save(policy_path)
    return episode
