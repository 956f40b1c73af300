"""The campaign runner: order-free seeding, resume without loss or duplicates, executor equality."""

from __future__ import annotations

import dataclasses
import json
import sys

import numpy as np
import pytest

from revertive.exceptions import ValidationError
from revertive.experiments.campaign import (
    TrialSpec,
    load_records,
    record_path,
    run_campaign,
    strip_runtime,
)
from revertive.experiments.conditions import CampaignPlan


def noisy_trial(spec: TrialSpec, context: dict) -> dict:
    """A cheap stand-in for a simulated trial: a pure function of the spec's random stream."""
    rng = spec.rng()
    draws = rng.normal(size=context.get("n", 8))
    if spec.index in context.get("fail_indices", ()):
        raise RuntimeError(f"scripted failure of trial {spec.index}")
    return {"draws": draws.tolist(), "success": bool(draws[0] > 0)}


def _plan(n: int = 3) -> CampaignPlan:
    return CampaignPlan(
        tasks=("pick_and_place",),
        models=("hmm", "shdp"),
        trials={("pick_and_place", "human", "one_per_node"): n},
        seed=7,
    )


def test_seeds_are_paired_across_models_and_policies_and_independent_of_order():
    specs = _plan().specs()
    by_id = {s.trial_id: s for s in specs}
    assert len(specs) == 2 * 2 * 3  # models x policies (none, revert) x trials
    hmm = by_id["pick_and_place/human/one_per_node/hmm/revert/s7-001"]
    shdp = by_id["pick_and_place/human/one_per_node/shdp/revert/s7-001"]
    blind = by_id["pick_and_place/human/one_per_node/hmm/none/s7-001"]
    assert hmm.seed() == shdp.seed() == blind.seed() and blind.policy == "none"
    assert np.array_equal(hmm.rng().normal(size=4), shdp.rng().normal(size=4))
    assert np.array_equal(hmm.rng().normal(size=4), blind.rng().normal(size=4))
    assert hmm.seed() != by_id["pick_and_place/human/one_per_node/hmm/revert/s7-002"].seed()
    assert [s.seed() for s in reversed(specs)] == [s.seed() for s in specs][::-1]
    assert {s.config_hash for s in specs} == {_plan().config_hash()}


def test_condition_two_keeps_its_stop_row():
    plan = CampaignPlan(tasks=("drawer",), models=("hmm",), policies=("none", "retry", "revert"),
                        trials={("drawer", "human", "no_recovery"): 2,
                                ("drawer", "human", "one_per_node"): 1})
    by_cond = {}
    for s in plan.specs():
        by_cond.setdefault(s.condition, set()).add(s.policy)
    assert by_cond == {"no_recovery": {"stop"}, "one_per_node": {"none", "retry", "revert"}}


def test_configuration_hash_names_every_field_and_bad_choices_name_the_allowed_values():
    plan = _plan()
    assert plan.config_hash() == _plan().config_hash()
    other = dataclasses.replace(plan, seed=8)
    assert other.config_hash() != plan.config_hash()
    assert other.differences(plan.to_dict()) == ["seed: 7 -> 8"]
    for name, value, allowed in (("policies", ("none", "revrt"), "learned"),
                                 ("regime", "soft", "paper, hard"),
                                 ("wrench", "imu", "ft, joint_torque")):
        with pytest.raises(ValidationError, match=f"{name}.*allowed values.*{allowed}"):
            dataclasses.replace(plan, **{name: value})


def test_inline_and_process_pool_give_identical_records(tmp_path):
    specs = _plan().specs()
    run_campaign(specs, noisy_trial, tmp_path / "a", n_workers=1, progress=False)
    run_campaign(specs, noisy_trial, tmp_path / "b", n_workers=2, progress=False)
    a, b = load_records(tmp_path / "a"), load_records(tmp_path / "b")
    assert len(a) == len(specs)
    assert strip_runtime(a) == strip_runtime(b)


