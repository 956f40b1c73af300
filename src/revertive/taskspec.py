"""Task specification files (TOML): nodes, their goals, successors and dependencies.

A goal is a pose computed from the perceived world: the position of `frame` plus `offset`
(metres, world frame) and the orientation of `orientation` (a frame name) or a literal quaternion
(x, y, z, w). This module only parses and checks the file; `revertive.task` builds the graph.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from revertive.exceptions import ValidationError


@dataclass(frozen=True)
class GoalSpec:
    frame: str
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orientation: str | tuple[float, float, float, float] = "start"

    def resolve(self, world: dict[str, np.ndarray]) -> np.ndarray:
        """The goal pose (7,) in the given perceived world."""
        for name in (self.frame,) + ((self.orientation,) if isinstance(self.orientation, str) else ()):
            if name not in world:
                raise ValidationError(f"goal frame {name!r} is not in the perceived world {sorted(world)}")
        pos = np.asarray(world[self.frame], dtype=float)[:3] + np.asarray(self.offset)
        if isinstance(self.orientation, str):
            quat = np.asarray(world[self.orientation], dtype=float)[3:7]
        else:
            quat = np.asarray(self.orientation, dtype=float)
        return np.concatenate([pos, quat / np.linalg.norm(quat)])


@dataclass(frozen=True)
class NodeSpec:
    name: str
    goal: GoalSpec
    duration: float = 2.0
    gripper: str | None = None  # action after the motion: "open", "close" or None
    gripper_before: str | None = None  # action before the motion
    motion: str = "dmp"  # "dmp" or "interpolated"
    next: tuple[str, ...] = ()
    depends_on: str | None = None
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class TaskSpec:
    name: str
    start: str
    nodes: dict[str, NodeSpec]
    source: str = "<python>"


def _node(name: str, raw: dict, source: str) -> NodeSpec:
    where = f"{source}: node {name!r}"
    if "goal" not in raw or "frame" not in raw["goal"]:
        raise ValidationError(f"{where} has no goal.frame")
    g = raw["goal"]
    offset = tuple(float(v) for v in g.get("offset", (0.0, 0.0, 0.0)))
    if len(offset) != 3:
        raise ValidationError(f"{where}: goal.offset must have 3 numbers, got {len(offset)}")
    orient = g.get("orientation", "start")
    if not isinstance(orient, str):
        orient = tuple(float(v) for v in orient)
        if len(orient) != 4:
            raise ValidationError(f"{where}: goal.orientation must be a frame name or 4 numbers")
    gripper = raw.get("gripper")
    gripper_before = raw.get("gripper_before")
    for key, val in (("gripper", gripper), ("gripper_before", gripper_before)):
        if val not in (None, "open", "close"):
            raise ValidationError(f"{where}: {key} must be 'open' or 'close', got {val!r}")
    nxt = raw.get("next", ())
    nxt = (nxt,) if isinstance(nxt, str) else tuple(nxt)
    known = {"goal", "duration", "gripper", "gripper_before", "motion", "next", "depends_on"}
    return NodeSpec(
        name=name,
        goal=GoalSpec(str(g["frame"]), offset, orient),
        duration=float(raw.get("duration", 2.0)),
        gripper=gripper,
        gripper_before=gripper_before,
        motion=str(raw.get("motion", "dmp")),
        next=nxt,
        depends_on=raw.get("depends_on"),
        extra={k: v for k, v in raw.items() if k not in known},
    )


def parse_task_spec(text: str, source: str = "<string>") -> TaskSpec:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValidationError(f"{source}: not valid TOML: {exc}") from None
    task = raw.get("task", {})
    nodes_raw = raw.get("nodes")
    if not isinstance(nodes_raw, dict) or not nodes_raw:
        raise ValidationError(f"{source}: no [nodes.*] tables")
    nodes = {name: _node(name, body, source) for name, body in nodes_raw.items()}
    start = task.get("start", next(iter(nodes)))
    if start not in nodes:
        raise ValidationError(f"{source}: start node {start!r} is not one of {list(nodes)}")
    return TaskSpec(name=str(task.get("name", Path(source).stem)), start=start, nodes=nodes, source=source)


def load_task_spec(name_or_path: str | Path) -> TaskSpec:
    """Load a shipped task by name ("pick_and_place", "drawer") or a TOML file by path."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise ValidationError(f"task file {p} does not exist")
        return parse_task_spec(p.read_text(), str(p))
    shipped = resources.files("revertive") / "tasks" / f"{name_or_path}.toml"
    if not shipped.is_file():
        raise ValidationError(f"unknown task {name_or_path!r}: not a shipped task and not a file")
    return parse_task_spec(shipped.read_text(), f"{name_or_path}.toml")
