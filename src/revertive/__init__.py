"""revertive: robot introspection and state-dependent revertive recovery."""

from revertive.exceptions import NotFittedError, RevertiveError, ValidationError
from revertive.robot import CHANNELS, N_CHANNELS, Command, Observation, Robot

__version__ = "0.1.0"

__all__ = [
    "CHANNELS",
    "N_CHANNELS",
    "Command",
    "NotFittedError",
    "Observation",
    "RevertiveError",
    "Robot",
    "ValidationError",
    "__version__",
]
