"""Skills: motion generators (DMPs, interpolation), gripper steps, and the py_trees-like `Skill`."""

from revertive.skills.library import MotionLibrary, trim_stationary
from revertive.skills.motion import (
    DMPMotion,
    InterpolatedMotion,
    minimum_jerk,
    motion_from_dict,
    quaternion_slerp,
)
from revertive.skills.skill import Skill, Status

__all__ = [
    "DMPMotion",
    "InterpolatedMotion",
    "MotionLibrary",
    "Skill",
    "Status",
    "minimum_jerk",
    "motion_from_dict",
    "quaternion_slerp",
    "trim_stationary",
]
