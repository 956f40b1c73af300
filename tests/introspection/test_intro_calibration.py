from __future__ import annotations

import numpy as np
import pytest

from revertive.exceptions import ValidationError
from revertive.introspection import F2Threshold, calibrate_curve_detector, leave_one_out_folds
from revertive.introspection.calibration import fold_seed, set_calibrated_threshold


def test_folds_hold_out_each_execution_and_are_deterministic(train_data, hmm_params):
    seqs = train_data["skill_0"][:4]
    folds = leave_one_out_folds(seqs, "hmm", hmm_params, random_state=3)
    again = leave_one_out_folds(seqs, "hmm", hmm_params, random_state=3, n_jobs=2)
    assert [f.heldout for f in folds] == [0, 1, 2, 3]
    for f, g in zip(folds, again, strict=True):
        assert f.heldout_curve.shape == (len(seqs[f.heldout]),)
        assert [len(c) for c in f.train_curves] == [
            len(s) for j, s in enumerate(seqs) if j != f.heldout
        ]
        np.testing.assert_array_equal(f.heldout_curve, g.heldout_curve)  # pool == in-process
    assert fold_seed(3, 0) != fold_seed(3, 1)


def test_folds_are_cached_on_disk(tmp_path, train_data, hmm_params):
    seqs = train_data["skill_1"][:3]
    first = leave_one_out_folds(seqs, "hmm", hmm_params, cache_dir=tmp_path)
    files = sorted(tmp_path.glob("fold-*.npz"))
    assert len(files) == 3
    mtimes = [f.stat().st_mtime_ns for f in files]
    second = leave_one_out_folds(seqs, "hmm", hmm_params, cache_dir=tmp_path)
    assert [f.stat().st_mtime_ns for f in files] == mtimes  # read, not rewritten
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a.heldout_curve, b.heldout_curve)
    files[0].write_bytes(b"garbage")  # a corrupted entry is recomputed, never trusted
    third = leave_one_out_folds(seqs, "hmm", hmm_params, cache_dir=tmp_path)
    np.testing.assert_array_equal(third[0].heldout_curve, first[0].heldout_curve)
    other = leave_one_out_folds(seqs, "hmm", {**hmm_params, "n_states": 2}, cache_dir=tmp_path)
    assert len(list(tmp_path.glob("fold-*.npz"))) == 6
    assert not np.array_equal(other[0].heldout_curve, first[0].heldout_curve)


def test_calibration_reports_rate_and_margin(train_data, hmm_params):
    seqs = train_data["skill_2"]
    folds = leave_one_out_folds(seqs, "hmm", hmm_params)
    from revertive.models import make_model

    full = make_model("hmm", random_state=0, **hmm_params).fit(seqs)
    det = F2Threshold().fit([full.cumulative_log_likelihood(X) for X in seqs])
    calibrate_curve_detector(det, folds, 0.01)
    expected = [F2Threshold().fit(list(f.train_curves)).score_curve(f.heldout_curve).max()
                for f in folds]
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
        leave_one_out_folds(train_data["skill_0"][:1], "hmm", hmm_params)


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
