"""The executor on the MuJoCo simulator, from skills learned from the scripted expert's demos.

The dev extra installs the simulator, so nothing here skips. The fast tier runs a few seeds; the slow tier
checks the issue's target: >= 98 % nominal success over 50 seeds per task.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest

import revertive.sim as sim  # the dev extra installs the simulator: no skip
from helpers.task import ScriptedMonitor
from revertive.skills import MotionLibrary
from revertive.task import Executor, TaskGraph, load_task
from revertive.task.policies import make_policy

pytestmark = pytest.mark.sim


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


def test_under_none_the_arm_carries_on_and_under_stop_it_stops_in_the_simulator():
    task = learned("pick_and_place")
    runs = {}
    for policy in ("none", "stop"):
        env = sim.make("pick_and_place", seed=2)
        ep = Executor().run(task, env, ScriptedMonitor([("pre_place", 0.5)]), make_policy(policy),
                            np.random.default_rng(2))
        runs[policy] = ep, env
    (blind, env_blind), (stopped, env_stopped) = runs["none"], runs["stop"]
    assert blind.outcome == "success" and env_blind.success(), (blind.reason, env_blind.outcome())
    assert [a["node"] for a in blind.anomalies] == ["pre_place"] and blind.reverts == []
    assert blind.nodes_completed() == [n.name for n in task]
    assert stopped.outcome == "anomaly_stopped" and not env_stopped.success()
    assert stopped.anomalies[0]["t"] == blind.anomalies[0]["t"]  # the same run until the flag


@pytest.mark.slow
@pytest.mark.parametrize("task", ["pick_and_place", "drawer"])
def test_nominal_success_rate_over_50_seeds(task):
    outcomes = [run_nominal(task, seed)[1].success() for seed in range(50)]
    assert np.mean(outcomes) >= 0.98, f"{task}: {sum(outcomes)}/50 succeeded"


def _knock_over(env, yaw: float, top: int, shift=(0.0, 0.0)) -> None:
    """Lay the pick-and-place cylinder on its side, its top towards `yaw` (top=1) or away, moved
    by `shift` (x, y)."""
    import mujoco
    from scipy.spatial.transform import Rotation

    m, d = env.model, env.data
    a = m.joint("object_free").qposadr[0]
    q = (Rotation.from_euler("z", yaw) * Rotation.from_euler("y", top * np.pi / 2)).as_quat()
    d.qpos[a:a + 2] += shift
    d.qpos[a + 2] = env.drawn_physics.get("object_radius", 0.03)  # resting on its side
    d.qpos[a + 3:a + 7] = [q[3], q[0], q[1], q[2]]
    mujoco.mj_forward(m, d)


@pytest.mark.parametrize("yaw, top", [(0.3, 1), (2.2, -1)])
def test_a_fallen_object_is_stood_up_then_picked_and_placed(yaw, top):
    # `requires` with a stand_up remedy: pre_pick finds the cylinder on its side, rights it,
    # returns the hand to where pre_pick starts and runs the task from there
    env = sim.make("pick_and_place", seed=5)
    env.reset(np.random.default_rng(5))
    _knock_over(env, yaw, top)
    ep = Executor(reset=False).run(learned("pick_and_place"), env, None, None, np.random.default_rng(5))
    assert ep.outcome == "success", (ep.reason, env.outcome())
    kinds = [e["type"] for e in ep.events]
    assert kinds.count("stand_up_start") == 1 and kinds.count("stand_up_done") == 1
    assert "precondition_failed" not in kinds
    starts = [e for e in ep.events if e["type"] == "node_start" and e["node"] == "pre_pick"]
    assert len(starts) == 1  # started once, after the stand-up
    assert env.success()


def test_without_stand_ups_a_fallen_object_ends_the_episode():
    env = sim.make("pick_and_place", seed=5)
    env.reset(np.random.default_rng(5))
    _knock_over(env, 0.3, 1)
    ep = Executor(reset=False, max_stand_ups=0).run(learned("pick_and_place"), env, None, None,
                                                    np.random.default_rng(5))
    assert ep.outcome == "precondition_failed" and not env.success()


class _KnockOverAt:
    """The simulator, with the cylinder knocked over and rolled away when `node` first starts."""

    def __init__(self, env, node: str, shift) -> None:
        self.env, self.node, self.shift, self.knocked = env, node, np.asarray(shift), False

    def __getattr__(self, name):
        return getattr(self.env, name)

    def set_active_node(self, name):
        if name == self.node and not self.knocked:
            self.knocked = True
            xy = self.env.perceive()["object"][:2]
            _knock_over(self.env, 1.0, -1)
            a = self.env.model.joint("object_free").qposadr[0]
            self.env.data.qpos[a:a + 2] = xy + self.shift
        self.env.set_active_node(name)


def test_a_fallen_object_is_stood_up_where_it_stood_when_the_episode_began():
    # knocked over (and 8 cm away) as pick starts; the flag reverts to pre_pick, whose precondition
    # fails: the stand-up sets the cylinder down where it stood at the start, not where it lay
    env = sim.make("pick_and_place", seed=6)
    robot = _KnockOverAt(env, "pick", [0.0, 0.08])
    ep = Executor().run(learned("pick_and_place"), robot, ScriptedMonitor([("pick", 0.1)]), None,
                        np.random.default_rng(6))
    assert robot.knocked and ep.outcome == "success", (ep.reason, env.outcome())
    assert [e["type"] for e in ep.events].count("stand_up_done") == 1
    starts = [e["goal"][:2] for e in ep.events if e["type"] == "node_start" and e["node"] == "pre_pick"]
    assert len(starts) == 2
    lay = np.add(starts[0], [0.0, 0.08])
    # back where it stood, within the few cm the cylinder swings by in the fingers while turned
    assert np.linalg.norm(np.subtract(starts[1], starts[0])) < 0.05
    assert np.linalg.norm(np.subtract(starts[1], lay)) > 0.06
    assert env.success()


def test_a_rolling_object_is_stood_up_once_it_comes_to_rest():
    # knocked over and set rolling at 3 cm/s: a grasp planned where it lies would close on air
    # (seen in a seed-1 tool-strike trial); the hand waits until it has stopped, then rights it
    env = sim.make("pick_and_place", seed=5)
    env.reset(np.random.default_rng(5))
    _knock_over(env, 0.3, 1)
    dof = env.model.jnt_dofadr[env.model.joint("object_free").id]
    axis = np.array([np.cos(0.3), np.sin(0.3), 0.0])  # the cylinder's axis: it rolls across it
    env.data.qvel[dof:dof + 3] = 0.03 * np.array([-axis[1], axis[0], 0.0])
    env.data.qvel[dof + 3:dof + 6] = 0.03 / 0.03 * axis
    ep = Executor(reset=False).run(learned("pick_and_place"), env, None, None, np.random.default_rng(5))
    assert ep.outcome == "success", (ep.reason, env.outcome())
    kinds = [e["type"] for e in ep.events]
    assert kinds.count("stand_up_start") == 1 and "stand_up_missed" not in kinds
    assert "settle_timeout" not in kinds  # it came to rest within the 5 s allowed
    t_start = next(e["t"] for e in ep.events if e["type"] == "stand_up_start")
    assert t_start > 1.0  # it waited for the roll to stop (a grasp without waiting: t = 0)
    assert env.success()


class _Misperceived:
    """The simulator, reporting the fallen cylinder `shift` m off until the gripper first closes."""

    def __init__(self, env, shift) -> None:
        self.env, self.shift, self.closed = env, np.asarray(shift), False

    def __getattr__(self, name):
        return getattr(self.env, name)

    def perceive(self):
        world = self.env.perceive()
        if not self.closed:
            world["object"][:3] += self.shift
        return world

    def command(self, target):
        if target.gripper == "close" and not self.closed:
            self.closed = True
            self.closed_at = self.env.perceive()["ee"][:3]
        self.env.command(target)


def test_a_stand_up_grasp_that_closes_on_nothing_lifts_and_tries_again():
    env = sim.make("pick_and_place", seed=5)
    env.reset(np.random.default_rng(5))
    _knock_over(env, 0.3, 1)
    robot = _Misperceived(env, [0.0, 0.0, 0.08])  # the first grasp closes 8 cm above it
    ep = Executor(reset=False).run(learned("pick_and_place"), robot, None, None, np.random.default_rng(5))
    kinds = [e["type"] for e in ep.events]
    assert robot.closed and kinds.count("stand_up_missed") == 1
    missed = next(i for i, k in enumerate(kinds) if k == "stand_up_missed")
    # the hand lifts from the missed grasp, then a second stand-up (the last allowed) rights it
    assert kinds[missed + 1] == "stand_up_leg" and ep.events[missed + 1]["pose"][2] > robot.closed_at[2]
    assert [e["grasped"] for e in ep.events if e["type"] == "stand_up_done"] == [False, True]
    assert kinds.count("stand_up_start") == 2
    assert ep.outcome == "success", (ep.reason, env.outcome())
    assert env.success()


def _fingers_on_the_table(env) -> list[float]:
    """Record, per sample, whether a finger touches the table (a sample callback)."""
    table = env.model.geom("table").id
    fingers = set(env.finger_geoms)
    seen: list[float] = []

    def check(obs):
        for c in env.data.contact[:env.data.ncon]:
            if {c.geom1, c.geom2} & fingers and table in (c.geom1, c.geom2):
                seen.append(obs.t)
                return

    env.add_sample_callback(check)
    return seen


def test_in_the_hard_regime_a_stand_up_keeps_the_fingertips_off_the_table():
    # The task file's plan puts the tool-centre point at the lying cylinder's axis, 2.7-3.3 cm
    # above the table, and so the fingertips (3.3 cm below it) onto the table: in the hard regime
    # that contact set off the collision reflex in 9 of 12 stand-ups (docs/hard_regime.md).
    from revertive.experiments.regimes import get_regime, trial_settings

    _, options = trial_settings({"regime": "hard"})
    task = learned("pick_and_place")
    runs = {}
    for plan, graph in (("task file", task), ("hard regime", get_regime("hard").adapt_task(task))):
        env = sim.make("pick_and_place", seed=9808, **options)  # a thin cylinder: r = 2.8 cm
        env.reset(np.random.default_rng(9808))
        _knock_over(env, -0.032, -1, shift=(-0.008, 0.033))
        touches = _fingers_on_the_table(env)
        ep = Executor(reset=False, max_stand_ups=1).run(graph, env, None, None, np.random.default_rng(9808))
        runs[plan] = ep, env, touches
    old, _, old_touches = runs["task file"]
    stand_up = [e["t"] for e in old.events if e["type"] in ("stand_up_start", "stand_up_done")]
    assert old_touches and stand_up[0] < old_touches[0] < stand_up[-1]  # during the stand-up
    new, env_new, new_touches = runs["hard regime"]
    assert new_touches == []
    assert new.outcome == "success" and env_new.success(), (new.reason, env_new.outcome())
    assert env_new.reflex_log() == []
