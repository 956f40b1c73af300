"""`Skill`: a py_trees-like behaviour that drives one motion generator and the gripper.

Lifecycle: `__init__` (configuration), `setup(robot)` (once), `initialise(goal)` (each activation),
`update(obs) -> Status` (non-blocking, one sample, issues `Command`s through the robot),
`terminate(status)`. `tick(obs)` is the framework's call: it runs `update`, demotes a bad return
value to INVALID and calls `terminate` when the skill stops running.
"""

from __future__ import annotations

import enum
import logging

import numpy as np

from revertive._validation import check_scalar
from revertive.exceptions import ValidationError
from revertive.robot import Command, Observation, Robot

__all__ = ["Skill", "Status"]

logger = logging.getLogger(__name__)


class Status(enum.Enum):
    """Result of a tick, as in py_trees."""

    SUCCESS = "SUCCESS"
    FAILURE = "FAILURE"
    RUNNING = "RUNNING"
    INVALID = "INVALID"


class Skill:
    """One node's behaviour: optional gripper action, a motion to the goal, optional gripper action.

    Parameters
    ----------
    name : str
        Node name (the label of its samples).
    motion : DMPMotion or InterpolatedMotion
        Motion generator; re-configured from the pose observed at motion start to the goal given
        to `initialise`, at every activation.
    gripper_before, gripper : {"open", "close", None}
        Gripper action before and after the motion.
    gripper_time : float
        Seconds waited for the fingers after a gripper command.
    goal_tolerance : float
        After the planned motion, the skill holds the goal until the hand is this close (m) ...
    settle_time : float
        ... or this many seconds have passed;
    max_goal_error : float, optional
        then it FAILS if the hand is still farther than this (m) from the goal. None (default):
        it goes on (a contact goal, such as putting an object down, is often not reached exactly;
        anomalies are introspection's business).
    stiffness : float, optional
        Translational stiffness sent with every pose command (None: controller default).
    """

    def __init__(
        self,
        name: str,
        motion,
        *,
        gripper_before: str | None = None,
        gripper: str | None = None,
        gripper_time: float = 0.5,
        goal_tolerance: float = 0.005,
        settle_time: float = 1.0,
        max_goal_error: float | None = None,
        stiffness: float | None = None,
    ) -> None:
        self.name = name
        self.motion = motion
        self.gripper_before = gripper_before
        self.gripper = gripper
        self.gripper_time = gripper_time
        self.goal_tolerance = goal_tolerance
        self.settle_time = settle_time
        self.max_goal_error = max_goal_error
        self.stiffness = stiffness
        self.robot: Robot | None = None
        self.status = Status.INVALID
        self.feedback_message = ""
        self.goal: np.ndarray | None = None
        self._phases: list[str] = []
        self._phase_start: float | None = None

    # --- lifecycle ----------------------------------------------------------------------------
    def setup(self, robot: Robot) -> None:
        """Bind the robot the skill commands (once, before the first activation)."""
        for key in ("gripper_before", "gripper"):
            if getattr(self, key) not in (None, "open", "close"):
                raise ValidationError(
                    f"skill {self.name!r}: {key} must be 'open', 'close' or None, got {getattr(self, key)!r}"
                )
        check_scalar(self.gripper_time, "gripper_time", min_val=0.0)
        check_scalar(self.goal_tolerance, "goal_tolerance", min_val=0.0, include_min=False)
        check_scalar(self.settle_time, "settle_time", min_val=0.0)
        self.robot = robot

    def initialise(self, goal: np.ndarray) -> None:
        """Start an activation towards `goal` (7,), the pose re-read from the world by the caller."""
        if self.robot is None:
            raise ValidationError(f"skill {self.name!r}: call setup(robot) before initialise()")
        goal = np.asarray(goal, dtype=float).reshape(-1)
        if goal.shape != (7,) or not np.all(np.isfinite(goal)):
            raise ValidationError(f"skill {self.name!r}: goal must be 7 finite numbers, got {goal.tolist()}")
        self.goal = goal
        self._phases = (["gripper_before"] if self.gripper_before else []) + ["motion", "settle"]
        self._phases += ["gripper"] if self.gripper else []
        self._phase_start = None
        self.status = Status.RUNNING
        self.feedback_message = "initialised"

    def update(self, obs: Observation) -> Status:
        """Advance by one sample: issue this sample's command and report progress."""
        while self._phases:
            phase = self._phases[0]
            first = self._phase_start is None
            if first:
                self._phase_start = obs.t
            elapsed = obs.t - self._phase_start
            if phase in ("gripper_before", "gripper"):
                if first:
                    action = self.gripper_before if phase == "gripper_before" else self.gripper
                    self.robot.command(Command(gripper=action, info={"skill": self.name}))
                if elapsed < self.gripper_time:
                    self.feedback_message = f"waiting for the gripper ({phase})"
                    return Status.RUNNING
            elif phase == "motion":
                if first:
                    self.motion.configure(start=obs.pose, goal=self.goal)
                if elapsed < self.motion.duration_:
                    self._command_pose(self.motion.sample(elapsed))
                    self.feedback_message = f"moving ({elapsed:.2f}/{self.motion.duration_:.2f} s)"
                    return Status.RUNNING
            elif phase == "settle":
                self._command_pose(self.goal)
                error = float(np.linalg.norm(obs.pose[:3] - self.goal[:3]))
                if error > self.goal_tolerance and elapsed < self.settle_time:
                    self.feedback_message = f"settling ({error * 1000:.1f} mm from the goal)"
                    return Status.RUNNING
                if self.max_goal_error is not None and error > self.max_goal_error:
                    self.feedback_message = (
                        f"goal not reached: {error * 1000:.1f} mm away after {elapsed:.2f} s "
                        f"(limit {self.max_goal_error * 1000:.1f} mm)"
                    )
                    return Status.FAILURE
            self._phases.pop(0)
            self._phase_start = None
        self.feedback_message = "done"
        return Status.SUCCESS

    def terminate(self, status: Status) -> None:
        """End the activation with `status` (INVALID when interrupted by the executor)."""
        self.status = status
        self._phases = []
        self._phase_start = None

    # --- framework-owned ----------------------------------------------------------------------
    def tick(self, obs: Observation) -> Status:
        """Run `update` once; a non-`Status` result becomes INVALID (logged); stop when not running."""
        status = self.update(obs)
        if not isinstance(status, Status):
            logger.warning("skill %r update() returned %r, not a Status: INVALID", self.name, status)
            status = Status.INVALID
        self.status = status
        if status != Status.RUNNING:
            self.terminate(status)
        return status

    def _command_pose(self, pose: np.ndarray) -> None:
        self.robot.command(Command(pose=pose, stiffness=self.stiffness, info={"skill": self.name}))
