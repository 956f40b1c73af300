"""The executor drives the simulator over ROS: `revertive sim serve --ros` on one side, `RosRobot`
on the other, a whole disturbed episode (push, detection, revert, success) in real time."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
from _ros_helpers import Collector, revertive_command, stop, subscribed, wait_for

TASK, SEED, DISTURBED = "pick_and_place", 4, "pre_place"


@pytest.fixture(scope="module")
def learned_task():
    """Skills learned from three expert demonstrations, and a library (HMMs, F2, goal frame)
    trained on four nominal in-process executions of them."""
    sim = pytest.importorskip("revertive.sim")
    from revertive.introspection import SkillLibrary
    from revertive.skills import MotionLibrary
    from revertive.task import Executor, load_task

    demos = [sim.make(TASK, seed=s).demonstrate() for s in range(100, 103)]
    base = load_task(TASK)
    graph = base.with_motions(MotionLibrary.from_recordings(
        demos, kinds={n.name: n.motion for n in base}))
    runs = []
    for seed in range(200, 204):
        env = sim.make(TASK, seed=seed)
        ep = Executor().run(graph, env, None, None, np.random.default_rng(seed))
        assert ep.success and env.success()
        runs.append(ep.recording)
    library = SkillLibrary(model="hmm", detector="f2", frame="goal", random_state=0,
                           unknown_skill="unmonitored",
                           model_params={"n_states": 4, "n_iter": 10}).fit(runs)
    return graph, library


@pytest.mark.slow
def test_the_executor_recovers_a_pushed_episode_over_ros(test_node, learned_task, tmp_path):
    from std_msgs.msg import String

    from revertive.ros.rospy_robot import RobotTopics, RosRobot
    from revertive.task import Executor, RevertPolicy

    graph, library = learned_task
    log = open(tmp_path / "sim.log", "w")  # noqa: SIM115
    server = subprocess.Popen(
        [*revertive_command(), "sim", "serve", "--ros", TASK, "--seed", str(SEED),
         "--disturb", f"{DISTURBED}:human", "__name:=revertive_sim"],
        stdout=log, stderr=subprocess.STDOUT)
    robot = RosRobot(timeout=10.0)
    truth = Collector(test_node, RobotTopics().ground_truth, String)
    try:
        wait_for(lambda: subscribed(RobotTopics().pose_target, "/revertive_sim"), 120,
                 "the served simulator", server)
        ep = Executor().run(graph, robot, library.monitor(), RevertPolicy(),
                            np.random.default_rng(SEED))
        served_success = robot.success()
        wait_for(lambda: truth.items, 10, "the served simulator's ground truth")
    finally:
        robot.close()
        stop(server)
        log.close()
    assert ep.outcome == "success", (ep.reason, (tmp_path / "sim.log").read_text()[-2000:])
    assert served_success is True  # the simulator's own check, asked over ROS
    (push,) = truth.json()[-1]  # the push the simulator fired, in the node it was meant for
    assert push["node"] == DISTURBED and push["kind"] == "human_collision"
    pushed = [a for a in ep.anomalies if a["node"] == DISTURBED]
    assert pushed, f"no anomaly detected in {DISTURBED}: {ep.anomalies}"
    delay = pushed[0]["t"] - push["onset"]
    assert 0.0 <= delay <= 1.0, f"first {DISTURBED} anomaly {delay:.3f} s after the push"
    assert any(r["node"] == DISTURBED and r["outcome"] == "recovered" for r in ep.reverts)
