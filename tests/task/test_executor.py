"""Executor behaviour with the FakeRobot and injected verdicts."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from helpers.task import (
    OBJECT,
    ScriptedMonitor,
    WrenchMonitor,
    fast_pick_and_place,
    pick_and_place_world,
)
from revertive.exceptions import ValidationError
from revertive.task import Episode, Executor, RetryPolicy, RevertPolicy, load_task
from revertive.task.policies import Policy
from revertive.testing import FakeRobot, WrenchBurst

NODES = ["pre_pick", "pick", "pre_pick_again", "pre_place", "place"]


def robot(bursts=()):
    return FakeRobot(pick_and_place_world(), place_frame="place_zone", bursts=list(bursts))


def run(monitor=None, policy=None, bursts=(), **kw):
    r = robot(bursts)
    ep = Executor(**kw).run(fast_pick_and_place(), r, monitor, policy, np.random.default_rng(0))
    return ep, r


def test_nominal_run_completes_every_node_and_places_the_object():
    ep, r = run(WrenchMonitor())
    assert ep.outcome == "success" and ep.success
    assert ep.nodes_completed() == NODES
    assert ep.anomalies == [] and ep.reverts == []
    assert r.success() is True
    # the object really moved to the place zone with the hand
    assert np.linalg.norm(r.frames["object"][:2] - r.frames["place_zone"][:2]) < 0.01


def test_anomaly_in_pick_reverts_to_pre_pick_and_finishes():
    ep, r = run(WrenchMonitor(), bursts=[WrenchBurst(node="pick", after=0.3, duration=0.05)])
    assert ep.success
    assert len(ep.anomalies) == 1 and ep.anomalies[0]["node"] == "pick"
    (rev,) = ep.reverts
    assert rev["node"] == "pick" and rev["target"] == "pre_pick"
    assert rev["chart_path"] == ["pick", "pre_pick"]
    assert rev["pose_of"] == "home"  # pre_pick is the start node: revert to the home pose
    assert rev["outcome"] == "recovered"
    types = [(e["type"], e["node"]) for e in ep.events]
    i = types.index(("anomaly", "pick"))
    assert types[i + 1:i + 5] == [("revert_start", "pre_pick"), ("revert_done", "pre_pick"),
                                  ("node_start", "pre_pick"), ("node_done", "pre_pick")]
    # the robot was stopped at the anomaly: a Command holding the pose is not needed, stop() is;
    # after the anomaly the hand went back up to the home pose before re-running pre_pick
    rec = ep.recording
    revert_rows = rec.skill == "revert:pre_pick"
    assert revert_rows.any()
    end_of_revert = rec.X[np.flatnonzero(revert_rows)[-1], :3]
    assert np.linalg.norm(end_of_revert - r.home[:3]) < 0.01


def test_goals_are_re_perceived_after_a_revert():
    r = robot([WrenchBurst(node="pick", after=0.3, duration=0.05)])
    task = fast_pick_and_place()
    moved = np.array([0.45, 0.15, 0.02, 0, 0, 0, 1.0])

    class MoveObjectOnAnomaly(WrenchMonitor):
        def update(self, obs):
            v = super().update(obs)
            if v.anomalous:
                r.frames["object"] = moved.copy()  # someone moves the object during the push
            return v

    ep = Executor().run(task, r, MoveObjectOnAnomaly(), None, np.random.default_rng(0))
    assert ep.success
    pick_goals = [e["goal"] for e in ep.events if e["type"] == "node_start" and e["node"] == "pick"]
    assert len(pick_goals) == 2
    assert np.allclose(pick_goals[0][:3], [0.5, 0.1, 0.02])
    assert np.allclose(pick_goals[1][:3], moved[:3])


def test_repeated_anomalies_in_one_node_are_all_handled():
    script = [("pick", 0.2), ("pick", 0.3), ("pick", 0.1), ("pick", 0.25)]
    ep, _ = run(ScriptedMonitor(script))
    assert ep.success
    assert [a["node"] for a in ep.anomalies] == ["pick"] * 4
    assert [r["target"] for r in ep.reverts] == ["pre_pick"] * 4
    assert [r["outcome"] for r in ep.reverts] == ["interrupted"] * 3 + ["recovered"]
    assert ep.nodes_completed().count("pre_pick") == 5


def test_anomalies_everywhere_one_per_node_all_recover():
    script = [(n, 0.2) for n in NODES]
    ep, r = run(ScriptedMonitor(script))
    assert ep.success and r.success()
    assert [a["node"] for a in ep.anomalies] == NODES
    assert all(rv["outcome"] == "recovered" for rv in ep.reverts)


def test_recovery_bound_per_node_ends_cleanly():
    script = [("pick", 0.2)] * 10
    ep, r = run(ScriptedMonitor(script), max_recoveries_per_node=3)
    assert ep.outcome == "recovery_failed" and not ep.success
    assert "max_recoveries_per_node=3" in ep.reason and "'pick'" in ep.reason
    assert len(ep.anomalies) == 4 and len(ep.reverts) == 3
    assert ep.events[-2]["type"] == "recovery_failed" and ep.events[-1]["type"] == "end"
    # the robot was stopped: its set-point is where the hand was when the episode ended
    assert np.allclose(r.target, r.pose)


def test_recovery_bound_per_episode():
    script = [(n, 0.2) for n in NODES]
    ep, _ = run(ScriptedMonitor(script), max_recoveries=2)
    assert ep.outcome == "recovery_failed"
    assert "max_recoveries=2" in ep.reason
    assert len(ep.reverts) == 2


def test_recovery_disabled_stops_at_first_anomaly():
    ep, r = run(ScriptedMonitor([("pre_place", 0.2)]), recovery=False)
    assert ep.outcome == "anomaly_stopped" and not ep.success
    assert ep.reverts == [] and len(ep.anomalies) == 1
    assert ep.nodes_completed() == ["pre_pick", "pick", "pre_pick_again"]
    assert np.allclose(r.target, r.pose)


def test_anomaly_during_revert_is_handled_and_introspection_stays_on():
    script = [("pick", 0.2), ("revert:pre_pick", 0.3)]
    mon = ScriptedMonitor(script)
    ep, _ = run(mon)
    assert ep.success
    assert [a["skill"] for a in ep.anomalies] == ["pick", "revert:pre_pick"]
    assert ep.anomalies[1]["during_revert"] is True
    assert [r["target"] for r in ep.reverts] == ["pre_pick", "pre_pick"]


def test_unknown_revert_model_runs_the_revert_without_introspection():
    mon = ScriptedMonitor([("pick", 0.2), ("revert:pre_pick", 0.1)], known=set(NODES))
    ep, _ = run(mon)
    assert ep.success
    unavailable = [e for e in ep.events if e["type"] == "introspection_unavailable"]
    assert [e["skill"] for e in unavailable] == ["revert:pre_pick"]
    assert len(ep.anomalies) == 1  # the scripted anomaly of the unknown revert model never fired


def test_monitor_contains_is_consulted():
    mon = WrenchMonitor(known=set(NODES))
    ep, _ = run(mon, bursts=[WrenchBurst(node="pick", after=0.3, duration=0.05)])
    assert ep.success
    assert "revert:pre_pick" not in mon.started


def test_retry_policy_resumes_at_the_failed_node():
    ep, _ = run(ScriptedMonitor([("pre_place", 0.2)]), RetryPolicy())
    assert ep.success
    (rev,) = ep.reverts
    assert rev["target"] == "pre_place" and rev["pose_of"] == "pre_pick_again"
    assert ep.nodes_completed() == NODES[:3] + ["pre_place", "place"]


def test_conditional_chart_keeps_the_object_when_it_is_still_in_the_hand():
    ep, r = run(ScriptedMonitor([("place", 0.1)]))
    assert ep.success and r.success()
    assert ep.reverts[0]["target"] == "pre_place"  # object still in hand: pre_place is stable
    # the paper's static chart goes all the way back
    ep2, r2 = run(ScriptedMonitor([("place", 0.1)]), RevertPolicy(use_conditions=False))
    assert ep2.reverts[0]["target"] == "pre_pick"


class _PivotingInTheHand(FakeRobot):
    """Reports the held object tilted 30 degrees from `tilt_from` s on (it pivots in the grasp
    during the revert), upright again once it is let go."""

    def __init__(self, tilt_from: float) -> None:
        super().__init__(pick_and_place_world(), place_frame="place_zone")
        self.tilt_from = tilt_from

    def perceive(self):
        world = super().perceive()
        if self.holding and self.time() >= self.tilt_from:
            world["object"][3:] = [np.sin(np.radians(15.0)), 0.0, 0.0, np.cos(np.radians(15.0))]
        return world


def test_a_revert_that_arrives_to_find_its_stable_condition_broken_goes_on_back():
    # the place anomaly (0.1 s into place) chooses pre_place: the object is held and upright; on
    # the way there it pivots 30 degrees in the grasp, so on arrival the revert goes on to
    # pre_pick, putting the object down where it was grasped, and the task completes from there
    nominal, _ = run()
    place_start = next(e["t"] for e in nominal.events if e["type"] == "node_start" and e["node"] == "place")
    r = _PivotingInTheHand(tilt_from=place_start + 0.1 + 1.0 + 0.05)  # after the hold, mid-revert
    ep = Executor().run(fast_pick_and_place(), r, ScriptedMonitor([("place", 0.1)]), None,
                        np.random.default_rng(0))
    ext = [e for e in ep.events if e["type"] == "revert_extended"]
    assert len(ext) == 1 and ext[0]["node"] == "pre_place" and ext[0]["target"] == "pre_pick"
    assert "15 degrees" not in ext[0]["reason"] and "0.26 rad" in ext[0]["reason"]
    rev = ep.reverts[0]
    assert rev["policy_target"] == "pre_place" and rev["extended_from"] == "pre_place"
    assert rev["target"] == "pre_pick" and rev["outcome"] == "recovered"
    assert len(ep.anomalies) == 1  # no second flag: the pivoting grasp was never carried again
    assert ep.success and r.success()
    # a static-chart or learned policy's choice stands: no extension
    r2 = _PivotingInTheHand(tilt_from=place_start + 0.1 + 1.0 + 0.05)
    ep2 = Executor().run(fast_pick_and_place(), r2, ScriptedMonitor([("place", 0.1)]), RetryPolicy(),
                         np.random.default_rng(0))
    assert not [e for e in ep2.events if e["type"] == "revert_extended"]


def test_knocked_out_object_reverts_to_pre_pick_and_is_picked_again():
    burst = WrenchBurst(node="pre_place", after=0.3, duration=0.05, push=(0.0, 0.0, 0.01), drop_object=True)
    ep, r = run(WrenchMonitor(), bursts=[burst])
    assert ep.reverts[0]["target"] == "pre_pick"
    assert ep.success and r.success()


def test_episode_log_is_complete_and_json_round_trips():
    ep, r = run(ScriptedMonitor([("pick", 0.2), ("place", 0.1)]))
    rec = ep.recording
    assert len(rec) == len(ep.t) > 100
    labels = set(rec.skills)
    assert set(NODES) <= labels and {"revert:pre_pick", "revert:pre_place"} <= labels
    assert np.all(np.diff(rec.t) > 0)
    for e in ep.events:
        assert {"t", "type", "node"} <= set(e)
    assert [e["type"] for e in ep.events].count("anomaly") == 2
    text = ep.to_json()
    d = json.loads(text)
    assert d["success"] is True and len(d["anomalies"]) == 2 and len(d["reverts"]) == 2
    back = Episode.from_json(text)
    assert back.to_dict() == ep.to_dict()
    assert np.array_equal(back.recording.X, rec.X)


def test_same_seed_same_episode():
    a, _ = run(WrenchMonitor(), bursts=[WrenchBurst(node="pick", after=0.3, duration=0.05)])
    b, _ = run(WrenchMonitor(), bursts=[WrenchBurst(node="pick", after=0.3, duration=0.05)])
    assert a.to_json() == b.to_json()


def test_dmp_node_without_learned_motion_is_a_clear_error():
    with pytest.raises(ValidationError, match="node 'pre_pick' needs a learned 'dmp' motion"):
        Executor().run(load_task("pick_and_place"), robot(), None, None, np.random.default_rng(0))


def test_bad_policy_target_is_rejected():
    class Forward(Policy):
        name = "forward"

        def select_target(self, task, node, world, rng):
            return "place"

    with pytest.raises(ValidationError, match="chose 'place' for node 'pick'"):
        run(ScriptedMonitor([("pick", 0.2)]), Forward())


def test_timeout():
    ep, _ = run(None, max_duration=2.0)
    assert ep.outcome == "timeout" and "2.0 s" in ep.reason


def test_episode_json_with_missing_values_is_strict_json():
    class NaNMonitor(ScriptedMonitor):
        def update(self, obs):
            v = super().update(obs)
            return v._replace(metric=float("nan")) if v.anomalous else v

    ep, _ = run(NaNMonitor([("pick", 0.2)]))
    ep.X[5] = ep.X[5].copy()
    ep.X[5][8] = np.nan  # a dropped force sample
    text = ep.to_json()
    assert "NaN" not in text
    back = Episode.from_json(text)
    assert back.anomalies[0]["metric"] is None
    assert np.isnan(back.recording.X[5, 8]) and np.isfinite(back.recording.X[6]).all()


def test_revert_monitoring_can_be_switched_off_like_the_paper():
    mon = ScriptedMonitor([("pick", 0.2), ("revert:pre_pick", 0.1)])
    ep, _ = run(mon, monitor_reverts=False)
    assert ep.success and len(ep.anomalies) == 1
    off = [e for e in ep.events if e["type"] == "introspection_unavailable"]
    assert [e["skill"] for e in off] == ["revert:pre_pick"] and "monitor_reverts=False" in off[0]["error"]


def test_a_monitor_that_uses_goals_gets_each_segments_goal():
    class GoalMonitor(ScriptedMonitor):
        uses_goal = True

        def __init__(self, script):
            super().__init__(script)
            self.goals = []

        def start(self, skill, goal=None):
            super().start(skill)
            self.goals.append((skill, None if goal is None else np.asarray(goal).copy()))

    mon = GoalMonitor([("pick", 0.2)])
    ep, _ = run(mon)
    assert ep.success
    starts = [e for e in ep.events if e["type"] in ("node_start", "revert_start")]
    assert [s for s, _ in mon.goals] == [e.get("skill", e["node"]) for e in starts]
    for (_, goal), e in zip(mon.goals, starts, strict=True):
        expected = e["goal"] if e["type"] == "node_start" else e["revert_pose"]
        assert goal is not None and np.allclose(goal, expected)
    # what the library reads back for training is what the monitor was given
    rec_goals = ep.recording.segment_goals()
    assert len(rec_goals) == len(mon.goals)
    assert all(np.allclose(a, b) for a, (_, b) in zip(rec_goals, mon.goals, strict=True))


def test_a_revert_first_sets_the_gripper_the_target_starts_with():
    # an anomaly in pick: the chart reverts to pre_pick, which starts with an open gripper, so the
    # revert opens it before it moves (it never drags a grasp along)
    r = robot(())
    log = []
    command = r.command
    r.command = lambda c: (log.append((r.time(), c.gripper)), command(c))[1]
    ep = Executor().run(fast_pick_and_place(), r, ScriptedMonitor([("pick", 0.2)]), None,
                        np.random.default_rng(0))
    assert ep.success and ep.reverts[0]["target"] == "pre_pick"
    t_revert = ep.reverts[0]["t_revert"]
    revert_done = next(e["t"] for e in ep.events if e["type"] == "revert_done")
    during = [g for t, g in log if t_revert <= t < revert_done and g is not None]
    assert during and during[0] == "open"  # by the revert itself, not by pre_pick afterwards
    pre_pick_again = next(e["t"] for e in ep.events if e["type"] == "node_start" and e["node"] == "pre_pick_again")
    # a revert into the carrying phase keeps the grasp
    assert fast_pick_and_place().gripper_at_start("pre_pick_again") == "close" and pre_pick_again > t_revert


def test_a_recurring_anomaly_escalates_one_chart_step_per_repeat():
    script = [("pre_pick_again", 0.2)] * 4
    ep, _ = run(ScriptedMonitor(list(script)), escalate_after=2)
    # object in hand: the chart's target is pre_pick_again itself; the 3rd anomaly in a row goes
    # one step back (pick: release, re-grasp), the 4th two steps (pre_pick)
    assert [r["target"] for r in ep.reverts] == ["pre_pick_again", "pre_pick_again", "pick", "pre_pick"]
    assert [r["escalated"] for r in ep.reverts] == [0, 0, 1, 2]
    assert all(r["policy_target"] == "pre_pick_again" for r in ep.reverts)
    assert ep.success
    plain, _ = run(ScriptedMonitor(list(script)))
    assert [r["target"] for r in plain.reverts] == ["pre_pick_again"] * 4  # the paper's behaviour
    with pytest.raises(ValidationError, match="escalate_after"):
        run(ScriptedMonitor([]), escalate_after=0)


def test_only_policies_that_follow_the_chart_escalate():
    from revertive.task.policies import make_policy

    script = [("pre_pick_again", 0.2)] * 4
    retried, _ = run(ScriptedMonitor(list(script)), make_policy("retry"), escalate_after=2)
    assert [(r["target"], r["escalated"]) for r in retried.reverts] == [("pre_pick_again", 0)] * 4
    assert retried.success
    assert make_policy("revert").escalates and make_policy("learned").escalates
    assert not any(make_policy(n).escalates for n in ("none", "stop", "retry", "restart"))


def test_an_unreachable_goal_ends_the_episode_instead_of_a_futile_run():
    r = robot(())
    r.reachable = lambda pose: bool(pose[2] > -0.5)  # the object "falls off the table" below
    r.initial_frames["object"][2] = -3.0  # reset() restores the frames from these
    ep = Executor().run(fast_pick_and_place(), r, ScriptedMonitor([]), None, np.random.default_rng(0))
    assert ep.outcome == "goal_unreachable" and not ep.success
    assert "pre_pick" in ep.reason and "outside the workspace" in ep.reason
    assert [e["type"] for e in ep.events if e["type"] in ("goal_unreachable", "node_start")] == ["goal_unreachable"]


def _spy_releases(r):
    """Where the object is each time an open command lets go of it."""
    releases, command = [], r.command

    def spy(c):
        was_holding = r.holding
        command(c)
        if c.gripper == "open" and was_holding:
            releases.append(r.frames["object"][:3].copy())

    r.command = spy
    return releases


def test_a_revert_that_releases_a_carried_object_puts_it_back_where_it_was_grasped():
    # five anomalies in a row in place, escalating: the 4th reverts to pick, which starts with an
    # open gripper while the object is in the hand above the place zone; the revert carries it
    # back along the executed path and opens only at the grasp pose (a straight revert would
    # have dropped it over the place zone, wherever the arm stopped)
    r = robot(())
    releases = _spy_releases(r)
    ep = Executor(escalate_after=2).run(fast_pick_and_place(), r, ScriptedMonitor([("place", 0.1)] * 5),
                                        None, np.random.default_rng(0))
    assert ep.success and r.success()
    assert [x["target"] for x in ep.reverts] == ["pre_place", "pre_place", "pre_pick_again", "pick", "pre_pick"]
    retraced = ep.reverts[2]
    assert retraced["legs"] == 3 and retraced["put_back_at"] is None  # carried back, kept in the hand
    put_back = ep.reverts[3]
    assert put_back["legs"] == 4 and put_back["put_back_at"] == "pick"
    assert len(releases) >= 2  # the put-back, then the final place
    assert np.allclose(releases[0], OBJECT[:3], atol=0.01)  # released where it had stood
    legs = [e for e in ep.events if e["type"] in ("revert_start", "revert_leg")]
    assert {e["skill"] for e in legs} >= {"revert:pick/retrace", "revert:pick"}
    goals = dict(zip([s[0] for s in ep.recording.segments()], ep.recording.segment_goals(), strict=True))
    assert np.allclose(goals["revert:pick"], put_back["revert_pose"])  # the last leg's pose
    # ... re-read from the world after the put-down: above the object where it now stands
    assert np.allclose(put_back["revert_pose"][:3], releases[0] + [0.0, 0.0, 0.12], atol=1e-9)
    # the paper's straight revert lets go wherever the arm stopped, over the place zone
    r2 = robot(())
    releases2 = _spy_releases(r2)
    ep2 = Executor(escalate_after=2, retrace=False).run(fast_pick_and_place(), r2,
                                                        ScriptedMonitor([("place", 0.1)] * 4), None,
                                                        np.random.default_rng(0))
    assert ep2.reverts[3]["legs"] == 1
    assert np.linalg.norm(releases2[0][:2] - OBJECT[:2]) > 0.1


def test_only_a_grasp_that_carries_its_frame_is_retraced_and_carries_is_validated():
    # a grasp without `carries` (nor `restores`) reverts straight, as before
    from dataclasses import replace

    from revertive.task import TaskGraph
    from revertive.taskspec import parse_task_spec

    task = fast_pick_and_place()
    held_only = TaskGraph(task.name, [replace(n, extra={k: v for k, v in n.extra.items() if k != "carries"})
                                      for n in task], task.start, task.source)
    ep = Executor(escalate_after=2).run(held_only, robot(()), ScriptedMonitor([("place", 0.1)] * 4), None,
                                        np.random.default_rng(0))
    assert [x["legs"] for x in ep.reverts] == [1, 1, 1, 1]
    toml = load_task("pick_and_place").to_toml()
    assert 'carries = "object"' in toml
    bad = toml.replace('carries = "object"', "carries = 3")
    with pytest.raises(ValidationError, match="carries"):
        TaskGraph.from_spec(parse_task_spec(bad, "bad.toml"))
    no_grasp = toml.replace('carries = "object"', "").replace(
        "[nodes.pre_pick_again]", '[nodes.pre_pick_again]\ncarries = "object"', 1)
    with pytest.raises(ValidationError, match="pre_pick_again.*carries"):
        TaskGraph.from_spec(parse_task_spec(no_grasp, "bad.toml"))


def test_a_restoring_grasp_goes_back_to_the_grasp_pose_lets_go_there_and_skips_the_path():
    # `restores` (a drawer handle): the held part is dragged straight back to where it was
    # grasped and released there; no leg through the start poses of the nodes in between
    from dataclasses import replace

    from revertive.task import TaskGraph
    from revertive.taskspec import parse_task_spec

    task = fast_pick_and_place()
    restoring = TaskGraph(task.name, [replace(n, extra={("restores" if k == "carries" else k): v
                                                        for k, v in n.extra.items()}) for n in task],
                          task.start, task.source)
    r = robot(())
    releases = _spy_releases(r)
    ep = Executor(escalate_after=2).run(restoring, r, ScriptedMonitor([("place", 0.1)] * 5), None,
                                        np.random.default_rng(0))
    assert ep.success and r.success()
    assert [x["target"] for x in ep.reverts] == ["pre_place", "pre_place", "pre_pick_again", "pick", "pre_pick"]
    assert ep.reverts[2]["legs"] == 1  # the target starts holding: straight, still holding
    released = ep.reverts[3]
    assert released["legs"] == 2 and released["put_back_at"] == "pick"
    assert np.allclose(releases[0], OBJECT[:3], atol=0.01)  # let go where it was grasped
    assert np.allclose(released["revert_pose"][:3], releases[0] + [0.0, 0.0, 0.12], atol=1e-9)
    toml = restoring.to_toml()
    assert 'restores = "object"' in toml
    both = toml.replace('restores = "object"', 'restores = "object"\ncarries = "object"')
    with pytest.raises(ValidationError, match="not both"):
        TaskGraph.from_spec(parse_task_spec(both, "bad.toml"))
    with pytest.raises(ValidationError, match="restores"):
        TaskGraph.from_spec(parse_task_spec(toml.replace('restores = "object"', "restores = 1"), "bad.toml"))


def _restoring_pick_and_place():
    from dataclasses import replace

    from revertive.task import TaskGraph

    task = fast_pick_and_place()
    return TaskGraph(task.name, [replace(n, extra={("restores" if k == "carries" else k): v
                                                   for k, v in n.extra.items()}) for n in task],
                     task.start, task.source)


def test_a_displaced_part_the_hand_lost_is_grasped_again_and_restored_before_the_revert():
    # the hand loses a part it `restores` (a push knocked it off a drawer handle; here the object
    # falls out of the hand in pre_place): the revert first grasps the part where it now lies,
    # moves it back to where it was grasped and lets go there, so the re-run nodes start from the
    # state their nominal executions started from (a drawer shut, not 20 cm out)
    burst = WrenchBurst(node="pre_place", after=0.3, duration=0.05, push=(0.0, 0.0, 0.01), drop_object=True)
    r = robot([burst])
    releases = _spy_releases(r)
    ep = Executor().run(_restoring_pick_and_place(), r, WrenchMonitor(), None, np.random.default_rng(0))
    assert ep.success and r.success()
    (rev,) = ep.reverts
    assert rev["target"] == "pre_pick" and rev["put_back_at"] == "pick"
    assert rev["legs"] == 5  # approach, grasp, back to the grasp pose (release), pre_pick's start, home
    assert np.allclose(releases[0][:2], OBJECT[:2], atol=0.01)  # back where it was first grasped
    legs = [e for e in ep.events if e["type"] in ("revert_start", "revert_leg")]
    starts = [e for e in ep.events if e["type"] == "node_start" and e["node"] == "pre_pick"]
    # the approach is re-read from the world: above where the part fell, not where it stood
    assert np.linalg.norm(np.subtract(legs[0]["revert_pose"][:3], starts[0]["goal"][:3])) > 0.02
    assert np.allclose(starts[1]["goal"][:3], starts[0]["goal"][:3], atol=0.01)  # the re-run: as before
    # a part within `restore_tolerance` of where it was grasped, or retrace=False: one straight leg
    for kw in ({"restore_tolerance": 10.0}, {"retrace": False}):
        r2 = robot([burst])
        ep2 = Executor(**kw).run(_restoring_pick_and_place(), r2, WrenchMonitor(), None,
                                 np.random.default_rng(0))
        assert ep2.reverts[0]["legs"] == 1 and ep2.reverts[0]["put_back_at"] is None
    with pytest.raises(ValidationError, match="restore_tolerance"):
        Executor(restore_tolerance=-1.0).run(_restoring_pick_and_place(), robot(), WrenchMonitor())


def test_a_node_whose_precondition_fails_ends_the_episode_instead_of_a_futile_loop():
    r = robot(())
    r.initial_frames["object"][3:] = [np.sin(0.8), 0.0, 0.0, np.cos(0.8)]  # lying tilted by 1.6 rad
    ep = Executor().run(fast_pick_and_place(), r, ScriptedMonitor([]), None, np.random.default_rng(0))
    assert ep.outcome == "precondition_failed" and not ep.success
    assert "'pre_pick' requires object upright" in ep.reason
    assert [e["type"] for e in ep.events if e["type"] in ("precondition_failed", "node_start")] == [
        "precondition_failed"]


def test_the_hand_rests_at_the_end_of_a_revert_before_the_node_re_runs():
    def revert_done(rest):
        ep = Executor(rest_after_revert=rest).run(fast_pick_and_place(), robot(()),
                                                  ScriptedMonitor([("pick", 0.1)]), None, np.random.default_rng(0))
        assert ep.success
        t = next(e["t"] for e in ep.events if e["type"] == "revert_done")
        restart = next(e["t"] for e in ep.events if e["type"] == "node_start" and e["t"] >= t)
        return ep, t, restart

    ep0, t0, s0 = revert_done(0.0)
    ep1, t1, s1 = revert_done(0.3)
    assert s0 == t0 and s1 == t1  # the node re-runs as the revert is done ...
    dt = float(np.median(np.diff(ep1.t)))
    assert abs((t1 - t0) - 0.3) <= dt + 1e-9  # ... 0.3 s later with the rest
    labels = np.asarray(ep1.recording.skill)[(np.asarray(ep1.t) > t0) & (np.asarray(ep1.t) < t1)]
    assert len(labels) > 0 and set(labels) == {"revert:pre_pick"}  # resting samples keep the revert's label
    with pytest.raises(ValidationError, match="rest_after_revert"):
        Executor(rest_after_revert=-1.0).run(fast_pick_and_place(), robot(()), None, None, np.random.default_rng(0))


def test_an_execution_the_monitor_does_not_judge_is_logged_once():
    from revertive.verdict import Verdict

    class Gating:
        """Every pick execution starts 'outside coverage'; the rest are nominal."""

        start_distance = 0.3  # SupportsCoverage: its distances go into the event
        goal_distance = float("nan")

        def start(self, skill):
            self.skill = skill

        def update(self, obs):
            reason = "outside_coverage" if self.skill == "pick" else "nominal"
            return Verdict(obs.t, self.skill, False, float("nan"), float("nan"), float("nan"), reason)

        def stop(self):
            self.skill = None

    ep, r = run(Gating())
    assert ep.success
    gated = [e for e in ep.events if e["type"] == "introspection_unavailable"]
    assert len(gated) == 1 and gated[0]["node"] == "pick" and gated[0]["error"] == "outside_coverage"
    assert gated[0]["start_distance"] == 0.3 and gated[0]["goal_distance"] is None  # NaN: not compared


class _RollsOffTheTable(FakeRobot):
    """The object lies on its side and, after `falls_at` s, drops off the table (z = -1 m)."""

    def __init__(self, falls_at: float) -> None:
        world = pick_and_place_world()
        world["object"][3:] = [np.sin(np.pi / 4), 0.0, 0.0, np.cos(np.pi / 4)]  # on its side
        super().__init__(world, place_frame="place_zone")
        self.falls_at = falls_at

    def observe(self):
        if self.time() >= self.falls_at:
            self.frames["object"][:3] = [0.5, 0.8, -1.0]
        else:  # still rolling towards the edge: the hand waits for it to rest
            self.frames["object"][1] += 0.05 * self.dt
        return super().observe()

    def reachable(self, pose) -> bool:
        return bool(np.asarray(pose)[2] > -0.1)


def test_an_object_that_falls_off_the_table_while_the_hand_waits_ends_the_episode():
    r = _RollsOffTheTable(falls_at=0.8)
    ep = Executor().run(fast_pick_and_place(), r, None, None, np.random.default_rng(0))
    kinds = [e["type"] for e in ep.events]
    assert ep.outcome == "goal_unreachable" and "stand_up_start" not in kinds
    assert "'object', to be stood up," in ep.reason and ep.events[-1]["t"] < 2.0
    # resting where it lies, it is stood up (the fake robot cannot turn it, so the precondition
    # fails again after the two attempts allowed)
    ep2 = Executor().run(fast_pick_and_place(), _RollsOffTheTable(falls_at=1e9), None, None,
                         np.random.default_rng(0))
    assert [e["type"] for e in ep2.events].count("stand_up_start") == 2


class _LyingRecordsContact(FakeRobot):
    """The object lies on its side (the fake robot cannot turn it); records what the executor
    declares about intended contact, with the time, and can trip a reflex at `reflex_at` s."""

    def __init__(self, reflex_at: float | None = None) -> None:
        world = pick_and_place_world()
        world["object"][3:] = [np.sin(np.pi / 4), 0.0, 0.0, np.cos(np.pi / 4)]  # on its side
        bursts = [] if reflex_at is None else [WrenchBurst(after=reflex_at, duration=0.05,
                                                           wrench=(60.0, 0, 0, 0, 0, 0), reflex=True)]
        super().__init__(world, place_frame="place_zone", bursts=bursts)
        self.contact: list[tuple[float, bool]] = []

    def expect_contact(self, expected: bool) -> None:
        self.contact.append((self.time(), expected))


def test_a_stand_up_declares_contact_from_its_grasp_to_its_retreat():
    r = _LyingRecordsContact()
    ep = Executor(max_stand_ups=1).run(fast_pick_and_place(), r, None, None, np.random.default_rng(0))
    assert ep.outcome == "precondition_failed"  # the fake robot cannot right it
    legs = [e for e in ep.events if e["type"] in ("stand_up_start", "stand_up_leg")]
    assert len(legs) == 9  # approach, grasp, lift, turn, carry, set down, retreat, rise, return
    # contact is declared as the grasp's descent starts and withdrawn as the hand rises clear
    assert r.contact == [(legs[1]["t"], True), (legs[7]["t"], False)]


def test_a_reflex_during_a_contact_leg_withdraws_the_declaration():
    r = _LyingRecordsContact(reflex_at=5.0)
    ep = Executor(max_stand_ups=1).run(fast_pick_and_place(), r, None, None, np.random.default_rng(0))
    reflex = next(a for a in ep.anomalies if a["reason"] == "reflex")
    legs = [e["t"] for e in ep.events if e["type"] in ("stand_up_start", "stand_up_leg")]
    assert legs[1] < reflex["t"]  # it fired during a contact leg ...
    assert r.contact[:2] == [(legs[1], True), (reflex["t"], False)]  # ... and contact ended there
    assert r.contact[-1][1] is False


def test_a_robot_without_contact_declarations_runs_stand_ups_as_before():
    class Lying(FakeRobot):
        def __init__(self):
            world = pick_and_place_world()
            world["object"][3:] = [np.sin(np.pi / 4), 0.0, 0.0, np.cos(np.pi / 4)]
            super().__init__(world, place_frame="place_zone")

    ep = Executor(max_stand_ups=1).run(fast_pick_and_place(), Lying(), None, None, np.random.default_rng(0))
    assert ep.outcome == "precondition_failed"
    assert [e["type"] for e in ep.events].count("stand_up_start") == 1


def test_with_still_speed_a_revert_waits_for_the_hand_to_stop_springing_back():
    # A slow-tracking hand pushed 5 cm: stopped at the flag, it drifts back to where it stopped
    # for about a second after the push ends.
    def first_revert(**kw):
        r = FakeRobot(pick_and_place_world(), place_frame="place_zone", tracking_time=0.4,
                      bursts=[WrenchBurst(node="pick", after=0.3, duration=0.3, push=(0.05, 0.0, 0.0))])
        ep = Executor(hold_after_anomaly=0.4, **kw).run(fast_pick_and_place(), r, WrenchMonitor(),
                                                         None, np.random.default_rng(0))
        assert ep.success
        flag = ep.anomalies[0]["t"]
        start = next(e["t"] for e in ep.events if e["type"] == "revert_start")
        t, pos = np.asarray(ep.t), np.asarray(ep.recording.X)[:, :3]
        i = int(np.searchsorted(t, start))
        speed = np.linalg.norm(pos[i] - pos[i - 10]) / (t[i] - t[i - 10])
        return ep, start - flag, speed

    _, wait0, speed0 = first_revert()
    ep, wait, speed = first_revert(still_speed=0.02)
    assert abs(wait0 - 0.4) < 0.02 and speed0 > 0.02  # the hold alone: the hand still moving
    assert wait > wait0 + 0.1 and speed < 0.02  # the revert started once it was still
    assert not any(e["type"] == "still_timeout" for e in ep.events)
    # a hand that never gets still enough: the revert starts still_timeout after the hold
    ep, wait, _ = first_revert(still_speed=1e-9, still_timeout=0.5)
    assert abs(wait - 0.9) < 0.02
    assert [e["type"] for e in ep.events].count("still_timeout") == 1
    for bad in ({"still_speed": 0.0}, {"still_speed": 0.02, "still_turn_rate": -1.0},
                {"still_speed": 0.02, "still_timeout": -1.0}):
        with pytest.raises(ValidationError, match=next(iter(bad)) if len(bad) == 1 else list(bad)[1]):
            Executor(**bad).run(fast_pick_and_place(), robot(()), None, None, np.random.default_rng(0))


class _SeenPose(FakeRobot):
    """Reports `offset(t)` added to the hand's position (None: a dropout, no pose at all)."""

    def __init__(self, offset, **kw):
        super().__init__(pick_and_place_world(), place_frame="place_zone", **kw)
        self.offset = offset

    def observe(self):
        obs = super().observe()
        extra = self.offset(obs.t)
        pose = obs.pose.copy()
        if extra is None:
            pose[:] = np.nan
        else:
            pose[:3] += extra
        return dataclasses.replace(obs, pose=pose)


