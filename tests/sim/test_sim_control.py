"""The compiled impedance law against the formula written with numpy, and its limits."""

from __future__ import annotations

import numpy as np
import pytest

from revertive.sim._control_kernel import impedance_torques


def _reference(jac, dq, err, k, d, posture_error, null_k, null_d, bias, lo, hi, damping):
    tau = jac.T @ (k * err - d * (jac @ dq))
    tau0 = null_k * posture_error - null_d * dq
    z = np.linalg.solve(jac @ jac.T + damping * np.eye(jac.shape[0]), jac @ tau0)
    return np.clip(tau + tau0 - jac.T @ z + bias, lo, hi)


@pytest.mark.parametrize("seed", range(20))
def test_kernel_matches_the_formula(seed):
    rng = np.random.default_rng(seed)
    jac = rng.normal(size=(6, 7))
    if seed % 4 == 0:  # a singular Jacobian: two equal rows, only the damping keeps it invertible
        jac[5] = jac[4]
    args = (jac, rng.normal(size=7), rng.normal(size=6), rng.uniform(10, 1000, 6),
            rng.uniform(1, 60, 6), rng.normal(size=7), 10.0, 2.0, rng.normal(size=7) * 20,
            np.full(7, -np.inf), np.full(7, np.inf), 1e-4)
    np.testing.assert_allclose(impedance_torques(*args), _reference(*args), rtol=1e-9, atol=1e-9)


def test_kernel_clips_to_the_torque_limits():
    rng = np.random.default_rng(0)
    jac = rng.normal(size=(6, 7))
    lo, hi = np.full(7, -1.0), np.full(7, 1.0)
    args = (jac, rng.normal(size=7), rng.normal(size=6) * 10, np.full(6, 1000.0), np.full(6, 50.0),
            rng.normal(size=7), 10.0, 2.0, np.zeros(7), lo, hi, 1e-4)
    tau = impedance_torques(*args)
    assert np.all(tau >= -1.0) and np.all(tau <= 1.0)
    assert np.any(np.abs(tau) == 1.0)  # the gains are large enough that some joint saturates
    np.testing.assert_allclose(tau, _reference(*args), rtol=1e-9, atol=1e-9)
