"""The sticky HDP-HMM: bound monotone, state recovery, AR emissions, files, errors."""

import numpy as np
import pytest
from sklearn.metrics import adjusted_rand_score

from revertive.exceptions import ImpossibleSequenceError, ValidationError
from revertive.models import BatchFilter, StickyHDPHMM, load_model, make_model
from revertive.models.synthetic import make_synthetic


def _small(variant, seed=0, **kw):
    params = dict(n_train=4, n_test=2, n_samples=300, n_states=3, n_features=3, random_state=seed)
    params.update(kw)
    return make_synthetic(variant, **params)


@pytest.fixture(scope="module")
def distinct():
    return _small("distinct")


@pytest.fixture(scope="module")
def var_data():
    return _small("var", seed=1)


@pytest.fixture(scope="module")
def fitted_gauss(distinct):
    return StickyHDPHMM(n_max_states=8, random_state=0).fit(distinct.train)


@pytest.fixture(scope="module")
def fitted_ar(var_data):
    return StickyHDPHMM(observation="autoregressive", n_max_states=8, random_state=0).fit(
        var_data.train
    )


def _monotone(history):
    history = np.asarray(history)
    return np.all(np.diff(history) >= -1e-9 * np.abs(history[1:]))


def test_recovers_true_states_on_easy_data(distinct, fitted_gauss):
    m = fitted_gauss
    assert m.n_states_ == 3
    truth = np.concatenate(distinct.test_states)
    assert adjusted_rand_score(truth, m.predict(distinct.test)) > 0.95
    n = sum(len(s) for s in distinct.test)
    # held-out fit close to the true model's (plug-in posterior means, 4 x 300 training samples)
    assert m.score(distinct.test) / n > distinct.true_model.score(distinct.test) / n - 0.1
    assert m.startprob_.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(m.transmat_.sum(axis=1), 1.0)
    assert np.all(np.diag(m.transmat_) > 0.8)  # sticky states


@pytest.mark.parametrize("observation", ["gaussian", "diagonal", "autoregressive"])
@pytest.mark.parametrize("n_batches", [1, 3])
def test_bound_never_decreases(observation, n_batches):
    data = _small("overlapping", seed=2, n_train=3, n_samples=200)
    m = StickyHDPHMM(observation=observation, n_max_states=6, n_batches=n_batches, n_laps=15,
                     tol=0.0, random_state=1).fit(data.train)
    assert len(m.elbo_history_) >= 2 and np.all(np.isfinite(m.elbo_history_))
    assert _monotone(m.elbo_history_)


def test_moves_only_raise_the_bound_and_reduce_states():
    data = _small("distinct", seed=3, n_train=3, n_samples=200)
    no_moves = StickyHDPHMM(n_max_states=8, moves=(), n_laps=30, random_state=0).fit(data.train)
    with_moves = StickyHDPHMM(n_max_states=8, n_laps=30, random_state=0).fit(data.train)
    assert no_moves.move_counts_ == {"birth": 0, "merge": 0, "delete": 0}
    assert sum(with_moves.move_counts_.values()) > 0
    assert with_moves.n_states_ < no_moves.n_states_
    assert with_moves.elbo_history_[-1] > no_moves.elbo_history_[-1]


@pytest.mark.parametrize("error", [ImpossibleSequenceError, FloatingPointError])
def test_a_proposal_under_which_a_sequence_is_impossible_is_rejected_not_fatal(monkeypatch, error):
    # a move can leave a sequence with no probability at all, or a degenerate state with a NaN
    # likelihood; it must be rejected
    data = _small("distinct", seed=3, n_train=3, n_samples=200)

    def underflowing(self, *args, **kwargs):
        raise error("training sequence 0 has no probability")

    monkeypatch.setattr(StickyHDPHMM, "_evaluate", underflowing)
    m = StickyHDPHMM(n_max_states=8, n_laps=30, random_state=0).fit(data.train)
    assert m.move_counts_ == {"birth": 0, "merge": 0, "delete": 0}
    no_moves = StickyHDPHMM(n_max_states=8, moves=(), n_laps=30, random_state=0).fit(data.train)
    np.testing.assert_array_equal(m.means_, no_moves.means_)