def test_the_still_check_judges_the_latest_tenth_of_a_second_and_waits_through_pose_dropouts():
    # A wrench-only burst: the hand itself never moves, so the revert starts when the hold ends
    # (0.45 s: not a whole number of windows after the flag).
    def revert_wait(offset):
        r = _SeenPose(offset, bursts=[WrenchBurst(node="pick", after=0.3, duration=0.3)])
        ep = Executor(hold_after_anomaly=0.45, still_speed=0.02).run(
            fast_pick_and_place(), r, WrenchMonitor(), None, np.random.default_rng(0))
        assert ep.success
        flag = ep.anomalies[0]["t"]
        return flag, next(e["t"] for e in ep.events if e["type"] == "revert_start") - flag

    flag, wait = revert_wait(lambda t: np.zeros(3))
    assert abs(wait - 0.45) < 0.02
    # seen drifting at 0.1 m/s from 30 ms before the hold's end for 0.3 s: the revert waits
    # until a whole window after the drift, however the windows fall
    until = flag + 0.45

    def drift(t):
        return np.array([0.1 * min(max(t - (until - 0.03), 0.0), 0.3), 0.0, 0.0])

    assert 0.45 - 0.03 + 0.3 + 0.05 < revert_wait(drift)[1] < 0.45 - 0.03 + 0.3 + 0.15
    # no pose from 50 ms before the hold's end for 0.25 s: no crash, and the wait restarts
    _, wait = revert_wait(lambda t: None if until - 0.05 <= t < until + 0.2 else np.zeros(3))
    assert 0.45 + 0.2 + 0.05 < wait < 0.45 + 0.2 + 0.15


