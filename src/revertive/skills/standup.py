"""Standing a fallen cylinder back up: waypoints for a parallel gripper, from perceived poses.

A cylinder knocked onto its side (a bottle, a can) cannot be grasped from above. `StandUp` plans
the motion that rights it: grasp it across its middle from above, lift it, turn the hand a
quarter turn about the finger axis so the cylinder's top points up, carry it to where it should
stand (optional), set it down on its base, let go, and back away along the hand's approach axis. Each waypoint is a pose (position, quaternion
x y z w) with a gripper action; the executor runs them as interpolated legs.

Hand convention (a Franka-style parallel gripper): the end-effector frame's z axis is the
approach axis (pointing down in a top grasp) and its y axis the line the fingers close along.
The grasp orientation is the top-down orientation the task starts with (its "start" frame),
turned about the vertical so the fingers close across the cylinder's axis.

A two-finger grip across a cylinder holds little torque about the finger axis: in the simulator
the cylinder (its weighted base below its middle) swings part of the way down in the fingers as
it is lifted, and lands a few centimetres from the planned spot, upright. The turn makes the
motion independent of that swing (a grip that holds, as with rubber pads, turns it all the way).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from revertive.exceptions import ValidationError

__all__ = ["StandUp", "Waypoint"]


@dataclass(frozen=True)
class Waypoint:
    """A pose to move to (7,), and the gripper action before / after the move (or None)."""

    pose: np.ndarray
    gripper_before: str | None = None
    gripper: str | None = None


@dataclass(frozen=True)
class StandUp:
    """Rights a cylinder of `radius` and `half_height` (m) lying on a horizontal surface.

    `lift`: height (m) the grasped cylinder is lifted by before it is turned (it must clear the
    surface while it swings, so at least `half_height`); `clearance`: gap (m) left under its base
    before the fingers open; `retreat`: distance (m) the hand backs away along its approach axis.
    `fingertip_depth`: how far (m) the fingertips reach below the tool-centre point; the grasp
    is raised, if need be, so that they stop `clearance` above the surface (0: the grasp puts
    the tool-centre point at the cylinder's axis, wherever the fingertips end up).
    """

    radius: float
    half_height: float
    lift: float = 0.15
    clearance: float = 0.008
    retreat: float = 0.12
    fingertip_depth: float = 0.0

    def __post_init__(self) -> None:
        for name in ("radius", "half_height", "lift", "retreat"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
                raise ValidationError(f"stand_up.{name} must be a positive number, got {value!r}")
        for name in ("clearance", "fingertip_depth"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0:
                raise ValidationError(f"stand_up.{name} must be a number >= 0, got {value!r}")
        if self.lift < self.half_height:
            raise ValidationError(
                f"stand_up.lift ({self.lift:g} m) must be at least half_height ({self.half_height:g} m): "
                "the cylinder swings down by that much when it is turned"
            )

    def to_dict(self) -> dict:
        d = {"radius": float(self.radius), "half_height": float(self.half_height),
             "lift": float(self.lift), "clearance": float(self.clearance), "retreat": float(self.retreat)}
        if self.fingertip_depth:  # only when set: task dicts (and hashes of them) stay as they were
            d["fingertip_depth"] = float(self.fingertip_depth)
        return d

    def waypoints(self, cylinder: np.ndarray, top_down: np.ndarray,
                  place_at: np.ndarray | None = None) -> list[Waypoint]:
        """The motion that stands `cylinder` (its pose (7,), z axis from base to top) back up.

        `top_down`: a top-grasp hand pose (7,) whose orientation the grasp is derived from.
        `place_at`: where (x, y) to set it down, e.g. where it stood before it fell (None: where
        it lies). The turned cylinder is carried there at the lift height.
        Raises `ValidationError` if the cylinder does not lie (its axis within 30 degrees of the
        vertical: it stands, or leans on something, and this motion would not right it).
        """
        cylinder = np.asarray(cylinder, dtype=float).reshape(-1)
        top_down = np.asarray(top_down, dtype=float).reshape(-1)
        if cylinder.shape != (7,) or top_down.shape != (7,):
            raise ValidationError(f"stand_up needs poses of shape (7,), got {cylinder.shape} and {top_down.shape}")
        axis = Rotation.from_quat(cylinder[3:]).apply([0.0, 0.0, 1.0])
        flat = np.array([axis[0], axis[1], 0.0])
        if np.linalg.norm(flat) < np.sin(np.radians(60.0)):
            raise ValidationError(
                f"stand_up: the cylinder's axis {np.round(axis, 3).tolist()} is not lying "
                "(within 30 degrees of horizontal)"
            )
        flat /= np.linalg.norm(flat)
        hand = Rotation.from_quat(top_down[3:])
        fingers = hand.apply([0.0, 1.0, 0.0])
        # turn about the vertical so the fingers close across the axis (either way round: the
        # fingers are symmetric, so the smaller turn)
        turn = np.arctan2(flat[1], flat[0]) + np.pi / 2 - np.arctan2(fingers[1], fingers[0])
        turn = (turn + np.pi / 2) % np.pi - np.pi / 2
        grasp_rot = Rotation.from_rotvec([0.0, 0.0, turn]) * hand
        finger_axis = grasp_rot.apply([0.0, 1.0, 0.0])
        # the quarter turn about the finger axis that takes the cylinder's top to the vertical
        pivot = np.cross([0.0, 0.0, 1.0], flat)
        pivot /= np.linalg.norm(pivot)
        upright_rot = Rotation.from_rotvec(-pivot * np.pi / 2) * grasp_rot
        if abs(abs(float(np.dot(pivot, finger_axis))) - 1.0) > 1e-6:  # by construction; a guard
            raise ValidationError("stand_up: the finger axis is not perpendicular to the cylinder")
        centre = cylinder[:3]
        surface = centre[2] - self.radius
        grasp_q, upright_q = grasp_rot.as_quat(), upright_rot.as_quat()
        above = np.r_[centre[:2], centre[2] + self.lift]
        xy = centre[:2] if place_at is None else np.asarray(place_at, dtype=float).reshape(-1)[:2]
        if xy.shape != (2,) or not np.all(np.isfinite(xy)):
            raise ValidationError(f"stand_up: place_at must hold finite x and y, got {place_at!r}")
        down = np.r_[xy, surface + self.half_height + self.clearance]
        back = down - self.retreat * upright_rot.apply([0.0, 0.0, 1.0])
        grasp = np.r_[centre[:2], max(centre[2], surface + self.fingertip_depth + self.clearance)]
        return [
            Waypoint(np.r_[above, grasp_q], gripper_before="open"),
            Waypoint(np.r_[grasp, grasp_q], gripper="close"),
            Waypoint(np.r_[above, grasp_q]),
            Waypoint(np.r_[above, upright_q]),
            Waypoint(np.r_[xy, above[2], upright_q]),
            Waypoint(np.r_[down, upright_q], gripper="open"),
            Waypoint(np.r_[back, upright_q]),
            Waypoint(np.r_[back[:2], down[2] + self.lift, grasp_q]),
        ]
