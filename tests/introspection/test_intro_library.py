from __future__ import annotations

import json

import numpy as np
import pytest

from revertive.exceptions import FileFormatError, NotFittedError, ValidationError
from revertive.introspection import SkillLibrary, UnknownSkillError, Verdict
from revertive.recording import Recording
from revertive.robot import Observation
from revertive.verdict import Monitor


def test_fit_builds_one_model_and_calibrated_detector_per_skill(library, train_data):
    assert library.skills == tuple(train_data)
    assert "skill_1" in library and "revert:skill_1" not in library and len(library) == 3
    for name in library.skills:
        det = library.detectors_[name]
        assert det.calibrated_ and det.loo_peaks_.shape == (5,)
        cal = library.calibration_[name]
        assert cal["n_sequences"] == 5 and cal["threshold"] == det.threshold_
        assert 0.0 <= cal["loo_false_alarm_rate"] <= 1.0


def test_monitor_flags_a_disturbance_but_not_a_nominal_run(library, generator):
    rng = np.random.default_rng(21)
    monitor = library.monitor()
    assert isinstance(monitor, Monitor)
    X = generator.nominal("skill_1", 1, rng)[0]
    Xd, d = generator.disturb(X, rng, strength=1.0)
    flagged = [v.anomalous for v in monitor.run("skill_1", Xd)]
    first = int(np.argmax(flagged))
    assert any(flagged) and d.onset <= first <= d.onset + 10
    assert not any(flagged[: d.onset])


def test_monitor_matches_batch_detector(library, generator):
    X = generator.nominal("skill_0", 1, np.random.default_rng(22))[0]
    verdicts = library.monitor().run("skill_0", X)
    L = library.models_["skill_0"].cumulative_log_likelihood(X)
    det = library.detectors_["skill_0"]
    np.testing.assert_allclose([v.log_lik for v in verdicts], L)
    np.testing.assert_allclose([v.metric for v in verdicts], det.score_curve(L))
    assert [v.anomalous for v in verdicts] == list(det.decision_curve(L))
    assert all(isinstance(v, Verdict) and v.skill == "skill_0" for v in verdicts)


def test_observation_input_keeps_its_time(library, generator):
    X = generator.nominal("skill_2", 1, np.random.default_rng(23))[0]
    monitor = library.monitor()
    monitor.start("skill_2")
    v = monitor.update(Observation.from_array(12.5, X[0]))
    assert v.t == 12.5 and v.skill == "skill_2"
    assert monitor.update(X[1]).t == 1.0  # arrays: sample index since start


def test_missing_samples_policy(library, generator):
    X = generator.nominal("skill_0", 1, np.random.default_rng(24))[0]
    monitor = library.monitor(max_dropouts=3)
    monitor.start("skill_0")
    ref = library.monitor().run("skill_0", X[:6])
    out = [monitor.update(x) for x in X[:3]]
    gap = np.full(13, np.nan)
    held = [monitor.update(gap) for _ in range(4)]
    assert [v.reason for v in held] == ["missing", "missing", "dropout", "dropout"]
    assert [v.anomalous for v in held] == [False, False, True, True]
    assert all(v.log_lik == out[-1].log_lik for v in held)  # the filter is held
    partial = X[3].copy()
    partial[8] = np.inf
    assert monitor.update(partial).reason == "dropout"  # the 5th consecutive missing sample
    out += [monitor.update(x) for x in X[3:6]]
    # after the gap the stream continues as if the missing samples never arrived
    np.testing.assert_allclose([v.log_lik for v in out], [v.log_lik for v in ref])
    assert monitor.n_dropouts == 5 and monitor.n_samples == 11


def test_debounce_needs_consecutive_crossings(library, generator):
    rng = np.random.default_rng(25)
    X = generator.nominal("skill_1", 1, rng)[0]
    Xd, d = generator.disturb(X, rng)
    plain = [v.anomalous for v in library.monitor().run("skill_1", Xd)]
    slow = [v.anomalous for v in library.monitor(debounce=3).run("skill_1", Xd)]
    assert sum(slow) <= sum(plain)
    over = np.array(plain)
    runs = np.convolve(over, np.ones(3, dtype=int), mode="full")[: len(over)] == 3
    assert slow == list(runs)


