from __future__ import annotations

import numpy as np
import pytest

from revertive.exceptions import ValidationError
from revertive.introspection.metrics import (
    auroc,
    false_alarms_per_minute,
    flag_times,
    match_trial,
    prf,
    roc_curve,
    score_detections,
)


def test_matching_rule_tp_fp_fn_and_duplicates():
    # onsets at 10 and 50, tolerance 5: flag 12 matches 10, flag 14 is a duplicate, flag 3 is
    # before any onset (FP), flag 56 is just outside [50, 55] (FP), onset 50 is missed (FN)
    m = match_trial([10, 50], [3, 12, 14, 56], tolerance=5)
    assert (m.n_tp, m.n_fp, m.n_fn, m.n_duplicates) == (1, 2, 1, 1)
    assert m.delays == (2.0,)


def test_flag_exactly_at_window_edges_counts():
    assert match_trial([10], [10], 0).n_tp == 1
    assert match_trial([10], [15], 5).n_tp == 1
    assert match_trial([10], [15.01], 5).n_fp == 1


def test_each_flag_matches_one_onset_at_most():
    m = match_trial([10, 11], [12], tolerance=5)
    assert (m.n_tp, m.n_fn, m.n_fp) == (1, 1, 0)


def test_flag_times_are_rising_edges():
    flags = [False, True, True, False, True, False, False, True]
    np.testing.assert_array_equal(flag_times(flags), [1, 4, 7])
    np.testing.assert_array_equal(flag_times(flags, t=np.arange(8) * 0.5), [0.5, 2.0, 3.5])
    with pytest.raises(ValidationError, match="shape"):
        flag_times(flags, t=[0.0, 1.0])


def test_score_detections_micro_and_macro():
    trials = [([10], [11]), ([20], []), ([], [5]), ([], []), ([30], [31])]
    groups = ["a", "a", "a", "b", "b"]
    rep = score_detections(trials, tolerance=3, groups=groups)
    a, b = rep.groups["a"], rep.groups["b"]
    assert (a.n_tp, a.n_fp, a.n_fn) == (1, 1, 1)
    assert (b.n_tp, b.n_fp, b.n_fn) == (1, 0, 0)
    assert rep.micro.precision == pytest.approx(2 / 3)
    assert rep.micro.recall == pytest.approx(2 / 3)
    assert rep.macro_precision == pytest.approx((0.5 + 1.0) / 2)
    assert rep.micro.median_delay == 1.0


def test_prf_zero_denominators_are_nan():
    p, r, f = prf(0, 0, 0)
    assert np.isnan(p) and np.isnan(r) and np.isnan(f)
    assert prf(0, 3, 2) == (0.0, 0.0, 0.0)


def test_auroc_matches_scikit_learn():
    from sklearn.metrics import roc_auc_score

    rng = np.random.default_rng(0)
    neg = rng.normal(0, 1, 200)
    pos = rng.normal(1, 1, 150)
    pos[:10] = neg[:10]  # ties
    y = np.r_[np.zeros(200), np.ones(150)]
    assert auroc(neg, pos) == pytest.approx(roc_auc_score(y, np.r_[neg, pos]))
    fpr, tpr, th = roc_curve(neg, pos)
    assert fpr[0] == 0 and tpr[0] == 0 and fpr[-1] == 1 and tpr[-1] == 1
    assert np.all(np.diff(fpr) >= 0) and np.all(np.diff(tpr) >= 0)


def test_bad_inputs_are_named():
    with pytest.raises(ValidationError, match="tolerance"):
        match_trial([1], [1], -1)
    with pytest.raises(ValidationError, match="flags has a non-finite"):
        match_trial([1], [np.nan], 1)
    with pytest.raises(ValidationError, match="2 group labels for 1 trials"):
        score_detections([([1], [1])], 1, groups=["a", "b"])
    with pytest.raises(ValidationError, match="negative and positive"):
        roc_curve([], [1.0])
    with pytest.raises(ValidationError, match="nominal_seconds"):
        false_alarms_per_minute(1, 0)
    assert false_alarms_per_minute(3, 90.0) == pytest.approx(2.0)
