"""Accidental collisions injected into a simulated trial: human pushes and tool strikes.

A disturbance is scheduled by node and time: it fires `at` seconds after its node starts, the first
time that node runs for that long (a node re-executed after a revert can be hit again only by the
disturbances that have not fired yet). `None` parameters are drawn from the environment's random
stream when the disturbances are set, so a seed fixes everything. What happens next (deflection,
a dropped object, a drawer left open) comes from physics only.

- `HumanCollision`: a force on one arm link or the hand, at its centre of mass, with a smooth
  raised-cosine profile (peak `force` N, `duration` s) in a random direction (horizontal azimuth,
  elevation within +-0.3 rad) unless `direction` is given.
- `ToolCollision`: the head of a swung tool, a 4 cm sphere of 1 kg (its weight carried by the
  person), sweeping horizontally at `speed` m/s along a 0.6 m straight line aimed at the link's
  current position (with a random miss distance of at most 3 cm); it hits whatever of the arm is
  in its way. The person drives it along the line with a force of at most 150 N (the strongest
  push above), so a strike is an impact of momentum m * speed followed by a push the arm can
  resist. (A kinematic head, which nothing can slow down, pinned links against the table and
  the object with contact forces of 1-12 kN and threw objects off the table.)

Both may also aim at the scene's "object" (the pick-and-place cylinder, held or not) instead of an
arm link; both may name a revert motion as their node ("revert:<target>", the executor's label);
and both may `follow` the disturbance before them in the list: such a one fires `follows` seconds
after that one fired, in whatever node runs then (its `node` only serves the random draws).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from revertive._validation import check_scalar
from revertive.events import REVERT_PREFIX
from revertive.exceptions import ValidationError
from revertive.sim._assets import ARM_BODIES

#: Links a human may bump into (the shoulder links barely move and are out of reach).
PUSHABLE_LINKS = ("panda0_link3", "panda0_link4", "panda0_link5", "panda0_link6", "panda0_link7",
                  "hand")
FORCE_RANGE = (20.0, 150.0)
DURATION_RANGE = (0.1, 0.5)
TOOL_SPEED_RANGE = (0.4, 1.0)
#: Where `at=None` falls within a node, as fractions of the node's nominal duration.
AT_RANGE = (0.15, 0.75)
TOOL_RADIUS = 0.04
TOOL_MASS = 1.0
#: The largest force (N) with which the person drives the tool head along its line.
TOOL_MAX_FORCE = FORCE_RANGE[1]
#: Gains (N/m, N s/m) of the person's tracking of the swing line (about 6 Hz with the head's mass).
TOOL_KP, TOOL_KD = 1600.0, 80.0
TOOL_SWEEP = 0.6
TOOL_PARKED = np.array([0.0, 0.0, -3.0])


#: What a disturbance may hit: an arm body or the scene's object.
TARGETS = ARM_BODIES + ("object",)


def _check_link(link: str | None) -> None:
    if link is not None and link not in TARGETS:
        raise ValidationError(f"link {link!r} is not one of the arm bodies or the object {list(TARGETS)}")


def _check_follows(name: str, follows: float | None) -> None:
    if follows is not None:
        check_scalar(follows, f"{name}.follows", min_val=0.0)


@dataclass(frozen=True)
class HumanCollision:
    """A push by a person on an arm link. None fields are drawn at random (see module doc)."""

    node: str | None = None
    at: float | None = None
    force: float | None = None
    duration: float | None = None
    link: str | None = None
    direction: tuple[float, float, float] | None = None
    follows: float | None = None

    kind = "human_collision"

    def __post_init__(self) -> None:
        _check_follows("HumanCollision", self.follows)
        if self.at is not None:
            check_scalar(self.at, "HumanCollision.at", min_val=0.0)
        if self.force is not None:
            check_scalar(self.force, "HumanCollision.force", min_val=0.0)
        if self.duration is not None:
            check_scalar(self.duration, "HumanCollision.duration", min_val=0.0,
                         include_min=False)
        _check_link(self.link)
        if self.direction is not None:
            d = np.asarray(self.direction, dtype=float)
            if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d) == 0:
                raise ValidationError(
                    f"HumanCollision.direction must be 3 finite numbers, not all zero, "
                    f"got {self.direction!r}"
                )


@dataclass(frozen=True)
class ToolCollision:
    """A tool swung through the arm's path. None fields are drawn at random (see module doc)."""

    node: str | None = None
    at: float | None = None
    speed: float | None = None
    link: str | None = None
    follows: float | None = None

    kind = "tool_collision"

    def __post_init__(self) -> None:
        _check_follows("ToolCollision", self.follows)
        if self.at is not None:
            check_scalar(self.at, "ToolCollision.at", min_val=0.0)
        if self.speed is not None:
            check_scalar(self.speed, "ToolCollision.speed", min_val=0.0, include_min=False)
        _check_link(self.link)


