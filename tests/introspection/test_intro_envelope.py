from __future__ import annotations

import numpy as np
import pytest

from revertive.exceptions import NotFittedError, ValidationError
from revertive.introspection import EnvelopeDetector, calibrate_envelope
from revertive.introspection.envelope import pooled_shrunk_spread
from revertive.introspection.synthetic import SyntheticSkills


def test_fitted_attributes(train_data):
    seqs = train_data["skill_0"]
    det = EnvelopeDetector(k=3.0, max_shift=2).fit(seqs)
    n_max = max(len(s) for s in seqs)
    assert det.mean_.shape == det.spread_.shape == (n_max, 13)
    assert det.n_support_ == n_max and det.threshold_ == 3.0 and not det.calibrated_
    assert np.all(det.spread_ > 0)
    shortest = min(seqs, key=len)
    # a shorter execution is held at its last sample: it still contributes past its end
    held = [np.concatenate([s, np.repeat(s[-1:], n_max - len(s), axis=0)]) for s in seqs]
    unaligned = EnvelopeDetector(align_shift=0).fit(seqs)
    np.testing.assert_allclose(unaligned.mean_, np.mean(held, axis=0))
    assert len(shortest) < n_max
    assert det.warps_.shape == (len(seqs), 2) and np.all(np.abs(det.warps_[:, 1]) <= 15)


def test_alignment_recovers_a_late_start_and_narrows_the_envelope():
    """An execution started 6 samples late is shifted back onto the others (equal durations), so
    the template's spread where the motion is fast is the executions' own, not the delay's."""
    gen = SyntheticSkills(n_skills=2, n_samples=60, time_warp=0.0, random_state=0)
    seqs = gen.nominal("skill_1", 6, np.random.default_rng(3))
    late = [np.concatenate([np.repeat(seqs[0][:1], 6, axis=0), seqs[0]])] + seqs[1:]
    aligned = EnvelopeDetector().fit(late)
    assert abs(aligned.warps_[0, 1] - 6) <= 1 and np.all(np.abs(aligned.warps_[1:, 1]) <= 1)
    plain = EnvelopeDetector(align_shift=0).fit(late)
    assert np.median(aligned.spread_[:, :3]) < np.median(plain.spread_[:, :3])


def test_pooled_shrunk_spread_formula():
    std = np.array([[1.0], [3.0], [1.0], [1.0]])
    out = pooled_shrunk_spread(std, n_sequences=3, window=1, shrinkage=2.0,
                               relative_floor=0.0, min_spread=1e-9)
    local = np.array([5.0, 11.0 / 3, 11.0 / 3, 1.0])  # variance pooled over +-1 index
    glob = 12.0 / 4
    np.testing.assert_allclose(out[:, 0], np.sqrt((2 * local + 2 * glob) / 4))
    # no pooling and no shrinkage: the per-index spread itself
    np.testing.assert_allclose(pooled_shrunk_spread(std, 3, 0, 0.0, 0.0, 1e-9), std)


def test_one_execution_spread_is_its_own_noise(train_data):
    X = train_data["skill_0"][0]
    det = EnvelopeDetector().fit([X])
    noise = np.diff(X, axis=0).std(axis=0) / np.sqrt(2.0)
    np.testing.assert_allclose(det.spread_, np.broadcast_to(noise, det.spread_.shape))
    assert det.score_curve(X).max() == 0.0  # the execution is its own mean


def test_time_shift_tolerance(generator):
    rng = np.random.default_rng(0)
    gen_seqs = generator.nominal("skill_1", 8, rng)
    ref = gen_seqs[0]
    shifted = np.concatenate([np.repeat(ref[:1], 3, axis=0), ref])[: len(ref)]  # 3 samples late
    rigid = EnvelopeDetector(max_shift=0).fit(gen_seqs[1:])
    tolerant = EnvelopeDetector(max_shift=4).fit(gen_seqs[1:])
    assert tolerant.score_curve(shifted).max() < rigid.score_curve(shifted).max()
    assert np.all(tolerant.score_curve(ref) <= rigid.score_curve(ref) + 1e-12)


def test_calibration_sets_threshold_from_leave_one_out_peaks(train_data):
    seqs = train_data["skill_2"]
    det = calibrate_envelope(EnvelopeDetector().fit(seqs), seqs, 0.05)
    assert det.calibrated_ and det.loo_peaks_.shape == (len(seqs),)
    for i, peak in enumerate(det.loo_peaks_):
        held = EnvelopeDetector().fit(seqs[:i] + seqs[i + 1:]).score_curve(seqs[i]).max()
        assert peak == pytest.approx(held)
    assert det.threshold_ >= det.loo_peaks_.max()
    assert det.loo_false_alarm_rate_ == 0.0
    assert det.margin_ == pytest.approx(det.threshold_ - det.loo_peaks_.max())


