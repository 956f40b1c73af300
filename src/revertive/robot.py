"""The small robot interface the executor talks to.

Simulated and real robots implement `Robot`; nothing here imports a simulator.
Data flows one way: robot -> `Observation` -> introspection -> executor -> `Command` -> robot.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from revertive.exceptions import ValidationError

#: Names of the 13 channels of one sample, in order: end-effector position (m, robot base
#: frame), orientation quaternion (x, y, z, w), wrist force (N) and torque (N m) in the sensor frame.
CHANNELS: tuple[str, ...] = (
    "x", "y", "z", "qx", "qy", "qz", "qw", "fx", "fy", "fz", "tx", "ty", "tz",
)
N_CHANNELS = len(CHANNELS)


def per_channel(position: float, orientation: float, force: float,
                torque: float) -> tuple[float, ...]:
    """One value per channel (13,) from one per channel group, e.g. a model's `noise_floor`."""
    return (float(position),) * 3 + (float(orientation),) * 4 + (float(force),) * 3 + (
        float(torque),) * 3


_TO_WXYZ = np.array([3, 0, 1, 2])
_TO_XYZW = np.array([1, 2, 3, 0])


def xyzw_to_wxyz(q: npt.ArrayLike) -> np.ndarray:
    """Quaternions (..., 4) from our order (x, y, z, w) to scalar-first (w, x, y, z)."""
    return np.asarray(q)[..., _TO_WXYZ]


def wxyz_to_xyzw(q: npt.ArrayLike) -> np.ndarray:
    """Quaternions (..., 4) from scalar-first (w, x, y, z) to our order (x, y, z, w)."""
    return np.asarray(q)[..., _TO_XYZW]


def quaternion_slerp(q0: npt.ArrayLike, q1: npt.ArrayLike, s: npt.ArrayLike) -> np.ndarray:
    """Spherical interpolation between unit quaternions (x, y, z, w) at fractions `s` in [0, 1].

    Returns shape (len(s), 4) for array `s`, (4,) for a scalar. Takes the short way round.
    (Kept in numpy rather than scipy's `Slerp`, whose rounding differs: see docs/architecture.md.)
    """
    q0 = np.asarray(q0, float) / np.linalg.norm(q0)
    q1 = np.asarray(q1, float) / np.linalg.norm(q1)
    s_arr = np.atleast_1d(np.asarray(s, dtype=float))
    dot = float(np.dot(q0, q1))
    if dot < 0.0:
        q1, dot = -q1, -dot
    if dot > 0.9995:  # nearly parallel: lerp is exact enough and avoids dividing by sin(0)
        out = q0[None] + s_arr[:, None] * (q1 - q0)[None]
    else:
        theta = np.arccos(dot)
        out = (np.sin((1 - s_arr) * theta)[:, None] * q0 + np.sin(s_arr * theta)[:, None] * q1)
        out /= np.sin(theta)
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    return out if np.ndim(s) else out[0]


def goal_position(goal: npt.ArrayLike) -> np.ndarray:
    """The position (3,) of a goal pose (7,), checked finite."""
    g = np.asarray(goal, dtype=float).reshape(-1)
    if g.shape[0] < 3 or not np.all(np.isfinite(g[:3])):
        raise ValidationError(f"goal must be a pose with a finite position, got {g.tolist()}")
    return g[:3].copy()


def to_goal_frame(X: npt.ArrayLike, goal: npt.ArrayLike) -> np.ndarray:
    """A copy of samples `X` (n, 13) or (13,) with the goal's position subtracted from x, y, z."""
    out = np.array(X, dtype=float, copy=True)
    out[..., :3] -= goal_position(goal)
    return out


