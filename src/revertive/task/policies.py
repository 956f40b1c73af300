"""Recovery policies: what the executor does when introspection flags a node, and where to revert.

A policy has `name`; `response` (a `Response`: carry on, stop the episode, or recover);
`escalates` (whether the executor's `escalate_after` may take its target further back along the
dependency chart: true only for policies that follow the chart, so the baselines stay what they
are);
`select_target(task, node, world, rng) -> str` (the node to resume at: the failed node itself or
one that comes before it); `on_arrival(task, target, perceive) -> str` (asked when a revert
motion reaches its target: the target itself, or a node further back to go on to; `perceive()`
returns the world, perceived at the first call only, since perception is noisy); and
`update(episode)` to learn. `Policy` gives the defaults; `POLICIES` names every policy and
`make_policy(name, **params)` builds one.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from enum import Enum
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from revertive._persist import atomic_write_json, header, read_versioned_json
from revertive._validation import check_scalar
from revertive.exceptions import FileFormatError, ValidationError
from revertive.task.episode import Episode
from revertive.task.graph import TaskGraph

__all__ = [
    "POLICIES",
    "LearnedRevertPolicy",
    "NoRecoveryPolicy",
    "Policy",
    "RecoveryPolicy",
    "Response",
    "RestartPolicy",
    "RetryPolicy",
    "RevertPolicy",
    "StopPolicy",
    "candidate_targets",
    "make_policy",
]


class Response(Enum):
    """What the executor does when introspection flags the running node."""

    IGNORE = "ignore"    # record the verdict and carry on, as if no one were watching
    STOP = "stop"        # stop the robot and end the episode ("anomaly_stopped")
    RECOVER = "recover"  # stop, hold, ask `select_target`, revert there and resume


@runtime_checkable
class RecoveryPolicy(Protocol):
    name: str
    response: Response
    escalates: bool

    def select_target(
        self, task: TaskGraph, node: str, world: Mapping[str, np.ndarray], rng: np.random.Generator
    ) -> str: ...

    def on_arrival(self, task: TaskGraph, target: str, perceive: Callable[[], Mapping[str, np.ndarray]]) -> str: ...

    def update(self, episode: Episode) -> None: ...


def candidate_targets(task: TaskGraph, node: str) -> list[str]:
    """Nodes a revert from `node` may resume at: itself, then the nodes before it, nearest first."""
    return [node, *task.ancestors(node)]


class Policy:
    """Defaults of the policy hooks: recover, re-run the failed node, keep the target on arrival."""

    name = ""
    response = Response.RECOVER
    escalates = False

    def select_target(self, task: TaskGraph, node: str, world=None, rng=None) -> str:
        task[node]
        return node

    def on_arrival(self, task: TaskGraph, target: str, perceive: Callable[[], Mapping[str, np.ndarray]]) -> str:
        """The node to resume at once a revert motion reached `target` (default: `target`)."""
        return target

    def update(self, episode: Episode) -> None:
        """Nothing to learn."""


class NoRecoveryPolicy(Policy):
    """The counterfactual: introspection runs and its verdicts are recorded, but nothing acts on
    them; the arm carries on blindly. A collision reflex ends the episode ("reflex_stop")."""

    name = "none"
    response = Response.IGNORE


class StopPolicy(Policy):
    """Condition (ii) of the paper: the first flag stops the robot and ends the episode."""

    name = "stop"
    response = Response.STOP


class RetryPolicy(Policy):
    """Baseline: re-run the failed node (back to the pose it started from)."""

    name = "retry"


class RestartPolicy(Policy):
    """Baseline: revert to the task's first node and run the whole task again."""

    name = "restart"

    def select_target(self, task: TaskGraph, node: str, world=None, rng=None) -> str:
        task[node]
        return task.start


class RevertPolicy(Policy):
    """The paper's policy: the dependency chart's recursive revert target.

    Parameters
    ----------
    use_conditions : bool
        Evaluate the chart's `stable_if` conditions on the perceived world (an extension over
        the paper). With them, a revert to a node chosen because its `stable_if` held is checked
        again on arrival (`on_arrival`): if the condition broke on the way (a held object pivoting
        out of the grasp) the revert goes on back along the chart. False gives the paper's
        static chart.
    """

    name = "revert"
    escalates = True

    def __init__(self, use_conditions: bool = True) -> None:
        self.use_conditions = use_conditions

    def select_target(self, task: TaskGraph, node: str, world: Mapping[str, np.ndarray], rng=None) -> str:
        return task.chart.revert_target(node, world if self.use_conditions else None)

    def on_arrival(self, task: TaskGraph, target: str, perceive: Callable[[], Mapping[str, np.ndarray]]) -> str:
        if not self.use_conditions or task[target].stable_if is None:
            return target
        return task.chart.revert_target(target, perceive())


_FORMAT = "revertive.LearnedRevertPolicy"
_VERSION = 1


