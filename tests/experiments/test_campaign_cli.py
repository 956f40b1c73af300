"""`revertive reproduce` options built from `CampaignPlan`, and results directories that refuse
to mix configurations."""

from __future__ import annotations

import dataclasses
import json

import pytest
from typer.testing import CliRunner

from revertive.cli import app
from revertive.exceptions import ValidationError
from revertive.experiments.conditions import CampaignPlan, quick_plan
from revertive.experiments.reproduce import claim_results_dir


def test_every_plan_field_but_the_trial_counts_is_an_option():
    result = CliRunner().invoke(app, ["reproduce", "--help"], env={"COLUMNS": "250"})
    assert result.exit_code == 0
    for f in dataclasses.fields(CampaignPlan):
        flag = f.metadata.get("flag") or "--" + f.name.replace("_", "-")
        assert (flag in result.output) == (f.name != "trials"), f.name


@pytest.mark.parametrize("args, message", [
    (["--policies", "none,pray"], "policies: 'pray' is not allowed; allowed values: none, stop"),
    (["--regime", "soft"], "regime: 'soft' is not allowed; allowed values: paper, hard"),
    (["--wrench", "imu"], "wrench: 'imu' is not allowed; allowed values: ft, joint_torque"),
    (["--escalate-after", "-1"], "escalate_after"),
    (["--revert-frame", "tool"], "revert_frame: 'tool' is not allowed; allowed values: goal, path"),
])
def test_bad_options_name_the_field_and_the_allowed_values(tmp_path, args, message):
    result = CliRunner().invoke(app, ["reproduce", "--out", str(tmp_path / "r"), *args])
    assert result.exit_code == 2, result.output
    assert message in result.output
    assert not (tmp_path / "r").exists()  # refused before any work


def test_resuming_with_another_seed_is_refused_naming_the_field(tmp_path):
    out = tmp_path / "r"
    out.mkdir()
    claim_results_dir(out, quick_plan(seed=0))
    claim_results_dir(out, quick_plan(seed=0))  # the same configuration resumes
    result = CliRunner().invoke(app, ["reproduce", "--quick", "--seed", "1", "--out", str(out)])
    assert result.exit_code == 2, result.output
    assert "seed: 0 -> 1" in result.output and "another configuration" in result.output
    with pytest.raises(ValidationError, match=r"policies: \['none', 'revert'\] -> \['none', 'retry'\]"):
        claim_results_dir(out, quick_plan(seed=0, policies=("none", "retry")))
    recorded = json.loads((out / "config.json").read_text())
    assert recorded["hash"] == quick_plan(seed=0).config_hash()
    assert recorded["config"]["seed"] == 0


def test_a_directory_of_unrecorded_trials_is_refused(tmp_path):
    (tmp_path / "trials").mkdir()
    (tmp_path / "trials" / "old.json").write_text("{}")
    with pytest.raises(ValidationError, match="no config.json"):
        claim_results_dir(tmp_path, quick_plan())


def test_the_revert_frame_is_part_of_the_configuration_only_when_reverts_are_monitored():
    # unmonitored reverts have no models: the frame changes nothing, and configurations made
    # before the option existed keep their hash (and their results directories)
    plain = quick_plan(seed=0)
    assert "revert_frame" not in plain.to_dict()
    assert plain.config_hash() == quick_plan(seed=0, revert_frame="goal").config_hash()
    path = quick_plan(seed=0, monitor_reverts=True)
    goal = quick_plan(seed=0, monitor_reverts=True, revert_frame="goal")
    assert path.to_dict()["revert_frame"] == "path"
    assert path.config_hash() != goal.config_hash()
    assert "revert_frame: 'goal' -> 'path'" in path.differences(goal.to_dict())
