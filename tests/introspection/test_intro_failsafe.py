"""Presets, calibration that fails safe, libraries that describe themselves, sensor hygiene."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from revertive.exceptions import ParameterError, ValidationError
from revertive.hygiene import (
    QuaternionContinuity,
    WrenchAllowance,
    WrenchTare,
    allow_start_wrench,
    continuous_quaternions,
    tare_wrench,
)
from revertive.introspection import SkillLibrary
from revertive.introspection.presets import PRESETS, get_preset
from revertive.recording import Recording


def test_campaign_preset_is_what_the_campaigns_use():
    from revertive.experiments import pipeline

    campaign = get_preset("campaign")
    assert pipeline.DEFAULT_MODEL_PARAMS == {k: dict(v) for k, v in campaign.model_params.items()}
    assert pipeline.DEFAULT_MONITOR_PARAMS == {"debounce": 10, "warmup": 5}
    assert pipeline.DEFAULT_DETECTOR_PARAMS["f2"] == {"window": 5}
    assert pipeline.DEFAULT_MODEL_PARAMS["shdp"]["n_max_states"] == 6


def test_preset_parameters_can_be_overridden():
    p = PRESETS["real-robot"].library_params(model="hmm", model_params={"n_states": 3},
                                             cv_folds=None)
    assert p["model"] == "hmm" and p["cv_folds"] == 5  # None: keep the preset's
    assert p["model_params"]["n_states"] == 3 and p["model_params"]["covariance_type"] == "diag"
    assert p["monitor_params"] == {"debounce": 10, "warmup": 5} and p["preset"] == "real-robot"
    with pytest.raises(ValidationError, match="unknown preset 'fast'"):
        get_preset("fast")
    with pytest.raises(ValidationError, match=r"unknown library parameters \['debounse'\]"):
        PRESETS["paper"].library_params(debounse=3)


def _execution_at_rate(rate: float, rng: np.random.Generator, n: int = 200) -> np.ndarray:
    """A smooth 13-D execution of one skill, run `rate` times as fast as the nominal one."""
    t = np.arange(int(n / rate)) * rate / n
    X = np.zeros((t.size, 13))
    X[:, 0:3] = np.stack([0.3 * np.sin(2 * np.pi * t), 0.2 * t, 0.1 * np.cos(np.pi * t)], 1)
    X[:, 6] = 1.0
    X[:, 7:10] = np.stack([5 * np.sin(3 * np.pi * t), 2 * t, 3 * np.cos(2 * np.pi * t)], 1)
    return X + rng.normal(scale=[1e-3] * 3 + [1e-4] * 4 + [0.2] * 3 + [0.02] * 3, size=X.shape)


@pytest.mark.parametrize("seed", range(4))
def test_real_robot_envelope_tolerates_a_faster_execution_and_still_sees_a_push(seed):
    """Real demonstrations differ in speed (docs/presets.md). Trained on five executions at
    rates 0.97-1.03, the real-robot preset's envelope passes a nominal execution 12 % faster and
    flags a 4 N push during it. On seed 0 the campaign's envelope (no rate tolerance, no pooled
    spread) does neither: it passes the fast execution and misses the push."""
    rng = np.random.default_rng(seed)
    train = {"reach": [_execution_at_rate(r, rng) for r in (0.97, 1.0, 1.03, 0.99, 1.01)]}
    fast = _execution_at_rate(1.12, rng)
    pushed = fast.copy()
    pushed[len(fast) // 2:len(fast) // 2 + 15, 7] += 4.0
    flags = {}
    for name in ("campaign", "real-robot"):
        params = {**get_preset(name).library_params(detector="envelope"), "frame": "world"}
        lib = SkillLibrary(**params, random_state=0).fit(train)
        flags[name] = [sum(v.anomalous for v in lib.monitor().run("reach", X))
                       for X in (fast, pushed)]
    assert flags["real-robot"][0] == 0 and flags["real-robot"][1] > 0, flags
    if seed == 0:
        assert flags["campaign"] == [0, 0], flags


def test_too_few_executions_refused_three_warned(train_data, hmm_params, caplog):
    two = {"skill_0": train_data["skill_0"][:2], "skill_1": train_data["skill_1"][:4]}
    with pytest.raises(ValidationError,
                       match="skill 'skill_0' has 2 executions; record at least 3"):
        SkillLibrary(model="hmm", model_params=hmm_params).fit(two)
    with caplog.at_level(logging.WARNING):
        lib = SkillLibrary(model="hmm", model_params=hmm_params).fit(
            {"skill_0": train_data["skill_0"][:3]})
    assert "skill 'skill_0' has 3 executions; it trains" in caplog.text
    cal = lib.calibration_["skill_0"]
    assert cal["n_folds"] == 3 and cal["fold_train_sizes"] == [2, 2, 2]
    assert len(cal["heldout_peaks"]) == 3
    assert any("zero by construction" in w for w in cal["warnings"])
    assert "zero by construction" in caplog.text


def test_skills_fitted_in_two_processes_match_one_and_warn_here(train_data, hmm_params, caplog):
    # skills go to worker processes with n_jobs > 1: the same models, thresholds and
    # calibration records, and their calibration warnings still reach this process's log
    data = {"skill_0": train_data["skill_0"][:3], "skill_1": train_data["skill_1"][:4]}
    one = SkillLibrary(model="hmm", model_params=hmm_params, random_state=0).fit(data)
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        two = SkillLibrary(model="hmm", model_params=hmm_params, random_state=0, n_jobs=2).fit(data)
    assert json.dumps(one.calibration_, sort_keys=True) == json.dumps(two.calibration_, sort_keys=True)
    for name in data:
        assert one.detectors_[name].threshold_ == two.detectors_[name].threshold_
        X = train_data[name][3]
        assert np.array_equal(one.models_[name].score_samples(X), two.models_[name].score_samples(X))
    assert "skill 'skill_0': held-out false-alarm rate" in caplog.text
    with pytest.raises(ParameterError, match="n_jobs must be None, -1"):
        SkillLibrary(model="hmm", model_params=hmm_params, n_jobs=0).fit(data)


def test_folds_of_one_execution_warned(train_data, hmm_params):
    # 3 executions in 2 interleaved folds: one fold holds out 2 and trains on 1
    lib = SkillLibrary(model="hmm", detector="f2", model_params=hmm_params, cv_folds=2).fit(
        {"skill_0": train_data["skill_0"][:3]})
    assert lib.calibration_["skill_0"]["fold_train_sizes"] == [1, 2]
    assert any("1 of 2 calibration folds train on a single execution" in w
               for w in lib.calibration_["skill_0"]["warnings"])


def test_bad_model_parameter_is_not_retried(train_data, caplog):
    with caplog.at_level(logging.WARNING), pytest.raises(ParameterError, match="n_states must be"):
        SkillLibrary(model="hmm", model_params={"n_states": "foo"}).fit(train_data)
    assert "retrying" not in caplog.text


def _recordings(train_data, n=3):
    recs = []
    for i in range(n):
        X = np.concatenate([train_data["skill_0"][i], train_data["skill_1"][i]])
        skill = ["skill_0"] * len(train_data["skill_0"][i]) + ["skill_1"] * len(train_data["skill_1"][i])
        recs.append(Recording(np.arange(len(X)) * 0.005, X, skill, metadata={"units": {"x": "m"}}))
    return recs


def test_manifest_describes_the_library(train_data, hmm_params, tmp_path):
    recs = _recordings(train_data)
    lib = SkillLibrary(model="hmm", model_params=hmm_params, tare_samples=5,
                       monitor_params={"debounce": 4}).fit(
        recs, trial_names=["a", "b", "c"], dataset="ds")
    assert lib.sample_rate_hz == pytest.approx(200.0)
    assert lib.trained_on(recs[1]) and not lib.trained_on(_recordings(train_data, 4)[3])
    assert lib.monitor().debounce == 4 and lib.monitor(debounce=2).debounce == 2
    lib.save(tmp_path / "lib")
    manifest = json.loads((tmp_path / "lib" / "manifest.json").read_text())
    training = manifest["training"]
    assert training["dataset"] == "ds" and training["units"] == {"x": "m"}
    assert [t["name"] for t in training["trials"]] == ["a", "b", "c"]
    assert training["wrench_tare_samples"] == 5 and training["position_frame"] == "world"
    assert manifest["params"]["tare_samples"] == 5
    assert manifest["monitor"] == {"debounce": 4, "max_dropouts": 5, "warmup": 0, "coverage": None}
    assert manifest["skills"][0]["model_params"]["n_states"] == hmm_params["n_states"]
    back = SkillLibrary.load(tmp_path / "lib")
    assert back.sample_rate_hz == pytest.approx(200.0) and back.trained_on(recs[0])
    assert back.monitor().debounce == 4


def test_monitor_applies_the_training_hygiene(train_data, hmm_params):
    """The online monitor sees each execution as training did: its verdicts on an execution
    equal those of a library without hygiene fed the batch-prepared execution."""
    data = {"skill_0": train_data["skill_0"]}
    lib = SkillLibrary(model="hmm", model_params=hmm_params, tare_samples=4,
                       sign_continuity=True).fit(data)
    X = train_data["skill_0"][0].copy()
    X[:, 7:10] += 3.0  # a bias the tare removes
    online = [v.metric for v in lib.monitor().run("skill_0", X)]
    plain = SkillLibrary(model="hmm", model_params=hmm_params)
    plain.skills_, plain.models_ = lib.skills_, lib.models_
    plain.detectors_, plain.calibration_ = lib.detectors_, lib.calibration_
    batch = [v.metric for v in plain.monitor().run("skill_0", lib.prepare(X))]
    np.testing.assert_allclose(online, batch, rtol=0, atol=1e-9, equal_nan=True)


def test_quaternion_continuity_batch_and_online_agree():
    rng = np.random.default_rng(0)
    q = np.array([0.02, -0.99, 0.01, 0.1]) + 0.01 * rng.normal(size=(30, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    signs = np.where(rng.random(30) < 0.3, -1.0, 1.0)[:, None]
    fixed, n = continuous_quaternions(q * signs)
    np.testing.assert_allclose(fixed, -q)  # the largest component (-0.99) made positive
    assert n == int(np.sum(signs > 0))
    online = QuaternionContinuity()
    X = np.zeros((30, 13))
    X[:, 3:7] = q * signs
    out = np.array([online.update(x) for x in X])
    np.testing.assert_array_equal(out[:, 3:7], fixed)


def test_wrench_tare_batch_and_online_agree():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(20, 13)) + 5.0
    batch = tare_wrench(X, 5)
    tare = WrenchTare(5)
    online = np.array([tare.update(x) for x in X])
    np.testing.assert_allclose(online, batch, rtol=0, atol=1e-12)
    np.testing.assert_allclose(batch[5:, 7:], X[5:, 7:] - X[:5, 7:].mean(axis=0))
    dropped = X.copy()
    dropped[1, 7:] = np.nan  # a dropout among the start samples passes and does not count
    tare.reset()
    np.testing.assert_allclose(np.array([tare.update(x) for x in dropped]), tare_wrench(dropped, 5),
                               rtol=0, atol=1e-12, equal_nan=True)
    np.testing.assert_allclose(tare_wrench(dropped, 5)[6:, 7:],
                               X[6:, 7:] - X[[0, 2, 3, 4, 5], 7:].mean(axis=0))
    np.testing.assert_array_equal(batch[:, :7], X[:, :7])
    with pytest.raises(ParameterError, match="tare_samples must be >= 1"):
        WrenchTare(0)


def test_start_wrench_allowance_batch_and_online_agree_and_keep_only_what_grows():
    """A start offset that persists or fades is taken back to the reference; a force that grows
    beyond it remains (less the allowance); dropouts pass and do not count."""
    ref = np.array([0.0, 0.0, 3.5, 0.0, 0.0, 0.0])
    X = np.zeros((40, 13))
    X[:, 7:13] = ref
    X[:, 9] += np.r_[np.full(10, -3.0), np.linspace(-3.0, 0.0, 10), np.zeros(20)]  # lift-off
    X[30:, 7] += 5.0  # a push along x after the start
    X[:35, 11], X[35:, 11] = -3.0, 5.0  # ty starts at -3 and is later pushed to +5
    X[25, 7:13] = np.nan
    X[2, 7:13] = np.nan  # a dropout among the start samples: skipped, as online
    batch = allow_start_wrench(X, 5, ref)
    online = WrenchAllowance(5, ref)
    np.testing.assert_allclose(np.array([online.update(x) for x in X]), batch, rtol=0,
                               atol=1e-12, equal_nan=True)
    ok = ~np.isnan(batch[:, 9])
    np.testing.assert_allclose(batch[ok, 9], 3.5)  # the resting load and its lift-off: gone
    np.testing.assert_allclose(batch[30:, 7], 5.0)  # the push: all of it (x started at 0)
    np.testing.assert_allclose(batch[:35][ok[:35], 11], 0.0)
    np.testing.assert_allclose(batch[35:, 11], 2.0)  # the push less the 3 it started with
    np.testing.assert_array_equal(batch[:, :7], X[:, :7])
    np.testing.assert_allclose(allow_start_wrench(X[:2], 5, ref)[:, 9], 3.5)  # shorter than n
    with pytest.raises(ValidationError, match="the reference wrench must be 6 finite numbers"):
        WrenchAllowance(5, [0.0, 1.0])
    with pytest.raises(ParameterError, match="n_samples must be >= 1"):
        allow_start_wrench(X, 0, ref)


def test_a_revert_started_against_a_contact_is_not_flagged_with_the_allowance(train_data,
                                                                              hmm_params, tmp_path):
    """Trained with `skill_wrench_allowance`, a skill whose executions start with a 6 N offset
    that fades is judged like its training executions, a push later in it still flags, and the
    monitor (online) sees what `prepare` (batch) gives; the reference survives save and load."""
    data = {"revert:a": train_data["skill_0"]}
    lib = SkillLibrary(model="hmm", model_params=hmm_params, random_state=0,
                       skill_wrench_allowance={"revert:": 10}).fit(data)
    plain = SkillLibrary(model="hmm", model_params=hmm_params, random_state=0).fit(data)
    X = train_data["skill_0"][1].copy()
    n = len(X)
    fade = np.clip(1.0 - np.arange(n) / 20.0, 0.0, None)
    started = X.copy()
    started[:, 9] -= 6.0 * fade  # pressed on the table, released over 20 samples
    assert any(v.anomalous for v in plain.monitor(debounce=3).run("revert:a", started))
    assert not any(v.anomalous for v in lib.monitor(debounce=3).run("revert:a", started))
    pushed = started.copy()
    pushed[n // 2:n // 2 + 15, 7] += 8.0
    assert any(v.anomalous for v in lib.monitor(debounce=3).run("revert:a", pushed))
    lib.save(tmp_path / "lib")
    back = SkillLibrary.load(tmp_path / "lib")
    np.testing.assert_array_equal(back.wrench_reference("revert:a"), lib.wrench_reference("revert:a"))
    online = [v.metric for v in back.monitor().run("revert:a", pushed)]
    bare = SkillLibrary(model="hmm", model_params=hmm_params)
    bare.skills_, bare.models_ = lib.skills_, lib.models_
    bare.detectors_, bare.calibration_ = lib.detectors_, lib.calibration_
    batch = [v.metric for v in bare.monitor().run("revert:a", lib.prepare(pushed, skill="revert:a"))]
    np.testing.assert_allclose(online, batch, rtol=0, atol=1e-9, equal_nan=True)
    manifest = json.loads((tmp_path / "lib" / "manifest.json").read_text())
    assert manifest["params"]["skill_wrench_allowance"] == {"revert:": 10}
    assert manifest["training"]["skill_wrench_allowance_samples"] == {"revert:": 10}
    with pytest.raises(ValidationError, match=r"has no calibration_\['revert:a'\]\['wrench_reference'\]"):
        plain.wrench_reference("revert:a")
