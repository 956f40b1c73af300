"""Recovery motions as legs: how the hand gets back to where a node can run again.

A revert motion is planned by a `RevertMotion` strategy: `StraightRevert` (the paper: one leg to
the start pose of the target) or `RetracingRevert` (retrace a carried object's path, put it back
where it was grasped, drag a held part back to how it was grasped, re-grip a displaced part; see
`Executor.retrace`). A stand-up (`StandUpPlan`) stands a fallen object back up before its node
runs again. Where to revert to is the policy's choice (`revertive.task.policies`); these plan
only the motion, from the run's `History` and the perceived world. Nothing here moves a robot.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Protocol

import numpy as np

from revertive.events import REVERT_PREFIX
from revertive.exceptions import ValidationError
from revertive.task.graph import GRASP_KEYS, TaskGraph, gripper_holds

__all__ = ["History", "Leg", "LegKind", "RetracingRevert", "RevertMotion", "StandUpPlan", "StraightRevert",
           "revert_skill_name"]

#: Label suffix of the legs of a retracing revert before its last one ("revert:pick/retrace").
RETRACE_SUFFIX = "/retrace"
#: `Leg.pose_of` of the home pose (a revert to the start node) and of stand-up legs.
HOME, STAND_UP = "home", "stand_up"


def revert_skill_name(target: str) -> str:
    """The label (and introspection model name) of the revert motion towards `target`."""
    return f"{REVERT_PREFIX}{target}"


class LegKind(Enum):
    """What a run of legs is: a revert motion (monitored, "revert:<target>") or a stand-up (not)."""

    REVERT = "revert"
    STAND_UP = "stand_up"


@dataclass
class Leg:
    """One interpolated motion of a recovery.

    `pose` (7,): where it goes; `pose_of`: the node whose last goal that is ("home", "stand_up");
    `label`: the sample label and monitor name; gripper commands before and after the motion.
    `reperceive`: re-read `pose` as the goal of `pose_of` from the world when the leg starts.
    `replan`: index of the stand-up waypoint to re-plan from the world when the leg starts.
    `check_grasp`, `lift_to`: a stand-up grasp, checked when it ends; where a missed one lifts to.
    `after_miss`: the lift after a missed stand-up grasp.
    `contact`: the leg makes contact on purpose (a stand-up's grasp, lift, turn and set-down): a
    robot that supports it raises its collision thresholds meanwhile (`SupportsContactMotion`).
    """

    pose: np.ndarray
    pose_of: str
    label: str
    gripper_before: str | None = None
    gripper: str | None = None
    reperceive: bool = False
    replan: int | None = None
    check_grasp: bool = False
    lift_to: float | None = None
    after_miss: bool = False
    contact: bool = False


@dataclass
class History:
    """What the run did so far, as the planners read it: the home pose, each node's last goal."""

    home: np.ndarray
    last_goal: dict[str, np.ndarray] = field(default_factory=dict)

    def revert_pose(self, task: TaskGraph, target: str) -> tuple[np.ndarray, str]:
        """Where a revert to `target` ends: the goal its predecessor last reached, or home."""
        done = [p for p in task.predecessors(target) if p in self.last_goal]  # a chain: at most one
        if not done:
            return self.home.copy(), HOME
        return self.last_goal[done[0]].copy(), done[0]


def undo_chain(task: TaskGraph, node: str, target: str) -> list[str] | None:
    """[node, its predecessor, ..., target]: the nodes a revert from `node` to `target` undoes."""
    back = [node, *task.ancestors(node)]  # a chain (the executor runs no other graph)
    return back[:back.index(target) + 1] if target in back else None


def grasp_held(task: TaskGraph, node: str, world: dict) -> tuple[str, str] | None:
    """(grasp node, "carries" or "restores") if the hand holds what that node grasped.

    The gripper must hold something and the latest grasp on the way to `node` (it included) must
    declare `carries` (a free object, put back where it was picked up) or `restores` (a part of
    something articulated, such as a drawer handle: moved back to where it was grasped before
    letting go).
    """
    if not gripper_holds(world):
        return None
    for name in [node, *task.ancestors(node)]:
        n = task[name]
        if n.gripper == "close":
            kind = next((k for k in GRASP_KEYS if n.extra.get(k)), None)
            return (name, kind) if kind else None
        # (the current node's own closing "open" has not happened: the gripper still holds)
        if n.gripper_before == "open" or (n.gripper == "open" and name != node):
            return None
    return None


class RevertMotion(Protocol):
    """Plans a revert motion from `node` to `target` as legs (the last one labelled
    "revert:<target>")."""

    def legs(self, task: TaskGraph, history: History, node: str, target: str, world: dict) -> list[Leg]: ...


class StraightRevert:
    """The paper's revert: one leg to the target's start pose, the gripper set as it starts."""

    def legs(self, task: TaskGraph, history: History, node: str, target: str, world: dict) -> list[Leg]:
        pose, source = history.revert_pose(task, target)
        return [Leg(pose, source, revert_skill_name(target), gripper_before=task.gripper_at_start(target))]


@dataclass
class RetracingRevert:
    """A revert that minds what the hand holds (see `Executor.retrace`).

    One straight leg to the target's start pose, unless the hand holds what a `carries` or
    `restores` grasp took (`grasp_held`) and the revert undoes more than the current node.
    Carried: one leg to the start pose of every undone node in turn (the path the object came
    along, backwards), and, if the target starts with an open gripper, the object is put down
    where it was grasped (the goal of the node that closed the gripper) before the gripper
    opens. Restored (the target starts open): one leg back to the grasp pose, which drags the
    part (the drawer) back to how it was grasped, the gripper opens there, then the legs from the
    grasp on. Legs after a release re-read their pose from the world when they start: the object
    rarely stands exactly where it was grasped (it shifts in the fingers under pushes), and the
    re-executed grasp must start where its nominal executions start, above the object. A
    displaced part that is not held (`displaced_restore`) is first grasped again where it is,
    then restored as if held.

    `restore_tolerance`: metres the grasp pose of a `restores` node may have moved since it ran
    before its part counts as displaced.
    """

    restore_tolerance: float = 0.02

    def displaced_restore(self, task: TaskGraph, history: History, node: str, target: str,
                          world: dict) -> str | None:
        """The `restores` grasp a revert to `target` undoes, if its part is displaced and not held."""
        for name in (undo_chain(task, node, target) or [])[1:]:
            n = task[name]
            if n.gripper != "close" or name not in history.last_goal:
                continue
            if not n.extra.get("restores"):
                return None  # the latest grasp undone is not one that restores a part
            shift = float(np.linalg.norm(n.resolve_goal(world)[:3] - history.last_goal[name][:3]))
            return name if shift > self.restore_tolerance else None
        return None

    def regrip(self, task: TaskGraph, history: History, target: str, grasp: str, world: dict) -> list[Leg]:
        """Legs that grasp the part of `grasp` again where it is: its approach pose, its grasp pose."""
        approach = history.revert_pose(task, grasp)[1]
        label = revert_skill_name(target) + RETRACE_SUFFIX
        known = approach in task
        return [
            Leg(task[approach].resolve_goal(world) if known else history.home.copy(), approach, label,
                gripper_before="open", reperceive=known),
            Leg(task[grasp].resolve_goal(world), grasp, label, gripper="close", reperceive=True),
        ]

    def legs(self, task: TaskGraph, history: History, node: str, target: str, world: dict) -> list[Leg]:
        starts_open = task.gripper_at_start(target) == "open"
        held = grasp_held(task, node, world)
        regrip: list[Leg] = []
        if held is None and starts_open:
            grasp = self.displaced_restore(task, history, node, target, world)
            if grasp is not None:
                held = (grasp, "restores")
                regrip = self.regrip(task, history, target, grasp, world)
        chain = undo_chain(task, node, target) if held is not None else None
        if chain is not None and len(chain) >= 2 and held[1] == "restores":
            if starts_open and held[0] in chain[1:]:
                chain = chain[chain.index(held[0]) - 1:]  # from the leg back to the grasp pose
            else:
                chain = None  # go on holding: drag the part straight to the target's start
        if chain is None or len(chain) < 2:
            return regrip + StraightRevert().legs(task, history, node, target, world)
        return regrip + self._retrace(task, history, chain, target, starts_open)

    @staticmethod
    def _retrace(task: TaskGraph, history: History, chain: list[str], target: str, starts_open: bool) -> list[Leg]:
        """A leg to the start pose of every node of `chain` in turn; put down where grasped."""
        legs = [Leg(*history.revert_pose(task, u), revert_skill_name(target) + RETRACE_SUFFIX) for u in chain]
        legs[-1].label = revert_skill_name(target)
        if not starts_open:
            return legs
        # The most recent grasp among the undone nodes: release at its goal, where the object was
        # picked up (the current node's own grasp: release right here, before moving).
        grasped = next((u for u in chain if task[u].gripper == "close"), None)
        if grasped == chain[0] or grasped is None:
            legs[0].gripper_before = "open"
        else:
            k = chain.index(grasped) - 1
            legs[k].gripper = "open"
            for leg in legs[k + 1:]:
                leg.reperceive = leg.pose_of in task
        return legs


@dataclass
class StandUpPlan:
    """Stand `frame` back up with `remedy` (a `revertive.skills.StandUp`), setting it down at
    `place_at` (x, y; where it stood when the episode began) or where it lies (None)."""

    remedy: object
    frame: str
    place_at: np.ndarray | None
    home: np.ndarray

    def waypoints(self, world: dict) -> list:
        """The remedy's waypoints in `world` (KeyError: the frame is out of sight; ValidationError:
        it does not lie)."""
        return self.remedy.waypoints(world[self.frame], world.get("start", self.home), self.place_at)

    def legs(self, world: dict, back: np.ndarray) -> list[Leg]:
        """The stand-up's legs, then one back to `back` (where the waiting node starts)."""
        legs = [Leg(w.pose, STAND_UP, "", w.gripper_before, w.gripper) for w in self.waypoints(world)]
        for i in (0, 1):  # the approach and the grasp re-read where the object lies when they start
            legs[i].replan = i
        grasp = next((i for i, leg in enumerate(legs) if leg.gripper == "close"), None)
        release = next((i for i, leg in enumerate(legs)
                        if grasp is not None and i > grasp and leg.gripper == "open"), None)
        if grasp is None or release is None:
            raise ValidationError("stand_up: the remedy's waypoints need a grasp (gripper "
                                  "'close') followed by a release (gripper 'open')")
        legs[grasp].check_grasp, legs[grasp].lift_to = True, float(legs[max(grasp - 1, 0)].pose[2])
        # from the descent onto the object to the retreat from it, the hand touches it on purpose
        for leg in legs[grasp:release + 2]:
            leg.contact = True
        legs.append(Leg(back.copy(), STAND_UP, ""))
        return legs

    def replan(self, leg: Leg, world: dict) -> np.ndarray:
        return self.waypoints(world)[leg.replan].pose
