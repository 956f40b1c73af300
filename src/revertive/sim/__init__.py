"""revertive.sim: a MuJoCo Panda testbed with compliant control, wrist F/T sensing, two task
scenes (pick-and-place, drawer), a scripted expert and human / tool collision injectors.

    >>> from revertive.sim import make, HumanCollision
    >>> env = make("pick_and_place", seed=0)
    >>> rec = env.demonstrate([HumanCollision(node="pre_place", at=1.0, force=80.0)])
    >>> env.success(), env.disturbance_log()[0]["magnitude"]

This is the only subpackage (with `experiments`) that imports mujoco; it needs the `sim` extra
(`pip install 'revertive[sim]'`), and says so when it is missing.
"""

from revertive._extras import require_sim

require_sim()

from revertive.sim.disturbances import HumanCollision, ToolCollision, random_disturbances  # noqa: E402
from revertive.sim.env import SimEnv, SimRobot, make  # noqa: E402
from revertive.sim.scenes import SCENES  # noqa: E402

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
