"""The shared interface: scoring agrees with hmmlearn, filter == batch, files, errors."""

import numpy as np
import pytest

from revertive.exceptions import FileFormatError, NotFittedError, ValidationError
from revertive.models import BatchFilter, GaussianHMM, load_model, make_model
from revertive.models.base import FilterStep


def _random_hmm(rng, K=4, D=3, covariance="full"):
    m = GaussianHMM(n_states=K)
    m.n_states_, m.n_features_ = K, D
    m.startprob_ = rng.dirichlet(np.ones(K))
    m.transmat_ = rng.dirichlet(np.ones(K), size=K)
    m.means_ = rng.normal(size=(K, D)) * 3
    B = rng.normal(size=(K, D, D))
    m.covars_ = B @ B.transpose(0, 2, 1) + 0.5 * np.eye(D)
    return m


def _as_hmmlearn(m):
    from hmmlearn import hmm

    h = hmm.GaussianHMM(m.n_states_, "full")
    h.n_features = m.n_features_
    h.startprob_, h.transmat_, h.means_, h.covars_ = m.startprob_, m.transmat_, m.means_, m.covars_
    return h


def test_score_and_viterbi_match_hmmlearn():
    rng = np.random.default_rng(1)
    m = _random_hmm(rng)
    h = _as_hmmlearn(m)
    X, _ = h.sample(400, random_state=2)
    lengths = [100, 300]
    assert m.score(X, lengths) == pytest.approx(h.score(X, lengths), rel=1e-10)
    lp, states = m.decode(X, lengths)
    h_lp, h_states = h.decode(X, lengths, algorithm="viterbi")
    assert lp == pytest.approx(h_lp, rel=1e-10)
    np.testing.assert_array_equal(states, h_states)
    np.testing.assert_allclose(m.predict_proba(X, lengths), h.predict_proba(X, lengths), atol=1e-8)


def test_predict_proba_of_a_sample_no_state_can_explain_names_the_sequence():
    from revertive.exceptions import ImpossibleSequenceError

    rng = np.random.default_rng(1)
    m = _random_hmm(rng)
    X, _ = _as_hmmlearn(m).sample(30, random_state=2)
    X[12] = 1e200  # finite, but its squared distance overflows: density 0 under every state
    assert m.predict_proba(X[:10]).shape == (10, 4)
    with pytest.raises(ImpossibleSequenceError, match=r"sequence 1 \(20 samples\) has no"):
        m.predict_proba(X, [10, 20])


def test_cumulative_is_cumsum_of_score_samples_and_ends_at_score():
    rng = np.random.default_rng(3)
    m = _random_hmm(rng)
    X, _ = _as_hmmlearn(m).sample(200, random_state=4)
    L = m.cumulative_log_likelihood(X)
    assert L.shape == (200,)
    np.testing.assert_allclose(L, np.cumsum(m.score_samples(X)))
    assert L[-1] == pytest.approx(m.score(X), rel=1e-12)


def test_filter_equals_batch_and_does_not_mutate_model():
    rng = np.random.default_rng(5)
    m = _random_hmm(rng, K=6, D=4)
    X, _ = _as_hmmlearn(m).sample(500, random_state=6)
    before = {k: v.copy() for k, v in m.to_arrays()[1].items()}
    L = m.cumulative_log_likelihood(X)
    f = m.filter()
    steps = [f.update(x) for x in X]
    assert isinstance(steps[0], FilterStep)
    cum = np.array([s.cum_log_lik for s in steps])
    np.testing.assert_allclose(cum, L, rtol=1e-8)
    np.testing.assert_allclose(np.diff(cum), [s.log_lik for s in steps[1:]], rtol=1e-8, atol=1e-8)
    post = steps[-1].posterior
    assert post.shape == (6,) and post.sum() == pytest.approx(1.0)
    # reset starts a new sequence
    f.reset()
    again = [f.update(x).cum_log_lik for x in X[:50]]
    np.testing.assert_allclose(again, L[:50], rtol=1e-8)
    for k, v in m.to_arrays()[1].items():
        np.testing.assert_array_equal(v, before[k])


def test_filter_stable_on_long_stream_and_outliers():
    rng = np.random.default_rng(7)
    m = _random_hmm(rng, K=3, D=2)
    X, _ = _as_hmmlearn(m).sample(20000, random_state=8)
    X[5000] = 1e3  # a wild outlier: every state's density underflows in probability space
    f = m.filter()
    for x in X:
        s = f.update(x)
    assert np.isfinite(s.cum_log_lik)
    assert np.all(np.isfinite(s.posterior)) and s.posterior.sum() == pytest.approx(1.0)
    assert s.cum_log_lik == pytest.approx(m.cumulative_log_likelihood(X)[-1], rel=1e-8)


def test_batch_filter_matches_single_filters():
    rng = np.random.default_rng(9)
    models = [_random_hmm(rng, K=k, D=3) for k in (2, 5, 3)]
    X = rng.normal(size=(120, 3)) * 2
    bf = BatchFilter(models)
    for x in X:
        ll, cum = bf.update(x)
    assert ll.shape == cum.shape == (3,)
    for i, m in enumerate(models):
        assert cum[i] == pytest.approx(m.cumulative_log_likelihood(X)[-1], rel=1e-8)
    assert [p.shape for p in bf.posteriors()] == [(2,), (5,), (3,)]


