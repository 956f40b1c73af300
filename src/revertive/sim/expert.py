"""The scripted expert: runs a task's nodes in order, as a human teacher would demonstrate them.

For each node (following `next` from the task's start node): the optional `gripper_before` action,
a minimum-jerk Cartesian motion from the measured pose to the node's goal (re-read from
`perceive()`) over the node's duration, then the optional `gripper` action, waiting until the
fingers settle. Every set-point goes through `command()` and every sample through `observe()`,
the same loop the executor uses.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from revertive.events import Event
from revertive.exceptions import ValidationError
from revertive.recording import Recording
from revertive.robot import Command, Observation, quaternion_slerp

#: Gripper waits: at least / at most this long (s), done when both fingers move slower than
#: `SETTLED_SPEED` (m/s) for `SETTLED_SAMPLES` samples in a row.
GRIPPER_MIN_WAIT = 0.1
GRIPPER_MAX_WAIT = 1.0
SETTLED_SPEED = 2e-3
SETTLED_SAMPLES = 5


def _minimum_jerk(s: np.ndarray | float) -> np.ndarray | float:
    """Minimum-jerk time scaling 10 s^3 - 15 s^4 + 6 s^5 of the phase s in [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 + s * (-15.0 + 6.0 * s))


def _minimum_jerk_pose(start: np.ndarray, goal: np.ndarray, s: float) -> np.ndarray:
    """The pose (7,) a fraction `s` of the way along a minimum-jerk straight-line motion."""
    u = float(_minimum_jerk(s))
    return np.concatenate([start[:3] + u * (goal[:3] - start[:3]), quaternion_slerp(start[3:], goal[3:], u)])


class _Recorder:
    def __init__(self) -> None:
        self.t: list[float] = []
        self.x: list[np.ndarray] = []
        self.skill: list[str] = []
        self.events: list[dict] = []

    def add(self, obs: Observation, skill: str) -> None:
        self.t.append(obs.t)
        self.x.append(obs.as_array())
        self.skill.append(skill)


def _gripper(env, action: str, node: str, rec: _Recorder) -> None:
    env.command(Command(gripper=action))
    rec.events.append({"t": env.time(), "type": "gripper", "node": node, "action": action})
    settled, waited = 0, 0.0
    period = 1.0 / env.rate_hz
    while waited < GRIPPER_MAX_WAIT:
        rec.add(env.observe(), node)
        waited += period
        settled = settled + 1 if env.gripper_speed() < SETTLED_SPEED else 0
        if waited >= GRIPPER_MIN_WAIT and settled >= SETTLED_SAMPLES:
            break


def demonstrate(env, disturbances: Sequence | None = None,
                rng: np.random.Generator | int | None = None,
                until: str | None = None) -> Recording:
    """One expert trial on `env`; returns its `Recording`.

    Parameters
    ----------
    env : SimEnv
    disturbances : list of HumanCollision / ToolCollision, optional
        Set on the environment for this trial (None keeps the environment's own).
    rng : Generator or int, optional
        If given, the environment is reset with it first (new layout and noise); otherwise the
        trial starts from the environment's current state (as left by `make` or `reset`).
    until : str, optional
        Stop after this node (a partial demonstration: no final settling, and the outcome in
        the metadata is that of the unfinished task).
    """
    if until is not None and until not in env.spec.nodes:
        raise ValidationError(f"until={until!r} is not a node of {env.task} {list(env.spec.nodes)}")
    if rng is not None:
        env.reset(rng)
    if disturbances is not None:
        env.set_disturbances(disturbances)
    rec = _Recorder()
    period = 1.0 / env.rate_hz
    obs = env.observe()
    rec.add(obs, "")
    spec = env.spec
    name: str | None = spec.start
    visited = 0
    while name is not None:
        node = spec.nodes[name]
        env.set_active_node(name)
        rec.events.append({"t": env.time(), "type": Event.NODE_START, "node": name})
        if node.gripper_before:
            _gripper(env, node.gripper_before, name, rec)
        start = env.tcp_pose()
        goal = node.goal.resolve(env.perceive())
        n_steps = max(1, int(round(node.duration / period)))
        for k in range(1, n_steps + 1):
            env.command(Command(pose=_minimum_jerk_pose(start, goal, k / n_steps)))
            rec.add(env.observe(), name)
        if node.gripper:
            _gripper(env, node.gripper, name, rec)
        visited += 1
        if visited > 10 * len(spec.nodes):
            raise RuntimeError(f"task {spec.name} loops: node {name!r} visited too often")
        name = node.next[0] if node.next else None
        if until == node.name:
            break
    else:
        env.set_active_node(None)
        # Let the scene come to rest before the physical check.
        for _ in range(int(round(0.25 / period))):
            rec.add(env.observe(), "")
    outcome = env.outcome()
    events = sorted(rec.events + env.disturbance_log(), key=lambda e: e["t"])
    metadata = {
        "robot": "franka_panda_mujoco", "task": env.task, "source": "revertive.sim.expert",
        "rate_hz": env.rate_hz, "layout": env.layout, "outcome": outcome,
        "success": outcome["success"],
        "units": {"position": "m", "orientation": "quaternion xyzw", "force": "N",
                  "torque": "N m", "t": "s"},
    }
    return Recording(np.array(rec.t), np.array(rec.x), np.array(rec.skill), events, metadata)
