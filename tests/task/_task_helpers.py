"""Test scaffolding: a pick-and-place world for the FakeRobot and scripted monitors."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from revertive.task import TaskGraph, load_task
from revertive.verdict import Verdict

OBJECT = np.array([0.5, 0.1, 0.02, 0.0, 0.0, 0.0, 1.0])
PLACE = np.array([0.5, -0.2, 0.0, 0.0, 0.0, 0.0, 1.0])


def pick_and_place_world() -> dict[str, np.ndarray]:
    return {"object": OBJECT.copy(), "place_zone": PLACE.copy()}


def interpolated(task: TaskGraph, duration_scale: float = 0.5) -> TaskGraph:
    """The task with interpolated motions (no learning needed), shortened to keep tests fast."""
    nodes = [replace(n, motion="interpolated", duration=n.duration * duration_scale) for n in task]
    return TaskGraph(task.name, nodes, task.start, task.source)


def fast_pick_and_place() -> TaskGraph:
    return interpolated(load_task("pick_and_place"))


class WrenchMonitor:
    """Flags a sample whose force exceeds `threshold` N (knows every skill unless `known` is given)."""

    def __init__(self, threshold: float = 10.0, known: set[str] | None = None) -> None:
        self.threshold = threshold
        self.known = known
        self.started: list[str] = []
        self.skill = None

    def __contains__(self, name: str) -> bool:
        return self.known is None or name in self.known

    def start(self, skill: str) -> None:
        self.skill = skill
        self.started.append(skill)

    def update(self, obs) -> Verdict:
        f = float(np.linalg.norm(obs.wrench[:3]))
        bad = f > self.threshold
        return Verdict(obs.t, self.skill, bad, f, self.threshold, 0.0, "threshold" if bad else "nominal")

    def stop(self) -> None:
        self.skill = None


class ScriptedMonitor:
    """Fires once at each (skill, seconds after its start) in `script`; nominal otherwise.

    Has no `__contains__` and raises KeyError when started on a skill outside `known`.
    """

    def __init__(self, script: list[tuple[str, float]], known: set[str] | None = None) -> None:
        self.script = list(script)
        self.known = known
        self.skill = None
        self.fired: list[tuple[str, float]] = []

    def start(self, skill: str) -> None:
        if self.known is not None and skill not in self.known:
            raise KeyError(f"no model for skill {skill!r}")
        self.skill, self.t0 = skill, None

    def update(self, obs) -> Verdict:
        if self.t0 is None:
            self.t0 = obs.t
        for i, (skill, after) in enumerate(self.script):
            if skill == self.skill and obs.t - self.t0 >= after:
                self.script.pop(i)
                self.fired.append((skill, obs.t))
                return Verdict(obs.t, skill, True, 5.0, 1.0, -100.0, "threshold")
        return Verdict(obs.t, self.skill, False, 0.0, 1.0, 0.0, "nominal")

    def stop(self) -> None:
        self.skill = None


def wrong_chart_pick_and_place() -> TaskGraph:
    """Pick-and-place whose chart says `pre_place` is stable on its own: wrong when the object fell out."""
    task = fast_pick_and_place()
    nodes = [replace(n, depends_on=None, stable_if=None) if n.name == "pre_place" else n for n in task]
    return TaskGraph(task.name, nodes, task.start, task.source)


def knocked_out_in_transport_robot(rng: np.random.Generator):
    """A FakeRobot whose hand is pushed early in `pre_place`, knocking the object out."""
    from revertive.testing import FakeRobot, WrenchBurst

    world = pick_and_place_world()
    world["object"][:2] += rng.uniform(-0.05, 0.05, 2)
    burst = WrenchBurst(node="pre_place", after=float(rng.uniform(0.1, 0.4)), duration=0.05,
                        push=(0.0, 0.01, 0.0), drop_object=True)
    return FakeRobot(world, place_frame="place_zone", bursts=[burst])
