"""The forward-backward kernel against every path enumerated, including sequences whose scaled
forward pass underflows (the log-space fallback)."""

import itertools

import numpy as np
import pytest
from scipy.special import logsumexp

from revertive.models import _kernels


def _enumerated(start, trans, frame_ll):
    """log Z, responsibilities and expected transition counts by summing over all K^T paths."""
    n_samples, n_states = frame_ll.shape
    with np.errstate(divide="ignore"):
        log_start, log_trans = np.log(start), np.log(trans)
    paths = np.array(list(itertools.product(range(n_states), repeat=n_samples)))
    t = np.arange(n_samples)
    weight = (log_start[paths[:, 0]] + frame_ll[t, paths].sum(1)
              + log_trans[paths[:, :-1], paths[:, 1:]].sum(1))
    log_z = logsumexp(weight)
    p = np.exp(weight - log_z)
    resp = np.zeros((n_samples, n_states))
    xi = np.zeros((n_states, n_states))
    for path, w in zip(paths, p, strict=True):
        resp[t, path] += w
        np.add.at(xi, (path[:-1], path[1:]), w)
    return log_z, resp, xi


def _random_case(rng, n_states=3, n_samples=6, spread=3.0):
    start = rng.uniform(0.05, 1.0, n_states)  # sub-normalised weights, as in the VB local step
    trans = rng.uniform(0.05, 1.0, (n_states, n_states))
    return start, trans, rng.normal(0.0, spread, (n_samples, n_states))


def _assert_matches_enumeration(kernel, start, trans, frame_ll, atol=1e-12):
    log_z, resp, xi = kernel(start, trans, frame_ll)
    ref_z, ref_resp, ref_xi = _enumerated(start, trans, frame_ll)
    assert log_z == pytest.approx(ref_z, rel=1e-12)
    np.testing.assert_allclose(resp, ref_resp, atol=atol)
    np.testing.assert_allclose(xi, ref_xi, atol=atol)


@pytest.mark.parametrize("kernel", [_kernels._forward_backward, _kernels._forward_backward_log])
@pytest.mark.parametrize("seed", range(5))
def test_forward_backward_matches_the_sum_over_paths(kernel, seed):
    _assert_matches_enumeration(kernel, *_random_case(np.random.default_rng(seed)))


def test_a_sequence_only_an_unlikely_state_explains_is_smoothed_in_log_space():
    # state 1 explains every sample but is unreachable; state 0's density is e^-1000 a sample, so
    # the scaled pass's normaliser underflows to 0 (it divided by it: seed 26's campaign crash)
    start = np.array([1.0, 0.0])
    trans = np.array([[0.9, 0.0], [0.5, 0.5]])
    frame_ll = np.tile([-1000.0, 0.0], (5, 1))
    log_z, resp, xi = _kernels._forward_backward(start, trans, frame_ll)
    assert log_z == pytest.approx(5 * (-1000.0 + 0.0) + 4 * np.log(0.9), rel=1e-12)
    np.testing.assert_allclose(resp, np.tile([1.0, 0.0], (5, 1)), atol=1e-12)
    np.testing.assert_allclose(xi, [[4.0, 0.0], [0.0, 0.0]], atol=1e-12)
    _assert_matches_enumeration(_kernels._forward_backward, start, trans, frame_ll)


def test_mixed_underflow_matches_the_sum_over_paths():
    # frame log-likelihoods 800 apart: some steps underflow in the scaled pass, others do not
    rng = np.random.default_rng(7)
    start, trans, frame_ll = _random_case(rng, n_states=3, n_samples=5)
    trans[:, 2] = 1e-300
    frame_ll[:, 2] += 800.0
    frame_ll[:, :2] -= 800.0
    _assert_matches_enumeration(_kernels._forward_backward, start, trans, frame_ll, atol=1e-9)


def test_a_sequence_without_any_weighted_path_has_log_z_minus_inf():
    start = np.zeros(2)
    trans = np.full((2, 2), 0.5)
    log_z, resp, _ = _kernels._forward_backward(start, trans, np.zeros((4, 2)))
    assert log_z == -np.inf
    assert np.all(resp == 0.0)


def test_a_backward_message_that_would_overflow_is_redone_in_log_space():
    # a state unreachable by every transition but explaining three samples 400 nats better: the
    # forward normalisers stay above the underflow limit, but that state's backward message grows
    # by 1/s a step (inf * 0 = NaN responsibilities in the scaled pass)
    rng = np.random.default_rng(2)
    start = np.array([0.6, 0.3, 0.0])
    trans = rng.uniform(0.1, 1.0, (3, 3))
    trans[:2, 2] = 0.0
    frame_ll = rng.normal(0.0, 1.0, (8, 3))
    frame_ll[3:6, 2] += 400.0
    _assert_matches_enumeration(_kernels._forward_backward, start, trans, frame_ll)


def test_nan_frame_likelihoods_give_nan_not_an_impossible_sequence():
    frame_ll = np.zeros((4, 2))
    frame_ll[2, 0] = np.nan
    log_z, _, _ = _kernels._forward_backward(np.full(2, 0.5), np.full((2, 2), 0.5), frame_ll)
    assert np.isnan(log_z)


@pytest.mark.parametrize("where", ["start", "trans"])
def test_nan_weights_give_nan_in_log_space_not_a_zero_weight(where):
    start, trans = np.full(2, 0.5), np.full((2, 2), 0.5)
    (start if where == "start" else trans)[0] = np.nan
    log_z, _, _ = _kernels._forward_backward_log(start, trans, np.zeros((4, 2)))
    assert np.isnan(log_z)
    log_z, _, _ = _kernels._forward_backward(start, trans, np.zeros((4, 2)))
    assert np.isnan(log_z)