Disturbance = HumanCollision | ToolCollision


def _random_direction(rng: np.random.Generator) -> np.ndarray:
    azimuth = rng.uniform(-np.pi, np.pi)
    elevation = rng.uniform(-0.3, 0.3)
    return np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                     np.sin(elevation)])


@dataclass
class ScheduledDisturbance:
    """A disturbance with every random field drawn; `onset` is set when its node starts."""

    kind: str
    node: str
    at: float
    link: str
    magnitude: float  # peak force (N) for a push, speed (m/s) for a tool
    duration: float
    direction: np.ndarray
    miss: np.ndarray  # tool only: offset (m) of the sweep line from the link
    fired: bool = False
    onset: float | None = None
    log: dict | None = None
    start: np.ndarray | None = None  # tool only: where the sweep starts
    follows: float | None = None
    leader: ScheduledDisturbance | None = None  # the one it follows


def resolve(
    disturbance: Disturbance,
    node_durations: dict[str, float],
    rng: np.random.Generator,
) -> ScheduledDisturbance:
    """Draw the random fields of `disturbance` for a task whose nodes last `node_durations`."""
    if not isinstance(disturbance, HumanCollision | ToolCollision):
        raise ValidationError(
            f"a disturbance must be a HumanCollision or a ToolCollision, got {disturbance!r}"
        )
    nodes = list(node_durations)
    node = disturbance.node if disturbance.node is not None else nodes[rng.integers(len(nodes))]
    base = node.removeprefix(REVERT_PREFIX)
    if base not in node_durations:
        raise ValidationError(
            f"disturbance node {node!r} is not a node of the task {nodes} (or 'revert:<node>')")
    at = disturbance.at
    if at is None:
        at = rng.uniform(*AT_RANGE) * node_durations[base]
    link = disturbance.link
    if link is None:
        link = PUSHABLE_LINKS[rng.integers(len(PUSHABLE_LINKS))]
    if isinstance(disturbance, HumanCollision):
        magnitude = disturbance.force if disturbance.force is not None else rng.uniform(*FORCE_RANGE)
        duration = (disturbance.duration if disturbance.duration is not None
                    else rng.uniform(*DURATION_RANGE))
        if disturbance.direction is not None:
            direction = np.asarray(disturbance.direction, dtype=float)
            direction = direction / np.linalg.norm(direction)
        else:
            direction = _random_direction(rng)
        miss = np.zeros(3)
    else:
        magnitude = (disturbance.speed if disturbance.speed is not None
                     else rng.uniform(*TOOL_SPEED_RANGE))
        duration = TOOL_SWEEP / magnitude
        azimuth = rng.uniform(-np.pi, np.pi)
        direction = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
        side = np.array([-direction[1], direction[0], 0.0])
        miss = side * rng.uniform(-0.03, 0.03) + np.array([0.0, 0.0, rng.uniform(-0.03, 0.03)])
    return ScheduledDisturbance(
        kind=disturbance.kind, node=node, at=float(at), link=link, magnitude=float(magnitude),
        duration=float(duration), direction=direction, miss=miss, follows=disturbance.follows,
    )


def random_disturbances(
    nodes: list[str] | tuple[str, ...],
    rng: np.random.Generator,
    per_node: int = 1,
    kind: str = "human",
) -> list[Disturbance]:
    """`per_node` disturbances at every node, all other fields random (drawn when they are set).

    `kind`: "human", "tool" or "mixed" (each one human or tool with equal probability).
    """
    check_scalar(per_node, "per_node", kind=int, min_val=0)
    if kind not in ("human", "tool", "mixed"):
        raise ValidationError(f"kind must be 'human', 'tool' or 'mixed', got {kind!r}")
    out: list[Disturbance] = []
    for node in nodes:
        for _ in range(per_node):
            tool = kind == "tool" or (kind == "mixed" and rng.random() < 0.5)
            out.append(ToolCollision(node=node) if tool else HumanCollision(node=node))
    return out


def raised_cosine(tau: float, duration: float) -> float:
    """Smooth pulse profile in [0, 1]: zero with zero slope at tau = 0 and tau = duration."""
    if tau <= 0.0 or tau >= duration:
        return 0.0
    return 0.5 - 0.5 * np.cos(2.0 * np.pi * tau / duration)
