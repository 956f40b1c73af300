"""The policy registry and what the executor does on a flag under each response: carry on
(`none`), stop (`stop`), recover (`retry`, `restart`, `revert`, `learned`); and the collision reflex."""

from __future__ import annotations

import numpy as np
import pytest

from helpers.task import (
    ScriptedMonitor,
    WrenchMonitor,
    fast_pick_and_place,
    knocked_out_in_transport_robot,
    pick_and_place_world,
)
from revertive.exceptions import ValidationError
from revertive.robot import SupportsReflexRecovery
from revertive.task import Executor
from revertive.task.policies import POLICIES, Policy, Response, make_policy
from revertive.testing import FakeRobot, WrenchBurst

NODES = ["pre_pick", "pick", "pre_pick_again", "pre_place", "place"]


def robot(bursts=()):
    return FakeRobot(pick_and_place_world(), place_frame="place_zone", bursts=list(bursts))


def run(policy, monitor=None, bursts=(), r=None, **kw):
    r = robot(bursts) if r is None else r
    ep = Executor(**kw).run(fast_pick_and_place(), r, monitor, make_policy(policy) if isinstance(policy, str)
                            else policy, np.random.default_rng(0))
    return ep, r


def test_registry_names_every_policy_and_builds_it():
    assert list(POLICIES) == ["none", "stop", "retry", "restart", "revert", "learned"]
    for name in POLICIES:
        assert make_policy(name).name == name
    assert make_policy("none").response is Response.IGNORE
    assert make_policy("stop").response is Response.STOP
    assert make_policy("revert", use_conditions=False).use_conditions is False
    assert make_policy("learned", prior="none").prior == "none"


def test_registry_errors_name_the_policy_or_parameter_and_the_allowed_values():
    with pytest.raises(ValidationError, match=r"unknown recovery policy 'chart'; allowed: \['none', 'stop'"):
        make_policy("chart")
    with pytest.raises(ValidationError, match=r"'retry' has no parameter\(s\) \['use_conditions'\]; allowed: \[\]"):
        make_policy("retry", use_conditions=True)
    with pytest.raises(ValidationError, match=r"allowed: \['prior', 'prior_strength', 'use_conditions'\]"):
        make_policy("learned", strength=1.0)


def test_a_policy_without_the_hooks_is_a_clear_error():
    class TargetOnly:
        name = "target_only"

        def select_target(self, task, node, world, rng):
            return node

    with pytest.raises(ValidationError, match=r"TargetOnly lacks \['response', 'escalates', 'on_arrival', 'update'\]"):
        run(TargetOnly())


def test_none_records_each_run_of_flags_once_and_carries_on():
    bursts = [WrenchBurst(node="pick", after=0.3, duration=0.05), WrenchBurst(node="pre_place", after=0.2,
                                                                              duration=0.05)]
    ep, r = run("none", WrenchMonitor(), bursts)
    assert ep.policy == "none" and ep.outcome == "success" and r.success()
    assert ep.nodes_completed() == NODES  # each node ran once: nothing reverted
    assert ep.reverts == []
    # the bursts last 5 samples each: one anomaly per burst, each logged as ignored
    assert [(a["node"], a["reason"]) for a in ep.anomalies] == [("pick", "threshold"), ("pre_place", "threshold")]
    assert [e["node"] for e in ep.events if e["type"] == "anomaly_ignored"] == ["pick", "pre_place"]
    assert not any(e["type"] in ("anomaly", "revert_start", "anomaly_stopped") for e in ep.events)


def test_none_is_the_counterfactual_of_a_revert_on_the_same_disturbance():
    blind, r_blind = run("none", WrenchMonitor(), r=knocked_out_in_transport_robot(np.random.default_rng(4)))
    saved, r_saved = run("revert", WrenchMonitor(), r=knocked_out_in_transport_robot(np.random.default_rng(4)))
    # the object fell out in pre_place: carrying on places nothing; the revert picks it up again
    assert [a["node"] for a in blind.anomalies] == ["pre_place"]
    assert blind.outcome == "task_failed" and r_blind.success() is False
    assert saved.anomalies[0]["t"] == blind.anomalies[0]["t"]  # identical until the policies act
    assert saved.outcome == "success" and r_saved.success() is True


def test_stop_ends_the_episode_at_the_first_flag():
    ep, r = run("stop", ScriptedMonitor([("pre_place", 0.2), ("place", 0.1)]))
    assert ep.outcome == "anomaly_stopped" and not ep.success
    assert "policy 'stop'" in ep.reason
    assert ep.reverts == [] and len(ep.anomalies) == 1
    assert ep.nodes_completed() == ["pre_pick", "pick", "pre_pick_again"]
    assert np.allclose(r.target, r.pose)  # the robot was stopped


