"""`revertive run` on a learned task: the monitors take the library's settings, else the
campaigns'; the executor waits for a still hand before a monitored revert, as the campaigns
validated."""

from __future__ import annotations

import json
import shutil

import pytest
from typer.testing import CliRunner

from helpers.learned import TASK, learn_task
from revertive.cli import app
from revertive.cli._options import executor_settings
from revertive.exceptions import ValidationError
from revertive.introspection import SkillLibrary

pytestmark = [pytest.mark.sim, pytest.mark.slow]

HOLD = 1.0  # Executor.hold_after_anomaly
SAMPLE = 1.0 / 200.0  # the simulator's sample period


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    folder = learn_task(tmp_path_factory.mktemp("learned"))
    (folder / "cache" / TASK).mkdir(parents=True)
    shutil.copy(folder / "motions.json", folder / "cache" / TASK / "motions.json")
    return folder


def _pushed(learned, monkeypatch, *options, library="library", push="pre_place:human"):
    """(first anomaly time, first revert start time) of a push in pre_place."""
    monkeypatch.setenv("REVERTIVE_CACHE", str(learned / "cache"))
    res = CliRunner().invoke(app, ["run", TASK, "--library", str(learned / library), "--seed",
                                   "4", "--disturb", push, "--episode-json",
                                   *options])
    assert res.exit_code == 0, res.output
    events = json.loads(res.stdout)["events"]
    anomaly = next(e["t"] for e in events if e["type"] == "anomaly")
    revert = next(e["t"] for e in events if e["type"] == "revert_start")
    return anomaly, revert


def test_run_monitors_with_the_librarys_settings_else_the_campaigns(learned, monkeypatch):
    campaigns = _pushed(learned, monkeypatch)  # the library has no monitor settings
    assert campaigns == _pushed(learned, monkeypatch, "--debounce", "10", "--warmup", "5")
    raw = _pushed(learned, monkeypatch, "--debounce", "1", "--warmup", "0")
    assert campaigns[0] - raw[0] >= 9 * SAMPLE - 1e-9  # debounce 10: nine samples later at least
    lib = SkillLibrary.load(learned / "library")
    lib.monitor_params = {"debounce": 1, "warmup": 0}
    lib.save(learned / "library_raw")
    assert _pushed(learned, monkeypatch, library="library_raw")[0] == raw[0]
    assert _pushed(learned, monkeypatch, "--debounce", "10", "--warmup", "5",
                   library="library_raw") == campaigns  # the options over the library's


def test_run_waits_for_a_still_hand_before_a_monitored_revert(learned, monkeypatch):
    """A push of 1.5 s goes on after the hold: the revert waits for it to end."""
    long_push = "pre_place:human:duration=1.5"
    still = _pushed(learned, monkeypatch, push=long_push)
    at_hold_end = _pushed(learned, monkeypatch, "--still-speed", "0", push=long_push)
    unmonitored = _pushed(learned, monkeypatch, "--no-revert-monitoring", push=long_push)
    assert still[0] == at_hold_end[0] == unmonitored[0]
    assert at_hold_end[1] - at_hold_end[0] == pytest.approx(HOLD, abs=SAMPLE)
    assert unmonitored[1] - unmonitored[0] == pytest.approx(HOLD, abs=SAMPLE)
    assert still[1] - still[0] > HOLD + 10 * SAMPLE


def test_executor_options_zero_is_off_and_negatives_are_refused():
    assert executor_settings(True, 0.02, 2) == {"monitor_reverts": True, "still_speed": 0.02,
                                                "still_for": 0.2, "escalate_after": 2}
    assert executor_settings(True, 0.02, 2, 0.5)["still_for"] == 0.5
    assert executor_settings(True, 0.0, 0) == {"monitor_reverts": True, "still_speed": None,
                                               "still_for": 0.0, "escalate_after": None}
    assert executor_settings(False, 0.02, 2, 0.2)["still_speed"] is None
    assert executor_settings(False, 0.02, 2, 0.2)["still_for"] == 0.0
    with pytest.raises(ValidationError, match="--still-for prolongs the still check: it needs a "
                                              "--still-speed above 0"):
        executor_settings(True, 0.0, 2, 0.2)
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValidationError, match="--still-speed must be a finite number >= 0"):
            executor_settings(True, bad, 2, 0.2)
        with pytest.raises(ValidationError, match="--still-for must be a finite number >= 0"):
            executor_settings(True, 0.02, 2, bad)
    with pytest.raises(ValidationError, match="--escalate-after must be >= 0"):
        executor_settings(True, 0.02, -1, 0.2)
