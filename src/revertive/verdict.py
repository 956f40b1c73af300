"""The value introspection hands to the executor at every sample."""

from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from revertive.robot import Observation


class Verdict(NamedTuple):
    """The monitor's decision for one sample.

    `metric` is the detector's statistic at `t` and `threshold` the value it is compared with
    (their meaning depends on the detector: L itself for F1, d|L - F1|/dt for F2, ...). `log_lik` is
    the cumulative log-likelihood L of the current skill's model since `start`. `reason` is
    "nominal", "threshold" (the detector fired), "dropout" (too many missing samples) or "warmup".
    `OnlineMonitor` also uses "missing" (this sample was missing; not yet a dropout) and
    "unmonitored" (the library has no model for this skill and was built to tolerate that).
    """

    t: float
    skill: str
    anomalous: bool
    metric: float
    threshold: float
    log_lik: float
    reason: str = "nominal"


@runtime_checkable
class Monitor(Protocol):
    """What the executor needs of introspection: one verdict per observation of the running
    skill.

    Optional capabilities the executor (and `revertive.io.stream.StreamMonitor`) use when a
    monitor has them, each declared by its own protocol below: `SupportsSkillLookup`,
    `SupportsGoalFrame`, `SupportsCoverage`.
    """

    def start(self, skill: str) -> None: ...

    def update(self, obs: Observation | np.ndarray) -> Verdict: ...

    def stop(self) -> None: ...


@runtime_checkable
class SupportsSkillLookup(Protocol):
    """A monitor that tells whether it has a model for a skill (`skill in monitor`): a segment
    it has none for runs unmonitored, without a `start`. (Without this capability every
    segment is started, and a start that raises a lookup error leaves it unmonitored.)"""

    def __contains__(self, skill: object) -> bool: ...


@runtime_checkable
class SupportsGoalFrame(Protocol):
    """A monitor that may judge positions relative to the segment's goal: while `uses_goal` is
    true it is started as `start(skill, goal=pose)` (the goal pose (7,))."""

    @property
    def uses_goal(self) -> bool: ...

    def start(self, skill: str, goal: np.ndarray | None = None) -> None: ...


@runtime_checkable
class SupportsCoverage(Protocol):
    """A monitor that leaves executions outside its training coverage unjudged (verdicts with
    `reason="outside_coverage"`) and says how far outside the current one is: `start_distance`
    and `goal_distance` (m) to the nearest training start and goal, NaN when not compared."""

    @property
    def start_distance(self) -> float: ...

    @property
    def goal_distance(self) -> float: ...


def needs_goal(monitor: object) -> bool:
    """Whether `monitor` is to be started with the segment's goal (`SupportsGoalFrame` with a
    true `uses_goal`)."""
    return isinstance(monitor, SupportsGoalFrame) and bool(monitor.uses_goal)