@dataclass(frozen=True)
class Observation:
    """One synchronized sample: time (s since reset), pose (7,) and wrench (6,).

    `reflex_active`: the robot stopped itself because its estimated external force or torque
    passed its collision thresholds (a Panda's collision reflex), and it ignores motion commands
    until told to recover (`SupportsReflexRecovery`). Not part of the 13-D sample.
    """

    t: float
    pose: np.ndarray
    wrench: np.ndarray
    reflex_active: bool = False

    def __post_init__(self) -> None:
        pose = np.asarray(self.pose, dtype=float).reshape(-1)
        wrench = np.asarray(self.wrench, dtype=float).reshape(-1)
        if pose.shape != (7,):
            raise ValueError(f"Observation.pose has shape {pose.shape}, expected (7,)")
        if wrench.shape != (6,):
            raise ValueError(f"Observation.wrench has shape {wrench.shape}, expected (6,)")
        object.__setattr__(self, "pose", pose)
        object.__setattr__(self, "wrench", wrench)
        object.__setattr__(self, "t", float(self.t))
        object.__setattr__(self, "reflex_active", bool(self.reflex_active))

    def as_array(self) -> np.ndarray:
        """The 13-D sample (pose then wrench), the layout every model is trained on."""
        return np.concatenate([self.pose, self.wrench])

    @classmethod
    def from_array(cls, t: float, x: np.ndarray) -> Observation:
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (N_CHANNELS,):
            raise ValueError(f"sample has shape {x.shape}, expected ({N_CHANNELS},)")
        return cls(t, x[:7], x[7:])


@dataclass(frozen=True)
class Command:
    """A set-point for the robot's low-level controller.

    `pose`: desired end-effector pose (7,) (position, quaternion x y z w); None keeps the current one.
    `gripper`: "open", "close" or None (no change). `stiffness`: optional translational stiffness
    (N/m) for compliant controllers; None keeps the controller's default.
    """

    pose: np.ndarray | None = None
    gripper: Literal["open", "close"] | None = None
    stiffness: float | None = None
    info: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if self.pose is not None:
            pose = np.asarray(self.pose, dtype=float).reshape(-1)
            if pose.shape != (7,) or not np.all(np.isfinite(pose)):
                raise ValueError(f"Command.pose must be 7 finite numbers, got shape {pose.shape}")
            object.__setattr__(self, "pose", pose)
        if self.gripper not in (None, "open", "close"):
            raise ValueError(f"Command.gripper must be 'open', 'close' or None, got {self.gripper!r}")


@runtime_checkable
class Robot(Protocol):
    """What the executor needs of a robot, simulated or real.

    `observe()` returns the *next* sample: a real robot blocks until it arrives; a simulator
    advances physics by one sample period. `command()` only sets the controller's set-point and
    returns at once. `stop()` holds the current pose. `perceive()` returns the poses (7,) of the
    objects of interest by name (the goals that skills re-read when re-executed).

    Optional capabilities the executor uses when a robot has them, each declared by its own
    protocol below: `SupportsActiveNode`, `SupportsSuccessCheck`, `SupportsReachability`,
    `SupportsReflexRecovery`.
    """

    def reset(self, rng: np.random.Generator) -> Observation: ...

    def observe(self) -> Observation: ...

    def command(self, target: Command) -> None: ...

    def stop(self) -> None: ...

    def time(self) -> float: ...

    def perceive(self) -> dict[str, np.ndarray]: ...


@runtime_checkable
class SupportsActiveNode(Protocol):
    """A robot told which task node runs (None: none; a simulator times disturbances by it)."""

    def set_active_node(self, name: str | None) -> None: ...


@runtime_checkable
class SupportsSuccessCheck(Protocol):
    """A robot with its own check of the task's end state (None: it cannot tell)."""

    def success(self) -> bool | None: ...


@runtime_checkable
class SupportsReachability(Protocol):
    """A robot that knows its workspace: a goal outside it ends the episode as
    "goal_unreachable" instead of a futile execution."""

    def reachable(self, pose: np.ndarray) -> bool: ...


@runtime_checkable
class SupportsReflexRecovery(Protocol):
    """A robot with a collision reflex (see `Observation.reflex_active`) that can be told to
    recover from it: afterwards it accepts motion commands again, holding the pose it stopped at."""

    def recover_from_reflex(self) -> None: ...


@runtime_checkable
class SupportsContactMotion(Protocol):
    """A robot whose collision thresholds can be raised for a motion that makes contact on
    purpose (a Panda's `setCollisionBehavior`): `expect_contact(True)` before it, False after."""

    def expect_contact(self, expected: bool) -> None: ...
