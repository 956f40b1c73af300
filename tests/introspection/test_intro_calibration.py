from __future__ import annotations

import numpy as np
import pytest

from revertive.exceptions import ValidationError
from revertive.introspection import F2Threshold, calibrate_curve_detector, cross_validation_folds
from revertive.introspection.calibration import fold_indices, fold_seed, set_calibrated_threshold


def test_folds_hold_out_each_execution_and_are_deterministic(train_data, hmm_params):
    seqs = train_data["skill_0"][:4]
    folds = cross_validation_folds(seqs, "hmm", hmm_params, random_state=3)
    again = cross_validation_folds(seqs, "hmm", hmm_params, random_state=3, n_jobs=2)
    assert [f.heldout for f in folds] == [(0,), (1,), (2,), (3,)]
    for f, g in zip(folds, again, strict=True):
        (i,) = f.heldout
        assert f.heldout_curves[0].shape == (len(seqs[i]),)
        assert [len(c) for c in f.train_curves] == [len(s) for j, s in enumerate(seqs) if j != i]
        np.testing.assert_array_equal(f.heldout_curves[0], g.heldout_curves[0])  # pool == in-process
    assert fold_seed(3, 0) != fold_seed(3, 1)


def test_folds_are_cached_on_disk(tmp_path, train_data, hmm_params):
    seqs = train_data["skill_1"][:3]
    first = cross_validation_folds(seqs, "hmm", hmm_params, cache_dir=tmp_path)
    files = sorted(tmp_path.glob("fold-*.npz"))
    assert len(files) == 3
    mtimes = [f.stat().st_mtime_ns for f in files]
    second = cross_validation_folds(seqs, "hmm", hmm_params, cache_dir=tmp_path)
    assert [f.stat().st_mtime_ns for f in files] == mtimes  # read, not rewritten
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a.heldout_curves[0], b.heldout_curves[0])
    files[0].write_bytes(b"garbage")  # a corrupted entry is recomputed, never trusted
    third = cross_validation_folds(seqs, "hmm", hmm_params, cache_dir=tmp_path)
    np.testing.assert_array_equal(third[0].heldout_curves[0], first[0].heldout_curves[0])
    other = cross_validation_folds(seqs, "hmm", {**hmm_params, "n_states": 2}, cache_dir=tmp_path)
    assert len(list(tmp_path.glob("fold-*.npz"))) == 6
    assert not np.array_equal(other[0].heldout_curves[0], first[0].heldout_curves[0])


def test_calibration_reports_rate_and_margin(train_data, hmm_params):
    seqs = train_data["skill_2"]
    folds = cross_validation_folds(seqs, "hmm", hmm_params)
    from revertive.models import make_model

    full = make_model("hmm", random_state=0, **hmm_params).fit(seqs)
    det = F2Threshold().fit([full.cumulative_log_likelihood(X) for X in seqs])
    calibrate_curve_detector(det, folds, 0.01)
    expected = [F2Threshold().fit(list(f.train_curves)).score_curve(f.heldout_curves[0]).max()
                for f in folds]  # one execution per fold: fold i holds out execution i
    np.testing.assert_allclose(det.loo_peaks_, expected)
    assert det.calibrated_ and det.loo_false_alarm_rate_ == 0.0
    assert det.margin_ >= 0.0 and det.threshold_ >= max(expected)


def test_reported_false_alarm_rate_counts_peaks_above_threshold():
    class Dummy:
        pass

    det = set_calibrated_threshold(Dummy(), np.array([1.0, 1.0, 1.0, 1.0, 50.0]), 0.3)
    assert det.loo_false_alarm_rate_ == pytest.approx(np.mean(det.loo_peaks_ > det.threshold_))
    assert det.margin_ == pytest.approx(det.threshold_ - 50.0)


def test_needs_two_executions(train_data, hmm_params):
    with pytest.raises(ValidationError, match="at least 2 nominal executions, got 1"):
        cross_validation_folds(train_data["skill_0"][:1], "hmm", hmm_params)


