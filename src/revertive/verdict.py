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
    skill. A monitor with a true `uses_goal` attribute is started as `start(skill, goal=pose)`."""

    def start(self, skill: str) -> None: ...

    def update(self, obs: Observation | np.ndarray) -> Verdict: ...

    def stop(self) -> None: ...
