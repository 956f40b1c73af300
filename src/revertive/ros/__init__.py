"""revertive on a ROS graph: the monitor node and (later) a robot over topics.

Layer: next to `io/` (it imports `io/` for the import's mapping and assembly rules, and
`introspection/` for the monitor and alarms); only `cli/` imports it. The cores (`assembly`,
`monitor`) import no ROS package, so a ROS 2 front end is one more thin file; `rospy_node` is
the ROS 1 front end and the only module that imports rospy (through `rospy_env.import_rospy`).
"""

from pathlib import Path


def launch_path() -> Path:
    """The folder to put on ROS_PACKAGE_PATH for `roslaunch revertive_ros monitor.launch`."""
    return Path(__file__).resolve().parent / "launch"
