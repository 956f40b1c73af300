"""Where a skill's training executions started: is a new execution one its model can judge?

A model of a skill learned from executions that all started within a few centimetres of some
place knows nothing of an execution that starts 20 cm away (a pre-grasp towards an object
knocked next to the place zone, a reach for a drawer left open): its first samples are unlike
any nominal one, and the detector flags it, again on every re-execution, whatever happens.
`SkillLibrary` keeps each skill's distinct start positions (in its frame: relative to the goal
with frame="goal"); an `OnlineMonitor` with `coverage` set leaves an execution unmonitored
(verdict reason "outside_coverage") when its first sample is farther from every one of them
than the skill's coverage radius: `coverage` times the largest distance from a training start
to its nearest neighbour (how sparse the starts are), and at least `MIN_COVERAGE_RADIUS`.

With frame="goal" every pick starts at the same place relative to its object, wherever the object
is: the start says nothing of where the arm works. The library then also keeps the distinct
goal positions (robot frame), and an execution whose goal is outside their coverage (same rule)
is not judged either: an object knocked 15 cm beyond every training layout is grasped with
another arm posture, whose orientation tracking and wrench no nominal execution had.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["MIN_COVERAGE_RADIUS", "coverage_radius", "distinct_positions", "distinct_starts",
           "start_distance"]

#: Smallest coverage radius (m): skills whose executions all start at one place (a grasp starts
#: where its pre-grasp ended) would otherwise count any start a few millimetres off as unknown.
MIN_COVERAGE_RADIUS = 0.05
#: Starts closer than this (m) are one start (re-executions in one layout start alike).
_SAME_START = 1e-3


def distinct_positions(points: Sequence[np.ndarray]) -> np.ndarray:
    """The distinct positions (m, 3) among `points` (each (>= 3,): a position or a pose)."""
    out: list[np.ndarray] = []
    for q in points:
        p = np.asarray(q, dtype=float).reshape(-1)[:3]
        if not out or np.min(np.linalg.norm(np.asarray(out) - p, axis=1)) > _SAME_START:
            out.append(p)
    return np.asarray(out).reshape(-1, 3)


def distinct_starts(sequences: Sequence[np.ndarray]) -> np.ndarray:
    """The distinct start positions (m, 3) of executions (n_i, >= 3), first one kept of each."""
    return distinct_positions([np.asarray(X, dtype=float)[0] for X in sequences])


def coverage_radius(starts: np.ndarray, factor: float) -> float:
    """`factor` x the largest nearest-neighbour distance among `starts`, at least the minimum."""
    starts = np.asarray(starts, dtype=float).reshape(-1, 3)
    if len(starts) < 2:
        return MIN_COVERAGE_RADIUS
    d = np.linalg.norm(starts[:, None] - starts[None], axis=2)
    np.fill_diagonal(d, np.inf)
    return max(MIN_COVERAGE_RADIUS, float(factor) * float(np.max(np.min(d, axis=1))))


def start_distance(starts: np.ndarray, position: np.ndarray) -> float:
    """Distance (m) from `position` (3,) to the nearest training start (inf without starts)."""
    starts = np.asarray(starts, dtype=float).reshape(-1, 3)
    if len(starts) == 0:
        return float("inf")
    return float(np.min(np.linalg.norm(starts - np.asarray(position, dtype=float)[:3], axis=1)))