def test_unknown_skill_raises_unless_unmonitored(library, train_data, hmm_params):
    monitor = library.monitor()
    assert "skill_0" in monitor and "revert:skill_0" not in monitor
    with pytest.raises(UnknownSkillError, match=r"'revert:skill_0' is not in the library.*skill_0"):
        monitor.start("revert:skill_0")
    with pytest.raises(ValidationError, match="call start"):
        monitor.update(np.zeros(13))
    tolerant = SkillLibrary(model="hmm", detector="envelope", model_params=hmm_params,
                            unknown_skill="unmonitored").fit(train_data)
    m = tolerant.monitor()
    m.start("revert:skill_0")
    v = m.update(train_data["skill_0"][0][0])
    assert v.reason == "unmonitored" and not v.anomalous and np.isnan(v.metric)


def test_revert_motions_are_just_skills(train_data, hmm_params, generator):
    data = {"skill_0": train_data["skill_0"], "revert:skill_0": train_data["skill_1"]}
    lib = SkillLibrary(model="hmm", detector="gradient", model_params=hmm_params).fit(data)
    verdicts = lib.monitor().run("revert:skill_0", train_data["skill_1"][0])
    assert len(verdicts) == len(train_data["skill_1"][0])
    assert lib.identify(train_data["skill_1"][0]) == "revert:skill_0"


def test_bad_inputs(library, train_data, hmm_params):
    with pytest.raises(ValidationError, match=r"skill 'skill_0'.*sequence 1 has shape \(10, 12\)"):
        SkillLibrary(model="hmm").fit({"skill_0": [np.zeros((10, 13)), np.zeros((10, 12)),
                                                   np.zeros((10, 13))]})
    with pytest.raises(ValidationError, match="skill 'skill_0' has 1 execution; record at least 3"):
        SkillLibrary(model="hmm").fit({"skill_0": train_data["skill_0"][:1]})
    with pytest.raises(ValidationError, match="detector must be one of"):
        SkillLibrary(model="hmm", detector="f3").fit(train_data)
    with pytest.raises(ValidationError, match="model must be"):
        SkillLibrary(model="lstm").fit(train_data)
    with pytest.raises(NotFittedError):
        SkillLibrary().monitor()
    with pytest.raises(ValidationError, match=r"shape \(12,\)"):
        m = library.monitor()
        m.start("skill_0")
        m.update(np.zeros(12))


def test_fit_from_recordings(train_data, hmm_params):
    recs = []
    for i in range(3):
        parts = [train_data["skill_0"][i], train_data["skill_1"][i]]
        X = np.concatenate(parts)
        labels = ["skill_0"] * len(parts[0]) + ["skill_1"] * len(parts[1])
        recs.append(Recording(t=np.arange(len(X)) * 0.01, X=X, skill=np.array(labels)))
    lib = SkillLibrary(model="hmm", detector="f1", model_params=hmm_params).fit(recs)
    assert lib.skills == ("skill_0", "skill_1")
    assert lib.calibration_["skill_1"]["n_sequences"] == 3


def test_save_load_round_trip(tmp_path, library, generator):
    library.save(tmp_path / "lib")
    back = SkillLibrary.load(tmp_path / "lib")
    assert back.skills == library.skills and back.get_params() == library.get_params()
    X = generator.nominal("skill_2", 1, np.random.default_rng(26))[0]
    assert back.monitor().run("skill_2", X) == library.monitor().run("skill_2", X)
    assert back.calibration_ == library.calibration_
    assert not list((tmp_path / "lib").rglob("*.pkl"))


