from __future__ import annotations

import numpy as np
import pytest

from helpers.curves import nominal_curves
from revertive.exceptions import NotFittedError, ValidationError
from revertive.introspection import (
    F1Threshold,
    F2Threshold,
    GradientThreshold,
    threshold_for_false_alarm,
)

DETECTORS = [F1Threshold, F2Threshold, GradientThreshold]


def test_f1_band_is_per_index_mean_and_std_for_equal_lengths():
    rng = np.random.default_rng(0)
    curves = [np.cumsum(30 + rng.standard_normal(50)) for _ in range(6)]
    det = F1Threshold(k=2.0).fit(curves)
    stacked = np.stack(curves)
    np.testing.assert_allclose(det.mean_, stacked.mean(axis=0))
    np.testing.assert_allclose(det.std_, np.maximum(stacked.std(axis=0, ddof=1), det.min_std))
    assert det.threshold_ == 2.0 and det.n_support_ == 50
    # the paper's observation: the spread of L grows along the skill
    assert det.std_[-1] > 3 * det.std_[2]


def test_band_is_continuous_where_short_curves_end_and_extrapolated_past_the_longest():
    rng = np.random.default_rng(1)
    curves = nominal_curves(8, 100, rng)
    det = F1Threshold().fit(curves)
    steps = np.diff(det.mean_)
    assert np.all(np.abs(steps - 30.0) < 5.0)  # no jump where a curve ends
    mean, std = det.band(det.n_support_ + 50)
    np.testing.assert_allclose(np.diff(mean[det.n_support_ - 1:]), det.tail_slope_)
    assert np.all(std[det.n_support_:] == det.std_[-1])
    assert abs(det.tail_slope_ - 30.0) < 2.0


@pytest.mark.parametrize("cls", DETECTORS)
def test_online_stream_equals_batch_scores(cls):
    rng = np.random.default_rng(2)
    curves = nominal_curves(6, 80, rng)
    det = cls().fit(curves)
    test = nominal_curves(1, 120, rng)[0]  # runs past the longest training curve
    stream = det.stream()
    online = np.array([stream.update(L)[0] for L in test])
    np.testing.assert_allclose(online, det.score_curve(test), rtol=1e-10, atol=1e-9)
    stream.reset()
    assert stream.update(test[0])[0] == pytest.approx(det.score_curve(test)[0])


@pytest.mark.parametrize("cls", [F2Threshold, GradientThreshold])
def test_window_derivative_online_equals_batch(cls):
    rng = np.random.default_rng(3)
    det = cls(window=4).fit(nominal_curves(5, 60, rng))
    test = nominal_curves(1, 60, rng)[0]
    stream = det.stream()
    online = np.array([stream.update(L)[0] for L in test])
    np.testing.assert_allclose(online, det.score_curve(test), rtol=1e-10, atol=1e-9)


def test_detectors_fire_on_a_sudden_likelihood_drop():
    rng = np.random.default_rng(4)
    curves = nominal_curves(10, 100, rng)
    per_sample = 30 + 2 * rng.standard_normal(100)
    per_sample[50:55] -= 200.0  # a collision: five very unlikely samples
    test = np.cumsum(per_sample)
    for cls in DETECTORS:
        det = cls().fit(curves)
        peaks = [det.score_curve(c).max() for c in nominal_curves(10, 100, rng)]
        det.threshold_ = threshold_for_false_alarm(np.array(peaks), 0.01)
        flags = np.flatnonzero(det.decision_curve(test))
        assert flags.size and 50 <= flags[0] <= 55, cls.__name__
        assert not det.decision_curve(test)[:50].any(), cls.__name__


def test_f1_verdict_values_are_L_and_the_F1_curve():
    rng = np.random.default_rng(5)
    det = F1Threshold(k=3.0).fit(nominal_curves(5, 40, rng))
    stream = det.stream()
    score, metric, threshold = stream.update(25.0)
    assert metric == 25.0
    assert threshold == pytest.approx(det.f1_curve(1)[0])
    assert (score > det.threshold_) == (metric < threshold)