def test_resume_loses_nothing_and_duplicates_nothing(tmp_path):
    specs = _plan(4).specs()
    out = tmp_path / "r"
    # First run: two trials fail (as if killed), a third record is damaged on disk afterwards.
    prog = run_campaign(
        specs, noisy_trial, out, context={"fail_indices": (1, 3)}, n_workers=1, progress=False
    )
    assert prog.failed == 8 and prog.done == 8  # indices 1 and 3, for both models and policies
    damaged = record_path(out, specs[0].trial_id)
    damaged.write_text(damaged.read_text()[:20])
    before = {p.name: p.read_text() for p in (out / "trials").glob("*.json") if p != damaged}
    prog = run_campaign(specs, noisy_trial, out, n_workers=1, progress=False)
    assert prog.skipped == 7 and prog.done == 9 and prog.failed == 0
    records = load_records(out)
    assert sorted(r["spec"]["trial_id"] for r in records) == sorted(s.trial_id for s in specs)
    for name, text in before.items():  # finished records were not redone
        assert (out / "trials" / name).read_text() == text
    fresh = tmp_path / "fresh"
    run_campaign(specs, noisy_trial, fresh, n_workers=1, progress=False)
    assert strip_runtime(records) == strip_runtime(load_records(fresh))
    for p in (fresh / "trials").glob("*.json"):  # the records' bytes: how they ran is apart
        assert (out / "trials" / p.name).read_bytes() == p.read_bytes()
    assert all("wall_s" in r["runtime"] for r in records)


def test_the_code_that_ran_a_trial_is_kept_beside_its_record_not_in_it(tmp_path):
    specs = _plan(1).specs()
    run_campaign(specs, noisy_trial, tmp_path / "plain", n_workers=1, progress=False)
    run_campaign(specs, noisy_trial, tmp_path / "stamped", n_workers=1, progress=False,
                 runtime_extra={"code": "0123456789abcdef"})
    for spec in specs:  # the records' bytes do not depend on the stamp
        plain, stamped = (record_path(tmp_path / d, spec.trial_id) for d in ("plain", "stamped"))
        assert plain.read_bytes() == stamped.read_bytes()
    assert {r["runtime"]["code"] for r in load_records(tmp_path / "stamped")} == {"0123456789abcdef"}
    assert all("code" not in r["runtime"] for r in load_records(tmp_path / "plain"))


def test_duplicate_trial_ids_are_rejected(tmp_path):
    spec = _plan(1).specs()[0]
    with pytest.raises(ValueError, match="duplicate trial ids"):
        run_campaign([spec, spec], noisy_trial, tmp_path, progress=False)


def test_records_are_plain_json(tmp_path):
    specs = _plan(1).specs()
    run_campaign(specs, noisy_trial, tmp_path, n_workers=1, progress=False)
    rec = json.loads(record_path(tmp_path, specs[0].trial_id).read_text())
    assert rec["status"] == "ok" and rec["spec"]["trial_id"] == specs[0].trial_id


def test_ray_executor_matches_local(tmp_path):
    ray = pytest.importorskip("ray")
    # Ray workers cannot import this test module by name: ship its functions by value.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    specs = _plan(2).specs()
    run_campaign(specs, noisy_trial, tmp_path / "local", n_workers=1, progress=False)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        run_campaign(specs, noisy_trial, tmp_path / "ray", executor="ray", progress=False)
    finally:
        ray.shutdown()
    assert strip_runtime(load_records(tmp_path / "local")) == strip_runtime(
        load_records(tmp_path / "ray")
    )


def test_plan_carries_revert_monitoring_into_every_trial():
    plan = CampaignPlan(tasks=("drawer",), trials={("drawer", "human", "one_per_node"): 2})
    assert {s.params["monitor_reverts"] for s in plan.specs()} == {False}  # the paper's protocol
    assert {s.params["escalate_after"] for s in plan.specs()} == {2}
    with pytest.raises(ValidationError, match="escalate_after"):
        dataclasses.replace(plan, escalate_after=0)
    assert plan.threshold_confidence == 0.95  # a training setting: not a trial parameter
    with pytest.raises(ValidationError, match="threshold_confidence"):
        dataclasses.replace(plan, threshold_confidence=1.0)
    assert plan.outlier_ratio == 10.0  # a training setting too
    with pytest.raises(ValidationError, match="outlier_ratio"):
        dataclasses.replace(plan, outlier_ratio=0.5)
    on = dataclasses.replace(plan, monitor_reverts=True).scaled(0.5)
    assert on.monitor_reverts and {s.params["monitor_reverts"] for s in on.specs()} == {True}


