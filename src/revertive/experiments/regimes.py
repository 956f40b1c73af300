"""Experiment regimes: which disturbances a trial meets and how its physics and sensors vary.

- "paper" (default): the paper's protocol (`disturbance_schedule` in `trial.py`), fixed physics,
  no collision reflex, no sensor drift. Bit for bit what campaigns ran before regimes existed.
- "hard": disturbances aimed at what recovery must repair (a grasp or a drawer grip broken) plus
  the arm's collision reflex, per-trial physics draws and a drifting wrench bias. Every range is
  stated (with the measurements behind it) in docs/hard_regime.md.

A trial reads its regime from `TrialSpec.params["regime"]` and its wrench source from
`TrialSpec.params["wrench"]` ("ft" or "joint_torque"); absent keys mean "paper" and "ft".
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from revertive.exceptions import ValidationError

REGIMES = ("paper", "hard")
WRENCH_SOURCES = ("ft", "joint_torque")

#: Nodes in which the hand holds something a disturbance can knock out of it.
GRIP_NODES = {
    "pick_and_place": ("pick", "pre_pick_again", "pre_place"),
    "drawer": ("grip", "pull_to_open"),
}

# Ranges (uniform) of the hard regime's disturbances; see docs/hard_regime.md.
#: A knock on the held cylinder: force (N), duration (s), elevation below horizontal (rad).
KNOCK_FORCE, KNOCK_DURATION, KNOCK_ELEVATION = (20.0, 30.0), (0.1, 0.2), (1.3, 1.45)
#: A push lifting the hand off the drawer handle: force (N), duration (s), elevation (rad) and
#: onset as a fraction of the node's duration (early: before the drawer is open far enough).
LIFT_FORCE, LIFT_DURATION, LIFT_ELEVATION, LIFT_AT = (130.0, 150.0), (0.4, 0.5), (1.2, 1.4), (0.1, 0.35)
#: A person leaning on the arm: force (N), duration (s), on one of `LEAN_LINKS`.
LEAN_FORCE, LEAN_DURATION = (40.0, 70.0), (1.0, 2.0)
LEAN_LINKS = ("hand", "panda0_link4", "panda0_link5", "panda0_link6")
#: A second push shortly after the first: delay (s), force (N), duration (s).
FOLLOW_DELAY, FOLLOW_FORCE, FOLLOW_DURATION = (0.3, 1.0), (40.0, 100.0), (0.2, 0.5)
#: A push during the revert to the task's first node: force (N), duration (s).
REVERT_PUSH_FORCE, REVERT_PUSH_DURATION = (40.0, 80.0), (0.3, 0.6)
#: Tool strikes (m/s): on the held object / the hand in a grip node, on any link elsewhere.
GRIP_STRIKE_SPEED, OTHER_STRIKE_SPEED = (1.0, 1.5), (1.0, 1.5)


def _direction(rng: np.random.Generator, elevation: float) -> tuple[float, float, float]:
    azimuth = rng.uniform(-np.pi, np.pi)
    return (float(np.cos(elevation) * np.cos(azimuth)), float(np.cos(elevation) * np.sin(azimuth)),
            float(np.sin(elevation)))


def _knock(task: str, node: str, durations: dict[str, float], rng: np.random.Generator):
    from revertive.sim.disturbances import HumanCollision

    if task == "pick_and_place":
        return HumanCollision(node=node, force=rng.uniform(*KNOCK_FORCE),
                              duration=rng.uniform(*KNOCK_DURATION), link="object",
                              direction=_direction(rng, -rng.uniform(*KNOCK_ELEVATION)))
    return HumanCollision(node=node, at=rng.uniform(*LIFT_AT) * durations[node],
                          force=rng.uniform(*LIFT_FORCE), duration=rng.uniform(*LIFT_DURATION),
                          link="hand", direction=_direction(rng, rng.uniform(*LIFT_ELEVATION)))


def _push(node: str, force: tuple[float, float], duration: tuple[float, float],
          rng: np.random.Generator, follows: float | None = None):
    from revertive.sim.disturbances import HumanCollision

    return HumanCollision(node=node, force=rng.uniform(*force), duration=rng.uniform(*duration),
                          link=LEAN_LINKS[rng.integers(len(LEAN_LINKS))],
                          direction=_direction(rng, 0.0), follows=follows)


def _strike(task: str, node: str, rng: np.random.Generator):
    from revertive.sim.disturbances import ToolCollision

    if node in GRIP_NODES[task]:
        link = "object" if task == "pick_and_place" else "hand"
        return ToolCollision(node=node, speed=rng.uniform(*GRIP_STRIKE_SPEED), link=link)
    return ToolCollision(node=node, speed=rng.uniform(*OTHER_STRIKE_SPEED),
                         link=LEAN_LINKS[rng.integers(len(LEAN_LINKS))])


def hard_schedule(task: str, condition: str, disturbance: str, index: int, n_per_node: int,
                  durations: dict[str, float], rng: np.random.Generator) -> list:
    """The hard regime's disturbances of one trial (all fields drawn here, from `rng`).

    "one_per_node" / "no_recovery": in every grip node a knock (or, for tools, a strike on what
    is held), in every other node a lean (or a strike); "many_per_node": `n_per_node` of them on
    one grip node, chosen round-robin by `index`. Then, in both, a push 0.3-1 s after the first
    disturbance and a push during the revert to the first node (if one happens).
    """
    if condition == "nominal":
        return []
    if task not in GRIP_NODES:
        raise ValidationError(f"the hard regime has no task {task!r}: choose one of {list(GRIP_NODES)}")
    nodes = list(durations)
    grip = GRIP_NODES[task]
    if condition in ("one_per_node", "no_recovery"):
        targets = nodes
    elif condition == "many_per_node":
        targets = [grip[index % len(grip)]] * n_per_node
    else:
        raise ValidationError(f"unknown condition {condition!r}")
    out = []
    for node in targets:
        if disturbance == "tool":
            out.append(_strike(task, node, rng))
        elif node in grip:
            out.append(_knock(task, node, durations, rng))
        else:
            out.append(_push(node, LEAN_FORCE, LEAN_DURATION, rng))
    out.insert(1, _push(out[0].node, FOLLOW_FORCE, FOLLOW_DURATION, rng,
                        follows=rng.uniform(*FOLLOW_DELAY)))
    out.append(_push(f"revert:{nodes[0]}", REVERT_PUSH_FORCE, REVERT_PUSH_DURATION, rng))
    return out


#: How far (m) the simulated Panda's fingertips reach below its tool-centre point (the lowest
#: finger pad, a capsule of 7 mm radius 25.9 mm below it). The hard regime's stand-ups stop the
#: fingertips above the table instead of driving them into it (docs/hard_regime.md).
FINGERTIP_DEPTH = 0.033


@dataclass(frozen=True)
class Regime:
    """A named regime: the simulator's options, the disturbance schedule of a trial and what
    its trials change in the task (`adapt_task`, graph -> graph)."""

    name: str
    env_options: Callable[[], dict]
    uses_hard_schedule: bool
    adapt_task: Callable = lambda graph: graph


def _paper_options() -> dict:
    return {}


def _hard_task(graph):
    """`graph` with every stand-up remedy (`Upright.stand_up`) minding the fingertips."""
    from dataclasses import replace

    from revertive.task import TaskGraph

    nodes = []
    for node in graph:
        remedy = getattr(node.requires, "stand_up", None)
        if remedy is not None:
            remedy = replace(remedy, fingertip_depth=FINGERTIP_DEPTH)
            node = replace(node, requires=replace(node.requires, stand_up=remedy))
        nodes.append(node)
    return TaskGraph(graph.name, nodes, graph.start, graph.source)


def _hard_options() -> dict:
    from revertive.sim.realism import CollisionReflex, PhysicsRanges, SensorDrift

    return {
        "physics": PhysicsRanges(
            object_mass=(0.35, 0.45), object_friction=(0.4, 0.7), object_radius=(0.027, 0.033),
            object_half_height=(0.045, 0.055), grip_force=(5.5, 8.0), stiffness=(650.0, 950.0),
            drawer_friction=(0.5, 2.0), drawer_damping=(5.0, 12.0)),
        "reflex": CollisionReflex(force_threshold=45.0, torque_threshold=12.0,
                                  contact_force_threshold=90.0, contact_torque_threshold=24.0),
        "drift": SensorDrift(force_rate=0.02, torque_rate=0.002),
    }


_REGIMES = {
    "paper": Regime("paper", _paper_options, False),
    "hard": Regime("hard", _hard_options, True, _hard_task),
}


def get_regime(name: str) -> Regime:
    if name not in _REGIMES:
        raise ValidationError(f"unknown regime {name!r}: choose one of {list(REGIMES)}")
    return _REGIMES[name]


def trial_settings(params: dict) -> tuple[Regime, dict]:
    """The regime of a trial's `params` and the simulator options it and the wrench source imply."""
    regime = get_regime(params.get("regime", "paper"))
    wrench = params.get("wrench", "ft")
    if wrench not in WRENCH_SOURCES:
        raise ValidationError(f"unknown wrench source {wrench!r}: choose one of {list(WRENCH_SOURCES)}")
    options = regime.env_options()
    if wrench != "ft":
        options["wrench_source"] = wrench
    return regime, options
