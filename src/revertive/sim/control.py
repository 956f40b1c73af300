"""Cartesian impedance control of the Panda arm, with gravity compensation and null-space posture.

The torque law (Franka's ``cartesian_impedance_example_controller``) is

    tau = J^T (K e - D J dq) + (I - J^T J^T#) (k_n (q_0 - q) - d_n dq) + qfrc_bias,

where e = (x_d - x, log(R_d R^T)) is the 6-D pose error of the tool centre point in the world frame,
J its 6 x 7 Jacobian, J^T# a damped pseudo-inverse of J^T, and ``qfrc_bias`` MuJoCo's gravity and
Coriolis torques. With moderate stiffness the arm gives way to a push and returns when it ends.
"""

from __future__ import annotations

import mujoco
import numpy as np

from revertive._validation import check_scalar
from revertive.exceptions import ValidationError
from revertive.sim._control_kernel import impedance_torques

#: Damping of the null-space projector's inverse (J J^T + damping I): finite near singularities.
NULL_SPACE_DAMPING = 1e-4


def quat_error(target_wxyz: np.ndarray, current_wxyz: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) (rad, world frame) taking `current` to `target`."""
    conj = np.array([current_wxyz[0], -current_wxyz[1], -current_wxyz[2], -current_wxyz[3]])
    err = np.empty(4)
    mujoco.mju_mulQuat(err, target_wxyz, conj)
    if err[0] < 0.0:  # the short way round
        err = -err
    vel = np.empty(3)
    mujoco.mju_quat2Vel(vel, err, 1.0)
    return vel


def _as_slice(ids: np.ndarray) -> slice | np.ndarray:
    if ids.size and np.array_equal(ids, np.arange(ids[0], ids[0] + ids.size)):
        return slice(int(ids[0]), int(ids[0]) + ids.size)
    return ids


class CartesianImpedance:
    """Cartesian impedance controller of the first `n_arm` dofs, for a site (the tool centre point).

    Parameters
    ----------
    model : mujoco.MjModel
    site_id : int
        The controlled site.
    dof_ids : array of int, shape (n_arm,)
        The arm's dof indices (also the columns of the Jacobian that are used).
    stiffness : float
        Translational stiffness (N/m).
    rotational_stiffness : float
        Rotational stiffness (N m/rad).
    damping_ratio : float
        Damping is ``2 * damping_ratio * sqrt(stiffness * effective_mass)``.
    posture : array, shape (n_arm,)
        Joint posture pulled towards in the null space.
    null_stiffness : float
        Null-space joint stiffness (N m/rad).
    torque_limits : array, shape (n_arm,)
    """

    #: Effective masses (kg, kg m^2) used to turn stiffness into damping: rough Panda values.
    EFFECTIVE_MASS = 2.5
    EFFECTIVE_INERTIA = 0.06

    def __init__(
        self,
        model: mujoco.MjModel,
        site_id: int,
        dof_ids: np.ndarray,
        stiffness: float = 800.0,
        rotational_stiffness: float = 40.0,
        damping_ratio: float = 1.0,
        posture: np.ndarray | None = None,
        null_stiffness: float = 10.0,
        torque_limits: np.ndarray | None = None,
    ) -> None:
        self.model = model
        self.site_id = int(site_id)
        self.dof_ids = np.asarray(dof_ids, dtype=int)
        n = self.dof_ids.size
        self.damping_ratio = damping_ratio
        self.rotational_stiffness = rotational_stiffness
        self.set_stiffness(stiffness)
        self.posture = np.zeros(n) if posture is None else np.asarray(posture, dtype=float)
        self.null_stiffness = null_stiffness
        self.null_damping = 2.0 * np.sqrt(null_stiffness * 0.1)
        self.torque_limits = (
            np.full(n, np.inf) if torque_limits is None else np.asarray(torque_limits, dtype=float)
        )
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._jac = np.zeros((6, n))
        self._quat = np.zeros(4)
        self._qpos_ids = model.jnt_qposadr[model.dof_jntid[self.dof_ids]]
        # Contiguous index ranges become slices: views instead of fancy-indexed copies.
        self._dofs = _as_slice(self.dof_ids)
        self._qpos = _as_slice(self._qpos_ids)
        self._err = np.zeros(6)
        self._conj = np.zeros(4)
        self._dquat = np.zeros(4)
        self._rot = np.zeros(3)
        for name in ("posture", "torque_limits"):  # the compiled law does not check bounds
            if getattr(self, name).shape != (n,):
                raise ValidationError(f"CartesianImpedance: {name} has shape "
                                      f"{getattr(self, name).shape}, expected ({n},) (one per arm dof)")
        self._lo, self._hi = -self.torque_limits, self.torque_limits

    def set_stiffness(self, stiffness: float) -> None:
        """Set the translational stiffness (N/m); damping follows it (same damping ratio)."""
        check_scalar(stiffness, "stiffness", min_val=0.0)
        self.stiffness = float(stiffness)
        k = np.array([self.stiffness] * 3 + [self.rotational_stiffness] * 3)
        mass = np.array([self.EFFECTIVE_MASS] * 3 + [self.EFFECTIVE_INERTIA] * 3)
        self._k = k
        self._d = 2.0 * self.damping_ratio * np.sqrt(k * mass)

    def site_pose(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """Position (3,) and quaternion (w, x, y, z) of the controlled site."""
        mujoco.mju_mat2Quat(self._quat, data.site_xmat[self.site_id])
        return data.site_xpos[self.site_id].copy(), self._quat.copy()

    def torques(
        self, data: mujoco.MjData, target_pos: np.ndarray, target_quat: np.ndarray
    ) -> np.ndarray:
        """Joint torques (n_arm,) for the target pose (position, quaternion w x y z)."""
        # Called at every physics step: buffers are preallocated, quaternions go through MuJoCo's
        # C routines and the linear algebra through one compiled function (numpy's per-call
        # overhead on 6 x 7 matrices exceeds the arithmetic).
        mujoco.mj_jacSite(self.model, data, self._jacp, self._jacr, self.site_id)
        jac = self._jac
        dofs = self._dofs
        jac[:3] = self._jacp[:, dofs]
        jac[3:] = self._jacr[:, dofs]
        dq = data.qvel[dofs]
        quat, err = self._quat, self._err
        mujoco.mju_mat2Quat(quat, data.site_xmat[self.site_id])
        mujoco.mju_negQuat(self._conj, quat)
        mujoco.mju_mulQuat(self._dquat, target_quat, self._conj)
        if self._dquat[0] < 0.0:  # the short way round
            self._dquat *= -1.0
        mujoco.mju_quat2Vel(self._rot, self._dquat, 1.0)
        err[:3] = target_pos - data.site_xpos[self.site_id]
        err[3:] = self._rot
        return impedance_torques(jac, dq, err, self._k, self._d, self.posture - data.qpos[self._qpos],
                                 self.null_stiffness, self.null_damping, data.qfrc_bias[dofs],
                                 self._lo, self._hi, NULL_SPACE_DAMPING)
