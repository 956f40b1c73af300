"""The executor drives the simulator over ROS: `revertive sim serve --ros` on one side,
`revertive ros robot` (the executor on `RosRobot`) on the other, a whole disturbed episode
(push, detection, revert, success) in real time."""

from __future__ import annotations

import subprocess

import pytest

from helpers.learned import TASK, learn_task
from helpers.ros import Collector, revertive_command, stop, subscribed, wait_for

pytestmark = pytest.mark.sim

SEED, DISTURBED = 4, "pre_place"


@pytest.fixture(scope="module")
def learned_task(tmp_path_factory):
    return learn_task(tmp_path_factory.mktemp("learned"))


@pytest.mark.slow
def test_revertive_ros_robot_recovers_a_pushed_episode_on_the_served_simulator(
        test_node, learned_task, tmp_path):
    """`revertive sim serve --ros` with a push in pre_place; `revertive ros robot` runs the
    episode over ROS: the push is detected, reverted and the task succeeds. Lock-step: on the
    wall clock, a machine short of CPU delays the executor's commands and the skills' signals
    leave what the library was trained on (seen here: repeated false alarms in pre_pick at a
    load average of 19 on 2 cores)."""
    import json

    from std_msgs.msg import Bool, String

    from revertive.ros.rospy_robot import RobotTopics

    folder = learned_task
    topics = RobotTopics()
    truth = Collector(test_node, topics.ground_truth, String)
    served_success = Collector(test_node, topics.success, Bool)
    log = open(tmp_path / "sim.log", "w")  # noqa: SIM115
    server = subprocess.Popen(
        [*revertive_command(), "sim", "serve", "--ros", TASK, "--seed", str(SEED),
         "--disturb", f"{DISTURBED}:human", "--lockstep", "__name:=revertive_sim"],
        stdout=log, stderr=subprocess.STDOUT)
    try:
        wait_for(lambda: subscribed(topics.pose_target, "/revertive_sim"), 120,
                 "the served simulator", server)
        done = subprocess.run(
            [*revertive_command(), "ros", "robot", TASK, "--library", str(folder / "library"),
             "--motions", str(folder / "motions.json"), "--seed", str(SEED), "--lockstep",
             "--json"],
            capture_output=True, text=True, timeout=240)
        assert done.returncode == 0, done.stderr[-2000:]
        ep = json.loads(done.stdout)
        assert ep["outcome"] == "success", (ep["reason"], ep["anomalies"])
        wait_for(lambda: truth.items and served_success.items, 10, "the simulator's answers")
    finally:
        stop(server)
        log.close()
    assert served_success.items[-1].data is True  # the simulator's own check, asked over ROS
    (push,) = json.loads(truth.items[-1].data)  # the push the simulator fired
    assert push["node"] == DISTURBED and push["kind"] == "human_collision"
    pushed = [a for a in ep["anomalies"] if a["node"] == DISTURBED]
    assert pushed, f"no anomaly detected in {DISTURBED}: {ep['anomalies']}"
    delay = pushed[0]["t"] - push["onset"]
    assert 0.0 <= delay <= 1.0, f"first {DISTURBED} anomaly {delay:.3f} s after the push"
    assert any(r["node"] == DISTURBED and r["outcome"] == "recovered" for r in ep["reverts"])
