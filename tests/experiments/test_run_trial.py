"""`revertive run` argument handling (the full trial needs a trained library: see the sim tests)."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from revertive.cli import app
from revertive.exceptions import ValidationError
from revertive.experiments.trial import cache_dir, parse_disturbance, run_trial
from revertive.sim.disturbances import HumanCollision, ToolCollision

NODES = ["pre_pick", "pick", "pre_place"]


def test_parse_disturbance_full_specs():
    assert parse_disturbance("pick:human", NODES) == HumanCollision(node="pick")
    assert parse_disturbance("pre_pick:tool", NODES) == ToolCollision(node="pre_pick")
    assert parse_disturbance("pre_place:human:force=150,link=hand,at=0.4,duration=0.4",
                             NODES) == HumanCollision(node="pre_place", at=0.4, force=150.0,
                                                      duration=0.4, link="hand")
    assert parse_disturbance("pick:tool:speed=0.9,link=hand", NODES) == ToolCollision(
        node="pick", speed=0.9, link="hand")
    push = parse_disturbance("pick:human:link=link4,direction=1/0/0", NODES)
    assert push.link == "panda0_link4" and push.direction == (1.0, 0.0, 0.0)


@pytest.mark.parametrize("text, message", [
    ("pick:elbow", "KIND one of human, tool"),
    ("pick", "expected NODE:KIND"),
    ("place:human", "unknown node 'place'"),
    ("pick:human:forse=100", "unknown field 'forse' for a human disturbance; allowed fields: "
                             "at, force, duration, link, direction, follows"),
    ("pick:tool:force=100", "unknown field 'force' for a tool disturbance; allowed fields: "
                            "at, speed, link, follows"),
    ("pick:human:force=strong", "field 'force' must be a number, got 'strong'"),
    ("pick:human:direction=1/0", "HumanCollision.direction must be 3 finite numbers"),
    ("pick:human:link=elbow", "link 'elbow' is not an arm body or the object; allowed values: panda0_link1"),
    ("pick:tool:speed=-1", "ToolCollision.speed"),
    ("pick:human:force", "unknown field 'force'"),
])
def test_malformed_disturbance_specs_name_the_field_and_the_allowed_values(text, message):
    with pytest.raises(ValidationError, match="disturbance") as err:
        parse_disturbance(text, NODES)
    assert message in str(err.value)


def test_cache_dir_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("REVERTIVE_CACHE", str(tmp_path))
    assert cache_dir() == tmp_path


def test_run_trial_rejects_bad_arguments_before_any_work(tmp_path):
    allowed = r"\[.none., .stop., .retry., .restart., .revert., .learned.\]"
    with pytest.raises(ValidationError, match=r"unknown recovery policy .pray.; allowed: " + allowed):
        run_trial("pick_and_place", policy="pray", cache=tmp_path)
    with pytest.raises(ValidationError, match="wrench: 'imu' is not allowed; allowed values: "
                                              "ft, joint_torque"):
        run_trial("pick_and_place", wrench="imu", cache=tmp_path)
    with pytest.raises(ValidationError, match="unknown node 'nowhere'"):
        run_trial("pick_and_place", disturb=["nowhere:human"], cache=tmp_path)
    with pytest.raises(ValidationError, match="unknown field 'speed'"):
        run_trial("pick_and_place", disturb=["pick:human:speed=1"], cache=tmp_path)
    with pytest.raises(ValidationError, match="library directory .* does not exist"):
        run_trial("pick_and_place", library=tmp_path / "missing", cache=tmp_path)
    assert list(tmp_path.iterdir()) == []  # nothing was recorded or trained


def test_cli_reports_errors_with_exit_code_2(tmp_path):
    result = CliRunner().invoke(app, ["run", "pick_and_place", "--library", str(tmp_path / "nope")])
    assert result.exit_code == 2
    assert "library directory" in result.output
    result = CliRunner().invoke(app, ["run", "pick_and_place", "--disturb", "pick:tool:speed=fast",
                                      "--library", str(tmp_path)])
    assert result.exit_code == 2 and "field 'speed' must be a number" in result.output
