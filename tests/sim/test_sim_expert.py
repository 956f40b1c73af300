"""The scripted expert: motion profile, recordings, success rates."""

import numpy as np
import pytest

from revertive.exceptions import ValidationError
from revertive.recording import Recording
from revertive.sim import make, random_disturbances
from revertive.sim.expert import _minimum_jerk, _minimum_jerk_pose
from revertive.taskspec import load_task_spec


def test_minimum_jerk_starts_and_ends_at_rest():
    s = np.linspace(0.0, 1.0, 1001)
    u = _minimum_jerk(s)
    assert u[0] == 0.0 and u[-1] == 1.0
    assert np.all(np.diff(u) >= 0)
    vel = np.gradient(u, s)
    assert abs(vel[0]) < 1e-3 and abs(vel[-1]) < 1e-3
    assert vel.max() == pytest.approx(1.875, rel=1e-3)  # the textbook peak, 15/8
    start = np.array([0, 0, 0, 0, 0, 0, 1.0])
    goal = np.array([1, 2, 3, 0, 0, np.sin(0.5), np.cos(0.5)])
    assert np.allclose(_minimum_jerk_pose(start, goal, 1.0), goal)
    half = _minimum_jerk_pose(start, goal, 0.5)
    assert np.allclose(half[:3], [0.5, 1.0, 1.5])
    assert np.allclose(half[3:], [0, 0, np.sin(0.25), np.cos(0.25)])


@pytest.mark.parametrize("task", ["pick_and_place", "drawer"])
def test_demonstration_runs_the_task_nodes_in_order(task):
    env = make(task, seed=11)
    rec = env.demonstrate()
    assert isinstance(rec, Recording)
    spec = load_task_spec(task)
    order, name = [], spec.start
    while name:
        order.append(name)
        name = spec.nodes[name].next[0] if spec.nodes[name].next else None
    assert rec.skills == order
    assert rec.X.shape == (len(rec), 13)
    assert np.allclose(np.diff(rec.t), 1.0 / 200.0)
    assert rec.metadata["task"] == task and rec.metadata["success"] is True
    for name in order:  # each node lasts at least its nominal duration
        n = int(np.sum(rec.skill == name))
        assert n >= spec.nodes[name].duration * 200 - 1
    assert env.success()


@pytest.mark.parametrize("task", ["pick_and_place", "drawer"])
def test_expert_succeeds_on_a_few_seeds(task):
    env = make(task, seed=0)
    outcomes = [env.demonstrate(rng=np.random.default_rng(s)).metadata["success"]
                for s in range(100, 103)]
    assert all(outcomes)


@pytest.mark.slow
@pytest.mark.parametrize("task", ["pick_and_place", "drawer"])
def test_expert_succeeds_on_98_percent_of_50_seeds(task):
    env = make(task, seed=0)
    outcomes = [env.demonstrate(rng=np.random.default_rng(s)).metadata["success"]
                for s in range(50)]
    assert np.mean(outcomes) >= 0.98


def test_partial_demonstration_and_bad_until():
    env = make("drawer", seed=0)
    rec = env.demonstrate(until="pull_to_open")
    assert rec.skills == ["pre_grip", "grip", "pull_to_open"]
    assert env.scene.opening(env.data) > 0.15
    with pytest.raises(ValidationError, match="until='fly' is not a node of drawer"):
        env.demonstrate(until="fly")


def test_random_disturbances_are_recorded_as_events():
    env = make("pick_and_place", seed=5)
    nodes = list(env.spec.nodes)
    dists = random_disturbances(nodes, np.random.default_rng(0), per_node=1, kind="mixed")
    assert [d.node for d in dists] == nodes
    rec = env.demonstrate(dists)
    log = env.disturbance_log()
    assert len(log) == len(nodes)  # `at` falls within each node's nominal duration
    fired = [e for e in rec.events if e["type"] in ("human_collision", "tool_collision")]
    assert fired == log
    for entry in log:
        assert set(entry) >= {"t", "onset", "node", "kind", "magnitude", "link", "duration"}
        labels = rec.skill[np.searchsorted(rec.t, entry["onset"])]
        assert labels == entry["node"]
        if entry["kind"] == "human_collision":
            assert 20.0 <= entry["magnitude"] <= 150.0 and 0.1 <= entry["duration"] <= 0.5
