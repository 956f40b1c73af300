"""The impedance law's linear algebra for one physics step, compiled (`CartesianImpedance.torques`).

At every physics step numpy's per-call overhead on 6 x 7 matrices cost more than the arithmetic
(about 20 small operations, docs/performance.md); one compiled function does them in a few
microseconds. The formula is the one in `revertive.sim.control`'s module docstring.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def impedance_torques(jac: np.ndarray, dq: np.ndarray, err: np.ndarray, k: np.ndarray,
                      d: np.ndarray, posture_error: np.ndarray, null_k: float, null_d: float,
                      bias: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                      damping: float) -> np.ndarray:
    """Joint torques (n,): J^T (k e - d J dq) + (I - J^T (J J^T + damping I)^-1 J) tau_0 + bias,
    with tau_0 = null_k posture_error - null_d dq, clipped to [lo, hi]."""
    m, n = jac.shape
    wrench = np.empty(m)
    for r in range(m):
        v = 0.0
        for c in range(n):
            v += jac[r, c] * dq[c]
        wrench[r] = k[r] * err[r] - d[r] * v
    tau0 = np.empty(n)
    for c in range(n):
        tau0[c] = null_k * posture_error[c] - null_d * dq[c]
    # z = (J J^T + damping I)^-1 J tau0 by Cholesky (the matrix is symmetric positive definite)
    a = np.empty((m, m))
    for r in range(m):
        for s in range(r + 1):
            v = 0.0
            for c in range(n):
                v += jac[r, c] * jac[s, c]
            a[r, s] = v
            a[s, r] = v
        a[r, r] += damping
    low = np.zeros((m, m))
    for r in range(m):
        for s in range(r + 1):
            v = a[r, s]
            for t in range(s):
                v -= low[r, t] * low[s, t]
            if r == s:
                low[r, r] = np.sqrt(v)
            else:
                low[r, s] = v / low[s, s]
    y = np.empty(m)
    for r in range(m):
        v = 0.0
        for c in range(n):
            v += jac[r, c] * tau0[c]
        for t in range(r):
            v -= low[r, t] * y[t]
        y[r] = v / low[r, r]
    z = np.empty(m)
    for r in range(m - 1, -1, -1):
        v = y[r]
        for t in range(r + 1, m):
            v -= low[t, r] * z[t]
        z[r] = v / low[r, r]
    tau = np.empty(n)
    for c in range(n):
        v = tau0[c] + bias[c]
        for r in range(m):
            v += jac[r, c] * (wrench[r] - z[r])
        tau[c] = min(max(v, lo[c]), hi[c])
    return tau