def test_load_errors_name_the_file(tmp_path, library):
    root = tmp_path / "lib"
    with pytest.raises(FileFormatError, match="manifest.json: missing"):
        SkillLibrary.load(root)
    library.save(root)
    manifest = json.loads((root / "manifest.json").read_text())
    (root / "skills" / "001-detector.npz").write_bytes(b"not a zip")
    with pytest.raises(FileFormatError, match="001-detector.npz: cannot be read"):
        SkillLibrary.load(root)
    (root / "skills" / "001-detector.npz").unlink()
    with pytest.raises(FileFormatError, match="001-detector.npz: missing.*skill_1"):
        SkillLibrary.load(root)
    (root / "manifest.json").write_text(json.dumps({**manifest, "version": 99}))
    with pytest.raises(FileFormatError, match="version 99 is not supported"):
        SkillLibrary.load(root)
    (root / "manifest.json").write_text("{not json")
    with pytest.raises(FileFormatError, match="not valid JSON"):
        SkillLibrary.load(root)
    library.save(root)
    (root / "skills" / "000-model.npz").write_bytes(b"\x00" * 10)
    with pytest.raises(FileFormatError, match="000-model.npz"):
        SkillLibrary.load(root)


@pytest.mark.slow
def test_shdp_library_fits_monitors_and_round_trips(tmp_path, train_data, generator):
    data = {s: train_data[s] for s in list(train_data)[:2]}
    lib = SkillLibrary(model="shdp", detector="f2", model_params={"n_max_states": 6,
                                                                  "n_laps": 15}).fit(data)
    rng = np.random.default_rng(50)
    X = generator.nominal("skill_0", 1, rng)[0]
    Xd, d = generator.disturb(X, rng)
    flags = [v.anomalous for v in lib.monitor().run("skill_0", Xd)]
    assert any(flags[d.onset: d.onset + 20])
    lib.save(tmp_path / "shdp")
    back = SkillLibrary.load(tmp_path / "shdp")
    assert back.monitor().run("skill_0", X) == lib.monitor().run("skill_0", X)


def _moved(X: np.ndarray, offset: np.ndarray) -> np.ndarray:
    out = X.copy()
    out[:, :3] += offset
    return out


def test_goal_frame_makes_a_moved_goal_look_nominal(train_data, hmm_params, generator, tmp_path):
    rng = np.random.default_rng(5)
    seqs = train_data["skill_0"]
    goals = [np.r_[rng.normal(0.0, 0.01, 3), 0, 0, 0, 1] for _ in seqs]  # a few mm of layout jitter
    moved = [_moved(X, g[:3]) for X, g in zip(seqs, goals, strict=True)]
    world = SkillLibrary(model="hmm", detector="f2", model_params=hmm_params).fit({"skill_0": moved})
    lib = SkillLibrary(model="hmm", detector="f2", model_params=hmm_params, frame="goal").fit(
        {"skill_0": moved}, goals={"skill_0": goals})
    X = generator.nominal("skill_0", 1, np.random.default_rng(23))[0]
    far = np.array([0.3, -0.2, 0.1, 0, 0, 0, 1.0])  # a goal no training execution had
    verdicts = lib.monitor().run("skill_0", _moved(X, far[:3]), goal=far)
    assert not any(v.anomalous for v in verdicts)
    assert any(v.anomalous for v in world.monitor().run("skill_0", _moved(X, far[:3])))
    # the same execution scores the same wherever its goal is
    near = np.array([0.0, 0.0, 0.0, 0, 0, 0, 1.0])
    assert lib.log_likelihoods(_moved(X, far[:3]), far)["skill_0"] == pytest.approx(
        lib.log_likelihoods(X, near)["skill_0"])
    again = SkillLibrary.load(lib.save(tmp_path / "lib"))
    assert again.frame == "goal" and again.monitor().uses_goal
    with pytest.raises(ValidationError, match="frame='goal'"):
        lib.monitor().start("skill_0")
    with pytest.raises(ValidationError, match="execution 0: .*give the goal pose"):
        SkillLibrary(model="hmm", model_params=hmm_params, frame="goal").fit({"skill_0": moved})
    with pytest.raises(ValidationError, match="2 goals for 5 executions"):
        SkillLibrary(model="hmm", model_params=hmm_params, frame="goal").fit(
            {"skill_0": moved}, goals={"skill_0": goals[:2]})
    with pytest.raises(ValidationError, match="frame must be one of"):
        SkillLibrary(model="hmm", model_params=hmm_params, frame="tool").fit({"skill_0": moved})