def test_with_still_for_a_revert_waits_past_the_turns_of_a_swinging_hand():
    # Seen swinging about its hold pose after the flag (a strike's spring-back: 3 cm, 1.3 s
    # period, decaying in 0.6 s). At each turn the hand is slow for a moment though far from
    # the hold pose: the first-still-window rule starts the revert there, still_for waits.
    def revert_start(still_for):
        flag = []

        def swing(t):
            if not flag:
                return np.zeros(3)
            s = max(t - flag[0], 0.0)
            return np.array([0.03 * np.exp(-s / 0.6) * np.sin(4.8 * s), 0.0, 0.0])

        class Flagged(_SeenPose):
            def stop(self):
                if not flag:
                    flag.append(self._t)
                super().stop()

        r = Flagged(swing, bursts=[WrenchBurst(node="pick", after=0.3, duration=0.3)])
        ep = Executor(hold_after_anomaly=0.3, still_speed=0.02, still_for=still_for).run(
            fast_pick_and_place(), r, WrenchMonitor(), None, np.random.default_rng(0))
        assert ep.success
        start = next(e["t"] for e in ep.events if e["type"] == "revert_start")
        return start - flag[0], abs(swing(start)[0])

    wait0, off0 = revert_start(0.0)
    wait, off = revert_start(0.2)
    assert off0 > 0.015  # at the first turn, 1.8 cm from the hold pose
    assert off < off0 / 3 and wait > wait0 + 0.5  # two turns later, the swing died down
    for bad, match in (({"still_speed": 0.02, "still_for": -0.1}, "still_for"),
                       ({"still_for": 0.2}, "still_for=0.2 needs a still_speed"),
                       ({"still_speed": 0.02, "still_for": 3.0},
                        "must be shorter than still_timeout=3 s")):
        with pytest.raises(ValidationError, match=match):
            Executor(**bad).run(fast_pick_and_place(), robot(()), None, None,
                                np.random.default_rng(0))


