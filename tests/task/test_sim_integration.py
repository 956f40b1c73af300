"""The executor on the MuJoCo simulator, from skills learned from the scripted expert's demos.

Skipped when the simulator cannot be imported. The fast tier runs a few seeds; the slow tier
checks the issue's target: >= 98 % nominal success over 50 seeds per task.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
from _task_helpers import ScriptedMonitor

from revertive.skills import MotionLibrary
from revertive.task import Executor, TaskGraph, load_task

sim = pytest.importorskip("revertive.sim")


@lru_cache(maxsize=2)
def learned(task: str, n_demos: int = 3) -> TaskGraph:
    demos = []
    for seed in range(100, 100 + n_demos):
        env = sim.make(task, seed=seed)
        rec = env.demonstrate()
        assert env.success(), f"the expert failed its demonstration (seed {seed})"
        demos.append(rec)
    base = load_task(task)
    return base.with_motions(MotionLibrary.from_recordings(demos, kinds={n.name: n.motion for n in base}))


def run_nominal(task: str, seed: int):
    env = sim.make(task, seed=seed)
    ep = Executor().run(learned(task), env, None, None, np.random.default_rng(seed))
    return ep, env


@pytest.mark.parametrize("task", ["pick_and_place", "drawer"])
def test_learned_skills_complete_the_task_in_the_simulator(task):
    ep, env = run_nominal(task, seed=7)
    assert ep.outcome == "success", (ep.reason, env.outcome())
    assert env.success()
    assert ep.nodes_completed() == [n.name for n in load_task(task)]


def test_reverts_in_every_drawer_node_recover_in_the_simulator():
    task = learned("drawer")
    nodes = [n.name for n in task]
    env = sim.make("drawer", seed=3)
    ep = Executor().run(task, env, ScriptedMonitor([(n, 0.5) for n in nodes]), None, np.random.default_rng(3))
    assert ep.success and env.success(), (ep.reason, env.outcome())
    assert [r["node"] for r in ep.reverts] == nodes
    assert all(r["target"] == "pre_grip" and r["outcome"] == "recovered" for r in ep.reverts)
    # reverts holding the handle push the drawer back shut before letting go (`restores`) ...
    assert [r["put_back_at"] for r in ep.reverts] == [None, None, "grip", "grip", None]
    # ... so pre_grip always re-runs towards the handle of a shut drawer
    starts = [e["goal"][:3] for e in ep.events if e["type"] == "node_start" and e["node"] == "pre_grip"]
    assert len(starts) == 1 + len(nodes)
    assert np.abs(np.asarray(starts) - starts[0]).max() < 0.01


def test_object_in_hand_reverts_to_pre_place_in_the_simulator():
    env = sim.make("pick_and_place", seed=2)
    ep = Executor().run(learned("pick_and_place"), env, ScriptedMonitor([("place", 0.5)]), None,
                        np.random.default_rng(2))
    assert ep.reverts[0]["node"] == "place" and ep.reverts[0]["target"] == "pre_place"
    assert ep.success and env.success(), (ep.reason, env.outcome())


@pytest.mark.slow
@pytest.mark.parametrize("task", ["pick_and_place", "drawer"])
def test_nominal_success_rate_over_50_seeds(task):
    outcomes = [run_nominal(task, seed)[1].success() for seed in range(50)]
    assert np.mean(outcomes) >= 0.98, f"{task}: {sum(outcomes)}/50 succeeded"