def test_training_sequences_keep_revert_motions_only_when_asked():
    from revertive.experiments.pipeline import training_sequences
    from revertive.recording import Recording

    labels = np.array(["pick"] * 5 + ["revert:pick"] * 5 + ["pick"] * 5, dtype=object)
    t = np.arange(15) * 0.005
    events = [{"t": 0.0, "type": "node_start", "node": "pick", "goal": [1.0, 0, 0, 0, 0, 0, 1]},
              {"t": t[5], "type": "revert_start", "node": "pick", "skill": "revert:pick",
               "revert_pose": [2.0, 0, 0, 0, 0, 0, 1]},
              {"t": t[9], "type": "node_start", "node": "pick", "goal": [3.0, 0, 0, 0, 0, 0, 1]}]
    rec = Recording(t, np.zeros((15, 13)), labels, events)
    with_reverts, goals = training_sequences([rec] * 3, None, min_revert=3)
    assert set(with_reverts) == {"pick", "revert:pick"} and len(with_reverts["pick"]) == 6
    assert [g[0] for g in goals["pick"][:2]] == [1.0, 3.0] and goals["revert:pick"][0][0] == 2.0
    assert set(training_sequences([rec] * 3, None, min_revert=3, reverts=False)[0]) == {"pick"}
    assert set(training_sequences([rec] * 2, None, min_revert=3)[0]) == {"pick"}  # too few reverts
    capped, capped_goals = training_sequences([rec] * 3, 4, min_revert=3)
    assert len(capped["pick"]) == 4 and len(capped["revert:pick"]) == 3
    assert len(capped_goals["pick"]) == 4


def test_a_revert_frame_names_its_own_library_folder_and_none_keeps_the_old_names():
    from revertive.experiments.pipeline import _library_name
    from revertive.introspection import SkillLibrary

    training = {"n_demos": 10, "revert_models": True}
    plain = SkillLibrary(model="shdp", frame="goal")
    path = SkillLibrary(model="shdp", frame="goal", skill_frames={"revert:": "path"})
    # the folder of a library without skill_frames is named as before the option existed (the
    # name 01fba68 gave it)
    assert _library_name(plain, training) == "shdp-f2-goal-c6d64d3d76d0589fe"
    assert _library_name(path, training) != _library_name(plain, training)
    tared = SkillLibrary(model="shdp", frame="goal", skill_frames={"revert:": "path"},
                         skill_tare_samples={"revert:": 10})
    assert _library_name(tared, training) not in (_library_name(path, training),
                                                   _library_name(plain, training))
    allowed = SkillLibrary(model="shdp", frame="goal", skill_frames={"revert:": "path"},
                           skill_wrench_allowance={"revert:": 10})
    assert _library_name(allowed, training) not in (_library_name(path, training),
                                                     _library_name(tared, training))
    floored = SkillLibrary(model="shdp", frame="goal", skill_frames={"revert:": "path"},
                           skill_wrench_allowance={"revert:": 10},
                           skill_noise_floor={"revert:": 0.002})
    assert _library_name(floored, training) != _library_name(allowed, training)


_KILLABLE = """
import sys, time
from revertive.experiments.campaign import run_campaign
from revertive.experiments.conditions import CampaignPlan

def slow_trial(spec, context):
    time.sleep(0.15)  # long enough for the kill to land mid-campaign
    draws = spec.rng().normal(size=6)
    return {"draws": draws.tolist(), "success": bool(draws[0] > 0)}

plan = CampaignPlan(tasks=("pick_and_place",), models=("hmm", "shdp"), seed=5,
                    trials={("pick_and_place", "human", "one_per_node"): 4})
run_campaign(plan.specs(), slow_trial, sys.argv[1], n_workers=1, progress=False)
"""


def _n_records(out) -> int:
    return len(list((out / "trials").glob("*.json"))) if (out / "trials").is_dir() else 0


@pytest.mark.slow  # three interpreters start: about 35 s on 2 busy cores
def test_killed_twice_then_resumed_gives_the_records_of_an_uninterrupted_run(tmp_path):
    import os
    import signal
    import subprocess
    import time

    def start(out):
        return subprocess.Popen([sys.executable, "-c", _KILLABLE, str(out)], env=os.environ.copy())

    straight = tmp_path / "straight"
    assert start(straight).wait(timeout=300) == 0
    total = _n_records(straight)
    assert total == 2 * 2 * 4
    out = tmp_path / "killed"
    for _ in range(2):
        proc, before = start(out), _n_records(out)
        deadline = time.monotonic() + 300
        while _n_records(out) < before + 3 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert proc.poll() is None, "the campaign ended before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        assert before < _n_records(out) < total
    assert start(out).wait(timeout=300) == 0
    names = sorted(p.name for p in (straight / "trials").glob("*.json"))
    assert names == sorted(p.name for p in (out / "trials").glob("*.json"))
    for name in names:
        assert (out / "trials" / name).read_bytes() == (straight / "trials" / name).read_bytes()
