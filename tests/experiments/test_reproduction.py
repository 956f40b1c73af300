"""End to end on the simulator: prepare a task, run a tiny campaign under both executors."""

from __future__ import annotations

import json

import pytest

from revertive.experiments.campaign import load_records, run_campaign, strip_runtime
from revertive.experiments.conditions import CampaignPlan
from revertive.experiments.pipeline import prepare_task
from revertive.experiments.report import write_report
from revertive.experiments.trial import simulated_trial

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    root = tmp_path_factory.mktemp("artefacts")
    return prepare_task("pick_and_place", root, models=("hmm",), n_demos=4, seed=3, n_jobs=1,
                        revert_models=True)


def _plan() -> CampaignPlan:
    return CampaignPlan(
        tasks=("pick_and_place",), models=("hmm",),
        trials={("pick_and_place", "human", "nominal"): 1,
                ("pick_and_place", "human", "one_per_node"): 2,
                ("pick_and_place", "tool", "many_per_node"): 1},
        anomalies_per_node=2, seed=11, monitor_reverts=True,
    )


def test_prepared_artefacts_are_reused(prepared, tmp_path):
    again = prepare_task("pick_and_place", prepared.root.parent, models=("hmm",), n_demos=4, seed=3,
                         revert_models=True)
    assert again == prepared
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
    assert "-struck1-m" in struck.libraries["hmm"].name  # then the model parameters' hash
    assert CampaignPlan().strike_training_runs is False  # the committed campaigns' setting
