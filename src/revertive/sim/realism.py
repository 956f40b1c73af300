"""What makes a simulated trial more like a real one: the collision reflex, drawn physics, sensor drift.

All three are off by default (the paper regime); `revertive.experiments.regimes` chooses values.

- `CollisionReflex`: as a Panda's collision behaviour, the arm stops when the estimated external
  force or torque (the observed wrench, from whichever `wrench_source`) exceeds a threshold: it
  holds the pose it had then, ignores pose and stiffness commands (the gripper still obeys) and
  reports `Observation.reflex_active` until `SimEnv.recover_from_reflex()` is called. It re-arms
  only once the wrench has fallen below `rearm_fraction` of both thresholds, so one sustained
  lean sets it off once, not at every sample after each recovery. While the robot has declared
  that its motion makes contact on purpose (`SimEnv.expect_contact`, as a Panda's
  `setCollisionBehavior` is raised for a contact task), the `contact_*` thresholds apply.
- `PhysicsRanges`: per reset, uniform draws of the object's mass, friction and size (pick-and-place),
  the drawer's friction and damping (drawer), the grip force and the controller stiffness.
- `SensorDrift`: the wrench reading's bias starts at zero at reset (a tared sensor) and drifts as
  a random walk of `force_rate` N / sqrt(s) and `torque_rate` N m / sqrt(s) per channel.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from revertive._validation import check_scalar
from revertive.exceptions import ValidationError


@dataclass(frozen=True)
class CollisionReflex:
    """Thresholds (N, N m) on the norms of the observed external force and torque.

    `contact_force_threshold`, `contact_torque_threshold`: the thresholds during a motion that
    makes contact on purpose (None: the same as outside one).
    """

    force_threshold: float = 60.0
    torque_threshold: float = 15.0
    rearm_fraction: float = 0.8
    contact_force_threshold: float | None = None
    contact_torque_threshold: float | None = None

    def __post_init__(self) -> None:
        check_scalar(self.force_threshold, "CollisionReflex.force_threshold", min_val=0.0,
                     include_min=False)
        check_scalar(self.torque_threshold, "CollisionReflex.torque_threshold", min_val=0.0,
                     include_min=False)
        check_scalar(self.rearm_fraction, "CollisionReflex.rearm_fraction", min_val=0.0,
                     max_val=1.0)
        for name, normal in (("contact_force_threshold", self.force_threshold),
                             ("contact_torque_threshold", self.torque_threshold)):
            value = getattr(self, name)
            if value is not None:
                check_scalar(value, f"CollisionReflex.{name}", min_val=normal)

    def thresholds(self, contact: bool = False) -> tuple[float, float]:
        """(force, torque) thresholds outside a contact motion, or during one (`contact`)."""
        if not contact:
            return self.force_threshold, self.torque_threshold
        force, torque = self.contact_force_threshold, self.contact_torque_threshold
        return (self.force_threshold if force is None else force,
                self.torque_threshold if torque is None else torque)

    def triggered(self, wrench: np.ndarray, fraction: float = 1.0, contact: bool = False) -> bool:
        """Whether the force or torque norm exceeds `fraction` of its threshold (those of a
        contact motion if `contact`)."""
        force, torque = self.thresholds(contact)
        return bool(np.linalg.norm(wrench[:3]) > fraction * force
                    or np.linalg.norm(wrench[3:]) > fraction * torque)


def _check_range(name: str, value: tuple[float, float], min_val: float = 0.0) -> None:
    lo, hi = (float(v) for v in value)
    if not (np.isfinite(lo) and np.isfinite(hi) and min_val <= lo <= hi):
        raise ValidationError(
            f"PhysicsRanges.{name} must be (low, high) with {min_val:g} <= low <= high, got {value!r}")


@dataclass(frozen=True)
class PhysicsRanges:
    """Uniform ranges (low, high) of the physical parameters drawn at every reset.

    Units: kg, friction coefficient (sliding), m, N (per finger), N/m, N (drawer friction
    loss), N s/m (drawer damping). A range with low == high fixes the value.
    """

    object_mass: tuple[float, float] = (0.4, 0.4)
    object_friction: tuple[float, float] = (0.5, 0.5)
    object_radius: tuple[float, float] = (0.03, 0.03)
    object_half_height: tuple[float, float] = (0.05, 0.05)
    grip_force: tuple[float, float] = (6.0, 6.0)
    stiffness: tuple[float, float] = (800.0, 800.0)
    drawer_friction: tuple[float, float] = (1.0, 1.0)
    drawer_damping: tuple[float, float] = (8.0, 8.0)

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            _check_range(name, value)
        if self.object_radius[0] <= 0.0 or self.object_half_height[0] <= 0.0:
            raise ValidationError("PhysicsRanges: object sizes must be positive")

    def draw(self, rng: np.random.Generator) -> dict[str, float]:
        """One value per field, in field order (a fixed number of draws: deterministic)."""
        return {name: float(rng.uniform(*value)) for name, value in asdict(self).items()}


@dataclass(frozen=True)
class SensorDrift:
    """Random-walk rates of the wrench reading's bias (N / sqrt(s), N m / sqrt(s))."""

    force_rate: float = 0.1
    torque_rate: float = 0.01

    def __post_init__(self) -> None:
        check_scalar(self.force_rate, "SensorDrift.force_rate", min_val=0.0)
        check_scalar(self.torque_rate, "SensorDrift.torque_rate", min_val=0.0)
        object.__setattr__(self, "_rates", np.array([self.force_rate] * 3 + [self.torque_rate] * 3))

    def step(self, bias: np.ndarray, dt: float, rng: np.random.Generator) -> np.ndarray:
        """The bias (6,) after `dt` seconds more."""
        return bias + np.sqrt(dt) * self._rates * rng.standard_normal(6)