def test_flags_a_disturbance(generator, train_data):
    seqs = train_data["skill_0"]
    det = calibrate_envelope(EnvelopeDetector().fit(seqs), seqs, 0.01)
    X = generator.nominal("skill_0", 1, np.random.default_rng(5))[0]
    Xd, d = generator.disturb(X, np.random.default_rng(6), strength=1.0)
    flags = np.flatnonzero(det.decision_curve(Xd))
    assert flags.size and d.onset <= flags[0] <= d.onset + d.length
    assert not det.decision_curve(Xd)[: d.onset].any()


def test_stream_equals_batch_and_keeps_constant_memory(train_data):
    seqs = train_data["skill_1"]
    det = EnvelopeDetector(max_shift=3).fit(seqs)
    X = np.concatenate([seqs[0], seqs[0][-1:].repeat(40, axis=0)])  # runs past the support
    stream = det.stream()
    online = np.array([stream.update(x)[0] for x in X])
    np.testing.assert_allclose(online, det.score_curve(X))
    sizes = {k: np.shape(v) for k, v in vars(stream).items() if k != "detector"}
    for _ in range(3000):
        stream.update(X[-1])
    assert {k: np.shape(v) for k, v in vars(stream).items() if k != "detector"} == sizes


def test_errors(train_data):
    with pytest.raises(NotFittedError):
        EnvelopeDetector().score_curve(np.zeros((3, 13)))
    det = EnvelopeDetector().fit(train_data["skill_0"])
    with pytest.raises(ValidationError, match=r"shape \(4, 12\)"):
        det.score_curve(np.zeros((4, 12)))
    with pytest.raises(ValidationError, match="max_shift"):
        EnvelopeDetector(max_shift=-1).fit(train_data["skill_0"])
    with pytest.raises(ValidationError, match="at least 2"):
        calibrate_envelope(det, train_data["skill_0"][:1], 0.01)


def test_round_trip(train_data):
    seqs = train_data["skill_0"]
    det = calibrate_envelope(EnvelopeDetector().fit(seqs), seqs, 0.01)
    back = EnvelopeDetector.from_arrays(*det.to_arrays())
    np.testing.assert_array_equal(back.score_curve(seqs[0]), det.score_curve(seqs[0]))
    assert back.threshold_ == det.threshold_ and back.margin_ == det.margin_


def test_threshold_is_a_tolerance_bound_unless_told_otherwise(train_data):
    """By default the cross-validated threshold is the 95 % tolerance bound of the held-out peaks
    (`threshold_for_false_alarm(confidence=0.95)`); `calibration_confidence=None` gives the point
    estimate; a confidence passed by the caller (the library's `threshold_confidence`) wins."""
    from revertive.introspection.thresholds import threshold_for_false_alarm

    seqs = train_data["skill_2"]
    bound = calibrate_envelope(EnvelopeDetector().fit(seqs), seqs, 0.01)
    point = calibrate_envelope(EnvelopeDetector(calibration_confidence=None).fit(seqs), seqs, 0.01)
    np.testing.assert_array_equal(bound.loo_peaks_, point.loo_peaks_)
    assert bound.threshold_ == threshold_for_false_alarm(bound.loo_peaks_, 0.01, 0.95)
    assert point.threshold_ == threshold_for_false_alarm(point.loo_peaks_, 0.01, None)
    assert bound.threshold_ > point.threshold_
    given = calibrate_envelope(EnvelopeDetector().fit(seqs), seqs, 0.01, confidence=0.6)
    assert given.threshold_ == threshold_for_false_alarm(given.loo_peaks_, 0.01, 0.6)
    with pytest.raises(ValidationError, match="calibration_confidence"):
        EnvelopeDetector(calibration_confidence=1.0).fit(seqs)


def test_a_record_without_calibration_confidence_loads_as_calibrated_without_one(train_data):
    seqs = train_data["skill_0"]
    meta, arrays = calibrate_envelope(EnvelopeDetector(calibration_confidence=None).fit(seqs),
                                      seqs, 0.01).to_arrays()
    del meta["params"]["calibration_confidence"]  # as written before the parameter existed
    back = EnvelopeDetector.from_arrays(meta, arrays)
    assert back.calibration_confidence is None
    assert EnvelopeDetector.from_arrays(*EnvelopeDetector().fit(seqs).to_arrays()
                                        ).calibration_confidence == 0.95


def test_real_robot_keeps_the_point_estimate_and_campaigns_pass_their_confidence():
    """With 3-5 real demonstrations the bound is too wide to detect anything (docs/presets.md):
    the real-robot preset says None. The campaigns pass their plan's `threshold_confidence`
    (0.95), which a caller's confidence overrides the detector's with, so their envelope
    libraries (and the folder names hashed from their parameters) are unchanged."""
    from revertive.experiments.conditions import CampaignPlan
    from revertive.experiments.pipeline import DEFAULT_DETECTOR_PARAMS
    from revertive.introspection.presets import get_preset

    real = get_preset("real-robot").library_params(detector="envelope")
    assert real["detector_params"]["calibration_confidence"] is None
    assert real["threshold_confidence"] is None
    assert DEFAULT_DETECTOR_PARAMS["envelope"] == {}
    assert CampaignPlan().threshold_confidence == 0.95
