"""Recovery policies, including the learned (Thompson sampling) one."""

from __future__ import annotations

import numpy as np
import pytest

from helpers.task import (
    WrenchMonitor,
    fast_pick_and_place,
    knocked_out_in_transport_robot,
    wrong_chart_pick_and_place,
)
from revertive.exceptions import FileFormatError
from revertive.task import (
    Executor,
    LearnedRevertPolicy,
    RetryPolicy,
    RevertPolicy,
    candidate_targets,
)


def test_candidates_are_the_node_and_what_comes_before_it():
    task = fast_pick_and_place()
    assert candidate_targets(task, "pick") == ["pick", "pre_pick"]
    assert candidate_targets(task, "place") == ["place", "pre_place", "pre_pick_again", "pick", "pre_pick"]


def test_revert_and_retry_policies():
    task = fast_pick_and_place()
    assert RevertPolicy().select_target(task, "pick", {}, None) == "pre_pick"
    assert RetryPolicy().select_target(task, "pick", {}, None) == "pick"


def test_learned_policy_prior_follows_the_chart():
    task = fast_pick_and_place()
    pol = LearnedRevertPolicy(prior="chart", prior_strength=50.0)
    rng = np.random.default_rng(0)
    picks = [pol.select_target(task, "pick", {}, rng) for _ in range(50)]
    assert picks.count("pre_pick") >= 45
    flat = LearnedRevertPolicy(prior="none")
    picks = [flat.select_target(task, "pick", {}, rng) for _ in range(200)]
    assert 70 < picks.count("pre_pick") < 130


def episodes(policy, n, seed=0):
    task = wrong_chart_pick_and_place()
    out = []
    for rng in map(np.random.default_rng, np.random.SeedSequence(seed).spawn(n)):
        robot = knocked_out_in_transport_robot(rng)
        ep = Executor(max_recoveries_per_node=2).run(task, robot, WrenchMonitor(), policy, rng)
        policy.update(ep)
        out.append(ep)
    return out


def test_learned_policy_learns_where_to_revert_when_the_chart_is_wrong():
    # The wrong chart alone never recovers: re-running `pre_place` carries nothing to the zone.
    chart_eps = episodes(RevertPolicy(), 5)
    assert all(ep.reverts[0]["target"] == "pre_place" and not ep.success for ep in chart_eps)
    pol = LearnedRevertPolicy(prior="chart", prior_strength=2.0)
    eps = episodes(pol, 30)
    success = np.array([ep.success for ep in eps])
    assert success[-10:].mean() > success[:10].mean()
    assert success[-10:].mean() >= 0.7
    means = pol.expected("pre_place")
    assert max(means, key=means.get) in ("pick", "pre_pick")
    assert means["pre_place"] < 0.5


def test_learned_policy_json_round_trip(tmp_path):
    pol = LearnedRevertPolicy()
    episodes(pol, 4)
    back = LearnedRevertPolicy.load(pol.save(tmp_path / "policy.json"))
    assert back.counts_ == pol.counts_ and back.prior_applied_ == pol.prior_applied_
    task = fast_pick_and_place()
    a = [pol.select_target(task, "place", {}, np.random.default_rng(5)) for _ in range(5)]
    b = [back.select_target(task, "place", {}, np.random.default_rng(5)) for _ in range(5)]
    assert a == b
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(FileFormatError, match="not a LearnedRevertPolicy file"):
        LearnedRevertPolicy.load(tmp_path / "bad.json")
