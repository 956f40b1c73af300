"""Task graph, dependency chart, TOML files."""

from __future__ import annotations

import numpy as np
import pytest

from revertive.exceptions import ValidationError
from revertive.task import (
    DependencyChart,
    GoalSpec,
    Held,
    Near,
    TaskGraph,
    TaskNode,
    load_task,
    parse_task,
    revert_target,
)
from revertive.task.graph import condition_from_dict

G = GoalSpec("object")


def chain(*names, deps=None, stable=None):
    deps = deps or {}
    stable = stable or {}
    nodes = []
    for i, n in enumerate(names):
        nxt = (names[i + 1],) if i + 1 < len(names) else ()
        nodes.append(TaskNode(n, G, next=nxt, depends_on=deps.get(n), stable_if=stable.get(n)))
    return TaskGraph("t", nodes)


def test_recursive_resolution_follows_the_chart_to_a_node_without_dependency():
    g = chain("a", "b", "c", "d", deps={"b": "a", "c": "b", "d": "c"})
    assert [g.revert_target(n) for n in "abcd"] == ["a", "a", "a", "a"]
    assert g.chart.revert_path("d") == ["d", "c", "b", "a"]
    g2 = chain("a", "b", "c", "d", deps={"d": "c", "b": "a"})
    assert revert_target(g2, "d") == "c"  # c has no dependency: the recursion stops there
    assert revert_target(g2.chart, "b") == "a"


def test_shipped_tasks_resolve_like_the_paper():
    pp = load_task("pick_and_place")
    assert [n.name for n in pp] == ["pre_pick", "pick", "pre_pick_again", "pre_place", "place"]
    assert pp.revert_target("pick") == "pre_pick"
    assert pp.revert_target("pre_pick") == "pre_pick"
    drawer = load_task("drawer")
    assert drawer.revert_target("push_to_close") == "pre_grip"


def test_stable_if_condition_is_evaluated_on_the_world():
    pp = load_task("pick_and_place")
    hand = np.array([0.5, -0.2, 0.16, 0, 0, 0, 1.0])
    holding = {"object": hand.copy(), "ee": hand.copy(), "place_zone": hand.copy(),
               "gripper": np.array([0.06, 1.0])}
    dropped = dict(holding, object=np.array([0.6, 0.0, 0.02, 0, 0, 0, 1.0]))
    # knocked out of the hand but still just below it: the closed gripper has shut on nothing
    knocked_out = dict(holding, object=hand + np.r_[0, 0, -0.06, 0, 0, 0, 0], gripper=np.array([0.0, 1.0]))
    assert pp.revert_target("place", holding) == "pre_place"
    assert pp.revert_target("place", dropped) == "pre_pick"
    assert pp.revert_target("place", knocked_out) == "pre_pick"
    assert pp.revert_target("place", {k: v for k, v in holding.items() if k != "gripper"}) == "pre_pick"
    assert pp.revert_target("place") == "pre_pick"  # no world: the paper's static chart
    assert pp.chart.revert_path("place", dropped) == ["place", "pre_place", "pre_pick_again", "pick", "pre_pick"]


def test_held_condition_parses_and_rejects_bad_tables():
    cond = condition_from_dict({"held": "object", "within": 0.08}, "t.toml")
    assert cond == Held("object", 0.08, 0.005) and condition_from_dict(cond.to_dict(), "t") == cond
    open_hand = {"object": np.zeros(7), "ee": np.zeros(7), "gripper": np.array([0.08, 0.0])}
    assert cond(open_hand) is False  # an open hand holds nothing, however near
    with pytest.raises(ValidationError, match="unknown key"):
        condition_from_dict({"held": "object", "to": "ee"}, "t.toml")
    with pytest.raises(ValidationError, match="near = .* or .*held"):
        condition_from_dict({"near": "a", "held": "b"}, "t.toml")
    with pytest.raises(ValidationError, match="min_width must be a positive number"):
        condition_from_dict({"held": "object", "min_width": -1}, "t.toml")


