"""Tests that need a system program (chromium, ROS 1) skip without it locally and fail under CI."""

from __future__ import annotations

import pytest

from helpers.browser import chromium
from helpers.system import missing


def test_a_missing_program_skips_locally_with_the_reason(monkeypatch):
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception, match="rosmaster is not installed here: not on PATH"):
        missing("rosmaster", "not on PATH")


@pytest.mark.parametrize("ci", ["true", "1"])
def test_a_missing_program_fails_under_ci(monkeypatch, ci):
    monkeypatch.setenv("CI", ci)
    with pytest.raises(pytest.fail.Exception, match="rosmaster is not installed.*not a skip"):
        missing("rosmaster", "not on PATH")


def test_the_browser_tests_fail_under_ci_without_chromium(monkeypatch, tmp_path):
    monkeypatch.setenv("PATH", str(tmp_path))  # an empty folder: no browser anywhere
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="chromium"):
        chromium()
    monkeypatch.setenv("CI", "false")
    with pytest.raises(pytest.skip.Exception, match="chromium"):
        chromium()
