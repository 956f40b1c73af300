"""Optional dependency groups (pyproject extras): a clear error naming the extra to install."""

from __future__ import annotations

import importlib.util

from revertive.exceptions import RevertiveError

#: The simulator stack: `pip install 'revertive[sim]'` (the `dev` extra includes it).
SIM_MODULES = {"mujoco": "mujoco", "gymnasium_robotics": "gymnasium-robotics",
               "movement_primitives": "movement_primitives"}


#: The live Foxglove view: `pip install 'revertive[live]'` (the `dev` extra includes it).
LIVE_MODULES = {"foxglove": "foxglove-sdk"}


class MissingExtraError(RevertiveError, ImportError):
    """A feature needs packages of an extra that is not installed."""


def require(extra: str, modules: dict[str, str], feature: str) -> None:
    """Raise `MissingExtraError` naming `extra` unless every module of `modules` (import name ->
    package name) can be imported."""
    missing = [pkg for mod, pkg in modules.items() if importlib.util.find_spec(mod) is None]
    if missing:
        raise MissingExtraError(
            f"{feature} needs {', '.join(missing)}, not installed: pip install "
            f"'revertive[{extra}]' (import, train, evaluate and monitor work without it)"
        )


def require_sim(feature: str = "the simulator (revertive.sim)") -> None:
    require("sim", SIM_MODULES, feature)