def test_held_upright_fails_for_an_object_tilting_in_the_grasp():
    cond = condition_from_dict({"held": "object", "within": 0.1, "max_tilt": 0.26}, "t.toml")
    assert cond == Held("object", 0.1, 0.005, 0.26) and condition_from_dict(cond.to_dict(), "t") == cond
    hand = np.r_[0.5, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0]
    world = {"ee": hand, "gripper": np.array([0.06, 1.0])}
    for degrees, held in [(0.0, True), (10.0, True), (20.0, False), (90.0, False)]:
        half = np.radians(degrees) / 2
        world["object"] = np.r_[0.5, 0.0, 0.15, np.sin(half), 0.0, 0.0, np.cos(half)]
        assert cond(world) is held, degrees
        assert Held("object")(world) is True  # without max_tilt the tilt does not matter
    assert "within 0.26 rad of vertical" in cond.describe()
    with pytest.raises(ValidationError, match="max_tilt must be a positive number"):
        condition_from_dict({"held": "object", "max_tilt": 0}, "t.toml")


def test_near_condition_missing_frame_is_false():
    assert Near("object")({"ee": np.zeros(7)}) is False
    assert Near("a", "b", 0.1)({"a": np.zeros(7), "b": np.r_[0.05, 0, 0, 0, 0, 0, 1]}) is True


def test_dependency_cycle_is_rejected_naming_the_nodes():
    with pytest.raises(ValidationError, match="dependency cycle: a -> b -> a"):
        DependencyChart({"a": "b", "b": "a", "c": None})
    with pytest.raises(ValidationError, match="dependency cycle"):
        chain("a", "b", "c", deps={"a": "c", "c": "b", "b": "a"})


def test_self_dependency_is_a_cycle():
    with pytest.raises(ValidationError, match="dependency cycle: b -> b"):
        DependencyChart({"a": None, "b": "b"})


def test_unknown_and_unreachable_nodes_are_named():
    with pytest.raises(ValidationError, match="node 'b' depends on unknown node 'zz'"):
        chain("a", "b", deps={"b": "zz"})
    with pytest.raises(ValidationError, match="node 'a' has unknown successor 'nope'"):
        TaskGraph("t", [TaskNode("a", G, next=("nope",))])
    with pytest.raises(ValidationError, match=r"node\(s\) \['c'\] unreachable from start 'a'"):
        TaskGraph("t", [TaskNode("a", G, next=("b",)), TaskNode("b", G), TaskNode("c", G)])
    with pytest.raises(ValidationError, match="start node 'x'"):
        TaskGraph("t", [TaskNode("a", G)], start="x")
    with pytest.raises(ValidationError, match="duplicate node name 'a'"):
        TaskGraph("t", [TaskNode("a", G), TaskNode("a", G)])


def test_successor_cycle_and_forward_dependency_are_rejected():
    with pytest.raises(ValidationError, match="successor cycle a -> b -> a"):
        TaskGraph("t", [TaskNode("a", G, next=("b",)), TaskNode("b", G, next=("a",))])
    with pytest.raises(ValidationError, match="node 'a' depends on 'b', which does not come before it"):
        chain("a", "b", deps={"a": "b"})


def test_toml_round_trip_of_shipped_and_python_built_tasks(tmp_path):
    for name in ("pick_and_place", "drawer"):
        g = load_task(name)
        g2 = parse_task(g.to_toml())
        assert g2.to_dict() == g.to_dict()
        assert [n.stable_if for n in g2] == [n.stable_if for n in g]
    built = chain("a", "b", "c", deps={"b": "a", "c": "b"}, stable={"c": Near("object", "ee", 0.03)})
    path = built.save(tmp_path / "mine.toml")
    back = load_task(path)
    assert back.to_dict() == built.to_dict()
    assert back["c"].stable_if == Near("object", "ee", 0.03)


