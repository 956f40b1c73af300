"""End to end on the simulator: prepare a task, run a tiny campaign under both executors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from revertive.experiments.campaign import load_records, run_campaign, strip_runtime
from revertive.experiments.conditions import CampaignPlan
from revertive.experiments.pipeline import prepare_task
from revertive.experiments.report import write_report
from revertive.experiments.trial import simulated_trial

pytestmark = [pytest.mark.slow, pytest.mark.sim]


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    root = tmp_path_factory.mktemp("artefacts")
    return prepare_task("pick_and_place", root, models=("hmm",), n_demos=4, seed=3, n_jobs=1,
                        revert_models=True)


def test_preparation_in_two_processes_records_the_same_as_in_one(prepared, tmp_path):
    # demonstrations and training runs go to worker processes: each is seeded by its own
    # index, so the recordings must not depend on how many processes made them
    from revertive.io import Dataset

    twice = prepare_task("pick_and_place", tmp_path, models=("hmm",), n_demos=4, seed=3,
                         n_jobs=2, revert_models=True)
    for sub in ("demos", "training"):
        one, two = Dataset.open(prepared.root / sub), Dataset.open(twice.root / sub)
        assert sorted(one.names) == sorted(two.names) and len(one.names) >= 4
        for name in one.names:
            a, b = one.load(name), two.load(name)
            assert np.array_equal(a.t, b.t) and np.array_equal(a.X, b.X), (sub, name)
            assert a.events == b.events and list(a.skill) == list(b.skill), (sub, name)
    skills = [json.loads((p.libraries["hmm"] / "manifest.json").read_text())["skills"]
              for p in (prepared, twice)]
    assert skills[0] == skills[1]  # the same models and thresholds


def _plan() -> CampaignPlan:
    return CampaignPlan(
        tasks=("pick_and_place",), models=("hmm",),
        trials={("pick_and_place", "human", "nominal"): 1,
                ("pick_and_place", "human", "one_per_node"): 2,
                ("pick_and_place", "tool", "many_per_node"): 1},
        anomalies_per_node=2, seed=11, monitor_reverts=True,
    )


def test_prepared_artefacts_are_reused(prepared, tmp_path):
    from revertive.experiments.pipeline import RECIPE_KEY
    from revertive.io import Dataset

    calls = []
    # reuse checks each recording's recipe (stamped by the worker that recorded it) against
    # the one this code would record it with: a mismatch would raise StaleArtefactError
    again = prepare_task("pick_and_place", prepared.root.parent, models=("hmm",), n_demos=4, seed=3,
                         revert_models=True, progress=lambda *a: calls.append(a))
    assert again == prepared
    training = Dataset.open(prepared.root / "training")
    recipes = {name: training.load(name).metadata[RECIPE_KEY] for name in training.names}
    kinds = {kind: [r for n, r in recipes.items() if n.startswith(kind)]
             for kind in ("nominal", "revert", "disturbed")}
    assert all(kinds.values())  # (runs that failed physically are left out)
    assert all(r == {"disturbances": [], "env_options": {}, "flag_times": {}}
               for r in kinds["nominal"])
    assert all(r["flag_times"] and not r["disturbances"] for r in kinds["revert"])
    assert all(len(r["disturbances"]) == 5 for r in kinds["disturbed"])  # a push in every node
    # the progress hook (the demo's and reproduce's preparation bars) sees every stage finish
    last = {stage: (done, total) for stage, done, total in calls}
    assert last["pick_and_place: demonstrations"] == (4, 4)
    assert last["pick_and_place: training runs"] == (12, 12)
    assert last["pick_and_place: libraries"] == (1, 1)
    lib_manifest = json.loads((prepared.libraries["hmm"] / "manifest.json").read_text())
    names = {s["name"] for s in lib_manifest["skills"]}
    assert {"pre_pick", "pick", "pre_pick_again", "pre_place", "place"} <= names
    assert any(n.startswith("revert:") for n in names)  # revert motions have their own models


def test_campaign_is_identical_under_local_pool_and_ray(prepared, tmp_path):
    ray = pytest.importorskip("ray")
    specs = _plan().specs()
    ctx = {"prepared": {"pick_and_place": prepared.to_dict()}}
    run_campaign(specs, simulated_trial, tmp_path / "local", context=ctx, n_workers=2, progress=False)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        run_campaign(specs, simulated_trial, tmp_path / "ray", context=ctx, executor="ray",
                     progress=False)
    finally:
        ray.shutdown()
    local, remote = load_records(tmp_path / "local"), load_records(tmp_path / "ray")
    assert [r["status"] for r in local] == ["ok"] * len(specs), [r.get("error") for r in local]
    assert strip_runtime(local) == strip_runtime(remote)
    by_cond = {r["spec"]["condition"]: r["result"] for r in local}
    assert by_cond["nominal"]["disturbances"] == []
    disturbed = by_cond["one_per_node"]
    assert {d["node"] for d in disturbed["disturbances"]} <= {"pre_pick", "pick", "pre_pick_again",
                                                              "pre_place", "place"}
    assert len(disturbed["disturbances"]) >= 1
    summary = write_report(tmp_path / "local")
    assert summary["n_records"] == len(specs)
    assert (tmp_path / "local" / "report.html").is_file()


def test_tool_strike_training_runs_are_recorded_and_get_their_own_libraries(prepared):
    from revertive.experiments.conditions import CampaignPlan
    from revertive.io import Dataset

    struck = prepare_task("pick_and_place", prepared.root.parent, models=("hmm",), n_demos=4,
                          seed=3, revert_models=True, n_struck_runs=1)
    names = Dataset.open(prepared.root / "training").names
    assert "struck_s3_000" in names  # a run with a tool strike in every node (it succeeded)
    assert "struck_s3_001" not in names
    assert struck.libraries["hmm"] != prepared.libraries["hmm"]
    assert struck.libraries["hmm"].name.startswith("hmm-f2-goal-c")  # then the configuration hash
    assert CampaignPlan().strike_training_runs is False  # the committed campaigns' setting


def test_paired_policies_see_the_same_trial_until_the_first_flag(prepared):
    """`none` and `revert` on one spec: same layout, noise and disturbance draws until revert acts."""
    import numpy as np

    from revertive.experiments import trial as trial_module
    from revertive.task import Executor
    from revertive.task.policies import make_policy

    plan = CampaignPlan(tasks=("pick_and_place",), models=("hmm",), seed=11,
                        policies=("none", "revert"),
                        trials={("pick_and_place", "human", "one_per_node"): 1})
    specs = {s.policy: s for s in plan.specs()}
    graph = prepared.graph()
    library = trial_module._library(str(prepared.libraries["hmm"]))
    runs = {}
    for policy, spec in specs.items():
        rng = spec.rng()
        schedule = trial_module.disturbance_schedule(spec, [n.name for n in graph], rng)
        episode, env = trial_module.simulate_episode(
            graph, spec.task, spec.seed(), schedule, library.monitor(debounce=10, warmup=5),
            make_policy(policy), Executor(), rng)
        runs[policy] = (episode, env)
    (blind, blind_env), (revert, revert_env) = runs["none"], runs["revert"]
    for a, b in zip(blind_env._schedule, revert_env._schedule, strict=True):  # drawn at reset
        assert (a.node, a.at, a.link, a.magnitude, a.duration) == (b.node, b.at, b.link,
                                                                   b.magnitude, b.duration)
        assert np.array_equal(a.direction, b.direction) and np.array_equal(a.miss, b.miss)
    assert revert.anomalies, "the push was not flagged: nothing to compare after"
    first = revert.anomalies[0]["t"]
    assert blind.anomalies[0]["t"] == first  # the counterfactual records the same flag
    n = int(np.searchsorted(np.asarray(revert.t), first))
    assert n > 100 and np.array_equal(np.asarray(blind.t)[:n], np.asarray(revert.t)[:n])
    assert np.array_equal(np.asarray(blind.X)[:n], np.asarray(revert.X)[:n])  # bit for bit
    before = lambda log: [(d["onset"], d["node"], d["link"], d["magnitude"], d["duration"])  # noqa: E731
                          for d in log if d["onset"] <= first]
    assert before(blind_env.disturbance_log()) == before(revert_env.disturbance_log())
    assert blind.reverts == [] and revert.reverts


def test_a_monitored_trial_hands_its_still_settings_to_the_executor_and_its_scene_out(
        prepared, monkeypatch):
    from revertive.experiments import trial as trial_module

    given = {}

    class Recorded(trial_module.Executor):
        def __init__(self, *args, **kwargs):
            given.update(kwargs)
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(trial_module, "Executor", Recorded)
    plan = CampaignPlan(tasks=("pick_and_place",), models=("hmm",), seed=11, policies=("revert",),
                        monitor_reverts=True,
                        trials={("pick_and_place", "human", "one_per_node"): 1})
    scenes, touched = [], []

    def on_scene(env):
        scenes.append(env)
        env.add_sample_callback(lambda obs: touched.append(env.contacts()))

    result = simulated_trial(plan.specs()[0], {"prepared": {"pick_and_place": prepared.to_dict()},
                                               "on_scene": on_scene})
    assert given["still_speed"] == 0.02 and given["still_for"] == 0.2
    assert len(scenes) == 1 and len(touched) > 100
    # the scene watched is the trial's: its last contacts are those of the outcome
    fingers = {("object", "panda0_leftfinger"), ("object", "panda0_rightfinger")}
    assert bool(fingers & {c.bodies for c in touched[-1]}) == (not result["physical"]["released"])
