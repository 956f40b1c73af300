"""A live ROS 1 core for the session (rosmaster on a free loopback port), a rospy node in the test
process, the Baxter bags and a library trained on them.

The tests skip when rospy cannot be imported (Debian's python3-rospy missing) or rosmaster is not
on PATH, and fail instead under CI (`helpers.system`: .ci/run installs ROS 1, so they must run
there); any other missing piece (rosbag, ...) is a failure, so they really run wherever ROS is.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
from pathlib import Path

import pytest

from helpers.system import missing

REPO_ROOT = Path(__file__).resolve().parents[2]


def _shared_dir() -> Path:
    env = os.environ.get("REVERTIVE_SHARED")
    return Path(env) if env else (REPO_ROOT / ".." / "shared").resolve()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session")
def rospy_module():
    from revertive.ros.rospy_env import RosUnavailableError, import_rospy

    try:
        return import_rospy()
    except RosUnavailableError as exc:
        missing("ROS 1", str(exc))


@pytest.fixture(scope="session")
def ros_master(rospy_module, tmp_path_factory):
    """rosmaster --core on a free loopback port; the environment points every node at it."""
    if shutil.which("rosmaster") is None:
        missing("rosmaster", "rospy imports but rosmaster is not on PATH (Debian's "
                "python3-rosmaster)")
    port = _free_port()
    home = tmp_path_factory.mktemp("ros_home")
    os.environ.update(ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_IP="127.0.0.1",
                      ROS_HOME=str(home), ROS_LOG_DIR=str(home / "log"))
    os.environ.pop("ROS_HOSTNAME", None)
    proc = subprocess.Popen(["rosmaster", "--core", "-p", str(port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    import rosgraph

    deadline = time.monotonic() + 20
    while not rosgraph.is_master_online():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise RuntimeError(f"rosmaster did not come up on port {port}")
        time.sleep(0.1)
    yield os.environ["ROS_MASTER_URI"]
    proc.terminate()
    proc.wait(10)


@pytest.fixture(scope="session")
def test_node(ros_master, rospy_module):
    """This process as the rospy node `revertive_tests` (rospy allows one per process)."""
    rospy_module.init_node("revertive_tests", disable_signals=True, anonymous=True)
    return rospy_module


@pytest.fixture(scope="session")
def baxter_dir() -> Path:
    folder = _shared_dir() / "data" / "baxter_pick_and_place"
    if len(sorted(folder.glob("*.bag"))) < 3:
        pytest.skip(f"the Baxter bags are not at {folder} (set REVERTIVE_SHARED)")
    return folder


@pytest.fixture(scope="session")
def baxter_library(baxter_dir, tmp_path_factory):
    """(library, folder): small HMMs with F2 thresholds, trained on all three bags (calibration
    needs three executions per skill; the tests compare the node with the offline monitor of the
    same library, and inject their anomalies)."""
    from revertive.introspection import SkillLibrary
    from revertive.io.rosbag import read_bag

    recs = [read_bag(baxter_dir / f"{s}.bag", "baxter_tag_multimodal")[0] for s in ("S04", "S05", "S06")]
    library = SkillLibrary(model="hmm", detector="f2", random_state=0,
                           model_params={"n_states": 3, "n_iter": 10}).fit(recs)
    folder = tmp_path_factory.mktemp("baxter") / "library"
    library.save(folder)
    return library, folder