def test_filter_rejects_bad_samples_without_changing_state():
    rng = np.random.default_rng(10)
    m = _random_hmm(rng, D=3)
    f = m.filter()
    f.update(np.zeros(3))
    with pytest.raises(ValidationError, match="shape"):
        f.update(np.zeros(4))
    with pytest.raises(ValidationError, match="index 1"):
        f.update(np.array([0.0, np.nan, 0.0]))
    assert f.n_seen == 1
    with pytest.raises(ValidationError, match="n_features_"):
        BatchFilter([m, _random_hmm(rng, D=2)])


def test_fit_recovers_two_regimes(two_state_seqs, fitted_hmm):
    states = fitted_hmm.predict(two_state_seqs[0])
    half = len(two_state_seqs[0]) // 2
    assert len(set(states[:half])) == 1 and len(set(states[half:])) == 1
    assert states[0] != states[-1]


def test_round_trip_identical_scores(tmp_path, two_state_seqs, fitted_hmm):
    path = tmp_path / "hmm.npz"
    fitted_hmm.save(path)
    loaded = load_model(path)
    assert type(loaded) is GaussianHMM
    assert loaded.get_params() == fitted_hmm.get_params()
    X = two_state_seqs[1]
    assert loaded.score(X) == fitted_hmm.score(X)
    np.testing.assert_array_equal(loaded.predict(X), fitted_hmm.predict(X))
    with np.load(path, allow_pickle=False) as data:  # no object arrays anywhere
        assert all(data[k].dtype != object for k in data.files)


def test_corrupted_truncated_foreign_files(tmp_path, fitted_hmm):
    good = tmp_path / "good.npz"
    fitted_hmm.save(good)
    raw = good.read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(FileFormatError, match="truncated"):
        load_model(truncated)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"definitely not a zip file" * 10)
    with pytest.raises(FileFormatError):
        load_model(garbage)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, a=np.arange(3))
    with pytest.raises(FileFormatError, match="not a model file"):
        load_model(foreign)
    # right container, wrong shapes
    meta, arrays = fitted_hmm.to_arrays()
    arrays = dict(arrays, means_=arrays["means_"][:, :2])
    import json

    bad = tmp_path / "bad_shape.npz"
    np.savez(bad, __meta__=np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays)
    with pytest.raises(FileFormatError, match="means_ has shape"):
        load_model(bad)
    meta2 = dict(meta, version=99)
    newer = tmp_path / "newer.npz"
    np.savez(newer, __meta__=np.frombuffer(json.dumps(meta2).encode(), np.uint8), **arrays)
    with pytest.raises(FileFormatError, match="version 99"):
        load_model(newer)


def test_unfitted_and_bad_input_errors(fitted_hmm):
    m = GaussianHMM()
    for call in (lambda: m.score(np.zeros((5, 3))), m.filter, lambda: m.save("x.npz")):
        with pytest.raises(NotFittedError):
            call()
    X = np.zeros((10, 3))
    with pytest.raises(ValidationError, match=r"sequence 0 has shape \(10, 4\)"):
        fitted_hmm.score(np.zeros((10, 4)))
    with pytest.raises(ValidationError, match="lengths sum to 9"):
        fitted_hmm.score(X, [4, 5, 0][:2])
    X[7, 2] = np.inf
    with pytest.raises(ValidationError, match="sequence 1 .* row 2, column 2"):
        fitted_hmm.score(X, [5, 5])
    with pytest.raises(ValidationError, match="n_states"):
        GaussianHMM(n_states=0).fit(np.zeros((10, 2)))


def test_make_model():
    m = make_model("hmm", n_states=3)
    assert isinstance(m, GaussianHMM) and m.n_states == 3
    with pytest.raises(ValidationError, match="unknown model kind"):
        make_model("lstm")
    with pytest.raises(ValidationError, match="bad parameters"):
        make_model("hmm", n_clusters=3)


def test_forward_falls_back_to_log_space_when_probability_space_underflows():
    """A sample only a nearly unreachable state explains: the fast scaled step would underflow."""
    m = GaussianHMM(n_states=2)
    m.n_states_, m.n_features_ = 2, 2
    m.startprob_ = np.array([1.0, 0.0])
    m.transmat_ = np.array([[1.0 - 1e-300, 1e-300], [0.5, 0.5]])
    m.means_ = np.array([[0.0, 0.0], [100.0, 100.0]])
    m.covars_ = np.array([np.eye(2), np.eye(2)])
    X = np.array([[0.0, 0.1], [100.0, 100.0], [100.2, 99.9], [0.0, 0.0]])
    L = m.cumulative_log_likelihood(X)
    assert np.all(np.isfinite(L))
    assert L[-1] == pytest.approx(_as_hmmlearn(m).score(X), rel=1e-10)
    f = m.filter()
    np.testing.assert_allclose([f.update(x).cum_log_lik for x in X], L, rtol=1e-12)