def test_library_reuses_cached_models_and_folds(tmp_path, train_data, hmm_params):
    from revertive.introspection import SkillLibrary

    data = {"skill_0": train_data["skill_0"][:3]}
    first = SkillLibrary(model="hmm", detector="f2", model_params=hmm_params,
                         cache_dir=tmp_path).fit(data)
    assert len(list(tmp_path.glob("model-*.npz"))) == 1
    assert len(list(tmp_path.glob("fold-*.npz"))) == 3
    second = SkillLibrary(model="hmm", detector="f1", model_params=hmm_params,
                          cache_dir=tmp_path).fit(data)
    assert len(list(tmp_path.glob("*.npz"))) == 4  # nothing refitted for another detector
    np.testing.assert_array_equal(first.models_["skill_0"].means_,
                                  second.models_["skill_0"].means_)


def test_heldout_outliers_flags_peaks_far_above_the_median_only():
    from revertive.introspection.calibration import heldout_outliers

    peaks = np.array([30.0, 35.0, 40.0, 41.0, 45.0, 4.0e6, 52.0, 60.0])
    assert heldout_outliers(peaks, 10.0).tolist() == [5]
    assert heldout_outliers(peaks, 1e6).tolist() == []
    assert heldout_outliers(np.r_[peaks, np.inf], 10.0).tolist() == [5, 8]  # non-finite: out
    # half of the peaks or more "far out": that is the norm, nothing is left out
    assert heldout_outliers(np.array([1.0, 1.0, 500.0, 500.0]), 10.0).tolist() == []
    # no positive scale to compare with (e.g. F1 scores below zero)
    assert heldout_outliers(np.array([-3.0, -2.0, -1.0, 50.0]), 10.0).tolist() == []


def test_k_folds_hold_out_every_execution_once_interleaved():
    folds = fold_indices(10, 3)
    assert [f.tolist() for f in folds] == [[0, 3, 6, 9], [1, 4, 7], [2, 5, 8]]
    assert [f.tolist() for f in fold_indices(3, 10)] == [[0], [1], [2]]  # more folds than runs: LOO
    assert [f.tolist() for f in fold_indices(3)] == [[0], [1], [2]]
    with pytest.raises(ValidationError, match="n_folds"):
        fold_indices(10, 1)


def test_k_fold_calibration_scores_each_execution_with_a_model_not_trained_on_it(
        train_data, hmm_params):
    from revertive.models import make_model

    seqs = train_data["skill_2"] + train_data["skill_2"][:1]  # 6 executions, one repeated
    folds = cross_validation_folds(seqs, "hmm", hmm_params, n_folds=3, random_state=1)
    assert [f.heldout for f in folds] == [(0, 3), (1, 4), (2, 5)]
    for f, idx in zip(folds, ((0, 3), (1, 4), (2, 5)), strict=True):
        assert len(f.train_curves) == 4 and len(f.heldout_curves) == 2
        # the fold's model is the one fitted on the other four executions, with the fold's seed
        est = make_model("hmm", random_state=fold_seed(1, folds.index(f)), **hmm_params).fit(
            [X for j, X in enumerate(seqs) if j not in idx])
        for i, curve in zip(idx, f.heldout_curves, strict=True):
            np.testing.assert_allclose(curve, est.cumulative_log_likelihood(seqs[i]))
    full = make_model("hmm", random_state=0, **hmm_params).fit(seqs)
    det = F2Threshold().fit([full.cumulative_log_likelihood(X) for X in seqs])
    calibrate_curve_detector(det, folds, 0.01)
    assert det.loo_peaks_.shape == (6,) and np.all(np.isfinite(det.loo_peaks_))
    fold_det = F2Threshold().fit(list(folds[1].train_curves))
    assert det.loo_peaks_[4] == pytest.approx(fold_det.score_curve(folds[1].heldout_curves[1]).max())


def test_library_with_k_folds_round_trips_and_validates(tmp_path, train_data, hmm_params):
    from revertive.introspection import SkillLibrary

    data = {"skill_0": train_data["skill_0"]}
    lib = SkillLibrary(model="hmm", model_params=hmm_params, cv_folds=3).fit(data)
    again = SkillLibrary.load(lib.save(tmp_path / "lib"))
    assert again.cv_folds == 3
    assert again.calibration_["skill_0"]["threshold"] == lib.calibration_["skill_0"]["threshold"]
    loo = SkillLibrary(model="hmm", model_params=hmm_params).fit(data)
    assert loo.detectors_["skill_0"].loo_peaks_.shape == lib.detectors_["skill_0"].loo_peaks_.shape
    with pytest.raises(ValidationError, match="cv_folds"):
        SkillLibrary(model="hmm", cv_folds=1).fit(data)
