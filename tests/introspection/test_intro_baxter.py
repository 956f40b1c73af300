"""The real Baxter benchmark runs end to end and reports (imperfect results are allowed)."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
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
        # every execution that is not clean raised at least one false alarm, and the rate is
        # those alarms over the executions' duration
        assert r["false_alarms"] >= round((1.0 - r["clean"]) * r["n_exec"])
        assert (r["false_alarms"] == 0) == (r["clean"] == 1.0) == (r["fa_per_min"] == 0.0)
    ident = out["identification"]["hmm"]
    # five distinct skills of one task: identification well above chance (0.2) is expected
    assert ident["accuracy"] > 0.4
    assert math.isnan(ident["mean_time"]) or ident["mean_time"] >= 0


@pytest.mark.slow
def test_a_force_burst_in_a_held_out_real_execution_is_flagged_during_the_burst(baxter):
    """Trained on two real trials, the HMM + F2 monitor of the third flags a 0.4 s wrench burst
    added to its "pick" execution while the burst lasts, and until the burst its verdicts are
    those of the untouched execution (an online monitor cannot see the future)."""
    from revertive.introspection import SkillLibrary
    from revertive.introspection.metrics import flag_times

    trials = baxter.load_trials(baxter.data_dir(), step=4)  # about 25 Hz
    train = {s: [trials[0][s], trials[1][s]] for s in trials[0]}
    # two executions per skill are below the library's safe minimum: allowed here on purpose
    lib = SkillLibrary(model="hmm", detector="f2", random_state=0, min_executions=2,
                       model_params=baxter.MODEL_PARAMS["hmm"]).fit(train)
    X = trials[2]["pick"]
    onset, n_burst = len(X) // 2, 10
    hit = X.copy()
    spread = np.maximum(X[:, 7:10].std(axis=0), 1.0)  # N
    hit[onset:onset + n_burst, 7:10] += 10.0 * spread
    clean = lib.monitor().run("pick", X)
    struck = lib.monitor().run("pick", hit)
    assert [v.anomalous for v in struck[:onset]] == [v.anomalous for v in clean[:onset]]
    window = slice(onset, onset + n_burst)
    n_struck = sum(v.anomalous for v in struck[window])
    n_clean = sum(v.anomalous for v in clean[window])
    assert n_struck > n_clean, (
        f"{n_struck} flagged samples during the burst at {onset}..{onset + n_burst}, "
        f"{n_clean} without it; flags at {flag_times([v.anomalous for v in struck]).tolist()}")