def test_a_training_sequence_without_probability_is_an_error_naming_it(monkeypatch):
    from revertive.models import _kernels

    data = _small("distinct", seed=3, n_train=3, n_samples=200)
    real = _kernels._forward_backward

    def no_weighted_path(start, trans, frame_ll):
        _, resp, xi = real(start, trans, frame_ll)
        return -np.inf, resp, xi

    monkeypatch.setattr(_kernels, "_forward_backward", no_weighted_path)
    with pytest.raises(ImpossibleSequenceError, match=r"training sequence 0 \(200 samples\)"):
        StickyHDPHMM(n_max_states=8, moves=(), n_laps=5, random_state=0).fit(data.train)


def test_a_nan_training_likelihood_is_a_floating_point_error_naming_the_sequence(monkeypatch):
    from revertive.models import _kernels

    data = _small("distinct", seed=3, n_train=3, n_samples=200)
    real = _kernels._forward_backward

    def nan_likelihood(start, trans, frame_ll):
        _, resp, xi = real(start, trans, frame_ll)
        return np.nan, resp, xi

    monkeypatch.setattr(_kernels, "_forward_backward", nan_likelihood)
    with pytest.raises(FloatingPointError, match=r"training sequence 0 \(200 samples\): NaN"):
        StickyHDPHMM(n_max_states=8, moves=(), n_laps=5, random_state=0).fit(data.train)


def test_birth_adds_a_state_when_initialised_too_small():
    data = _small("distinct", seed=4, n_train=3, n_samples=300)
    m = StickyHDPHMM(n_max_states=6, n_init_states=1, random_state=0).fit(data.train)
    assert m.move_counts_["birth"] >= 2
    assert m.n_states_ == 3


def test_autoregressive_beats_gaussian_on_var_data(var_data, fitted_ar):
    gauss = StickyHDPHMM(n_max_states=8, random_state=0).fit(var_data.train)
    n = sum(len(s) for s in var_data.test)
    assert fitted_ar.score(var_data.test) / n > gauss.score(var_data.test) / n + 0.5
    truth = np.concatenate(var_data.test_states)
    assert adjusted_rand_score(truth, fitted_ar.predict(var_data.test)) > 0.9
    assert fitted_ar.n_states_ == 3


def test_first_ar_samples_scored_under_init_gaussian(var_data, fitted_ar):
    """The first r samples use the per-state Gaussian (init_means_, init_covars_)."""
    from scipy.stats import multivariate_normal

    m = fitted_ar
    X = var_data.test[0]
    first = sum(
        m.startprob_[k] * multivariate_normal(m.init_means_[k], m.init_covars_[k]).pdf(X[0])
        for k in range(m.n_states_)
    )
    assert m.score_samples(X)[0] == pytest.approx(np.log(first), rel=1e-10)
    # a one-sample sequence is scored by the same Gaussian; its filter matches
    assert m.score(X[:1]) == pytest.approx(np.log(first), rel=1e-10)
    f = m.filter()
    cum = [f.update(x).cum_log_lik for x in X]
    np.testing.assert_allclose(cum, m.cumulative_log_likelihood(X), rtol=1e-8)


def test_ar_order_two_and_batch_filter(var_data):
    m2 = StickyHDPHMM(observation="autoregressive", ar_order=2, n_max_states=5, n_laps=20,
                      random_state=0).fit(var_data.train)
    assert m2.ar_coefs_.shape == (m2.n_states_, 3, 6)
    g = StickyHDPHMM(n_max_states=5, n_laps=10, random_state=0).fit(var_data.train)
    X = var_data.test[1][:100]
    bf = BatchFilter([m2, g])
    for x in X:
        _, cum = bf.update(x)
    np.testing.assert_allclose(
        cum, [m2.cumulative_log_likelihood(X)[-1], g.cumulative_log_likelihood(X)[-1]], rtol=1e-8
    )


def test_raw_units_and_standardisation_invariance(distinct):
    """Channels on wildly different scales (pose vs wrench): same states, shifted log-lik."""
    scale = np.array([1e-3, 1.0, 1e3])
    shift = np.array([5.0, -2.0, 100.0])
    raw = [s * scale + shift for s in distinct.train]
    a = StickyHDPHMM(n_max_states=8, random_state=0).fit(distinct.train)
    b = StickyHDPHMM(n_max_states=8, random_state=0).fit(raw)
    X = distinct.test[0]
    assert b.n_states_ == a.n_states_
    assert adjusted_rand_score(a.predict(X), b.predict(X * scale + shift)) == pytest.approx(1.0)
    # log-densities differ by exactly the Jacobian of the change of units
    jac = -len(X) * np.sum(np.log(scale))
    assert b.score(X * scale + shift) == pytest.approx(a.score(X) + jac, rel=1e-6)
    np.testing.assert_allclose(b.scaler_scale_ / a.scaler_scale_, scale, rtol=1e-10)