class LearnedRevertPolicy(Policy):
    """Beta-Bernoulli Thompson sampling over revert targets, per failed node.

    For each node, each candidate target (the node itself or one before it) has a Beta(a, b)
    belief about the probability that reverting there recovers. `select_target` draws one sample
    per candidate from `rng` and picks the largest. `update(episode)` counts each revert of the
    episode as a success when its outcome is "recovered" and, for the episode's last revert, the
    episode also succeeded (a revert after which the task still failed was not a good choice).

    Parameters
    ----------
    prior : {"chart", "none"}
        "chart": the chart's target starts at Beta(1 + prior_strength, 1), the others at
        Beta(1, 1); "none": all at Beta(1, 1).
    prior_strength : float
        Pseudo-successes given to the chart's choice.
    use_conditions : bool
        Whether the chart prior evaluates `stable_if` conditions.
    """

    name = "learned"
    escalates = True

    def __init__(self, prior: str = "chart", prior_strength: float = 2.0, use_conditions: bool = True) -> None:
        self.prior = prior
        self.prior_strength = prior_strength
        self.use_conditions = use_conditions
        # Beliefs grow as nodes fail; they are learned state, kept apart from the hyperparameters.
        self.counts_: dict[str, dict[str, list[float]]] = {}
        self.prior_applied_: set[str] = set()

    def _beliefs(self, task: TaskGraph, node: str, world) -> dict[str, list[float]]:
        if self.prior not in ("chart", "none"):
            raise ValidationError(f"prior must be 'chart' or 'none', got {self.prior!r}")
        check_scalar(self.prior_strength, "prior_strength", min_val=0.0)
        beliefs = self.counts_.setdefault(node, {})
        for c in candidate_targets(task, node):
            beliefs.setdefault(c, [1.0, 1.0])
        if self.prior == "chart" and node not in self.prior_applied_:
            # The chart's prior is added once per node, from the world of its first failure.
            target = task.chart.revert_target(node, world if self.use_conditions else None)
            beliefs[target][0] += self.prior_strength
            self.prior_applied_.add(node)
        return beliefs

    def select_target(
        self, task: TaskGraph, node: str, world: Mapping[str, np.ndarray], rng: np.random.Generator
    ) -> str:
        beliefs = self._beliefs(task, node, world)
        names = candidate_targets(task, node)
        draws = [rng.beta(*beliefs[c]) for c in names]
        return names[int(np.argmax(draws))]

    def expected(self, node: str) -> dict[str, float]:
        """Posterior mean success probability per candidate target of `node`."""
        return {c: a / (a + b) for c, (a, b) in self.counts_.get(node, {}).items()}

    def update(self, episode: Episode) -> None:
        """Learn from the reverts of a finished episode."""
        for i, r in enumerate(episode.reverts):
            beliefs = self.counts_.setdefault(r["node"], {})
            ab = beliefs.setdefault(r["target"], [1.0, 1.0])
            ok = r["outcome"] == "recovered"
            if i == len(episode.reverts) - 1:
                ok = ok and episode.success
            ab[0 if ok else 1] += 1.0

    # --- persistence ---------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        return atomic_write_json(path, {
            **header(_FORMAT, _VERSION),
            "params": {"prior": self.prior, "prior_strength": self.prior_strength,
                       "use_conditions": self.use_conditions},
            "counts": self.counts_, "prior_applied": sorted(self.prior_applied_),
        }, indent=1)

    @classmethod
    def load(cls, path: str | Path) -> LearnedRevertPolicy:
        path = Path(path)
        if not path.is_file():
            raise FileFormatError(f"policy file {path} does not exist")
        d = read_versioned_json(path.read_text(), str(path), _FORMAT, _VERSION,
                                "a LearnedRevertPolicy file")
        try:
            pol = cls(**d["params"])
            for node, beliefs in d["counts"].items():
                for target, ab in beliefs.items():
                    if len(ab) != 2 or min(ab) <= 0:
                        raise FileFormatError(f"{path}: counts[{node!r}][{target!r}] = {ab!r} is not a Beta(a>0, b>0)")
            pol.counts_ = {n: {t: [float(a), float(b)] for t, (a, b) in v.items()} for n, v in d["counts"].items()}
            pol.prior_applied_ = {str(n) for n in d["prior_applied"]}
        except (KeyError, TypeError, ValueError) as exc:
            raise FileFormatError(f"{path}: missing or bad field ({exc})") from None
        return pol


#: Every recovery policy by name (`revertive run --policy`, campaigns' `--policies`).
POLICIES: dict[str, type[Policy]] = {
    cls.name: cls for cls in (NoRecoveryPolicy, StopPolicy, RetryPolicy, RestartPolicy, RevertPolicy,
                              LearnedRevertPolicy)
}


def make_policy(name: str, **params) -> Policy:
    """The policy called `name` (a key of `POLICIES`), built with `params`.

    Unknown names and parameters are a `ValidationError` naming the allowed values.
    """
    if name not in POLICIES:
        raise ValidationError(f"unknown recovery policy {name!r}; allowed: {list(POLICIES)}")
    cls = POLICIES[name]
    allowed = list(inspect.signature(cls).parameters)
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise ValidationError(f"policy {name!r} has no parameter(s) {unknown}; allowed: {allowed}")
    return cls(**params)