def test_the_still_time_counts_windows_ending_in_it_and_restarts_after_a_dropout():
    # A hand that never moves: the revert starts still_for after the first still window
    # (0.1 s after the flag), or when the hold ends if that is later (0.3 s here).
    def revert_wait(still_for, offset=lambda t: np.zeros(3)):
        r = _SeenPose(offset, bursts=[WrenchBurst(node="pick", after=0.3, duration=0.3)])
        ep = Executor(hold_after_anomaly=0.3, still_speed=0.02, still_for=still_for).run(
            fast_pick_and_place(), r, WrenchMonitor(), None, np.random.default_rng(0))
        assert ep.success
        flag = ep.anomalies[0]["t"]
        return flag, next(e["t"] for e in ep.events if e["type"] == "revert_start") - flag

    flag, wait = revert_wait(0.05)
    assert wait == pytest.approx(0.3, abs=0.011)  # the hold is the longer wait
    assert revert_wait(0.5)[1] == pytest.approx(0.1 + 0.5, abs=0.011)
    # a dropout 0.4 s after the flag, in the still time: the windows start again after it
    _, wait = revert_wait(0.5, lambda t: None if abs(t - (flag + 0.4)) < 0.004 else np.zeros(3))
    assert wait == pytest.approx(0.4 + 0.1 + 0.5, abs=0.011)
