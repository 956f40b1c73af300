"""Skill lifecycle on the FakeRobot, and MotionLibrary learning from recordings."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from revertive.exceptions import FileFormatError, ValidationError
from revertive.recording import Recording
from revertive.robot import N_CHANNELS
from revertive.skills import (
    DMPMotion,
    InterpolatedMotion,
    MotionLibrary,
    Skill,
    Status,
    trim_stationary,
)
from revertive.testing import FakeRobot, WrenchBurst

HOME = np.array([0.4, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0])


def run_skill(skill: Skill, robot: FakeRobot, goal: np.ndarray, max_steps: int = 2000):
    skill.setup(robot)
    skill.initialise(goal)
    statuses = []
    for _ in range(max_steps):
        status = skill.tick(robot.observe())
        statuses.append(status)
        if status != Status.RUNNING:
            break
    return statuses


def test_skill_runs_gripper_motion_gripper_in_order_and_reaches_the_goal():
    robot = FakeRobot({"object": np.r_[0.5, 0.1, 0.1, 0, 0, 0, 1.0]})
    goal = np.r_[0.5, 0.1, 0.1, HOME[3:]]
    skill = Skill("pick", InterpolatedMotion(1.0), gripper_before="open", gripper="close", gripper_time=0.2)
    statuses = run_skill(skill, robot, goal)
    assert statuses[-1] == Status.SUCCESS and skill.status == Status.SUCCESS
    kinds = [("gripper", c.gripper) if c.gripper else "pose" for c in robot.commands]
    assert kinds[0] == ("gripper", "open") and kinds[-1] == ("gripper", "close")
    assert all(k == "pose" for k in kinds[1:-1])
    assert np.linalg.norm(robot.pose[:3] - goal[:3]) < 0.005
    assert robot.holding  # closing at the object grasped it
    # about 0.2 s gripper + 1 s motion + settling + 0.2 s gripper at 100 Hz
    assert 140 <= len(statuses) <= 200


def test_skill_reconfigures_from_the_current_pose_each_activation():
    robot = FakeRobot()
    skill = Skill("move", InterpolatedMotion(0.5))
    g1 = np.r_[0.5, 0.0, 0.4, HOME[3:]]
    g2 = np.r_[0.3, 0.2, 0.3, HOME[3:]]
    run_skill(skill, robot, g1)
    first_plan_start = skill.motion.open_loop()[1][0]
    run_skill(skill, robot, g2)
    second_plan_start = skill.motion.open_loop()[1][0]
    assert np.allclose(first_plan_start[:3], HOME[:3], atol=1e-9)
    assert np.linalg.norm(second_plan_start[:3] - g1[:3]) < 0.005
    assert np.linalg.norm(robot.pose[:3] - g2[:3]) < 0.005


def test_skill_fails_when_it_cannot_reach_the_goal():
    robot = FakeRobot(bursts=[WrenchBurst(node=None, after=0.1, duration=2.0, push=(0.0, 0.0, 4.0))])
    skill = Skill("move", InterpolatedMotion(0.3), settle_time=0.2, max_goal_error=0.02)
    statuses = run_skill(skill, robot, np.r_[0.5, 0.0, 0.4, HOME[3:]])
    assert statuses[-1] == Status.FAILURE
    assert "goal not reached" in skill.feedback_message


def test_bad_update_result_is_demoted_to_invalid(caplog):
    class Broken(Skill):
        def update(self, obs):
            return "yes"

    robot = FakeRobot()
    skill = Broken("broken", InterpolatedMotion(0.3))
    with caplog.at_level(logging.WARNING):
        statuses = run_skill(skill, robot, HOME)
    assert statuses == [Status.INVALID]
    assert "not a Status" in caplog.text


def test_skill_input_errors():
    with pytest.raises(ValidationError, match="call setup"):
        Skill("s", InterpolatedMotion()).initialise(HOME)
    s = Skill("s", InterpolatedMotion(), gripper="squeeze")
    with pytest.raises(ValidationError, match="gripper must be 'open', 'close' or None"):
        s.setup(FakeRobot())
    s = Skill("s", InterpolatedMotion())
    s.setup(FakeRobot())
    with pytest.raises(ValidationError, match="goal must be 7 finite numbers"):
        s.initialise(np.r_[0.0, np.nan, 0, 0, 0, 0, 1])


def test_dmp_skill_on_the_fake_robot_reaches_a_new_goal():
    T = np.linspace(0, 1.5, 301)
    s = T / 1.5
    Y = np.tile(HOME, (len(T), 1))
    Y[:, 0] += 0.2 * s
    Y[:, 2] += 0.05 * np.sin(np.pi * s)
    robot = FakeRobot()
    goal = np.r_[0.55, 0.1, 0.45, HOME[3:]]
    statuses = run_skill(Skill("reach", DMPMotion().imitate(T, Y)), robot, goal)
    assert statuses[-1] == Status.SUCCESS
    assert np.linalg.norm(robot.pose[:3] - goal[:3]) < 0.005


def synthetic_recording(offset: float) -> Recording:
    """Two labelled segments with still parts (gripper waits) at their ends."""
    rows, labels = [], []
    for name, (a, b) in (("lift", (0.0, 0.1)), ("slide", (0.0, 0.2))):
        still = 20
        s = np.r_[np.zeros(still), np.linspace(0, 1, 100), np.ones(still)]
        for v in s:
            x = np.zeros(N_CHANNELS)
            x[:3] = [0.4 + offset, 0.0, 0.3]
            x[2 if name == "lift" else 0] += a + (b - a) * v
            x[6] = 1.0
            rows.append(x)
            labels.append(name)
    t = np.arange(len(rows)) * 0.01
    return Recording(t, np.array(rows), np.array(labels))


def test_trim_stationary_drops_still_ends():
    rec = synthetic_recording(0.0)
    name, a, b = rec.segments()[0]
    t, Y = trim_stationary(rec.t[a:b], rec.X[a:b, :7])
    assert 100 <= len(t) <= 104


def test_motion_library_from_recordings_and_json_round_trip(tmp_path):
    recs = [synthetic_recording(0.0), synthetic_recording(0.01)]
    lib = MotionLibrary.from_recordings(recs, kinds={"lift": "dmp", "slide": "interpolated"})
    assert set(lib) == {"lift", "slide"}
    assert isinstance(lib["lift"], DMPMotion) and lib["lift"].n_demonstrations_ == 2
    assert isinstance(lib["slide"], InterpolatedMotion) and 0.95 < lib["slide"].duration < 1.1
    path = lib.save(tmp_path / "motions.json")
    back = MotionLibrary.load(path)
    start, goal = np.r_[0.5, 0, 0.3, 0, 0, 0, 1.0], np.r_[0.5, 0.05, 0.45, 0, 0, 0, 1.0]
    _, a = lib["lift"].configure(start, goal).open_loop()
    _, b = back["lift"].configure(start, goal).open_loop()
    assert np.allclose(a, b)
    with pytest.raises(ValidationError, match=r"no demonstration samples for node\(s\) \['grasp'\]"):
        MotionLibrary.from_recordings(recs, kinds={"lift": "dmp", "grasp": "dmp"})
    with pytest.raises(KeyError, match="no motion for node 'nope'"):
        lib["nope"]
    (tmp_path / "bad.json").write_text('{"format": "something else"}')
    with pytest.raises(FileFormatError, match="bad.json: not a revertive motion library"):
        MotionLibrary.load(tmp_path / "bad.json")