def test_restart_reverts_to_the_first_node():
    ep, r = run("restart", ScriptedMonitor([("pre_place", 0.2)]))
    assert ep.success and r.success()
    (rev,) = ep.reverts
    assert rev["node"] == "pre_place" and rev["target"] == "pre_pick" and rev["outcome"] == "recovered"
    assert ep.nodes_completed() == NODES[:3] + NODES


def test_a_reflex_is_recovered_then_handled_as_a_flag():
    r = robot([WrenchBurst(node="pick", after=0.3, duration=0.05, reflex=True)])
    assert isinstance(r, SupportsReflexRecovery)
    ep, _ = run("revert", None, r=r)
    assert ep.success and r.success()
    assert r.n_reflex_recoveries == 1
    (a,) = ep.anomalies
    assert a["node"] == "pick" and a["reason"] == "reflex"
    assert [(e["type"], e.get("reason")) for e in ep.events if e["type"] == "anomaly"] == [("anomaly", "reflex")]
    (rev,) = ep.reverts
    assert rev["node"] == "pick" and rev["target"] == "pre_pick" and rev["outcome"] == "recovered"


def test_a_reflex_during_the_hold_after_a_flag_is_part_of_that_anomaly():
    flagged = WrenchBurst(node="pick", after=0.3, duration=0.05)
    alone, _ = run("revert", WrenchMonitor(), [flagged])
    t_flag = alone.anomalies[0]["t"]
    # the flagged push goes on and trips the reflex 0.2 s into the 1 s hold
    bursts = [WrenchBurst(node="pick", after=0.3, duration=0.05),
              WrenchBurst(node=None, after=t_flag + 0.2, duration=0.05, wrench=(0.0,) * 6, reflex=True)]
    ep, r = run("revert", WrenchMonitor(), bursts)
    assert ep.success and r.n_reflex_recoveries == 1
    assert [(a["node"], a["reason"]) for a in ep.anomalies] == [("pick", "threshold")]
    (held,) = [e for e in ep.events if e["type"] == "reflex_in_hold"]
    assert held["node"] == "pick" and held["t"] > t_flag
    (rev,) = ep.reverts
    assert rev["outcome"] == "recovered"
    # the hold restarted at the reflex: the revert starts a full hold after it
    (start,) = [e for e in ep.events if e["type"] == "revert_start"]
    assert start["t"] >= held["t"] + 1.0 - 1e-9


def test_under_stop_a_reflex_is_recovered_and_the_episode_stops():
    r = robot([WrenchBurst(node="pick", after=0.3, duration=0.05, reflex=True)])
    ep, _ = run("stop", None, r=r)
    assert ep.outcome == "anomaly_stopped" and r.n_reflex_recoveries == 1


def test_under_none_a_reflex_ends_the_episode():
    r = robot([WrenchBurst(node="pick", after=0.3, duration=0.05, reflex=True)])
    ep, _ = run("none", WrenchMonitor(threshold=1e9), r=r)
    assert ep.outcome == "reflex_stop" and not ep.success
    assert r.n_reflex_recoveries == 0 and r.reflex_active
    assert "'pick'" in ep.reason and "policy 'none' does not recover" in ep.reason
    assert [a["reason"] for a in ep.anomalies] == ["reflex"]
    assert [e["type"] for e in ep.events[-2:]] == ["reflex_stop", "end"]


def test_a_robot_that_cannot_recover_from_its_reflex_ends_the_episode():
    class NoRecovery:
        """Every Robot method of a FakeRobot, without `recover_from_reflex`."""

        def __init__(self, inner):
            self.inner = inner

        def __getattr__(self, name):
            if name == "recover_from_reflex":
                raise AttributeError(name)
            return getattr(self.inner, name)

    inner = robot([WrenchBurst(node="pick", after=0.3, duration=0.05, reflex=True)])
    r = NoRecovery(inner)
    assert not isinstance(r, SupportsReflexRecovery)
    ep = Executor().run(fast_pick_and_place(), r, None, make_policy("revert"), np.random.default_rng(0))
    assert ep.outcome == "reflex_stop"
    assert "cannot be told to recover (no recover_from_reflex)" in ep.reason
    assert ep.reverts == []


def test_custom_policies_subclass_the_defaults():
    class Forgetful(Policy):
        name = "forgetful"

    ep, _ = run(Forgetful(), ScriptedMonitor([("pick", 0.2)]))
    assert ep.success and ep.policy == "forgetful"
    assert [r["target"] for r in ep.reverts] == ["pick"]  # the default target: the failed node
