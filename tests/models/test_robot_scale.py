"""Robot-like data: mixed channel scales, constant and near-constant channels, repeated samples.

Regression tests for fits that used to raise "covars_[k] is not symmetric positive definite" or give
NaN parameters (GaussianHMM on the Baxter bags and on simulated skill data).
"""

import os
from pathlib import Path

import numpy as np
import pytest

from revertive.exceptions import ValidationError
from revertive.models import GaussianHMM, StickyHDPHMM, load_model
from revertive.models import hmm as hmm_module
from revertive.models._scaling import log_jacobian

#: channel scales of a robot signal: metres, a quaternion component, newtons, newton-metres
_SCALES = np.array([1e-2, 1e-5, 30.0, 1e-3, 1.0])


def _robot_like(seed=0, n_seq=3, n=240):
    """Two regimes per sequence; channel 5 constant, channel 1 near constant, channel 3 held."""
    rng = np.random.default_rng(seed)
    seqs = []
    for _ in range(n_seq):
        z = rng.normal(size=(n, 5))
        z[n // 2 :] += 4.0
        x = z * _SCALES + np.array([0.5, 0.9999, -2.0, 0.01, 0.0])
        x[:, 3] = np.repeat(x[::4, 3], 4)[:n]  # sample-and-hold at a quarter of the rate
        x = np.concatenate([x, np.full((n, 1), 0.7)], axis=1)  # a channel that never moves
        seqs.append(x)
    return seqs


@pytest.mark.parametrize("covariance_type", ["full", "diag", "spherical", "tied"])
def test_gaussian_hmm_fits_mixed_scales_and_constant_channels(covariance_type):
    seqs = _robot_like()
    m = GaussianHMM(n_states=2, covariance_type=covariance_type, random_state=0).fit(seqs)
    for name in ("startprob_", "transmat_", "means_", "covars_"):
        assert np.all(np.isfinite(getattr(m, name))), name
    assert np.all(np.linalg.eigvalsh(m.covars_) > 0)
    assert np.isfinite(m.score(seqs))
    states = m.predict(seqs[0])
    n = len(seqs[0])
    # the two regimes are told apart
    assert len(set(states[: n // 2 - 5])) == 1 and len(set(states[n // 2 + 5 :])) == 1
    assert states[0] != states[-1]
    # more states than regimes: no crash, a valid model
    m3 = GaussianHMM(n_states=4, covariance_type=covariance_type, random_state=0).fit(seqs)
    assert np.all(np.linalg.eigvalsh(m3.covars_) > 0) and np.isfinite(m3.score(seqs))
    assert m.scaler_scale_[5] == 1.0  # the constant channel keeps unit scale
    np.testing.assert_allclose(m.scaler_scale_[:5], np.concatenate(seqs).std(0)[:5])


def test_more_states_than_distinct_samples_does_not_crash():
    rng = np.random.default_rng(1)
    X = np.repeat(rng.normal(size=(3, 4)) * [1e-3, 1.0, 50.0, 1e-5], 40, axis=0)
    m = GaussianHMM(n_states=6, random_state=0).fit(X)
    assert np.isfinite(m.score(X))


@pytest.mark.parametrize(
    "make",
    [
        lambda: GaussianHMM(n_states=3, random_state=0),
        lambda: StickyHDPHMM(n_max_states=6, n_laps=8, random_state=0),
    ],
    ids=["hmm", "shdp"],
)
def test_scores_are_in_raw_units_whatever_the_channel_units(make):
    """Refitting on rescaled channels gives the same model: scores differ by the log-Jacobian."""
    seqs = _robot_like(seed=2)
    # e.g. metres -> centimetres, N -> hN, ...; the constant channel carries no unit information
    # (it keeps unit scale and an absolute variance floor), so only its offset changes
    c = np.array([100.0, 1e3, 1e-2, 10.0, 2.0, 1.0])
    offset = np.array([1.0, 0.0, -3.0, 0.0, 0.0, 2.0])
    scaled = [s * c + offset for s in seqs]
    a, b = make().fit(seqs), make().fit(scaled)
    n = sum(len(s) for s in seqs)
    test = _robot_like(seed=3, n_seq=1)
    test_scaled = [s * c + offset for s in test]
    assert b.score(scaled) == pytest.approx(a.score(seqs) - n * np.log(c).sum(), rel=1e-6)
    assert b.score(test_scaled) == pytest.approx(
        a.score(test) - len(test[0]) * np.log(c).sum(), rel=1e-6
    )
    np.testing.assert_array_equal(a.predict(test), b.predict(test_scaled))


def test_gaussian_hmm_likelihood_is_hmmlearn_in_standard_units_plus_log_jacobian():
    from hmmlearn import hmm

    seqs = _robot_like(seed=4)
    m = GaussianHMM(n_states=2, random_state=0).fit(seqs)
    mean, scale = m.scaler_mean_, m.scaler_scale_
    h = hmm.GaussianHMM(2, "full")
    h.n_features = 6
    h.startprob_, h.transmat_ = m.startprob_, m.transmat_
    h.means_ = (m.means_ - mean) / scale
    h.covars_ = m.covars_ / np.outer(scale, scale)[None]
    X = np.concatenate(seqs)
    z_score = h.score((X - mean) / scale, [len(s) for s in seqs])
    assert m.score(seqs) == pytest.approx(z_score + len(X) * log_jacobian(scale), rel=1e-9)


def test_scaler_is_saved_and_round_trips(tmp_path):
    seqs = _robot_like()
    m = GaussianHMM(n_states=2, random_state=0).fit(seqs)
    m.save(tmp_path / "m.npz")
    loaded = load_model(tmp_path / "m.npz")
    np.testing.assert_array_equal(loaded.scaler_mean_, m.scaler_mean_)
    np.testing.assert_array_equal(loaded.scaler_scale_, m.scaler_scale_)
    assert loaded.score(seqs) == m.score(seqs)


def test_fit_is_deterministic_and_converges_early():
    seqs = _robot_like()
    a = GaussianHMM(n_states=2, random_state=7).fit(seqs)
    b = GaussianHMM(n_states=2, random_state=7).fit(seqs)
    np.testing.assert_array_equal(a.covars_, b.covars_)
    # tol is per sample: an easy two-regime set converges well before the n_iter cap
    assert a.monitor_converged_ and a.n_iter_ < a.n_iter and a.n_attempts_ == 1


def test_failed_attempt_is_retried_with_a_new_initialisation(monkeypatch):
    seqs = _robot_like()
    seeds = []
    original = GaussianHMM._run_em

    def first_fails(self, Z, lengths, seed, floor):
        seeds.append(seed)
        if seed == seeds[0]:  # the first attempt of every fit
            raise hmm_module._FitFailure("covars_[1] is not symmetric positive definite")
        return original(self, Z, lengths, seed, floor)

    monkeypatch.setattr(GaussianHMM, "_run_em", first_fails)
    m = GaussianHMM(n_states=2, random_state=0).fit(seqs)
    assert m.n_attempts_ == 2 and len(set(seeds)) == 2
    again = GaussianHMM(n_states=2, random_state=0).fit(seqs)
    assert seeds[1] == seeds[3]  # the retry schedule is drawn from the seeded generator
    np.testing.assert_array_equal(m.means_, again.means_)


def test_all_attempts_failing_gives_a_clear_error(monkeypatch):
    def always_fails(self, Z, lengths, seed, floor):
        raise np.linalg.LinAlgError("leading minor not positive definite")

    monkeypatch.setattr(GaussianHMM, "_run_em", always_fails)
    with pytest.raises(ValidationError, match=r"3 sequences \(720 samples, 6 features\) in all "
                                              r"2 attempts.*attempt 2 .*min_covar"):
        GaussianHMM(n_states=2, max_attempts=2, random_state=0).fit(_robot_like())


def test_bad_hyperparameters_are_named():
    with pytest.raises(ValidationError, match="max_attempts"):
        GaussianHMM(max_attempts=0).fit(_robot_like())
    with pytest.raises(ValidationError, match="min_covar"):
        GaussianHMM(min_covar=0.0).fit(_robot_like())


@pytest.mark.parametrize("observation", ["gaussian", "diagonal", "autoregressive"])
def test_shdp_defaults_on_one_short_robot_like_sequence(observation):
    seq = _robot_like(seed=5, n_seq=1, n=100)
    m = StickyHDPHMM(observation=observation, random_state=0).fit(seq)
    assert 1 <= m.n_states_ <= m.n_max_states
    assert np.isfinite(m.score(seq)) and np.isfinite(m.score(_robot_like(seed=6, n_seq=2)))


# ---------------------------------------------------------------------------------- real data
def _baxter_dir() -> Path:
    """The shared Baxter bags, located as the io tests do ($REVERTIVE_SHARED or ../shared)."""
    env = os.environ.get("REVERTIVE_SHARED")
    shared = Path(env) if env else Path(__file__).resolve().parents[2] / ".." / "shared"
    return (shared / "data" / "baxter_pick_and_place").resolve()


@pytest.mark.slow
def test_default_models_on_a_real_baxter_skill_leave_one_out():
    folder = _baxter_dir()
    bags = sorted(folder.glob("*.bag"))
    if len(bags) < 3:
        pytest.skip(f"the Baxter bags are not at {folder} (set REVERTIVE_SHARED to the shared "
                    "folder holding data/baxter_pick_and_place)")
    from revertive.io import read_bag

    seqs = []
    for bag in bags:
        rec, _ = read_bag(bag, "baxter_tag_multimodal")
        seqs += rec.by_skill()["pick"]
    assert len(seqs) >= 3 and seqs[0].shape[1] == 13
    for held in range(len(seqs)):
        train = [s for i, s in enumerate(seqs) if i != held]
        for model in (GaussianHMM(random_state=held),
                      GaussianHMM(covariance_type="diag", random_state=held),
                      StickyHDPHMM(random_state=held)):
            model.fit(train)
            assert np.isfinite(model.score(train)), model
            assert np.isfinite(model.score(seqs[held])), model


# ----------------------------------------------------------------------------- noise floor
_FLOOR_MODELS = [
    lambda nf: GaussianHMM(n_states=2, covariance_type="diag", random_state=0, noise_floor=nf),
    lambda nf: GaussianHMM(n_states=2, covariance_type="full", random_state=0, noise_floor=nf),
    lambda nf: StickyHDPHMM(observation="diagonal", n_max_states=3, n_laps=5, random_state=0,
                            noise_floor=nf),
    lambda nf: StickyHDPHMM(observation="gaussian", n_max_states=3, n_laps=5, random_state=0,
                            noise_floor=nf),
    lambda nf: StickyHDPHMM(observation="autoregressive", n_max_states=3, n_laps=5,
                            random_state=0, noise_floor=nf),
]


@pytest.mark.parametrize("make", _FLOOR_MODELS)
def test_noise_floor_bounds_every_state_spread_and_softens_a_small_offset(make):
    """A channel repeatable to 1e-5 (a quaternion component in simulation): without a floor an
    offset of 1e-4 costs thousands of nats; with a 1e-3 floor that channel's spread is >= 1e-3 and
    the same offset costs a small fraction of that (the VAR model still sees the offset through
    its lagged regressors, which the floor does not touch). The other channels keep their fit."""
    seqs = _robot_like()
    floor = np.zeros(6)
    floor[1] = 1e-3
    plain, floored = make(None).fit(seqs), make(tuple(floor)).fit(seqs)
    sd = np.sqrt(np.diagonal(floored.covars_, axis1=1, axis2=2))
    # (a Wishart posterior mean shrinks the floor by its prior's share, N / (N + nu0 - D - 1))
    assert np.all(sd[:, 1] >= 0.99e-3)
    assert np.sqrt(np.diagonal(plain.covars_, axis1=1, axis2=2))[:, 1].max() < 1e-4
    shifted = seqs[0].copy()
    shifted[:, 1] += 1e-4
    cost_plain = plain.score(seqs[0]) - plain.score(shifted)
    cost_floored = floored.score(seqs[0]) - floored.score(shifted)
    assert cost_plain > 1000.0 and cost_floored < cost_plain / 20
    # the floor lowers the density of the floored channel only: other channels' spreads stay
    np.testing.assert_allclose(np.sort(np.diagonal(floored.covars_, axis1=1, axis2=2)[:, 2]),
                               np.sort(np.diagonal(plain.covars_, axis1=1, axis2=2)[:, 2]),
                               rtol=0.2)


def test_noise_floor_scalar_applies_to_every_channel_and_survives_a_save(tmp_path):
    seqs = _robot_like()
    m = StickyHDPHMM(observation="diagonal", n_max_states=3, n_laps=5, random_state=0,
                     noise_floor=1e-3).fit(seqs)
    assert np.sqrt(np.diagonal(m.covars_, axis1=1, axis2=2)).min() >= 0.999e-3
    h = GaussianHMM(n_states=2, covariance_type="diag", random_state=0,
                    noise_floor=(0.0, 1e-3, 0.0, 0.0, 0.0, 0.0)).fit(seqs)
    for model in (m, h):
        path = tmp_path / f"{type(model).__name__}.npz"
        model.save(path)
        back = load_model(path)
        assert back.get_params()["noise_floor"] == model.get_params()["noise_floor"]
        assert back.score(seqs[0]) == model.score(seqs[0])


@pytest.mark.parametrize("bad, match", [
    ((1e-3, 1e-3), r"noise_floor has shape \(2,\), expected one number or \(6,\)"),
    (-1.0, r"noise_floor must be finite and >= 0"),
    ((0.0, 0.0, float("nan"), 0.0, 0.0, 0.0), r"noise_floor must be finite"),
    ("high", r"noise_floor must be a number or 6 numbers"),
])
@pytest.mark.parametrize("cls", [GaussianHMM, StickyHDPHMM])
def test_bad_noise_floor_is_named(cls, bad, match):
    with pytest.raises(ValidationError, match=match):
        cls(noise_floor=bad, random_state=0).fit(_robot_like())