def test_bad_toml_errors_name_the_problem(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[nodes.a]\ngoal = { frame = "o" }\nstable_if = { far = "o" }\n')
    with pytest.raises(ValidationError, match=r"bad.toml: node 'a': stable_if must be a table"):
        load_task(bad)
    bad.write_text('[nodes.a]\ngoal = { frame = "o" }\nmotion = "teleport"\n')
    with pytest.raises(ValidationError, match="motion must be 'dmp' or 'interpolated', got 'teleport'"):
        load_task(bad)
    with pytest.raises(ValidationError, match="does not exist"):
        load_task(tmp_path / "missing.toml")


def test_goal_resolution_uses_the_world():
    g = load_task("pick_and_place")
    world = {"object": np.array([0.5, 0.1, 0.02, 0, 0, 0, 1.0]), "start": np.array([0.3, 0, 0.5, 1.0, 0, 0, 0])}
    goal = g["pre_pick"].resolve_goal(world)
    assert np.allclose(goal, [0.5, 0.1, 0.14, 1.0, 0, 0, 0])
    callable_goal = TaskNode("x", lambda w: w["object"])
    assert np.allclose(callable_goal.resolve_goal(world), world["object"])


def test_gripper_at_start_follows_the_nominal_chain():
    pp = load_task("pick_and_place")
    assert [pp.gripper_at_start(n) for n in ("pre_pick", "pick", "pre_pick_again", "pre_place", "place")] == [
        "open", "open", "close", "close", "close"]
    dr = load_task("drawer")
    assert [dr.gripper_at_start(n) for n in ("pre_grip", "grip", "pull_to_open", "push_to_close",
                                             "go_back_to_start")] == ["open", "open", "close", "close", "open"]
    bare = chain("a", "b")
    assert bare.gripper_at_start("b") is None  # nothing sets it: leave the gripper alone


def test_requires_is_parsed_round_trips_and_an_upright_condition_reads_the_tilt():
    from revertive.skills.standup import StandUp
    from revertive.task import Upright, load_task
    from revertive.taskspec import parse_task_spec

    task = load_task("pick_and_place")
    assert task["pick"].requires == Upright("object", 0.5, StandUp(radius=0.03, half_height=0.05))
    again = TaskGraph.from_spec(parse_task_spec(task.to_toml(), "again.toml"))
    assert again["pre_pick"].requires == task["pre_pick"].requires
    standing = {"object": np.array([0.5, 0.0, 0.05, 0.0, 0.0, 0.0, 1.0])}
    s = np.sin(0.7 / 2)  # tilted 0.7 rad about x
    leaning = {"object": np.array([0.5, 0.0, 0.05, s, 0.0, 0.0, np.cos(0.7 / 2)])}
    cond = Upright("object", 0.5)
    assert cond(standing) and not cond(leaning) and not cond({})
    assert Upright("object", 0.8)(leaning)
    bad = task.to_toml().replace('requires = { upright = "object", within = 0.5',
                                 'requires = { upright = "object", within = -1', 1)
    with pytest.raises(ValidationError, match="requires.within must be a positive number"):
        TaskGraph.from_spec(parse_task_spec(bad, "bad.toml"))
    two = task.to_toml().replace('requires = { upright = "object", within = 0.5',
                                 'requires = { upright = "object", near = "object"', 1)
    with pytest.raises(ValidationError, match="requires must be a table"):
        TaskGraph.from_spec(parse_task_spec(two, "bad.toml"))


def test_the_drawer_pull_opens_to_a_fixed_distance_from_the_shut_position():
    # a pull re-executed after a revert starts with the drawer part open: its goal must not move
    # with the handle (20 cm from there dragged the hand into the drawer's end stop)
    pull = load_task("drawer")["pull_to_open"]
    q = np.array([0.0, 0.0, 0.0, 1.0])
    closed = np.r_[0.62, 0.0, 0.2, q]
    goals = []
    for opening in (0.0, 0.08, 0.2):
        handle = closed.copy()
        handle[0] -= opening  # the drawer slides out along -x
        world = {"handle": handle, "handle_closed": closed, "start": np.r_[0.3, 0.0, 0.5, q],
                 "ee": handle.copy()}
        goals.append(pull.resolve_goal(world))
    for g in goals:
        np.testing.assert_allclose(g[:3], closed[:3] + [-0.20, 0.0, 0.015])
