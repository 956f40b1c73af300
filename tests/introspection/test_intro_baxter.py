"""The real Baxter benchmark runs end to end and reports (imperfect results are allowed)."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "baxter.py"


def _load():
    spec = importlib.util.spec_from_file_location("baxter_benchmark", BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def baxter():
    module = _load()
    try:
        module.data_dir()
    except FileNotFoundError as exc:
        pytest.skip(str(exc))
    return module


def test_trials_import_five_skills_each(baxter):
    trials = baxter.load_trials(baxter.data_dir(), step=4)
    assert len(trials) == 3
    for t in trials:
        assert list(t) == ["pre_pick", "pick", "pre_pick_again", "pre_place", "place"]
        assert all(X.shape[1] == 13 and len(X) > 50 for X in t.values())


@pytest.mark.slow
def test_benchmark_runs_and_reports(baxter, capsys):
    out = baxter.run(["hmm"], step=4, detectors=("f2", "envelope"))
    for key in (("hmm", "f2"), ("hmm", "envelope")):
        r = out["detection"][key]
        assert r["n_exec"] == 15
        assert r["false_alarms"] >= 0 and 0.0 <= r["clean"] <= 1.0
    ident = out["identification"]["hmm"]
    assert 0.0 <= ident["accuracy"] <= 1.0
    # five distinct skills of one task: identification well above chance (0.2) is expected
    assert ident["accuracy"] > 0.4
    assert math.isnan(ident["mean_time"]) or ident["mean_time"] >= 0
