"""`revertive run` argument handling (the full trial needs a trained library: see the sim tests)."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from revertive.cli import app
from revertive.exceptions import ValidationError
from revertive.task.trial import cache_dir, parse_disturbance, run_trial

NODES = ["pre_pick", "pick"]


def test_parse_disturbance():
    assert parse_disturbance("pick:human", NODES) == ("pick", "human")
    assert parse_disturbance("pre_pick:tool", NODES) == ("pre_pick", "tool")
    with pytest.raises(ValidationError, match="expected NODE:human or NODE:tool"):
        parse_disturbance("pick:elbow", NODES)
    with pytest.raises(ValidationError, match="unknown node 'place'"):
        parse_disturbance("place:human", NODES)


def test_cache_dir_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("REVERTIVE_CACHE", str(tmp_path))
    assert cache_dir() == tmp_path


def test_run_trial_rejects_bad_arguments_before_any_work(tmp_path):
    allowed = r"\[.none., .stop., .retry., .restart., .revert., .learned.\]"
    with pytest.raises(ValidationError, match=r"unknown recovery policy .pray.; allowed: " + allowed):
        run_trial("pick_and_place", policy="pray", cache=tmp_path)
    with pytest.raises(ValidationError, match="unknown node 'nowhere'"):
        run_trial("pick_and_place", disturb=["nowhere:human"], cache=tmp_path)
    with pytest.raises(ValidationError, match="library directory .* does not exist"):
        run_trial("pick_and_place", library=tmp_path / "missing", cache=tmp_path)
    assert list(tmp_path.iterdir()) == []  # nothing was recorded or trained


def test_cli_reports_errors_with_exit_code_2(tmp_path):
    result = CliRunner().invoke(app, ["run", "pick_and_place", "--library", str(tmp_path / "nope")])
    assert result.exit_code == 2
    assert "library directory" in result.output