def test_goal_frame_reads_goals_from_recording_events(train_data, hmm_params):
    recs = []
    for i in range(3):
        goal = [0.1 * i, 0.0, 0.0, 0, 0, 0, 1]
        X = _moved(train_data["skill_0"][i], np.asarray(goal[:3]))
        events = [{"t": 0.0, "type": "node_start", "node": "skill_0", "goal": goal}]
        recs.append(Recording(np.arange(len(X)) * 0.01, X, np.array(["skill_0"] * len(X)), events))
    lib = SkillLibrary(model="hmm", detector="f1", model_params=hmm_params, frame="goal").fit(recs)
    assert lib.calibration_["skill_0"]["n_sequences"] == 3
    bare = [Recording(r.t, r.X, r.skill) for r in recs]
    with pytest.raises(ValidationError, match="give the goal pose"):
        SkillLibrary(model="hmm", model_params=hmm_params, frame="goal").fit(bare)


def test_threshold_confidence_raises_every_threshold_over_the_same_peaks_and_round_trips(
        tmp_path, library, train_data, hmm_params):
    bounded = SkillLibrary(model="hmm", detector="f2", model_params=hmm_params, random_state=0,
                           threshold_confidence=0.95).fit(train_data)
    for name in library.skills:
        np.testing.assert_array_equal(bounded.detectors_[name].loo_peaks_, library.detectors_[name].loo_peaks_)
        assert bounded.detectors_[name].threshold_ > library.detectors_[name].threshold_
    bounded.save(tmp_path / "lib")
    back = SkillLibrary.load(tmp_path / "lib")
    assert back.threshold_confidence == 0.95 and back.calibration_ == bounded.calibration_
    with pytest.raises(ValidationError, match="threshold_confidence"):
        SkillLibrary(model="hmm", threshold_confidence=1.5).fit(train_data)


def test_outlier_ratio_leaves_out_an_off_nominal_training_execution(tmp_path, generator, train_data, hmm_params):
    # one training execution of skill_0 was disturbed (a collision nobody noticed while recording)
    bad, _ = generator.disturb(train_data["skill_0"][0], np.random.default_rng(5), strength=5.0)
    data = {**train_data, "skill_0": [*train_data["skill_0"], bad]}
    kw = dict(model="hmm", detector="f2", model_params=hmm_params, random_state=0)
    plain = SkillLibrary(**kw).fit(data)
    screened = SkillLibrary(**kw, outlier_ratio=10.0).fit(data)
    peaks = plain.detectors_["skill_0"].loo_peaks_
    assert peaks[-1] > 10 * np.median(peaks)  # the disturbed execution stands out ...
    assert plain.calibration_["skill_0"]["excluded"] == []
    assert screened.calibration_["skill_0"]["excluded"] == [len(data["skill_0"]) - 1]  # ... and only it
    assert screened.calibration_["skill_0"]["n_sequences"] == len(train_data["skill_0"])
    assert screened.detectors_["skill_0"].threshold_ < plain.detectors_["skill_0"].threshold_ / 5
    for name in ("skill_1", "skill_2"):  # clean skills are untouched
        assert screened.calibration_[name]["excluded"] == []
        assert screened.detectors_[name].threshold_ == plain.detectors_[name].threshold_
    screened.save(tmp_path / "lib")
    back = SkillLibrary.load(tmp_path / "lib")
    assert back.outlier_ratio == 10.0 and back.calibration_ == screened.calibration_
    with pytest.raises(ValidationError, match="outlier_ratio"):
        SkillLibrary(**kw, outlier_ratio=1.0).fit(train_data)
