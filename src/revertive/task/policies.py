"""Recovery policies: where to revert to when an anomaly stops a node.

A policy has `name` and `select_target(task, node, world, rng) -> str` (the node to resume at:
the failed node itself or one that comes before it); `update(episode)` lets it learn.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from revertive._validation import check_scalar, read_versioned_json
from revertive.exceptions import FileFormatError, ValidationError
from revertive.task.episode import Episode
from revertive.task.graph import TaskGraph

__all__ = ["LearnedRevertPolicy", "RecoveryPolicy", "RetryPolicy", "RevertPolicy", "candidate_targets"]


@runtime_checkable
class RecoveryPolicy(Protocol):
    name: str

    def select_target(
        self, task: TaskGraph, node: str, world: Mapping[str, np.ndarray], rng: np.random.Generator
    ) -> str: ...


def candidate_targets(task: TaskGraph, node: str) -> list[str]:
    """Nodes a revert from `node` may resume at: itself, then the nodes before it, nearest first."""
    return [node, *task.ancestors(node)]


class RevertPolicy:
    """The paper's policy: the dependency chart's recursive revert target.

    Parameters
    ----------
    use_conditions : bool
        Evaluate the chart's `stable_if` conditions on the perceived world (an extension over
        the paper). False gives the paper's static chart.
    """

    name = "revert"

    def __init__(self, use_conditions: bool = True) -> None:
        self.use_conditions = use_conditions

    def select_target(self, task: TaskGraph, node: str, world: Mapping[str, np.ndarray], rng=None) -> str:
        return task.chart.revert_target(node, world if self.use_conditions else None)

    def update(self, episode: Episode) -> None:
        """Nothing to learn."""


class RetryPolicy:
    """Baseline: re-run the failed node (back to the pose it started from)."""

    name = "retry"

    def select_target(self, task: TaskGraph, node: str, world=None, rng=None) -> str:
        task[node]
        return node

    def update(self, episode: Episode) -> None:
        """Nothing to learn."""


_FORMAT = "revertive.LearnedRevertPolicy"
_VERSION = 1


class LearnedRevertPolicy:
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
        path = Path(path)
        path.write_text(json.dumps({
            "format": _FORMAT, "version": _VERSION,
            "params": {"prior": self.prior, "prior_strength": self.prior_strength,
                       "use_conditions": self.use_conditions},
            "counts": self.counts_, "prior_applied": sorted(self.prior_applied_),
        }, indent=1))
        return path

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