def test_gradient_verdict_reports_dL_dt_and_the_constant():
    rng = np.random.default_rng(6)
    det = GradientThreshold(threshold=-5.0).fit(nominal_curves(5, 40, rng))
    stream = det.stream()
    stream.update(30.0)
    score, metric, threshold = stream.update(20.0)
    assert metric == pytest.approx(-10.0) and score == pytest.approx(10.0)
    assert threshold == pytest.approx(5.0)


@pytest.mark.parametrize("cls", DETECTORS)
def test_unfitted_detector_raises_not_fitted(cls):
    det = cls()
    with pytest.raises(NotFittedError, match="not fitted"):
        det.score_curve(np.arange(5.0))
    with pytest.raises(NotFittedError):
        det.stream()


@pytest.mark.parametrize("bad, message", [
    ([np.ones((5, 2))], r"curves\[0\] has shape \(5, 2\)"),
    ([np.arange(5.0), np.array([1.0, np.nan])], "sequence 1"),
    ([], "empty"),
])
def test_bad_training_curves_are_named(bad, message):
    with pytest.raises(ValidationError, match=message):
        F2Threshold().fit(bad)


def test_bad_hyperparameters_are_named():
    with pytest.raises(ValidationError, match="k must be >= 0"):
        F1Threshold(k=-1.0).fit([np.arange(5.0)] * 2)
    with pytest.raises(ValidationError, match="window"):
        F2Threshold(window=0).fit([np.arange(5.0)] * 2)


def test_threshold_for_false_alarm_is_above_all_peaks_and_grows_with_strictness():
    rng = np.random.default_rng(7)
    peaks = rng.normal(10, 1, 20)
    loose = threshold_for_false_alarm(peaks, 0.2)
    strict = threshold_for_false_alarm(peaks, 0.001)
    assert strict > loose
    assert strict > peaks.max()
    with pytest.raises(ValidationError, match="target_false_alarm"):
        threshold_for_false_alarm(peaks, 0.0)
    with pytest.raises(ValidationError, match="not finite"):
        threshold_for_false_alarm(np.array([1.0, np.inf]), 0.01)


def test_detector_arrays_round_trip():
    rng = np.random.default_rng(8)
    for cls in DETECTORS:
        det = cls().fit(nominal_curves(4, 30, rng))
        meta, arrays = det.to_arrays()
        back = cls.from_arrays(meta, arrays)
        test = nominal_curves(1, 40, rng)[0]
        np.testing.assert_array_equal(back.score_curve(test), det.score_curve(test))
        assert back.threshold_ == det.threshold_


def test_streams_keep_constant_memory():
    rng = np.random.default_rng(9)
    det = F2Threshold(window=3).fit(nominal_curves(4, 30, rng))
    stream = det.stream()
    stream.update(1.0)
    sizes = {k: np.shape(v) for k, v in vars(stream._deriv).items()}
    for L in np.cumsum(np.full(5000, 30.0)):
        stream.update(L)
    assert {k: np.shape(v) for k, v in vars(stream._deriv).items()} == sizes


def test_a_tolerance_bound_covers_the_tail_of_unseen_nominal_peaks_more_often():
    # peaks of new nominal executions drawn from the same log-normal law as 12 training peaks:
    # the point estimate lets through more than the 1 % target, the 95 % tolerance bound keeps
    # the rate at or below it in most draws
    rng = np.random.default_rng(3)
    over_point, over_bound = [], []
    for _ in range(200):
        train = np.exp(rng.normal(2.0, 0.2, size=12))
        fresh = np.exp(rng.normal(2.0, 0.2, size=2000))
        point = threshold_for_false_alarm(train, 0.01)
        bound = threshold_for_false_alarm(train, 0.01, confidence=0.95)
        assert bound > point
        over_point.append(np.mean(fresh > point) > 0.01)
        over_bound.append(np.mean(fresh > bound) > 0.01)
    assert np.mean(over_point) > 0.3
    assert np.mean(over_bound) <= 0.1
    # fewer peaks, less known about the tail: a higher bound
    few = threshold_for_false_alarm(train[:4], 0.01, confidence=0.95)
    assert few > threshold_for_false_alarm(train[:4], 0.01)
    with pytest.raises(ValidationError, match="confidence"):
        threshold_for_false_alarm(train, 0.01, confidence=1.0)
