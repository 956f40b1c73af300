"""`revertive reproduce` options built from `CampaignPlan`, and results directories that refuse
to mix configurations or code."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess

import pytest
from typer.testing import CliRunner

from revertive.cli import app
from revertive.exceptions import ValidationError
from revertive.experiments.campaign import load_records, run_campaign
from revertive.experiments.conditions import CampaignPlan, quick_plan
from revertive.experiments.provenance import (
    RUNTIME_CODE_KEY,
    code_identity,
    describe_code,
    git_state,
    read_code_history,
    source_hash,
)
from revertive.experiments.reproduce import claim_results_dir, provenance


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
    (["--monitor-reverts", "--revert-frame", "tool"],
     "revert_frame: 'tool' is not allowed; allowed values: goal, path"),
    (["--monitor-reverts", "--revert-tare", "-2"], "revert_tare"),
    (["--monitor-reverts", "--revert-warmup", "-3"], "revert_warmup"),
    (["--monitor-reverts", "--revert-allowance", "-1"], "revert_allowance"),
    (["--revert-allowance", "10"],
     "--revert-allowance applies to the revert motions' monitors: it needs --monitor-reverts"),
    (["--monitor-reverts", "--still-speed", "-0.1"], "still_speed"),
    (["--revert-warmup", "60"],
     "--revert-warmup applies to the revert motions' monitors: it needs --monitor-reverts"),
    (["--still-speed", "0.05", "--revert-frame", "goal"],
     "--revert-frame, --still-speed apply to the revert motions' monitors: they need"),
    (["--monitor-reverts", "--revert-warmup", "0", "--revert-warmup-factor", "5"],
     "--revert-warmup-factor applies during the reverts' warmup: it needs a --revert-warmup"),
    (["--monitor-reverts", "--still-speed", "0", "--still-for", "0.5"],
     "--still-for prolongs the still check: it needs a --still-speed above 0"),
    (["--still-for", "0.5"], "--still-for applies to the revert motions' monitors"),
    (["--monitor-reverts", "--revert-position-floor", "-0.001"], "revert_position_floor"),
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
    # the revert tare is an error without monitored reverts; unset, it leaves monitored
    # configurations' hashes as they were
    with pytest.raises(ValidationError, match="revert_tare .* needs monitor_reverts"):
        quick_plan(seed=0, revert_tare=10)
    assert "revert_tare" not in path.to_dict()
    tared = quick_plan(seed=0, monitor_reverts=True, revert_tare=10)
    assert tared.to_dict()["revert_tare"] == 10 and tared.config_hash() != path.config_hash()
    # the start-wrench allowance (validated default 10) is in the configuration only with
    # monitored reverts; the libraries carry it, so no trial spec has it
    assert quick_plan(seed=0, revert_allowance=5).config_hash() == plain.config_hash()
    assert path.to_dict()["revert_allowance"] == 10
    without = quick_plan(seed=0, monitor_reverts=True, revert_allowance=None)
    assert "revert_allowance" not in without.to_dict()
    assert without.config_hash() != path.config_hash()
    assert [s.params for s in without.specs()] == [s.params for s in path.specs()]


def test_the_command_line_monitors_reverts_with_the_validated_settings_and_zero_switches_each_off(
        tmp_path):
    out = tmp_path / "r"
    out.mkdir()
    claim_results_dir(out, quick_plan(seed=0, monitor_reverts=True, revert_warmup=None,
                                      revert_warmup_factor=None, still_speed=None,
                                      revert_allowance=None))
    result = CliRunner().invoke(app, ["reproduce", "--quick", "--out", str(out),
                                      "--monitor-reverts", "--still-speed", "0"])
    assert result.exit_code == 2, result.output
    assert "revert_allowance: None -> 10" in result.output
    assert "revert_warmup: None -> 140" in result.output
    assert "revert_warmup_factor: None -> 10.0" in result.output
    assert "still_speed" not in result.output  # 0 switched it off, as the claimed configuration
    # all four switched off: the claimed configuration but for the seed (given so that the
    # command stops at the check instead of running the campaign)
    result = CliRunner().invoke(app, ["reproduce", "--quick", "--out", str(out), "--monitor-reverts",
                                      "--revert-warmup", "0", "--revert-warmup-factor", "0",
                                      "--still-speed", "0", "--revert-allowance", "0", "--seed", "7"])
    assert result.exit_code == 2 and "seed: 0 -> 7" in result.output, result.output
    assert "revert_warmup" not in result.output and "still_speed" not in result.output
    assert "revert_allowance" not in result.output


def test_monitored_reverts_take_the_validated_warmup_factor_and_still_speed_unless_switched_off():
    validated = quick_plan(seed=0, monitor_reverts=True)
    assert validated.revert_settings() == {"revert_tare": None, "revert_allowance": 10,
                                           "revert_position_floor": 0.002, "revert_warmup": 140,
                                           "revert_warmup_factor": 10.0, "still_speed": 0.02,
                                           "still_for": 0.2}
    assert all(s.params["revert_warmup"] == 140 and s.params["revert_warmup_factor"] == 10.0
               and s.params["still_speed"] == 0.02 and s.params["still_for"] == 0.2
               for s in validated.specs())
    # switched off, each leaves the configuration and the trial specs: with all of them off it
    # is the monitored configuration of before they existed (its hash then: d92d5eda539c)
    raw = quick_plan(seed=0, monitor_reverts=True, revert_warmup=None, revert_warmup_factor=None,
                     still_speed=None, revert_allowance=None, revert_position_floor=None)
    assert raw.config_hash() == "d92d5eda539c"
    assert all(k not in raw.to_dict() and k not in s.params for s in raw.specs()
               for k in ("revert_warmup", "revert_warmup_factor", "still_speed", "still_for"))
    # the still time applies with a still speed only; with it and the position floor off it is
    # the configuration of session 16's fresh sets (seed 9384's hash then: 9b24b5cd6475)
    assert quick_plan(seed=0, monitor_reverts=True, still_speed=None).revert_settings()[
        "still_for"] is None
    assert (quick_plan(seed=9384, tasks=("pick_and_place",), models=("shdp",), policies=("revert",),
                       monitor_reverts=True, still_for=None, revert_position_floor=None)
            .config_hash() == "9b24b5cd6475")
    # the floor is the libraries': it changes the configuration, not the trial specs
    assert all("revert_position_floor" not in s.params for s in validated.specs())
    assert "revert_warmup: 140 -> None" in raw.differences(validated.to_dict())
    # the factor applies during a warmup only: without one it changes nothing
    no_warmup = quick_plan(seed=0, monitor_reverts=True, revert_warmup=None)
    assert no_warmup.revert_settings()["revert_warmup_factor"] is None
    assert all("revert_warmup_factor" not in s.params for s in no_warmup.specs())
    # unmonitored, none of them changes a configuration or a trial (Table I's hashes stay)
    plain = quick_plan(seed=0)
    assert plain.config_hash() == quick_plan(seed=0, still_speed=0.5, revert_warmup=60,
                                             revert_warmup_factor=3.0,
                                             revert_allowance=3, still_for=0.5,
                                             revert_position_floor=0.01).config_hash()
    assert all(k not in s.params for s in plain.specs()
               for k in ("revert_warmup", "revert_warmup_factor", "still_speed"))
    for name, bad in (("still_speed", 0.0), ("still_speed", -0.1), ("still_for", -0.1),
                      ("still_for", 2.9),
                      ("revert_position_floor", -0.001),
                      ("revert_warmup", 0),
                      ("revert_warmup_factor", 0.5), ("revert_warmup_factor", 1.0)):
        with pytest.raises(ValidationError, match=name):
            quick_plan(seed=0, monitor_reverts=True, **{name: bad})



def _other_code(code: dict, **changes) -> dict:
    return {**code, **changes}


def test_source_hash_covers_every_source_file_and_ignores_caches(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "tasks").mkdir(parents=True)
    (pkg / "a.py").write_text("X = 1\n")
    (pkg / "tasks" / "t.json").write_text("{}")
    first = source_hash(pkg)
    (pkg / "__pycache__").mkdir()
    (pkg / "__pycache__" / "a.cpython-311.pyc").write_bytes(b"\0")
    (pkg / ".a.py.swp").write_text("editor")
    assert source_hash(pkg) == first  # caches and hidden files make no records
    (pkg / "tasks" / "t.json").write_text('{"n": 2}')
    edited = source_hash(pkg)
    assert edited != first  # data files shape records as code does
    (pkg / "tasks" / "t.json").rename(pkg / "tasks" / "u.json")
    assert source_hash(pkg) not in (first, edited)
    with pytest.raises(ValidationError, match="not a directory"):
        source_hash(tmp_path / "missing")


def test_git_state_names_the_commit_and_whether_the_sources_were_edited(tmp_path):
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    repo, pkg = tmp_path / "repo", tmp_path / "repo" / "pkg"
    pkg.mkdir(parents=True)
    (pkg / "a.py").write_text("X = 1\n")
    git = ["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@example.org",
           "-c", "commit.gpgsign=false"]
    env = {k: v for k, v in os.environ.items() if not k.startswith("GIT_")}
    for args in (["init", "-q"], ["add", "."], ["commit", "-q", "-m", "a"]):
        subprocess.run([*git, *args], check=True, env=env)
    head = subprocess.run([*git, "rev-parse", "HEAD"], check=True, capture_output=True, text=True,
                          env=env).stdout.strip()
    assert git_state(pkg) == {"commit": head, "dirty": False}
    (pkg / "a.py").write_text("X = 2\n")
    assert git_state(pkg) == {"commit": head, "dirty": True}
    (repo / "untracked").mkdir()  # a package merely inside another repository: no commit of it
    (repo / "untracked" / "b.py").write_text("")
    assert git_state(repo / "untracked") is None
    (tmp_path / "exported").mkdir()
    assert git_state(tmp_path / "exported") is None


def test_resuming_under_other_code_is_refused_naming_both_versions(tmp_path):
    out, plan = tmp_path / "r", quick_plan(seed=0)
    out.mkdir()
    code = code_identity()
    other = _other_code(code, source_hash="0123456789abcdef", commit="c0ffee" + "0" * 34,
                        dirty=False)
    assert [h["source_hash"] for h in claim_results_dir(out, plan, code=code)] == [code["source_hash"]]
    recorded = (out / "code.json").read_bytes()
    claim_results_dir(out, plan, code=code)  # the same code resumes, and records nothing new
    assert (out / "code.json").read_bytes() == recorded
    # a commit that changes no source file makes the same records: not a change
    claim_results_dir(out, plan, code=_other_code(code, commit="f" * 40, dirty=False))
    (out / "trials").mkdir()
    for name in ("a", "b"):
        (out / "trials" / f"{name}.json").write_text("{}")
    with pytest.raises(ValidationError) as err:
        claim_results_dir(out, plan, code=other)
    message = str(err.value)
    assert describe_code(code) in message and describe_code(other) in message
    assert "commit c0ffee000000" in message and "sources 0123456789abcdef" in message
    assert f"source_hash: {code['source_hash']} -> 0123456789abcdef" in message
    assert "--out" in message and "--allow-code-change" in message
    assert (out / "code.json").read_bytes() == recorded  # refused: nothing written
    history = claim_results_dir(out, plan, code=other, allow_code_change=True)
    assert [h["source_hash"] for h in history] == [code["source_hash"], "0123456789abcdef"]
    assert history[1]["records_before"] == 2 and history[1]["allowed_change"]
    assert read_code_history(out / "code.json") == history
    claim_results_dir(out, plan, code=other)  # the directory now goes on under the new code
    with pytest.raises(ValidationError, match="made by other code"):
        claim_results_dir(out, plan, code=code)
    prov = provenance("revertive reproduce", plan, other, history)
    assert prov["source_hash"] == "0123456789abcdef" and prov["commit"] == "c0ffee0"
    assert "from record 0" in prov["mixed_code"] and "from record 2" in prov["mixed_code"]
    assert "mixed_code" not in provenance("revertive reproduce", plan, code, history[:1])


def test_another_version_of_a_numerical_dependency_is_other_code(tmp_path):
    code = code_identity()
    claim_results_dir(tmp_path, quick_plan(), code=code)
    bumped = _other_code(code, dependencies={**code["dependencies"], "mujoco": "0.0.1"})
    with pytest.raises(ValidationError, match=f"mujoco: {code['dependencies']['mujoco']} -> 0.0.1"):
        claim_results_dir(tmp_path, quick_plan(), code=bumped)


def test_a_directory_from_before_code_was_recorded_resumes_only_when_allowed(tmp_path):
    claim_results_dir(tmp_path, quick_plan())
    (tmp_path / "code.json").unlink()  # as a campaign of an earlier revertive left it
    with pytest.raises(ValidationError, match="recorded unrecorded code"):
        claim_results_dir(tmp_path, quick_plan())
    history = claim_results_dir(tmp_path, quick_plan(), allow_code_change=True)
    assert history[0]["source_hash"] is None and history[1]["source_hash"]


@pytest.mark.parametrize("command", ["demo", "reproduce"])
def test_both_campaign_commands_take_allow_code_change(command):
    result = CliRunner().invoke(app, [command, "--help"], env={"COLUMNS": "250"})
    assert result.exit_code == 0 and "--allow-code-change" in result.output


def test_the_cli_refuses_to_resume_under_other_code_before_any_work(tmp_path):
    out = tmp_path / "r"
    out.mkdir()
    claim_results_dir(out, quick_plan(), code=_other_code(code_identity(), source_hash="f" * 16))
    before = sorted(p.name for p in out.iterdir())
    result = CliRunner().invoke(app, ["reproduce", "--quick", "--out", str(out)])
    assert result.exit_code == 2, result.output
    assert "made by other code" in result.output and "--allow-code-change" in result.output
    assert sorted(p.name for p in out.iterdir()) == before


def test_a_damaged_code_record_is_an_error_naming_the_file(tmp_path):
    claim_results_dir(tmp_path, quick_plan())
    (tmp_path / "code.json").write_text('{"format": "revertive.CodeProvenance", "version": 1')
    result = CliRunner().invoke(app, ["reproduce", "--quick", "--out", str(tmp_path)])
    assert result.exit_code == 2, result.output
    assert f"{tmp_path / 'code.json'}: not valid JSON" in result.output


def _draws(spec, context: dict) -> dict:
    if spec.index in context.get("fail", ()):
        raise RuntimeError("as if killed")
    return {"draws": spec.rng().normal(size=4).tolist(), "success": True}


def test_a_resume_under_the_same_code_gives_the_records_of_a_straight_run(tmp_path):
    plan = CampaignPlan(tasks=("pick_and_place",), models=("hmm",), seed=5,
                        trials={("pick_and_place", "human", "one_per_node"): 4})

    def start(out, **context):
        code = claim_results_dir(out, plan)[-1]  # what run_reproduction does on every start
        run_campaign(plan.specs(), _draws, out, context=context, n_workers=1, progress=False,
                     runtime_extra={RUNTIME_CODE_KEY: code["source_hash"]})

    for out in (tmp_path / "straight", tmp_path / "resumed"):
        out.mkdir()
    start(tmp_path / "straight")
    start(tmp_path / "resumed", fail=(1, 2))
    start(tmp_path / "resumed")
    names = sorted(p.name for p in (tmp_path / "straight" / "trials").glob("*.json"))
    assert len(names) == 8 and names == sorted(
        p.name for p in (tmp_path / "resumed" / "trials").glob("*.json"))
    for name in names:
        assert (tmp_path / "resumed" / "trials" / name).read_bytes() == \
            (tmp_path / "straight" / "trials" / name).read_bytes()
    assert len(read_code_history(tmp_path / "resumed" / "code.json")) == 1
    assert {r["runtime"]["code"] for r in load_records(tmp_path / "resumed")} == {
        code_identity()["source_hash"]}
