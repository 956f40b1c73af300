"""The task graph (nodes, successor edges) and its state-dependency chart.

The chart is the paper's annotation: node -> the node it depends on for safe re-execution.
`revert_target` follows dependencies recursively until a node without one (section VI). As an
extension over the paper, a node may declare `stable_if`, a condition on the perceived world
under which the recursion stops at it (e.g. pre_place is a safe restart point only while the
object is still in the hand; otherwise the recursion continues back to pre_pick).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from revertive._persist import atomic_write_text
from revertive.exceptions import ValidationError
from revertive.skills.standup import StandUp
from revertive.taskspec import GoalSpec, NodeSpec, TaskSpec, load_task_spec, parse_task_spec

__all__ = [
    "DependencyChart",
    "GRIPPER",
    "Held",
    "Near",
    "TaskGraph",
    "TaskNode",
    "Upright",
    "condition_from_dict",
    "gripper_holds",
    "load_task",
    "revert_target",
]

#: World key the executor adds for the end-effector pose (last observation) when evaluating conditions.
EE_FRAME = "ee"
#: World key of the gripper's own state, for robots that report one: [opening (m), closed (0 or 1)].
GRIPPER = "gripper"
#: A closed gripper kept at least this far open (m) has something between its fingers.
MIN_HELD_WIDTH = 0.005


#: Task keys of a grasp node (gripper = "close") naming what the grasp takes hold of: `carries`
#: (a free object, put back where it was picked up) or `restores` (a part of something
#: articulated, moved back to where it was grasped); see `Executor.retrace`.
GRASP_KEYS = ("carries", "restores")


def gripper_holds(world: Mapping[str, np.ndarray], min_width: float = MIN_HELD_WIDTH) -> bool | None:
    """Whether the gripper is closed on something (`GRIPPER` in `world`); None if not reported."""
    if GRIPPER not in world:
        return None
    width, closed = (float(v) for v in np.asarray(world[GRIPPER], dtype=float).reshape(-1)[:2])
    return bool(closed >= 0.5 and width >= min_width)


@dataclass(frozen=True)
class Near:
    """Condition: frame `frame` is within `within` metres of frame `to` in the perceived world.

    With the default `to="ee"` (the end effector, added to the world by the executor) this reads
    "the object is still in the hand". A frame missing from the world makes the condition false.
    """

    frame: str
    to: str = EE_FRAME
    within: float = 0.05

    def __call__(self, world: Mapping[str, np.ndarray]) -> bool:
        if self.frame not in world or self.to not in world:
            return False
        a = np.asarray(world[self.frame], dtype=float)[:3]
        b = np.asarray(world[self.to], dtype=float)[:3]
        return bool(np.linalg.norm(a - b) <= self.within)

    def to_dict(self) -> dict:
        return {"near": self.frame, "to": self.to, "within": float(self.within)}

    def describe(self) -> str:
        return f"{self.frame} within {self.within:g} m of {self.to}"


@dataclass(frozen=True)
class Held:
    """Condition: frame `frame` is held, i.e. within `within` metres of the end effector while the
    gripper is closed but kept at least `min_width` metres open by something between its fingers.

    Nearness alone cannot tell an object in the hand from one knocked out of it that stands just
    below the fingers (seen in the simulator after tool strikes); a closed gripper with nothing
    between its fingers shuts. Needs the robot's gripper state in the world (`GRIPPER`); without
    it the condition is false, so the chart reverts further back (the safe side).
    `max_tilt` (optional, radians): the object must also stand within this angle of vertical,
    for objects carried upright: one that tilts in the grasp is pivoting out of it (seen in the
    simulator after tool strikes on a cylinder being set down: 4 degrees at the strike, 21 when
    the revert arrived, 48 three reverts later), and re-running the transport with it is futile.
    """

    frame: str
    within: float = 0.10
    min_width: float = MIN_HELD_WIDTH
    max_tilt: float | None = None

    def __call__(self, world: Mapping[str, np.ndarray]) -> bool:
        if not Near(self.frame, EE_FRAME, self.within)(world):
            return False
        if self.max_tilt is not None and not Upright(self.frame, self.max_tilt)(world):
            return False
        return bool(gripper_holds(world, self.min_width))

    def to_dict(self) -> dict:
        d = {"held": self.frame, "within": float(self.within), "min_width": float(self.min_width)}
        if self.max_tilt is not None:
            d["max_tilt"] = float(self.max_tilt)
        return d

    def describe(self) -> str:
        tilt = "" if self.max_tilt is None else f", within {self.max_tilt:g} rad of vertical"
        return f"{self.frame} held (within {self.within:g} m of {EE_FRAME}, gripper closed on it{tilt})"


@dataclass(frozen=True)
class Upright:
    """Condition: frame `frame` stands upright, its z axis within `within` radians of the world's.

    E.g. a precondition of a top grasp: a bottle lying on its side cannot be picked from above.
    A frame missing from the world makes the condition false. `stand_up` (optional): how the
    robot can make it true when it fails, by righting the fallen cylinder (`StandUp`).
    """

    frame: str
    within: float = 0.5
    stand_up: StandUp | None = None

    def __call__(self, world: Mapping[str, np.ndarray]) -> bool:
        if self.frame not in world:
            return False
        qx, qy = (float(v) for v in np.asarray(world[self.frame], dtype=float)[3:5])
        cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy)  # z component of the frame's z axis (unit quaternion)
        return bool(np.arccos(np.clip(cos_tilt, -1.0, 1.0)) <= self.within)

    def to_dict(self) -> dict:
        d = {"upright": self.frame, "within": float(self.within)}
        if self.stand_up is not None:
            d["stand_up"] = self.stand_up.to_dict()
        return d

    def describe(self) -> str:
        return f"{self.frame} upright (within {self.within:g} rad of vertical)"


Condition = Near | Held | Upright
#: Keys of the condition tables of task files, and each kind's own keys.
_CONDITION_KEYS = {"near": {"to", "within"}, "held": {"within", "min_width", "max_tilt"},
                   "upright": {"within", "stand_up"}}
_STAND_UP_KEYS = {"radius", "half_height", "lift", "clearance", "retreat", "fingertip_depth"}


def _positive(d: Mapping, key: str, default: float, where: str) -> float:
    value = d.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise ValidationError(f"{where}.{key} must be a positive number, got {value!r}")
    return float(value)


def condition_from_dict(d: Any, where: str, field_name: str = "stable_if") -> Condition:
    """Parse a condition table (a node's `stable_if` or `requires`):
    {near = FRAME, to = FRAME, within = METRES}, {held = FRAME, within = METRES, min_width = METRES,
    max_tilt = RADIANS} or {upright = FRAME, within = RADIANS, stand_up = {radius = M, half_height = M, ...}}."""
    kinds = [k for k in _CONDITION_KEYS if isinstance(d, Mapping) and k in d]
    if len(kinds) != 1:
        raise ValidationError(
            f"{where}: {field_name} must be a table like {{ near = \"object\" }}, {{ held = \"object\" }} "
            f"or {{ upright = \"object\" }}, got {d!r}"
        )
    kind = kinds[0]
    unknown = set(d) - _CONDITION_KEYS[kind] - {kind}
    if unknown:
        raise ValidationError(f"{where}: {field_name} has unknown key(s) {sorted(unknown)}")
    at = f"{where}: {field_name}"
    if kind == "held":
        tilt = _positive(d, "max_tilt", 1.0, at) if "max_tilt" in d else None
        return Held(str(d["held"]), _positive(d, "within", 0.10, at),
                    _positive(d, "min_width", MIN_HELD_WIDTH, at), tilt)
    if kind == "upright":
        remedy = d.get("stand_up")
        if remedy is not None:
            unknown = set(remedy) - _STAND_UP_KEYS if isinstance(remedy, Mapping) else set()
            if unknown:
                raise ValidationError(f"{at}.stand_up has unknown key(s) {sorted(unknown)}; known: "
                                      f"{sorted(_STAND_UP_KEYS)}")
            if not isinstance(remedy, Mapping) or not {"radius", "half_height"} <= set(remedy):
                raise ValidationError(f"{at}.stand_up must be a table with radius and half_height "
                                      f"(m), got {remedy!r}")
            try:
                remedy = StandUp(**remedy)
            except ValidationError as exc:
                raise ValidationError(f"{at}: {exc}") from None
        return Upright(str(d["upright"]), _positive(d, "within", 0.5, at), remedy)
    return Near(str(d["near"]), str(d.get("to", EE_FRAME)), _positive(d, "within", 0.05, at))


@dataclass(frozen=True)
class TaskNode:
    """One node (milestone) of a task.

    `goal` is a `GoalSpec` or any callable `world -> pose (7,)`; `motion` is a kind ("dmp",
    "interpolated") or a motion generator object; `next` the successors; `depends_on` the chart
    edge; `stable_if` the optional condition that makes this node its own revert target;
    `requires` an optional precondition on the world at every (re)start (the executor ends the
    episode as "precondition_failed" when it does not hold: no revert can fix that world).
    """

    name: str
    goal: GoalSpec | Callable[[Mapping[str, np.ndarray]], np.ndarray]
    next: tuple[str, ...] = ()
    depends_on: str | None = None
    stable_if: Condition | None = None
    requires: Condition | None = None
    duration: float = 2.0
    motion: Any = "dmp"
    gripper_before: str | None = None
    gripper: str | None = None
    extra: dict = field(default_factory=dict, compare=False)

    def resolve_goal(self, world: Mapping[str, np.ndarray]) -> np.ndarray:
        """The goal pose (7,) in the perceived `world`."""
        goal = self.goal.resolve(dict(world)) if isinstance(self.goal, GoalSpec) else self.goal(world)
        goal = np.asarray(goal, dtype=float).reshape(-1)
        if goal.shape != (7,) or not np.all(np.isfinite(goal)):
            raise ValidationError(f"node {self.name!r}: goal resolved to {goal.tolist()}, expected 7 finite numbers")
        return goal

    @property
    def motion_kind(self) -> str:
        return self.motion if isinstance(self.motion, str) else type(self.motion).__name__


def _find_cycle(edges: Mapping[str, Iterable[str]]) -> list[str] | None:
    """A cycle in a directed graph as [a, b, ..., a], or None (iterative DFS, deterministic order)."""
    colour: dict[str, int] = {}
    for root in edges:
        if colour.get(root):
            continue
        stack: list[tuple[str, Iterable[str]]] = [(root, iter(edges.get(root, ())))]
        path = [root]
        colour[root] = 1
        while stack:
            node, children = stack[-1]
            for child in children:
                if colour.get(child) == 1:
                    return path[path.index(child):] + [child]
                if not colour.get(child):
                    colour[child] = 1
                    path.append(child)
                    stack.append((child, iter(edges.get(child, ()))))
                    break
            else:
                colour[node] = 2
                path.pop()
                stack.pop()
    return None


class DependencyChart:
    """node -> the node it depends on (None: a stable node), plus optional `stable_if` conditions.

    Parameters
    ----------
    depends_on : dict of str -> str or None
        One entry per node.
    stable_if : dict of str -> condition, optional
        Callables `world -> bool`; when true, the node is its own revert target.

    Raises `ValidationError` naming an unknown node or the nodes of a dependency cycle.
    """

    def __init__(self, depends_on: Mapping[str, str | None], stable_if: Mapping[str, Callable] | None = None) -> None:
        self.depends_on = dict(depends_on)
        self.stable_if = dict(stable_if or {})
        for node, dep in self.depends_on.items():
            if dep is not None and dep not in self.depends_on:
                raise ValidationError(
                    f"node {node!r} depends on unknown node {dep!r} (nodes: {list(self.depends_on)})"
                )
        for node in self.stable_if:
            if node not in self.depends_on:
                raise ValidationError(f"stable_if given for unknown node {node!r}")
        cycle = _find_cycle({n: [d] if d is not None else [] for n, d in self.depends_on.items()})
        if cycle:
            raise ValidationError(f"dependency cycle: {' -> '.join(cycle)}")

    def dependency(self, node: str, world: Mapping[str, np.ndarray] | None = None) -> str | None:
        """The node `node` depends on in `world` (None if it is stable there).

        Without a world, conditions are not evaluated (the paper's static chart).
        """
        if node not in self.depends_on:
            raise ValidationError(f"unknown node {node!r} (nodes: {list(self.depends_on)})")
        cond = self.stable_if.get(node)
        if cond is not None and world is not None and cond(world):
            return None
        return self.depends_on[node]

    def revert_path(self, node: str, world: Mapping[str, np.ndarray] | None = None) -> list[str]:
        """[node, its dependency, ..., the revert target]."""
        dep = self.dependency(node, world)
        return [node] if dep is None else [node, *self.revert_path(dep, world)]

    def revert_target(self, node: str, world: Mapping[str, np.ndarray] | None = None) -> str:
        """Follow dependencies recursively until a node without one (pure: no state changes)."""
        return self.revert_path(node, world)[-1]


def revert_target(
    chart: DependencyChart | TaskGraph, node: str, world: Mapping[str, np.ndarray] | None = None
) -> str:
    """Function form of `DependencyChart.revert_target` (accepts a graph or a chart)."""
    return (chart.chart if isinstance(chart, TaskGraph) else chart).revert_target(node, world)


class TaskGraph:
    """A task: nodes with goals and motions, successor edges, and the dependency chart.

    Checked at construction: duplicate or unknown node names (in `start`, `next`, `depends_on`),
    successor cycles, dependency cycles, nodes unreachable from `start`, and dependencies on a
    node that does not come before the dependent one (a revert must go back). Each error names
    the nodes involved.
    """

    def __init__(self, name: str, nodes: Iterable[TaskNode], start: str | None = None, source: str = "<python>") -> None:
        self.name = name
        self.source = source
        node_list = list(nodes)
        if not node_list:
            raise ValidationError(f"task {name!r} has no nodes")
        self.nodes: dict[str, TaskNode] = {}
        for n in node_list:
            if not isinstance(n, TaskNode):
                raise ValidationError(f"task {name!r}: {n!r} is not a TaskNode")
            if n.name in self.nodes:
                raise ValidationError(f"task {name!r}: duplicate node name {n.name!r}")
            self.nodes[n.name] = n
        self.start = node_list[0].name if start is None else start
        if self.start not in self.nodes:
            raise ValidationError(f"task {name!r}: start node {self.start!r} is not one of {list(self.nodes)}")
        for n in node_list:
            for s in n.next:
                if s not in self.nodes:
                    raise ValidationError(f"task {name!r}: node {n.name!r} has unknown successor {s!r}")
            if n.depends_on is not None and n.depends_on not in self.nodes:
                raise ValidationError(f"task {name!r}: node {n.name!r} depends on unknown node {n.depends_on!r}")
        cycle = _find_cycle({n: list(v.next) for n, v in self.nodes.items()})
        if cycle:
            raise ValidationError(f"task {name!r}: successor cycle {' -> '.join(cycle)}")
        try:
            self.chart = DependencyChart(
                {n: v.depends_on for n, v in self.nodes.items()},
                {n: v.stable_if for n, v in self.nodes.items() if v.stable_if is not None},
            )
        except ValidationError as exc:
            raise ValidationError(f"task {name!r}: {exc}") from None
        reachable = self._reachable_from(self.start)
        unreachable = [n for n in self.nodes if n not in reachable]
        if unreachable:
            raise ValidationError(f"task {name!r}: node(s) {unreachable} unreachable from start {self.start!r}")
        for n in node_list:
            if n.depends_on is not None and n.depends_on not in self.ancestors(n.name):
                raise ValidationError(
                    f"task {name!r}: node {n.name!r} depends on {n.depends_on!r}, which does not come before it"
                )

    # --- structure ------------------------------------------------------------------------------
    def _reachable_from(self, start: str) -> list[str]:
        seen, todo = [start], [start]
        while todo:
            for s in self.nodes[todo.pop()].next:
                if s not in seen:
                    seen.append(s)
                    todo.append(s)
        return seen

    def __iter__(self):
        return iter(self.nodes.values())

    def __len__(self) -> int:
        return len(self.nodes)

    def __contains__(self, name: object) -> bool:
        return name in self.nodes

    def __getitem__(self, name: str) -> TaskNode:
        try:
            return self.nodes[name]
        except KeyError:
            raise KeyError(f"task {self.name!r} has no node {name!r} (nodes: {list(self.nodes)})") from None

    def check_chain(self, user: str) -> None:
        """Raise a `ValidationError` unless the task is a chain (no node has two successors;
        with one start and every node reachable, none has two predecessors either)."""
        branching = [n.name for n in self if len(n.next) > 1]
        if branching:
            raise ValidationError(
                f"task {self.name!r}: node(s) {branching} have several successors; {user} runs "
                "linear chains only"
            )

    def successors(self, name: str) -> tuple[str, ...]:
        return self[name].next

    def predecessors(self, name: str) -> list[str]:
        self[name]
        return [n for n, v in self.nodes.items() if name in v.next]

    def gripper_at_start(self, name: str) -> str | None:
        """The gripper state ("open"/"close") node `name` starts its motion with in a nominal run.

        Its own `gripper_before`, else the state its predecessors leave (None when unknown: no
        predecessor sets it, or they disagree).
        """
        seen: set[str] = set()

        def start(n: str) -> str | None:
            node = self[n]
            if node.gripper_before is not None:
                return node.gripper_before
            if n in seen:  # a cycle through the successor edges
                return None
            seen.add(n)
            ends = {self[p].gripper or start(p) for p in self.predecessors(n)}
            return ends.pop() if len(ends) == 1 else None

        return start(name)

    def ancestors(self, name: str) -> list[str]:
        """Nodes from which `name` is reachable (excluding itself), nearest first."""
        out, todo = [], [name]
        while todo:
            for p in self.predecessors(todo.pop(0)):
                if p not in out:
                    out.append(p)
                    todo.append(p)
        return out

    def revert_target(self, node: str, world: Mapping[str, np.ndarray] | None = None) -> str:
        return self.chart.revert_target(node, world)

    def with_motions(self, motions: Mapping[str, Any]) -> TaskGraph:
        """A copy whose nodes use the given motion generators (e.g. a `MotionLibrary`)."""
        unknown = [n for n in motions if n not in self.nodes and not str(n).startswith("revert:")]
        if unknown:
            raise ValidationError(f"task {self.name!r} has no node(s) {unknown} to attach motions to")
        nodes = [replace(n, motion=motions[n.name]) if n.name in motions else n for n in self]
        return TaskGraph(self.name, nodes, self.start, self.source)

    # --- files ------------------------------------------------------------------------------------
    @classmethod
    def from_spec(cls, spec: TaskSpec) -> TaskGraph:
        nodes = []
        for ns in spec.nodes.values():
            extra = dict(ns.extra)
            stable_if = None
            if "stable_if" in extra:
                stable_if = condition_from_dict(extra.pop("stable_if"), f"{spec.source}: node {ns.name!r}")
            requires = None
            if "requires" in extra:
                requires = condition_from_dict(extra.pop("requires"), f"{spec.source}: node {ns.name!r}",
                                               "requires")
            if ns.depends_on is not None and not isinstance(ns.depends_on, str):
                raise ValidationError(
                    f"{spec.source}: node {ns.name!r}: depends_on must be a node name, got {ns.depends_on!r}"
                )
            for key in GRASP_KEYS:
                if key in extra and (not isinstance(extra[key], str) or ns.gripper != "close"):
                    raise ValidationError(
                        f"{spec.source}: node {ns.name!r}: {key} must name the frame the node's grasp "
                        f"(gripper = \"close\") takes hold of, got {key} = {extra[key]!r} with "
                        f"gripper = {ns.gripper!r}"
                    )
            if "carries" in extra and "restores" in extra:
                raise ValidationError(
                    f"{spec.source}: node {ns.name!r}: a grasp either carries a free object or "
                    "restores an articulated part, not both"
                )
            if ns.motion not in ("dmp", "interpolated"):
                raise ValidationError(
                    f"{spec.source}: node {ns.name!r}: motion must be 'dmp' or 'interpolated', got {ns.motion!r}"
                )
            nodes.append(TaskNode(
                name=ns.name, goal=ns.goal, next=ns.next, depends_on=ns.depends_on, stable_if=stable_if,
                requires=requires, duration=ns.duration, motion=ns.motion, gripper_before=ns.gripper_before,
                gripper=ns.gripper, extra=extra,
            ))
        return cls(spec.name, nodes, spec.start, spec.source)

    def to_spec(self) -> TaskSpec:
        """The file-level description (motion objects are written as their kind)."""
        nodes = {}
        for n in self:
            if not isinstance(n.goal, GoalSpec):
                raise ValidationError(f"node {n.name!r}: a Python goal function cannot be written to a file")
            extra = dict(n.extra)
            if n.stable_if is not None:
                extra["stable_if"] = n.stable_if.to_dict()
            if n.requires is not None:
                extra["requires"] = n.requires.to_dict()
            kind = n.motion if isinstance(n.motion, str) else (
                "dmp" if type(n.motion).__name__ == "DMPMotion" else "interpolated")
            nodes[n.name] = NodeSpec(n.name, n.goal, n.duration, n.gripper, n.gripper_before, kind,
                                     n.next, n.depends_on, extra)
        return TaskSpec(self.name, self.start, nodes, self.source)

    def to_toml(self) -> str:
        """The task as TOML text that `parse_task_spec` reads back to an equal graph."""
        spec = self.to_spec()
        lines = ["[task]", f"name = {_toml_value(spec.name)}", f"start = {_toml_value(spec.start)}"]
        for ns in spec.nodes.values():
            goal = {"frame": ns.goal.frame, "offset": list(ns.goal.offset),
                    "orientation": ns.goal.orientation if isinstance(ns.goal.orientation, str)
                    else list(ns.goal.orientation)}
            lines += ["", f"[nodes.{_toml_key(ns.name)}]", f"goal = {_toml_value(goal)}",
                      f"duration = {_toml_value(ns.duration)}", f"motion = {_toml_value(ns.motion)}"]
            for key in ("gripper_before", "gripper", "depends_on"):
                if getattr(ns, key) is not None:
                    lines.append(f"{key} = {_toml_value(getattr(ns, key))}")
            if ns.next:
                lines.append(f"next = {_toml_value(list(ns.next))}")
            for key, val in ns.extra.items():
                lines.append(f"{_toml_key(key)} = {_toml_value(val)}")
        return "\n".join(lines) + "\n"

    def save(self, path: str | Path) -> Path:
        return atomic_write_text(path, self.to_toml())

    def to_dict(self) -> dict:
        """Plain-data description (for equality checks and the episode log)."""
        return json.loads(json.dumps({
            "name": self.name, "start": self.start,
            "nodes": {n.name: {"goal": repr(n.goal), "next": list(n.next), "depends_on": n.depends_on,
                               "stable_if": None if n.stable_if is None else n.stable_if.to_dict(),
                               "requires": None if n.requires is None else n.requires.to_dict(),
                               "duration": n.duration, "motion": n.motion_kind,
                               "gripper_before": n.gripper_before, "gripper": n.gripper,
                               "extra": n.extra} for n in self},
        }))


def _toml_key(key: str) -> str:
    return key if key.replace("_", "").replace("-", "").isalnum() else json.dumps(key)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValidationError(f"cannot write the non-finite number {v} to TOML")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{ " + ", ".join(f"{_toml_key(str(k))} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise ValidationError(f"cannot write {type(v).__name__} {v!r} to TOML")


def load_task(name_or_path: str | Path) -> TaskGraph:
    """A shipped task by name ("pick_and_place", "drawer") or a TOML file by path."""
    return TaskGraph.from_spec(load_task_spec(name_or_path))


def parse_task(text: str, source: str = "<string>") -> TaskGraph:
    """A task graph from TOML text."""
    return TaskGraph.from_spec(parse_task_spec(text, source))