def test_round_trip(tmp_path, fitted_ar, var_data):
    path = tmp_path / "ar.npz"
    fitted_ar.save(path)
    loaded = load_model(path)
    assert isinstance(loaded, StickyHDPHMM) and loaded.get_params() == fitted_ar.get_params()
    X = var_data.test[0]
    assert loaded.score(X) == fitted_ar.score(X)
    np.testing.assert_array_equal(loaded.elbo_history_, fitted_ar.elbo_history_)
    np.testing.assert_array_equal(loaded.scaler_mean_, fitted_ar.scaler_mean_)
    assert loaded.move_counts_ == fitted_ar.move_counts_


def test_deterministic_under_seed(distinct):
    a = StickyHDPHMM(n_max_states=6, random_state=7).fit(distinct.train)
    b = StickyHDPHMM(n_max_states=6, random_state=7).fit(distinct.train)
    np.testing.assert_array_equal(a.elbo_history_, b.elbo_history_)
    np.testing.assert_array_equal(a.means_, b.means_)


def test_bad_input_errors():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(50, 3))
    m = StickyHDPHMM(observation="autoregressive", ar_order=3)
    with pytest.raises(ValidationError, match=r"sequence 1 has shape \(3, 3\)"):
        m.fit([X, X[:3]])
    bad = X.copy()
    bad[17, 1] = np.nan
    with pytest.raises(ValidationError, match=r"sequence 0 .* row 17, column 1"):
        StickyHDPHMM().fit(bad)
    with pytest.raises(ValidationError, match="lengths sum to 40 but X has 50"):
        StickyHDPHMM().fit(X, [20, 20])
    with pytest.raises(ValidationError, match="observation"):
        StickyHDPHMM(observation="poisson").fit(X)
    with pytest.raises(ValidationError, match="unknown moves"):
        StickyHDPHMM(moves=("split",)).fit(X)
    with pytest.raises(ValidationError, match="kappa"):
        StickyHDPHMM(kappa=-1.0).fit(X)
    fitted = StickyHDPHMM(n_max_states=3, n_laps=3, random_state=0).fit(X)
    with pytest.raises(ValidationError, match=r"sequence 0 has shape \(5, 2\), expected \(n, 3\)"):
        fitted.score(np.zeros((5, 2)))


def test_constant_channel_is_numerically_safe():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(400, 4))
    X[:, 2] = 0.25  # a channel that never moves (e.g. a locked joint)
    m = StickyHDPHMM(n_max_states=4, random_state=0).fit([X[:200], X[200:]])
    assert np.all(np.isfinite(m.elbo_history_))
    assert np.isfinite(m.score(X))


def test_make_model_shdp():
    m = make_model("shdp", observation="autoregressive", n_max_states=4)
    assert isinstance(m, StickyHDPHMM) and m.n_max_states == 4


@pytest.mark.parametrize("observation", ["gaussian", "diagonal", "autoregressive"])
def test_degenerate_data_fits_without_errors(observation):
    """All-constant and heavily repeated data: finite bound, finite scores, warning-free."""
    import warnings

    rng = np.random.default_rng(2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for X in (np.ones((60, 4)), np.repeat(rng.normal(size=(10, 3)), 20, axis=0)):
            m = StickyHDPHMM(observation=observation, n_max_states=5, random_state=0).fit(X)
            assert np.all(np.isfinite(m.elbo_history_))
            assert np.isfinite(m.score(X))


def test_overlapping_states_kept_with_the_empirical_prior_weighted_4d():
    """Development set 104 (issue 20): 5 states with one shared covariance and close means. With
    nu0 = D + 2 the bound prefers 3 states (each extra full covariance costs more than the close
    means repay); the default nu0 = 4 D for the empirical-Bayes prior keeps all 5."""
    data = make_synthetic("overlapping", n_train=6, n_test=2, random_state=104)
    truth = np.concatenate(data.test_states)
    D = data.train[0].shape[1]
    default = StickyHDPHMM(n_max_states=10, random_state=0).fit(data.train)
    weak = StickyHDPHMM(n_max_states=10, nu0=D + 2.0, random_state=0).fit(data.train)
    assert default.n_states_ == 5 and weak.n_states_ < 5
    assert adjusted_rand_score(truth, default.predict(data.test)) > \
        adjusted_rand_score(truth, weak.predict(data.test)) + 0.1
    assert np.all(np.diff(default.elbo_history_) >= -1e-9 * abs(default.elbo_history_[-1]))
