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


@pytest.mark.sim
def test_the_controller_applies_the_law_to_the_simulated_arm():
    # the wiring: the controller's torques on a stepped scene against the law written out
    import mujoco

    from revertive.sim import make
    from revertive.sim.control import quat_error

    env = make("pick_and_place", seed=3)
    for _ in range(30):
        env.observe()
    c, data, model = env.controller, env.data, env.model
    pos, quat = c.site_pose(data)
    target_pos = pos + np.array([0.05, -0.02, 0.03])
    target_quat = np.array([quat[0], quat[1] + 0.1, quat[2], quat[3]])
    target_quat /= np.linalg.norm(target_quat)
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jacp, jacr, c.site_id)
    jac = np.vstack([jacp[:, c.dof_ids], jacr[:, c.dof_ids]])
    k = np.array([c.stiffness] * 3 + [c.rotational_stiffness] * 3)
    mass = np.array([c.EFFECTIVE_MASS] * 3 + [c.EFFECTIVE_INERTIA] * 3)
    err = np.concatenate([target_pos - pos, quat_error(target_quat, quat)])
    qpos = data.qpos[model.jnt_qposadr[model.dof_jntid[c.dof_ids]]]
    expected = _reference(jac, data.qvel[c.dof_ids], err, k, 2.0 * c.damping_ratio * np.sqrt(k * mass),
                          c.posture - qpos, c.null_stiffness, c.null_damping,
                          data.qfrc_bias[c.dof_ids], -c.torque_limits, c.torque_limits, 1e-4)
    got = c.torques(data, target_pos, target_quat)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9)
    assert np.abs(got - data.qfrc_bias[c.dof_ids]).max() > 1.0  # the pose error is felt


def test_posture_and_torque_limits_must_have_one_value_per_dof():
    import mujoco

    from revertive.exceptions import ValidationError
    from revertive.sim.control import CartesianImpedance

    model = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body><joint type='hinge'/><geom size='0.1'/><site name='s'/>"
        "</body></worldbody></mujoco>")
    with pytest.raises(ValidationError, match=r"posture has shape \(2,\), expected \(1,\)"):
        CartesianImpedance(model, 0, np.array([0]), posture=np.zeros(2))
    with pytest.raises(ValidationError, match=r"torque_limits has shape \(3,\), expected \(1,\)"):
        CartesianImpedance(model, 0, np.array([0]), torque_limits=np.ones(3))
