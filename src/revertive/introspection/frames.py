"""Coordinates of the position channels (x, y, z) a skill's model sees.

- "world": as recorded.
- "goal": relative to the goal the skill was started with (`revertive.robot.to_goal_frame`).
- "path": along the straight line from where the execution started (its first sample) to its
  goal. Channel x is the *progress*: the displacement from the start projected on the start->goal
  direction, over the start->goal distance (0 at the start, 1 at the goal, dimensionless);
  y and z are the offsets (m) across that line, y horizontal and z in the vertical plane through
  the line. The orientation (qx, qy, qz, qw) is the rotation from the orientation the straight
  motion has at that progress (the slerp from the start's orientation to the goal's, progress
  clipped to [0, 1]) to the measured one, with qw >= 0: identity along the planned motion. A
  point-to-point motion towards its goal then looks alike from every start. That is the frame
  for revert motions, which start wherever a collision left the arm, often turned
  (docs/introspection.md, "Revert motions"). The wrench channels are left as they are, so a
  second collision during a revert is judged on the raw wrench.

Paths shorter than `MIN_PATH_LENGTH` are normalised by that length instead (the progress of a
revert that starts at its goal stays near 0 instead of amplifying sensor noise).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from revertive.exceptions import ValidationError
from revertive.robot import goal_position, quaternion_slerp, to_goal_frame

__all__ = ["FRAMES", "MIN_PATH_LENGTH", "PathFrame", "frame_needs_goal", "to_frame"]

#: The frames a library's skills can be modelled in (see the module docstring).
FRAMES = ("world", "goal", "path")
#: Shortest start->goal distance (m) the progress is normalised by.
MIN_PATH_LENGTH = 0.02
_UP = np.array([0.0, 0.0, 1.0])
_X = np.array([1.0, 0.0, 0.0])


def frame_needs_goal(frame: str) -> bool:
    """Whether samples in `frame` are computed from the skill's goal."""
    return frame in ("goal", "path")


class PathFrame:
    """The "path" frame of one execution: from `start` to `goal` (poses (7,), or positions (3,):
    then the orientation channels are left as they are).

    Attributes: `origin` (3,), the start; `axes` (3, 3), rows along the path, across it
    horizontally and across it vertically (orthonormal); `length`, the normaliser of the progress
    (the start->goal distance, at least `MIN_PATH_LENGTH`); `orientations`, the start's and the
    goal's quaternions (2, 4), or None.
    """

    def __init__(self, start: npt.ArrayLike, goal: npt.ArrayLike) -> None:
        start = np.asarray(start, dtype=float).reshape(-1)
        self.origin = start[:3].copy()
        if self.origin.shape != (3,) or not np.all(np.isfinite(self.origin)):
            raise ValidationError(f"path frame: start must be a finite position, got "
                                  f"{start.tolist()}")
        goal_pose = np.asarray(goal, dtype=float).reshape(-1)
        self.orientations = None
        if len(start) >= 7 and len(goal_pose) >= 7:
            quats = np.stack([start[3:7], goal_pose[3:7]])
            norms = np.linalg.norm(quats, axis=1)
            if not np.all(np.isfinite(quats)) or np.any(norms < 1e-6):
                raise ValidationError(f"path frame: start and goal orientations must be finite "
                                      f"quaternions, got {quats.tolist()}")
            self.orientations = quats / norms[:, None]
        d = goal_position(goal) - self.origin
        distance = float(np.linalg.norm(d))
        along = d / distance if distance > 1e-9 else _X
        across = np.cross(_UP, along)
        if np.linalg.norm(across) < 1e-6:  # a vertical path: "across" is the world x axis
            across = np.cross(along, np.cross(_X, along))
        across /= np.linalg.norm(across)
        self.axes = np.stack([along, across, np.cross(along, across)])
        self.length = max(distance, MIN_PATH_LENGTH)

    def apply(self, X: npt.ArrayLike) -> np.ndarray:
        """A copy of samples `X` (n, 13) or (13,) with x, y, z in this frame."""
        out = np.array(X, dtype=float, copy=True)
        local = (out[..., :3] - self.origin) @ self.axes.T
        local[..., 0] /= self.length
        if self.orientations is not None:
            planned = quaternion_slerp(*self.orientations, np.clip(local[..., 0], 0.0, 1.0))
            rel = (Rotation.from_quat(planned).inv()
                   * Rotation.from_quat(out[..., 3:7])).as_quat()
            out[..., 3:7] = np.where(rel[..., 3:] < 0, -rel, rel)
        out[..., :3] = local
        return out


def to_frame(X: npt.ArrayLike, frame: str, goal: npt.ArrayLike | None) -> np.ndarray:
    """Samples `X` (n, 13) of one whole execution in `frame` (the path starts at `X[0]`)."""
    if frame == "world":
        return np.asarray(X, dtype=float)
    if goal is None:
        raise ValidationError(f"frame {frame!r} needs the goal the skill was started with")
    if frame == "goal":
        return to_goal_frame(X, goal)
    if frame == "path":
        X = np.asarray(X, dtype=float)
        return PathFrame(X[0, :7], goal).apply(X)
    raise ValidationError(f"frame must be one of {FRAMES}, got {frame!r}")
