"""Regimes: the hard regime's schedules and settings; the paper regime adds nothing."""

import numpy as np
import pytest

from revertive.exceptions import ValidationError
from revertive.experiments.regimes import GRIP_NODES, hard_schedule, trial_settings
from revertive.taskspec import load_task_spec


def _durations(task):
    return {name: node.duration for name, node in load_task_spec(task).nodes.items()}


def test_the_paper_regime_and_ft_add_no_simulator_options():
    regime, options = trial_settings({})
    assert regime.name == "paper" and not regime.uses_hard_schedule and options == {}
    regime, options = trial_settings({"regime": "hard", "wrench": "joint_torque"})
    assert regime.uses_hard_schedule and options["wrench_source"] == "joint_torque"
    assert {"physics", "reflex", "drift"} <= set(options)
    with pytest.raises(ValidationError, match="unknown regime 'easy'.*'paper', 'hard'"):
        trial_settings({"regime": "easy"})
    with pytest.raises(ValidationError, match="unknown wrench source 'wrist'.*'ft', 'joint_torque'"):
        trial_settings({"wrench": "wrist"})


@pytest.mark.parametrize("task", ["pick_and_place", "drawer"])
def test_hard_schedules_aim_at_the_grip_and_follow_the_seed(task):
    durations = _durations(task)
    a = hard_schedule(task, "one_per_node", "human", 0, 5, durations, np.random.default_rng(9))
    b = hard_schedule(task, "one_per_node", "human", 0, 5, durations, np.random.default_rng(9))
    assert a == b
    assert len(a) == len(durations) + 2
    assert a[1].follows is not None and a[-1].node == f"revert:{next(iter(durations))}"
    knocks = [d for d in a if d.node in GRIP_NODES[task]]
    assert len(knocks) == len(GRIP_NODES[task])
    assert all(d.link == ("object" if task == "pick_and_place" else "hand") for d in knocks)
    many = hard_schedule(task, "many_per_node", "tool", 1, 4, durations, np.random.default_rng(9))
    assert [d.node for d in many[2:-1]] == [GRIP_NODES[task][1 % len(GRIP_NODES[task])]] * 3
    assert hard_schedule(task, "nominal", "human", 0, 5, durations, np.random.default_rng(9)) == []


def test_training_is_recorded_with_the_trials_physics_and_wrench_but_no_reflex():
    from revertive.experiments.pipeline import training_env_options

    assert training_env_options() == {}
    assert training_env_options("paper", "joint_torque") == {"wrench_source": "joint_torque"}
    hard = training_env_options("hard", "ft")
    assert {"physics", "drift"} <= set(hard) and "reflex" not in hard
    with pytest.raises(ValidationError, match="unknown regime 'easy'"):
        training_env_options("easy")


@pytest.mark.parametrize("task", ["pick_and_place", "drawer"])
def test_hard_training_runs_meet_the_hard_regimes_knocks(task):
    from revertive.experiments.pipeline import _training_disturbances

    durations = _durations(task)
    paper = _training_disturbances(task, "disturbed", "paper", 0, durations, np.random.default_rng(1))
    assert [d.node for d in paper] == list(durations) and all(d.link is None for d in paper)
    hard = _training_disturbances(task, "struck", "hard", 2, durations, np.random.default_rng(1))
    assert hard == hard_schedule(task, "one_per_node", "tool", 1, 1, durations,
                                 np.random.default_rng(1))
    assert {d.node for d in hard} >= set(GRIP_NODES[task])
    # odd runs: three knocks on one grip node (round-robin), as the many-per-node trials have
    repeated = _training_disturbances(task, "disturbed", "hard", 3, durations, np.random.default_rng(1))
    grip = GRIP_NODES[task][1 % len(GRIP_NODES[task])]
    assert [d.node for d in repeated].count(grip) == 4  # and the follow-up push after the first


def test_the_hard_regime_raises_the_reflex_for_contact_and_minds_the_fingertips_in_stand_ups():
    from revertive.experiments.regimes import FINGERTIP_DEPTH, get_regime
    from revertive.task import load_task

    _, options = trial_settings({"regime": "hard"})
    reflex = options["reflex"]
    assert reflex.thresholds() == (45.0, 12.0) and reflex.thresholds(contact=True) == (90.0, 24.0)
    task = load_task("pick_and_place")
    hard = get_regime("hard").adapt_task(task)
    for name in ("pre_pick", "pick"):
        assert task[name].requires.stand_up.fingertip_depth == 0.0  # the task file's plan
        assert hard[name].requires.stand_up.fingertip_depth == FINGERTIP_DEPTH
        assert hard[name].requires.within == task[name].requires.within
    assert [n.name for n in hard] == [n.name for n in task] and hard.start == task.start
    assert get_regime("paper").adapt_task(task) is task  # the paper regime: the plan as it was
