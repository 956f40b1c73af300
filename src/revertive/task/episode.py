"""`Episode`: the complete log of one executor run, and the only place run state lives."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from revertive._persist import read_versioned_json
from revertive.events import Event
from revertive.exceptions import FileFormatError
from revertive.recording import Recording
from revertive.robot import CHANNELS, Observation

__all__ = ["OUTCOMES", "AnomalyRecord", "Episode", "RevertRecord"]

_FORMAT = "revertive.Episode"
_VERSION = 1

#: How an episode can end.
OUTCOMES = (
    "success",          # every node completed (and the robot's own success check, if any, passed)
    "task_failed",      # every node completed but the robot's success check failed
    "recovery_failed",  # a recovery bound was exceeded; the robot was stopped
    "anomaly_stopped",  # an anomaly with recovery disabled; the robot was stopped
    "reflex_stop",      # the robot's collision reflex stopped it and nothing recovered it
    "timeout",          # the episode exceeded its time budget
    "goal_unreachable",  # a re-perceived goal lay outside the robot's workspace (`robot.reachable`)
    "precondition_failed",  # a node's `requires` did not hold in the world it was (re)started in
    "running",          # not finished (only while the executor runs)
)


def _plain(v):
    """JSON-ready copy: arrays to lists, numpy scalars to Python, non-finite floats to None."""
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        v = v.item()
    if isinstance(v, float) and not np.isfinite(v):
        return None
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


@dataclass
class AnomalyRecord:
    """One anomaly as the executor records it (`Episode.anomalies` holds its `to_dict()`).

    `reason`: the verdict's ("threshold", "dropout", ...), "skill_failed" (then `message` is the
    skill's) or "reflex" (the robot's collision reflex). Verdict fields are None for the others.
    """

    t: float
    node: str | None
    skill: str
    reason: str
    during_revert: bool
    metric: float | None = None
    threshold: float | None = None
    log_lik: float | None = None
    message: str | None = None

    def to_dict(self) -> dict:
        d = {"t": self.t, "node": self.node, "skill": self.skill, "metric": self.metric,
             "threshold": self.threshold, "log_lik": self.log_lik, "reason": self.reason}
        if self.message is not None:
            d["message"] = self.message
        d["during_revert"] = self.during_revert
        return d


@dataclass
class RevertRecord:
    """One recovery as the executor records it (`Episode.reverts` holds its `to_dict()`; the
    fields are described there). `extended_from` and `t_interrupted` are written only when set."""

    t: float
    node: str
    skill: str
    target: str
    chart_path: list[str]
    revert_pose: np.ndarray
    pose_of: str
    legs: int
    put_back_at: str | None
    t_revert: float
    policy_target: str
    escalated: int
    outcome: str = "pending"
    t_recovered: float | None = None
    extended_from: str | None = None
    t_interrupted: float | None = None

    def to_dict(self) -> dict:
        d = {"t": self.t, "node": self.node, "skill": self.skill, "target": self.target,
             "chart_path": self.chart_path, "revert_pose": self.revert_pose, "pose_of": self.pose_of,
             "legs": self.legs, "put_back_at": self.put_back_at, "t_revert": self.t_revert,
             "outcome": self.outcome, "t_recovered": self.t_recovered,
             "policy_target": self.policy_target, "escalated": self.escalated}
        if self.extended_from is not None:
            d["extended_from"] = self.extended_from
        if self.t_interrupted is not None:
            d["t_interrupted"] = self.t_interrupted
        return d


@dataclass
class Episode:
    """What happened in one run.

    Attributes
    ----------
    events : list of dict
        Every transition in order, each with "t" (s, robot clock), "type" and "node"; types:
        node_start, node_done, anomaly, anomaly_ignored (a flag under a policy that ignores
        them: the node goes on), skill_failed, revert_start, revert_leg, revert_done,
        revert_extended, introspection_unavailable, recovery_failed, anomaly_stopped,
        reflex_stop, timeout, goal_unreachable, precondition_failed, settle_timeout, still_timeout,
        stand_up_start, stand_up_leg, stand_up_done, stand_up_missed, stand_up_unavailable, end.
    anomalies : list of dict
        Every verdict that fired (t, node, skill running, metric, threshold, log_lik, reason),
        skill failures (reason "skill_failed") and collision reflexes (reason "reflex"). Under a
        policy that ignores flags, each run of consecutive anomalous verdicts counts once.
    reverts : list of dict
        Each recovery: t (of the anomaly), node (where it happened; for an anomaly during a revert
        towards X, X), skill (the running label), target (the policy's choice), chart_path (the
        chart's recursion in the perceived world), revert_pose and pose_of (the node whose last
        goal it is, or "home"), legs (1, or more for a retracing revert), put_back_at (the node
        at whose goal a carried object was put down, or None), t_revert (start of the revert
        motion), outcome ("recovered": the failed node was completed afterwards with no anomaly
        in between; "interrupted": another anomaly came first; "unresolved": the episode ended
        before either), t_recovered.
    Non-finite numbers (e.g. a detector metric of NaN) are written to JSON as null.
    outcome, reason, success : the end (see `OUTCOMES`).
    """

    task: str
    policy: str = ""
    recovery_enabled: bool = True
    metadata: dict = field(default_factory=dict)
    outcome: str = "running"
    reason: str = ""
    success: bool = False
    events: list[dict] = field(default_factory=list)
    anomalies: list[dict] = field(default_factory=list)
    reverts: list[dict] = field(default_factory=list)
    t: list[float] = field(default_factory=list)
    X: list[np.ndarray] = field(default_factory=list)
    labels: list[str] = field(default_factory=list)

    # --- written by the executor ----------------------------------------------------------------
    def add_sample(self, obs: Observation, label: str) -> None:
        self.t.append(obs.t)
        self.X.append(obs.as_array())
        self.labels.append(label)

    def log(self, t: float, type: str, node: str | None, **info) -> dict:
        event = {"t": float(t), "type": type, "node": node, **_plain(info)}
        self.events.append(event)
        return event

    # --- read ------------------------------------------------------------------------------------
    @property
    def n_anomalies(self) -> int:
        return len(self.anomalies)

    @property
    def n_reverts(self) -> int:
        return len(self.reverts)

    @property
    def recording(self) -> Recording:
        """The full sample stream with labels (node names, "revert:<target>" for revert motions)."""
        X = np.vstack(self.X) if self.X else np.zeros((0, len(CHANNELS)))
        return Recording(
            t=np.asarray(self.t, dtype=float), X=X, skill=np.asarray(self.labels, dtype=str),
            events=[dict(e) for e in self.events],
            metadata={"task": self.task, "source": "revertive.Executor", "policy": self.policy,
                      **self.metadata},
        )

    def nodes_completed(self) -> list[str]:
        return [e["node"] for e in self.events if e["type"] == Event.NODE_DONE]

    def summary(self) -> dict:
        """Counts for tables: anomalies, reverts, recovered reverts, per node."""
        per_node: dict[str, dict[str, int]] = {}
        for a in self.anomalies:
            per_node.setdefault(a["node"], {"anomalies": 0, "reverts": 0})["anomalies"] += 1
        for r in self.reverts:
            per_node.setdefault(r["node"], {"anomalies": 0, "reverts": 0})["reverts"] += 1
        return {"task": self.task, "outcome": self.outcome, "success": self.success,
                "anomalies": self.n_anomalies, "reverts": self.n_reverts,
                "recovered": sum(r["outcome"] == "recovered" for r in self.reverts),
                "duration": self.t[-1] - self.t[0] if self.t else 0.0, "per_node": per_node}

    # --- JSON ------------------------------------------------------------------------------------
    def to_dict(self, samples: bool = True) -> dict:
        d = {
            "format": _FORMAT, "version": _VERSION, "task": self.task, "policy": self.policy,
            "recovery_enabled": self.recovery_enabled, "metadata": _plain(self.metadata),
            "outcome": self.outcome, "reason": self.reason, "success": self.success,
            "n_anomalies": self.n_anomalies, "n_reverts": self.n_reverts,
            "events": _plain(self.events), "anomalies": _plain(self.anomalies),
            "reverts": _plain(self.reverts),
        }
        if samples:
            X = np.asarray(self.X, dtype=float).reshape(-1, len(CHANNELS))
            rows = X.tolist() if np.all(np.isfinite(X)) else _plain(X)  # missing samples -> null
            d["samples"] = {"channels": list(CHANNELS), "t": [float(v) for v in self.t],
                            "X": rows, "skill": list(self.labels)}
        return d

    def to_json(self, samples: bool = True, **kwargs) -> str:
        """JSON text; `samples=False` leaves out the sample stream (events only)."""
        return json.dumps(self.to_dict(samples), allow_nan=False, **kwargs)

    @classmethod
    def from_json(cls, text: str, source: str = "<string>") -> Episode:
        d = read_versioned_json(text, source, _FORMAT, _VERSION, "a revertive episode")
        try:
            ep = cls(task=d["task"], policy=d["policy"], recovery_enabled=d["recovery_enabled"],
                     metadata=d["metadata"], outcome=d["outcome"], reason=d["reason"],
                     success=d["success"], events=d["events"], anomalies=d["anomalies"],
                     reverts=d["reverts"])
            s = d.get("samples")
            if s is not None:
                X = np.asarray(s["X"], dtype=float).reshape(-1, len(CHANNELS))
                if not (len(s["t"]) == len(X) == len(s["skill"])):
                    raise FileFormatError(
                        f"{source}: samples have {len(s['t'])} times, {len(X)} rows, {len(s['skill'])} labels"
                    )
                ep.t, ep.X, ep.labels = list(s["t"]), list(X), list(s["skill"])
        except KeyError as exc:
            raise FileFormatError(f"{source}: missing field {exc}") from None
        return ep
