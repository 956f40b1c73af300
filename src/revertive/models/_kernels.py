"""Compiled (numba) kernels: emission densities, log-space forward step, Viterbi, forward-backward.

Every model in `revertive.models` is scored through these functions. Emissions of every kind are one
form, a Gaussian whose mean is linear in a regressor ``phi = [1, x_{t-1}, ..., x_{t-r}]``::

    log p(x_t | z_t = k) = logc[k] - 0.5 * || (x_t - W[k] @ phi_t) @ U[k] ||^2

with ``U[k]`` the upper-triangular Cholesky factor of the precision (``Lambda = U U^T``) and
``logc[k] = sum(log diag U[k]) - D/2 log(2 pi)``. Arrays are stored state-last, ``W`` (D, P, K) and
``U`` (D, D, K), so the innermost loops run over states on contiguous memory (SIMD). A Gaussian state has ``r = 0`` (``W[k]`` holds the
mean in column 0); an autoregressive state of order r has ``P = 1 + r D`` columns. For the first r
samples of a sequence (no full history yet) a second set ``(W0, U0, logc0)`` with ``P = 1`` (a
per-state Gaussian) is used.

The forward step (`_forward_step`) is the single recursion behind batch scoring
(`_forward_sequence`) and online filtering (`_filter_update`): both call it with the same numbers
in the same order, so the online cumulative log-likelihood equals the batch one bit for bit. The
posterior is kept normalised in probability space and the combination with the frame likelihood is
done in log space (log-sum-exp), so it neither underflows on anomalous samples nor drifts over
long streams.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_LOG_2PI = math.log(2.0 * math.pi)
# below this a scaled forward normaliser is redone in log space (1/s must stay finite)
_TINY = 1e-280
# a backward message above this is redone in log space too (it would overflow to inf * 0 = NaN);
# a margin below overflow, as the next step multiplies it by likelihoods and 1/s before its check
_HUGE = 1e280


@njit(cache=True, nogil=True)
def _emission_loglik(x, phi, n_reg, n_states, W, U, logc, resid, out):
    """Per-state log-density (K,) of one sample `x` (D,) given the regressor `phi` (first n_reg).

    W (D, P, K), U (D, D, K) state-last; `resid` is a (D, K) work buffer.
    """
    n_features = x.shape[0]
    for d in range(n_features):
        for k in range(n_states):
            resid[d, k] = x[d]
        for p in range(n_reg):
            ph = phi[p]
            for k in range(n_states):
                resid[d, k] -= W[d, p, k] * ph
    for k in range(n_states):
        out[k] = 0.0
    y = resid[n_features:, :]  # the extra last row of `resid` holds the projections y
    for j in range(n_features):
        for k in range(n_states):
            y[0, k] = 0.0
        for i in range(j + 1):
            for k in range(n_states):
                y[0, k] += resid[i, k] * U[i, j, k]
        for k in range(n_states):
            out[k] += y[0, k] * y[0, k]
    for k in range(n_states):
        out[k] = logc[k] - 0.5 * out[k]


@njit(cache=True, nogil=True)
def _forward_step(first, frame_ll, n_states, startprob, transmat, post, work):
    """One forward step: update the normalised filtering posterior `post` in place.

    Returns log p(x_t | x_<t). `first` selects the start distribution instead of the transition.
    """
    if first:
        for k in range(n_states):
            work[k] = startprob[k]
    else:
        for k in range(n_states):
            work[k] = 0.0
        for j in range(n_states):
            pj = post[j]
            for k in range(n_states):
                work[k] += pj * transmat[j, k]
    # fast path: shift by the best frame log-likelihood, K exps and one log
    top = -np.inf
    for k in range(n_states):
        if frame_ll[k] > top:
            top = frame_ll[k]
    total = 0.0
    for k in range(n_states):
        work[k] *= math.exp(frame_ll[k] - top)
        total += work[k]
    if total > _TINY:
        for k in range(n_states):
            post[k] = work[k] / total
        return top + math.log(total)
    # rare (an outlier that only an unlikely state explains): redo it fully in log space
    return _forward_step_log(first, frame_ll, n_states, startprob, transmat, post, work)


@njit(cache=True, nogil=True)
def _forward_step_log(first, frame_ll, n_states, startprob, transmat, post, work):
    """`_forward_step` entirely in log space (no underflow whatever the frame likelihoods)."""
    best = -np.inf
    for k in range(n_states):
        if first:
            pred = startprob[k]
        else:
            pred = 0.0
            for j in range(n_states):
                pred += post[j] * transmat[j, k]
        a = math.log(pred) + frame_ll[k] if pred > 0.0 else -np.inf
        work[k] = a
        if a > best:
            best = a
    if best == -np.inf:
        return -np.inf
    total = 0.0
    for k in range(n_states):
        e = math.exp(work[k] - best)
        work[k] = e
        total += e
    for k in range(n_states):
        post[k] = work[k] / total
    return best + math.log(total)


@njit(cache=True, nogil=True)
def _forward_sequence(X, order, n_states, W, U, logc, W0, U0, logc0, startprob, transmat):
    """Conditional log-likelihoods log p(x_t | x_<t) (T,) and final posterior of one sequence."""
    n_samples, n_features = X.shape
    n_reg = 1 + order * n_features
    phi = np.zeros(n_reg)
    phi[0] = 1.0
    one = np.ones(1)
    resid = np.empty((n_features + 1, n_states))
    frame = np.empty(n_states)
    work = np.empty(n_states)
    post = np.zeros(n_states)
    out = np.empty(n_samples)
    for t in range(n_samples):
        x = X[t]
        if t < order:
            _emission_loglik(x, one, 1, n_states, W0, U0, logc0, resid, frame)
        else:
            for lag in range(order):
                for d in range(n_features):
                    phi[1 + lag * n_features + d] = X[t - 1 - lag, d]
            _emission_loglik(x, phi, n_reg, n_states, W, U, logc, resid, frame)
        out[t] = _forward_step(t == 0, frame, n_states, startprob, transmat, post, work)
    return out, post


@njit(cache=True, nogil=True)
def _frame_loglik(X, order, n_states, W, U, logc, W0, U0, logc0):
    """Emission log-densities (T, K) of one sequence (first `order` samples use W0/U0)."""
    n_samples, n_features = X.shape
    n_reg = 1 + order * n_features
    phi = np.zeros(n_reg)
    phi[0] = 1.0
    one = np.ones(1)
    resid = np.empty((n_features + 1, n_states))
    out = np.empty((n_samples, n_states))
    for t in range(n_samples):
        if t < order:
            _emission_loglik(X[t], one, 1, n_states, W0, U0, logc0, resid, out[t])
        else:
            for lag in range(order):
                for d in range(n_features):
                    phi[1 + lag * n_features + d] = X[t - 1 - lag, d]
            _emission_loglik(X[t], phi, n_reg, n_states, W, U, logc, resid, out[t])
    return out


@njit(cache=True, nogil=True)
def _filter_update(x, phi, ints, W, U, vecs, transmat, post, acc, resid, work):
    """Update M filters (one per model) with one sample; returns False if `x` is not finite.

    Few arguments on purpose (the call runs at the sensor rate; each argument costs dispatch):

    - `phi` (1 + r_max D,): the shared history [1, x_{t-1}, ..., x_{t-r_max}];
    - `ints` (1 + 2M,): [samples seen so far, orders (M), n_states (M)];
    - `W` (2, M, D, P_max, K_max), `U` (2, M, D, D, K_max): index 0 the main emissions, index 1
      the Gaussians of the first r samples (only column 0 of W[1] is used);
    - `vecs` (3, M, K_max): logc, logc0, startprob; `transmat` (M, K_max, K_max);
    - `post` (M, K_max) filtering posteriors, `acc` (2, M) [step log-lik, cumulative];
    - work buffers `resid` (D + 1, K_max) and `work` (2, K_max).
    """
    n_features = x.shape[0]
    for d in range(n_features):
        if not math.isfinite(x[d]):
            return False
    t = ints[0]
    n_models = post.shape[0]
    one = np.ones(1)
    frame = work[0]
    scratch = work[1]
    for m in range(n_models):
        order = ints[1 + m]
        K = ints[1 + n_models + m]
        if t < order:
            _emission_loglik(x, one, 1, K, W[1, m], U[1, m], vecs[1, m], resid, frame)
        else:
            _emission_loglik(x, phi, 1 + order * n_features, K, W[0, m], U[0, m], vecs[0, m],
                             resid, frame)
        ll = _forward_step(t == 0, frame, K, vecs[2, m], transmat[m], post[m], scratch)
        acc[0, m] = ll
        acc[1, m] += ll
    # shift the history: most recent sample first
    n_reg = phi.shape[0]
    for p in range(n_reg - 1, n_features, -1):
        phi[p] = phi[p - n_features]
    if n_reg > 1:
        for d in range(n_features):
            phi[1 + d] = x[d]
    ints[0] = t + 1
    return True


@njit(cache=True, nogil=True)
def _viterbi(log_startprob, log_transmat, frame_ll):
    """Most likely state path (T,) and its log-probability."""
    n_samples, n_states = frame_ll.shape
    delta = np.empty(n_states)
    new = np.empty(n_states)
    back = np.empty((n_samples, n_states), dtype=np.int64)
    for k in range(n_states):
        delta[k] = log_startprob[k] + frame_ll[0, k]
    for t in range(1, n_samples):
        for k in range(n_states):
            best = -np.inf
            arg = 0
            for j in range(n_states):
                v = delta[j] + log_transmat[j, k]
                if v > best:
                    best = v
                    arg = j
            new[k] = best + frame_ll[t, k]
            back[t, k] = arg
        delta[:] = new
    path = np.empty(n_samples, dtype=np.int64)
    arg = 0
    best = -np.inf
    for k in range(n_states):
        if delta[k] > best:
            best = delta[k]
            arg = k
    path[n_samples - 1] = arg
    for t in range(n_samples - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return best, path


@njit(cache=True, nogil=True)
def _forward_backward(start, trans, frame_ll):
    """Scaled forward-backward with (possibly sub-normalised) start (K,) and trans (K, K) weights.

    Returns (log Z, responsibilities (T, K), expected transition counts (K, K)) where
    Z = sum_z start[z_1] prod trans[z_{t-1}, z_t] prod exp(frame_ll[t, z_t]). Used both for plain
    smoothing (normalised weights) and for the variational local step (weights exp(E log pi)).
    When a step's normaliser underflows (every state that explains a sample is all but unreachable)
    or a backward message overflows, the whole sequence is redone in log space
    (`_forward_backward_log`); log Z is -inf only when no path has any weight, NaN only for NaN
    inputs.
    """
    n_samples, n_states = frame_ll.shape
    lik = np.empty((n_samples, n_states))
    shift = np.empty(n_samples)
    for t in range(n_samples):
        m = -np.inf
        for k in range(n_states):
            if frame_ll[t, k] > m:
                m = frame_ll[t, k]
        shift[t] = m
        for k in range(n_states):
            lik[t, k] = math.exp(frame_ll[t, k] - m)
    alpha = np.empty((n_samples, n_states))
    scale = np.empty(n_samples)
    s = 0.0
    for k in range(n_states):
        alpha[0, k] = start[k] * lik[0, k]
        s += alpha[0, k]
    if not s > _TINY:
        return _forward_backward_log(start, trans, frame_ll)
    scale[0] = s
    for k in range(n_states):
        alpha[0, k] /= s
    for t in range(1, n_samples):
        s = 0.0
        for k in range(n_states):
            a = 0.0
            for j in range(n_states):
                a += alpha[t - 1, j] * trans[j, k]
            a *= lik[t, k]
            alpha[t, k] = a
            s += a
        if not s > _TINY:
            return _forward_backward_log(start, trans, frame_ll)
        scale[t] = s
        for k in range(n_states):
            alpha[t, k] /= s
    log_z = 0.0
    for t in range(n_samples):
        log_z += math.log(scale[t]) + shift[t]
    beta = np.ones(n_states)
    new = np.empty(n_states)
    tmp = np.empty(n_states)
    resp = np.empty((n_samples, n_states))
    xi = np.zeros((n_states, n_states))
    for k in range(n_states):
        resp[n_samples - 1, k] = alpha[n_samples - 1, k]
    for t in range(n_samples - 1, 0, -1):
        for k in range(n_states):
            tmp[k] = lik[t, k] * beta[k]
        inv = 1.0 / scale[t]
        for j in range(n_states):
            b = 0.0
            for k in range(n_states):
                w = trans[j, k] * tmp[k]
                b += w
                xi[j, k] += alpha[t - 1, j] * w * inv
            new[j] = b * inv
            if not new[j] < _HUGE:  # a state the forward pass all but excluded explains far better
                return _forward_backward_log(start, trans, frame_ll)
        beta[:] = new
        for k in range(n_states):
            resp[t - 1, k] = alpha[t - 1, k] * beta[k]
    return log_z, resp, xi



@njit(cache=True, nogil=True)
def _logsumexp(a):
    m = -np.inf
    for v in a:
        if v != v:
            return v
        if v > m:
            m = v
    if m == -np.inf:
        return -np.inf
    total = 0.0
    for v in a:
        total += math.exp(v - m)
    return m + math.log(total)


@njit(cache=True, nogil=True)
def _log_weight(x):
    """log of a start or transition weight: -inf for 0, NaN for NaN or a negative weight."""
    if x > 0.0:
        return math.log(x)
    return -np.inf if x == 0.0 else np.nan


@njit(cache=True, nogil=True)
def _forward_backward_log(start, trans, frame_ll):
    """`_forward_backward` entirely in log space: slower (K^2 exps a sample), never underflows."""
    n_samples, n_states = frame_ll.shape
    resp = np.zeros((n_samples, n_states))
    xi = np.zeros((n_states, n_states))
    log_start = np.empty(n_states)
    log_trans = np.empty((n_states, n_states))
    for k in range(n_states):
        log_start[k] = _log_weight(start[k])
        for j in range(n_states):
            log_trans[j, k] = _log_weight(trans[j, k])
    log_alpha = np.empty((n_samples, n_states))
    log_beta = np.zeros((n_samples, n_states))
    terms = np.empty(n_states)
    for k in range(n_states):
        log_alpha[0, k] = log_start[k] + frame_ll[0, k]
    for t in range(1, n_samples):
        for k in range(n_states):
            for j in range(n_states):
                terms[j] = log_alpha[t - 1, j] + log_trans[j, k]
            log_alpha[t, k] = _logsumexp(terms) + frame_ll[t, k]
    log_z = _logsumexp(log_alpha[n_samples - 1])
    if log_z != log_z or log_z == -np.inf:  # NaN inputs, or no path with any weight
        return log_z, resp, xi
    for t in range(n_samples - 2, -1, -1):
        for j in range(n_states):
            for k in range(n_states):
                terms[k] = log_trans[j, k] + frame_ll[t + 1, k] + log_beta[t + 1, k]
            log_beta[t, j] = _logsumexp(terms)
    for t in range(n_samples):
        for k in range(n_states):
            resp[t, k] = math.exp(log_alpha[t, k] + log_beta[t, k] - log_z)
    for t in range(1, n_samples):
        for j in range(n_states):
            a = log_alpha[t - 1, j] - log_z
            if a == -np.inf:
                continue
            for k in range(n_states):
                xi[j, k] += math.exp(a + log_trans[j, k] + frame_ll[t, k] + log_beta[t, k])
    return log_z, resp, xi
