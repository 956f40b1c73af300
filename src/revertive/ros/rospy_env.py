"""Reaching Debian's rospy from the venv: rospy is pure Python and lives in the system's
dist-packages, which a venv does not see; `import_rospy` adds that folder to the end of
`sys.path` (venv packages keep precedence) only when rospy is not importable already."""

from __future__ import annotations

import importlib
import sys
from types import ModuleType

from revertive.exceptions import RevertiveError

#: Where Debian installs python3-rospy and the message packages.
DEBIAN_DIST_PACKAGES = "/usr/lib/python3/dist-packages"
#: The Debian (bookworm) packages the ROS front end needs.
DEBIAN_PACKAGES = (
    "ros-core", "python3-rospy", "python3-rosmaster", "python3-rosbag", "python3-std-msgs",
    "python3-geometry-msgs", "python3-diagnostic-msgs", "python3-tf2-ros",
)


class RosUnavailableError(RevertiveError, ImportError):
    """rospy (ROS 1) cannot be imported."""


def import_rospy() -> ModuleType:
    """`rospy`, from the environment or Debian's dist-packages; a clear error when neither has it."""
    try:
        return importlib.import_module("rospy")
    except ImportError:
        pass
    if DEBIAN_DIST_PACKAGES not in sys.path:
        sys.path.append(DEBIAN_DIST_PACKAGES)
    try:
        return importlib.import_module("rospy")
    except ImportError as exc:
        raise RosUnavailableError(
            f"rospy (ROS 1) is not importable ({exc}); install Debian's packages: "
            f"apt-get install {' '.join(DEBIAN_PACKAGES)} (the `ros` extra of revertive "
            "documents this; they are not on PyPI)"
        ) from None
