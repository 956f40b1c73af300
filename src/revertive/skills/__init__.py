"""Skills: motion generators (DMPs, interpolation, `StandUp`), gripper steps, the py_trees-like `Skill`."""

from revertive.skills.library import MotionLibrary, trim_stationary
from revertive.skills.motion import (
    DMPMotion,
    InterpolatedMotion,
    minimum_jerk,
    motion_from_dict,
    quaternion_slerp,
)
from revertive.skills.skill import Skill, Status
from revertive.skills.standup import StandUp, Waypoint

__all__ = [
    "DMPMotion",
    "InterpolatedMotion",
    "MotionLibrary",
    "Skill",
    "StandUp",
    "Status",
    "Waypoint",
    "minimum_jerk",
    "motion_from_dict",
    "quaternion_slerp",
    "trim_stationary",
]
