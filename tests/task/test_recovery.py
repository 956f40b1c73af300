"""Recovery motion planning (`revertive.task.recovery`) as pure functions of the task, the run's
history and the world; the executor's records and its chain check."""

from __future__ import annotations

import numpy as np
import pytest
from _task_helpers import OBJECT, fast_pick_and_place
from _task_helpers import pick_and_place_world as _frames

from revertive.exceptions import ValidationError
from revertive.task import Executor, TaskGraph, TaskNode
from revertive.task.episode import AnomalyRecord, RevertRecord
from revertive.task.recovery import History, RetracingRevert, StraightRevert, grasp_held, undo_chain
from revertive.testing import FakeRobot

HOME = np.array([0.4, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0])


def pick_and_place_world():
    return {**_frames(), "start": HOME.copy()}  # as the FakeRobot perceives it


def ran_until(task, node: str, world) -> History:
    """The history of a nominal run that reached `node`: each node before it reached its goal."""
    history = History(HOME.copy())
    for n in task:
        if n.name == node:
            break
        history.last_goal[n.name] = n.resolve_goal(world)
    return history


def holding(world, held: bool = True):
    return {**world, "gripper": np.array([0.06 if held else 0.0, 1.0])}


def test_a_straight_revert_is_one_leg_to_the_goal_before_the_target():
    task, world = fast_pick_and_place(), pick_and_place_world()
    history = ran_until(task, "place", world)
    (leg,) = StraightRevert().legs(task, history, "place", "pre_pick_again", world)
    assert leg.pose_of == "pick" and leg.label == "revert:pre_pick_again"
    assert np.allclose(leg.pose, history.last_goal["pick"])
    assert leg.gripper_before == task.gripper_at_start("pre_pick_again")
    (home,) = StraightRevert().legs(task, history, "place", "pre_pick", world)
    assert home.pose_of == "home" and np.allclose(home.pose, HOME)


def test_a_carried_object_is_retraced_and_put_down_where_it_was_grasped():
    task, world = fast_pick_and_place(), holding(pick_and_place_world())
    history = ran_until(task, "place", world)
    assert grasp_held(task, "place", world) == ("pick", "carries")
    assert undo_chain(task, "place", "pre_pick") == ["place", "pre_place", "pre_pick_again", "pick", "pre_pick"]
    legs = RetracingRevert().legs(task, history, "place", "pre_pick", world)
    assert [leg.pose_of for leg in legs] == ["pre_place", "pre_pick_again", "pick", "pre_pick", "home"]
    assert [leg.label for leg in legs] == ["revert:pre_pick/retrace"] * 4 + ["revert:pre_pick"]
    # released at the goal of the grasp (where the object was picked up), then re-read from the world
    assert [leg.gripper for leg in legs] == [None, None, "open", None, None]
    assert [leg.reperceive for leg in legs] == [False, False, False, True, False]
    # nothing held (the object fell out): one straight leg, the gripper opened first
    dropped = holding(pick_and_place_world(), held=False)
    (leg,) = RetracingRevert().legs(task, history, "place", "pre_pick", dropped)
    assert leg.pose_of == "home" and leg.gripper_before == "open"


def test_a_part_displaced_beyond_tolerance_is_gripped_again_before_it_is_restored():
    from dataclasses import replace

    base = fast_pick_and_place()
    task = TaskGraph(base.name, [replace(n, extra={("restores" if k == "carries" else k): v
                                                   for k, v in n.extra.items()}) for n in base], base.start)
    world = pick_and_place_world()
    history = ran_until(task, "place", world)
    moved = holding({**world, "object": OBJECT + [0.05, 0.0, 0.0, 0, 0, 0, 0]}, held=False)
    planner = RetracingRevert(restore_tolerance=0.02)
    assert planner.displaced_restore(task, history, "place", "pre_pick", moved) == "pick"
    legs = planner.legs(task, history, "place", "pre_pick", moved)
    # approach, grasp, back to the grasp pose (release), pre_pick's start, home
    assert [leg.pose_of for leg in legs] == ["pre_pick", "pick", "pick", "pre_pick", "home"]
    assert [(leg.gripper_before, leg.gripper) for leg in legs[:2]] == [("open", None), (None, "close")]
    assert legs[2].gripper == "open"  # let go where it was first grasped
    assert RetracingRevert(restore_tolerance=1.0).displaced_restore(task, history, "place", "pre_pick", moved) is None


def test_records_serialise_to_the_episode_json_layout():
    a = AnomalyRecord(1.0, "pick", "pick", "threshold", False, 5.0, 1.0, -3.0)
    assert list(a.to_dict()) == ["t", "node", "skill", "metric", "threshold", "log_lik", "reason", "during_revert"]
    f = AnomalyRecord(1.0, "pick", "pick", "skill_failed", True, message="stuck")
    assert list(f.to_dict())[-2:] == ["message", "during_revert"] and f.to_dict()["metric"] is None
    r = RevertRecord(1.0, "pick", "pick", "pre_pick", ["pick", "pre_pick"], HOME, "home", 1, None, 2.0, "pre_pick", 0)
    keys = ["t", "node", "skill", "target", "chart_path", "revert_pose", "pose_of", "legs", "put_back_at",
            "t_revert", "outcome", "t_recovered", "policy_target", "escalated"]
    assert list(r.to_dict()) == keys
    r.extended_from, r.t_interrupted = "pre_place", 3.0
    assert list(r.to_dict()) == [*keys, "extended_from", "t_interrupted"]


def test_the_executor_runs_chains_only():
    fork = TaskGraph("fork", [TaskNode("a", lambda w: HOME, next=("b", "c"), motion="interpolated"),
                              TaskNode("b", lambda w: HOME, motion="interpolated"),
                              TaskNode("c", lambda w: HOME, motion="interpolated")])
    with pytest.raises(ValidationError, match=r"node\(s\) \['a'\] have several successors; the executor runs"):
        Executor().run(fork, FakeRobot(), None, None, 0)
    fast_pick_and_place().check_chain("the executor")  # a chain passes
