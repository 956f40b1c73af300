"""revertive.sim: a MuJoCo Panda testbed with compliant control, wrist F/T sensing, two task
scenes (pick-and-place, drawer), a scripted expert and human / tool collision injectors.

    >>> from revertive.sim import make, HumanCollision
    >>> env = make("pick_and_place", seed=0)
    >>> rec = env.demonstrate([HumanCollision(node="pre_place", at=1.0, force=80.0)])
    >>> env.success(), env.disturbance_log()[0]["magnitude"]

This is the only subpackage (with `experiments`) that imports mujoco.
"""

from revertive.sim.disturbances import HumanCollision, ToolCollision, random_disturbances
from revertive.sim.env import SimEnv, SimRobot, make
from revertive.sim.scenes import SCENES

TASKS = tuple(SCENES)

__all__ = [
    "TASKS",
    "HumanCollision",
    "SimEnv",
    "SimRobot",
    "ToolCollision",
    "make",
    "random_disturbances",
]
