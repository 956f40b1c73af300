"""`SimEnv`: a MuJoCo Panda in a task scene, implementing `revertive.robot.Robot`.

Data flow per sample (1 / rate_hz s): for each physics step, disturbances set external forces or
move the tool, the impedance controller turns the set-point into joint torques (`mj_step1` ->
controller -> `mj_step2`, so the controller sees the current state); after the last step the wrist
sensor and the tool-centre-point pose are read into an `Observation`.

Observation frames and units: `pose` is the tool centre point (centre of the finger pads) in the
world = robot base frame, position (m) and quaternion (x, y, z, w), sign kept continuous between
samples; `wrench` is the external force (N) and torque (N m, about the sensor origin) acting on the
hand, expressed in the sensor frame (hand frame: z along the approach axis, y along the finger
travel). Its source is chosen by `wrench_source`:

- "ft" (default): a wrist force/torque sensor between link7 and the hand. It feels only what acts
  beyond the wrist. By default the hand's own weight is compensated, as a tared F/T sensor would,
  so a held 0.4 kg object reads 3.9 N.
- "joint_torque": the external wrench estimated from joint torques, as a Panda's `O_F_ext_hat_K`:
  the residual of the measured joint torques against the arm's rigid-body dynamics,
  tau_ext = M(q) ddq + c(q, dq) - tau_motor - tau_passive, with per-joint noise
  (`joint_torque_noise`) and offset (`joint_torque_bias`), mapped to a wrench at the sensor site by
  the damped pseudo-inverse of the site Jacobian's transpose. A push on the elbow shows in it
  (through joints 1-4), as it does on a real arm; the held object's weight does too (3.9 N).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import mujoco
import numpy as np

from revertive._validation import check_random_state, check_scalar
from revertive.exceptions import ValidationError
from revertive.recording import Recording
from revertive.robot import Command, Observation, wxyz_to_xyzw, xyzw_to_wxyz
from revertive.sim import disturbances as dist
from revertive.sim._assets import (
    ARM_BODIES,
    ARM_JOINTS,
    FINGER_BODIES,
    FINGER_JOINTS,
    TCP_OFFSET,
    TOOL_BIT,
    TORQUE_LIMITS,
    robot_xml,
)
from revertive.sim.control import CartesianImpedance, quat_error
from revertive.sim.realism import CollisionReflex, PhysicsRanges, SensorDrift
from revertive.sim.scenes import SCENES, contact_forces
from revertive.taskspec import TaskSpec, load_task_spec

GRAVITY = np.array([0.0, 0.0, -9.81])
#: A posture of the Panda's arm joints (rad) near which the home pose is solved for.
READY_POSTURE = np.array([0.0, -0.6, 0.0, -2.4, 0.0, 1.9, 0.785])
#: Sources of the observed wrench (see the module doc).
WRENCH_SOURCES = ("ft", "joint_torque")
#: Damping (m^2) of the pseudo-inverse that maps joint torques to a wrench; small against the
#: Panda's J J^T (0.01-1 m^2 in the task postures), it only matters near singularities.
JACOBIAN_DAMPING = 1e-4


#: The robot's bodies: arm links, hand and fingers.
ROBOT_BODIES = (*ARM_BODIES, *FINGER_BODIES)
#: Normal force (N) above which two bodies touch (`SimEnv.contacts`): the fingers' 1 mm contact
#: margin makes contacts that carry no force.
TOUCH_FORCE = 0.1


@dataclasses.dataclass(frozen=True)
class Contact:
    """Two bodies touching now: their names (sorted), the normal force (N) between them summed
    over their contact points, and whether one of them is the robot's (arm, hand, fingers)."""

    bodies: tuple[str, str]
    force: float
    robot: bool


class SimEnv:
    """A simulated Panda executing one task; also its own `Robot` (see `revertive.robot`).

    Parameters
    ----------
    task : {"pick_and_place", "drawer"}
    seed : int, Generator or None
        Seeds the environment's random stream; `make` resets with it, so the first layout,
        noise and random disturbances are fixed by the seed.
    rate_hz : float
        Sensing / control rate (samples per second of simulated time).
    timestep : float
        Physics step (s); 1 / rate_hz must be a whole multiple of it.
    stiffness, rotational_stiffness : float
        Cartesian impedance (N/m, N m/rad).
    grip_force : float
        Force limit (N) of each finger.
    wrench_noise, torque_noise : float
        Standard deviation of Gaussian sensor noise on force (N) and torque (N m).
    wrench_bias : array of 6 floats or None
        A constant offset added to every wrench reading (an untared sensor).
    pose_noise : float
        Standard deviation (m) of noise on the reported position.
    perception_noise : float
        Standard deviation (m) of noise on the positions returned by `perceive`.
    compensate_hand_weight : bool
        Remove the hand's own weight from the wrench (a tared sensor; "ft" only).
    wrench_source : {"ft", "joint_torque"}
        Where the wrench comes from (see the module doc).
    joint_torque_noise : float
        Standard deviation (N m) of the noise on each joint torque ("joint_torque" only; it
        replaces `wrench_noise` and `torque_noise`, which are the F/T sensor's).
    joint_torque_bias : array of 7 floats or None
        A constant offset (N m) on each measured joint torque ("joint_torque" only).
    disturbances : list of HumanCollision / ToolCollision, optional
        Kept across resets (see `set_disturbances`).
    reflex : CollisionReflex or None
        The arm's collision reflex (see `revertive.sim.realism`); None: no reflex.
    physics : PhysicsRanges or None
        Ranges of the physical parameters drawn at every reset; None: the fixed defaults.
    drift : SensorDrift or None
        A random-walk bias on the wrench reading; None: no drift.
    """

    def __init__(
        self,
        task: str = "pick_and_place",
        seed: int | np.random.Generator | None = 0,
        rate_hz: float = 200.0,
        timestep: float = 0.0025,
        stiffness: float = 800.0,
        rotational_stiffness: float = 40.0,
        grip_force: float = 6.0,
        wrench_noise: float = 0.05,
        torque_noise: float = 0.005,
        wrench_bias: Sequence[float] | None = None,
        pose_noise: float = 0.0,
        perception_noise: float = 0.001,
        compensate_hand_weight: bool = True,
        wrench_source: str = "ft",
        joint_torque_noise: float = 0.05,
        joint_torque_bias: Sequence[float] | None = None,
        disturbances: Sequence[dist.Disturbance] | None = None,
        reflex: CollisionReflex | None = None,
        physics: PhysicsRanges | None = None,
        drift: SensorDrift | None = None,
    ) -> None:
        if task not in SCENES:
            raise ValidationError(f"unknown simulated task {task!r}: choose one of {list(SCENES)}")
        check_scalar(rate_hz, "rate_hz", min_val=1.0)
        check_scalar(timestep, "timestep", min_val=1e-4, max_val=0.01)
        for name, value in (("grip_force", grip_force), ("wrench_noise", wrench_noise),
                            ("torque_noise", torque_noise), ("pose_noise", pose_noise),
                            ("perception_noise", perception_noise),
                            ("joint_torque_noise", joint_torque_noise)):
            check_scalar(value, name, min_val=0.0)
        n_sub = (1.0 / rate_hz) / timestep
        if abs(n_sub - round(n_sub)) > 1e-6 or round(n_sub) < 1:
            raise ValidationError(
                f"the sample period 1/rate_hz = {1.0 / rate_hz:g} s must be a whole multiple of "
                f"timestep = {timestep:g} s"
            )
        self.task = task
        self.rate_hz = float(rate_hz)
        self.timestep = float(timestep)
        self.n_substeps = int(round(n_sub))
        self.grip_force = float(grip_force)
        self.wrench_noise = float(wrench_noise)
        self.torque_noise = float(torque_noise)
        bias = np.zeros(6) if wrench_bias is None else np.asarray(wrench_bias, dtype=float)
        if bias.shape != (6,) or not np.all(np.isfinite(bias)):
            raise ValidationError(f"wrench_bias must be 6 finite numbers, got {wrench_bias!r}")
        self.wrench_bias = bias
        if wrench_source not in WRENCH_SOURCES:
            raise ValidationError(
                f"unknown wrench_source {wrench_source!r}: choose one of {list(WRENCH_SOURCES)}")
        self.wrench_source = wrench_source
        self.joint_torque_noise = float(joint_torque_noise)
        jt_bias = (np.zeros(len(ARM_JOINTS)) if joint_torque_bias is None
                   else np.asarray(joint_torque_bias, dtype=float))
        if jt_bias.shape != (len(ARM_JOINTS),) or not np.all(np.isfinite(jt_bias)):
            raise ValidationError(
                f"joint_torque_bias must be {len(ARM_JOINTS)} finite numbers, got {joint_torque_bias!r}")
        self.joint_torque_bias = jt_bias
        for name, value, kind in (("reflex", reflex, CollisionReflex),
                                  ("physics", physics, PhysicsRanges),
                                  ("drift", drift, SensorDrift)):
            if value is not None and not isinstance(value, kind):
                raise ValidationError(f"{name} must be a {kind.__name__} or None, got {value!r}")
        self.reflex, self.physics, self.drift = reflex, physics, drift
        self.pose_noise = float(pose_noise)
        self.perception_noise = float(perception_noise)
        self.compensate_hand_weight = bool(compensate_hand_weight)
        self.spec: TaskSpec = load_task_spec(task)
        self.scene = SCENES[task]()
        self._build()
        self.controller = CartesianImpedance(
            self.model, self._tcp_site, self._arm_dofs, stiffness=stiffness,
            rotational_stiffness=rotational_stiffness, posture=self.home_qpos,
            torque_limits=np.array(TORQUE_LIMITS),
        )
        self.stiffness = float(stiffness)
        self._disturbance_specs: list[dist.Disturbance] = list(disturbances or [])
        self._sample_callbacks: list = []
        self._rng = check_random_state(seed)
        self.reset(self._rng)

    # ------------------------------------------------------------------ construction
    def _build(self) -> None:
        """Compile the scene: robot, table, task objects, sensors and actuators (one sequential
        MjSpec recipe; splitting it would scatter the order MuJoCo's compile depends on)."""
        spec = mujoco.MjSpec.from_string(robot_xml())
        spec.option.timestep = self.timestep
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        # Elliptic friction cones with impratio 10 (MuJoCo's advice for grasping): with the default
        # pyramidal cones and impratio 1 a held object crept 7 cm down the fingers in transport
        # and fell out when the arm stopped after a push; now it moves < 5 mm.
        spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        spec.option.impratio = 10.0
        spec.compiler.inertiagrouprange = [0, 5]
        hand = spec.body("hand")
        # The hand's geoms and fingers sit rotated -45 deg about z in the flange frame: the sensor
        # and TCP sites take that rotation so that their y axis is the fingers' travel.
        hand_quat = [0.92388, 0, 0, -0.382683]
        hand.add_site(name="ft_sensor", pos=[0, 0, 0], quat=hand_quat, size=[0.005] * 3)
        hand.add_site(name="tcp", pos=[0, 0, TCP_OFFSET], quat=hand_quat, size=[0.005] * 3)
        spec.add_sensor(name="wrist_force", type=mujoco.mjtSensor.mjSENS_FORCE,
                        objtype=mujoco.mjtObj.mjOBJ_SITE, objname="ft_sensor")
        spec.add_sensor(name="wrist_torque", type=mujoco.mjtSensor.mjSENS_TORQUE,
                        objtype=mujoco.mjtObj.mjOBJ_SITE, objname="ft_sensor")
        for joint, limit in zip(ARM_JOINTS, TORQUE_LIMITS, strict=True):
            spec.add_actuator(name=joint.split(":")[-1], target=joint,
                              trntype=mujoco.mjtTrn.mjTRN_JOINT, ctrlrange=[-limit, limit],
                              ctrllimited=True)
        kp, kv = 2000.0, 20.0
        for joint in FINGER_JOINTS:
            spec.add_actuator(
                name=joint.split(":")[-1], target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT,
                gainprm=[kp] + [0.0] * 9, biastype=mujoco.mjtBias.mjBIAS_AFFINE,
                biasprm=[0.0, -kp, -kv] + [0.0] * 7, ctrlrange=[0.0, 0.04], ctrllimited=True,
                forcerange=[-self.grip_force, self.grip_force], forcelimited=True,
            )
        # The fingers move together, as the Panda's do (one motor and a rack): an off-centre
        # grasp slides the object to the middle instead of holding it off-centre.
        spec.add_equality(type=mujoco.mjtEq.mjEQ_JOINT, name1=FINGER_JOINTS[0],
                          name2=FINGER_JOINTS[1], objtype=mujoco.mjtObj.mjOBJ_JOINT,
                          data=[0.0, 1.0, 0.0, 0.0, 0.0] + [0.0] * 7)
        self.scene.build(spec)
        # The tool head: a free body whose weight the person carries (gravcomp), driven along its
        # swing line by a bounded force (see `_drive_tool`); it collides with the robot only.
        tool = spec.worldbody.add_body(name="tool", pos=dist.TOOL_PARKED, gravcomp=1.0)
        tool.add_freejoint(name="tool_free")
        tool.add_geom(name="tool", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[dist.TOOL_RADIUS, 0, 0],
                      rgba=[0.9, 0.8, 0.1, 1.0], contype=TOOL_BIT, conaffinity=0, mass=dist.TOOL_MASS)
        self.mjspec = spec
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.scene.bind(m)
        self._arm_dofs = np.array([m.joint(j).dofadr[0] for j in ARM_JOINTS])
        self._arm_qpos = np.array([m.joint(j).qposadr[0] for j in ARM_JOINTS])
        self._finger_qpos = np.array([m.joint(j).qposadr[0] for j in FINGER_JOINTS])
        self._finger_dofs = np.array([m.joint(j).dofadr[0] for j in FINGER_JOINTS])
        self._arm_act = np.array([m.actuator(j.split(":")[-1]).id for j in ARM_JOINTS])
        self._finger_act = np.array([m.actuator(j.split(":")[-1]).id for j in FINGER_JOINTS])
        self._tcp_site = m.site("tcp").id
        self._ft_site = m.site("ft_sensor").id
        self._rne = np.zeros(m.nv)
        self._jacp, self._jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        self._hand_body = m.body("hand").id
        self._tool_body = m.body("tool").id
        tool_joint = m.joint("tool_free")
        self._tool_qpos = int(tool_joint.qposadr[0])
        self._tool_dof = int(tool_joint.dofadr[0])
        self._tool_geom = m.geom("tool").id
        self._body_ids = {m.body(i).name: i for i in range(m.nbody)}
        finger_bodies = {m.body(n).id for n in FINGER_BODIES}
        self._robot_bodies = set(ROBOT_BODIES)
        self.finger_geoms = {g for g in range(m.ngeom)
                             if m.geom_bodyid[g] in finger_bodies and m.geom_contype[g]}
        adr = m.sensor("wrist_force").adr[0], m.sensor("wrist_torque").adr[0]
        self._force_adr = slice(int(adr[0]), int(adr[0]) + 3)
        self._torque_adr = slice(int(adr[1]), int(adr[1]) + 3)
        self.home_qpos = self._solve_home()

    def _solve_home(self) -> np.ndarray:
        """Arm joint angles putting the TCP at the scene's home pose (damped least squares)."""
        m, d = self.model, mujoco.MjData(self.model)
        q = READY_POSTURE.copy()
        target_quat = self.scene.home_quat
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        quat = np.empty(4)
        for _ in range(300):
            d.qpos[self._arm_qpos] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            mujoco.mju_mat2Quat(quat, d.site_xmat[self._tcp_site])
            err = np.concatenate([self.scene.home_pos - d.site_xpos[self._tcp_site],
                                  quat_error(target_quat, quat)])
            if np.linalg.norm(err) < 1e-9:
                break
            mujoco.mj_jacSite(m, d, jacp, jacr, self._tcp_site)
            jac = np.vstack([jacp[:, self._arm_dofs], jacr[:, self._arm_dofs]])
            step = jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(6), err)
            # Stay near the ready posture in the null space.
            null = np.eye(7) - np.linalg.pinv(jac) @ jac
            step += null @ (0.1 * (READY_POSTURE - q))
            q = np.clip(q + step, m.jnt_range[m.dof_jntid[self._arm_dofs], 0],
                        m.jnt_range[m.dof_jntid[self._arm_dofs], 1])
        if np.linalg.norm(err[:3]) > 1e-4:
            raise RuntimeError(f"home pose of {self.task} is unreachable (error {err})")
        return q

    # ------------------------------------------------------------------ Robot protocol
    def reset(self, rng: np.random.Generator | int | None = None) -> Observation:
        """Home the arm, open the gripper, draw a new layout from `rng` and return a sample.

        `rng` (a Generator or seed) also seeds this trial's sensor noise, perception noise and
        random disturbance fields; None continues the environment's own stream.
        """
        rng = self._rng if rng is None else check_random_state(rng)
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self._arm_qpos] = self.home_qpos
        d.qpos[self._finger_qpos] = 0.04
        stiffness = self.stiffness
        if self.physics is None and self.drift is None:
            self.layout = self.scene.randomize(m, d, rng)
            self._noise_rng, self._perception_rng, self._disturbance_rng = rng.spawn(3)
            self.drawn_physics: dict[str, float] = {}
        else:  # two more streams; the first three are the same as without them
            (self._noise_rng, self._perception_rng, self._disturbance_rng, physics_rng,
             self._drift_rng) = rng.spawn(5)
            self.drawn_physics = self._draw_physics(physics_rng)
            stiffness = self.drawn_physics.get("stiffness", stiffness)
            self.layout = self.scene.randomize(m, d, rng)
        self._wrench_drift = np.zeros(6)
        self._reflex_active = False
        self._reflex_armed = True
        self._reflex_log: list[dict] = []
        self._contact_expected = False
        d.ctrl[self._finger_act] = 0.04
        self.controller.set_stiffness(stiffness)  # a Command may have changed it
        mujoco.mj_forward(m, d)
        # Settle the sensors: with the holding torques applied the hand is static at t = 0.
        pos, quat = self.controller.site_pose(d)
        d.ctrl[self._arm_act] = self.controller.torques(d, pos, quat)
        mujoco.mj_forward(m, d)
        self._target_pos, self._target_quat = pos, quat
        self._start_pose = np.concatenate([pos, wxyz_to_xyzw(quat)])
        self._last_quat = self._start_pose[3:].copy()
        self._gripper = "open"
        self._node: str | None = None
        self._node_start = 0.0
        self._log: list[dict] = []
        self._active: list[dist.ScheduledDisturbance] = []
        self._pushed_bodies: set[int] = set()
        self._schedule = self._resolve_all()
        self.scene.update(m, d)
        return self._read()

    def observe(self) -> Observation:
        """Advance physics by one sample period and return the sample at its end."""
        m, d = self.model, self.data
        arm_act = self._arm_act
        for _ in range(self.n_substeps):
            if self._schedule or self._active:
                self._apply_disturbances()
            mujoco.mj_step1(m, d)
            d.ctrl[arm_act] = self.controller.torques(d, self._target_pos, self._target_quat)
            mujoco.mj_step2(m, d)
        if not np.isfinite(d.qacc).all():
            raise RuntimeError(f"the simulation diverged at t = {d.time:.4f} s")
        self.scene.update(m, d)
        if self.drift is not None:
            self._wrench_drift = self.drift.step(self._wrench_drift, 1.0 / self.rate_hz,
                                                 self._drift_rng)
        obs = self._read()
        if self.reflex is not None:
            obs = self._check_reflex(obs)
        for callback in self._sample_callbacks:
            callback(obs)
        return obs

    def add_sample_callback(self, callback) -> None:
        """Call `callback(observation)` after every `observe()` (used for rendering)."""
        self._sample_callbacks.append(callback)

    def remove_sample_callback(self, callback) -> None:
        self._sample_callbacks.remove(callback)

    def command(self, target: Command) -> None:
        """Set the impedance set-point (TCP pose), the gripper and/or the stiffness."""
        if not isinstance(target, Command):
            raise ValidationError(f"command() takes a revertive.robot.Command, got {target!r}")
        if self._reflex_active:  # the arm stays stopped; the gripper is a separate device
            target = Command(gripper=target.gripper)
        if target.pose is not None:
            self._target_pos = target.pose[:3].copy()
            quat = xyzw_to_wxyz(target.pose[3:])
            self._target_quat = quat / np.linalg.norm(quat)
        if target.gripper is not None:
            self._gripper = target.gripper
            self.data.ctrl[self._finger_act] = 0.04 if target.gripper == "open" else 0.0
        if target.stiffness is not None:
            self.controller.set_stiffness(target.stiffness)

    def stop(self) -> None:
        """Hold the current (measured) pose."""
        self._target_pos, self._target_quat = self.controller.site_pose(self.data)

    def recover_from_reflex(self) -> None:
        """Leave the reflex (no-op outside one): commands are obeyed again, from the pose now."""
        if self._reflex_active:
            self._reflex_active = False
            self._reflex_log[-1]["recovered"] = float(self.data.time)
            self.stop()

    @property
    def reflex_active(self) -> bool:
        return self._reflex_active

    def expect_contact(self, expected: bool) -> None:
        """Declare that the motion now starting makes contact on purpose (True) or not (False):
        the reflex uses its contact thresholds meanwhile (`CollisionReflex`; no-op without one)."""
        self._contact_expected = bool(expected)

    def n_unstable_steps(self) -> int:
        """MuJoCo's instability warnings since reset (NaN, infinite or huge positions, velocities
        or accelerations: a violent contact blew up); 0 for a sound run. A lower bound on the
        unstable steps: MuJoCo resets its state and its warning counters when it warns, so
        several blow-ups in one run may count as one; > 0 means it blew up at least once."""
        warnings = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                    mujoco.mjtWarning.mjWARN_BADQACC)
        return int(sum(self.data.warning[int(w)].number for w in warnings))

    def reflex_log(self) -> list[dict]:
        """The reflexes since reset: time, node, the force and torque norms that set them off."""
        return [dict(e) for e in self._reflex_log]

    def _check_reflex(self, obs: Observation) -> Observation:
        contact = self._contact_expected
        if not self._reflex_armed and not self.reflex.triggered(obs.wrench, self.reflex.rearm_fraction,
                                                                contact):
            self._reflex_armed = True
        if self._reflex_armed and not self._reflex_active and self.reflex.triggered(obs.wrench,
                                                                                    contact=contact):
            self._reflex_armed = False
            self._reflex_active = True
            self.stop()
            self._reflex_log.append({
                "t": obs.t, "node": self._node,
                "force": float(np.linalg.norm(obs.wrench[:3])),
                "torque": float(np.linalg.norm(obs.wrench[3:])), "recovered": None,
                "contact_expected": contact})
        if self._reflex_active:
            obs = dataclasses.replace(obs, reflex_active=True)
        return obs

    def _draw_physics(self, rng: np.random.Generator) -> dict[str, float]:
        """Draw the physical parameters (all fields, always: a fixed draw count) and apply them."""
        if self.physics is None:  # drift only: keep the fixed defaults
            return {}
        values = self.physics.draw(rng)
        force = values["grip_force"]
        self.model.actuator_forcerange[self._finger_act] = [-force, force]
        self.scene.set_physics(self.model, values)
        return values

    def time(self) -> float:
        """Simulated seconds since the last reset."""
        return float(self.data.time)

    def perceive(self) -> dict[str, np.ndarray]:
        """Poses (7,) of the task's frames by name (see `revertive.sim.scenes`).

        Scene frames carry `perception_noise` on their positions; "start" (the TCP pose at reset)
        and "ee" (the TCP pose now) are the robot's own and exact, and so is "gripper" (not a
        pose: [opening in m, 1 if commanded closed else 0], `revertive.task.GRIPPER`).
        """
        frames = self.scene.frames(self.model, self.data)
        if self.perception_noise > 0:
            for name in frames:
                frames[name][:3] += self._perception_rng.normal(0.0, self.perception_noise, 3)
        frames["start"] = self._start_pose.copy()
        frames["ee"] = self.tcp_pose()  # proprioception: exact, not camera-noisy
        frames["gripper"] = np.array([self.gripper_width(), float(self._gripper == "close")])
        return frames

    def set_active_node(self, name: str | None) -> None:
        """Tell the simulator which task node runs now (each call (re)starts that node's clock).

        Any label is accepted: the executor also labels revert motions ("revert:<target>");
        disturbances fire only while the node they name runs.
        """
        if name is not None and not isinstance(name, str):
            raise ValidationError(f"node name must be a string or None, got {name!r}")
        self._node = name
        self._node_start = float(self.data.time)
        self._arm()

    set_node = set_active_node

    @property
    def active_node(self) -> str | None:
        return self._node

    @property
    def robot(self) -> SimEnv:
        """The `Robot` interface (the environment itself)."""
        return self

    # ------------------------------------------------------------------ readouts
    def _read(self) -> Observation:
        d = self.data
        pos = d.site_xpos[self._tcp_site].copy()
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, d.site_xmat[self._tcp_site])
        quat = wxyz_to_xyzw(quat)
        if quat @ self._last_quat < 0.0:  # keep the quaternion's sign continuous
            quat = -quat
        self._last_quat = quat
        if self.pose_noise > 0:
            pos += self._noise_rng.normal(0.0, self.pose_noise, 3)
        if self.wrench_source == "joint_torque":
            wrench = self._joint_torque_reading()
            if self.drift is not None:
                wrench += self._wrench_drift
            return Observation(d.time, np.concatenate([pos, quat]), wrench)
        wrench = self.true_wrench()
        if self.wrench_noise > 0 or self.torque_noise > 0:
            wrench[:3] += self._noise_rng.normal(0.0, self.wrench_noise, 3)
            wrench[3:] += self._noise_rng.normal(0.0, self.torque_noise, 3)
        wrench += self.wrench_bias
        if self.drift is not None:
            wrench += self._wrench_drift
        return Observation(d.time, np.concatenate([pos, quat]), wrench)

    def true_wrench(self) -> np.ndarray:
        """Noise-free external wrench (6,) on the hand, in the sensor frame (see module doc)."""
        d, m = self.data, self.model
        # MuJoCo's force/torque sensors give the wrench link7 exerts on the hand subtree (the
        # support; sign checked in tests/sim). In static balance the external wrench on the hand
        # is minus the support minus the hand's own weight.
        force = -d.sensordata[self._force_adr]
        torque = -d.sensordata[self._torque_adr]
        wrench = np.concatenate([force, torque])
        if self.compensate_hand_weight:
            rot = d.site_xmat[self._ft_site].reshape(3, 3)
            weight = m.body_subtreemass[self._hand_body] * GRAVITY
            lever = d.subtree_com[self._hand_body] - d.site_xpos[self._ft_site]
            wrench[:3] -= rot.T @ weight
            # lever x weight, written out (np.cross costs more than the rest of this method)
            moment = np.array([lever[1] * weight[2] - lever[2] * weight[1],
                               lever[2] * weight[0] - lever[0] * weight[2],
                               lever[0] * weight[1] - lever[1] * weight[0]])
            wrench[3:] -= rot.T @ moment
        return wrench

    def external_joint_torques(self) -> np.ndarray:
        """Noise-free residual (7,) (N m) of the arm's joint torques against its dynamics.

        tau_ext = M(q) ddq + c(q, dq) - tau_motor - tau_passive over the arm's joints, evaluated
        at the state of the last physics step (the one the sensors read).
        """
        m, d = self.model, self.data
        mujoco.mj_rne(m, d, 1, self._rne)
        dofs = self._arm_dofs
        return self._rne[dofs] - d.qfrc_actuator[dofs] - d.qfrc_passive[dofs]

    def joint_torque_wrench(self, tau_ext: np.ndarray | None = None) -> np.ndarray:
        """The wrench (6,) at the sensor site, in the sensor frame, explaining `tau_ext` (7,).

        `tau_ext` defaults to the noise-free `external_joint_torques()`. The map is the damped
        least-squares inverse of tau = J^T w, with J the sensor site's 6 x 7 Jacobian.
        """
        m, d = self.model, self.data
        tau = self.external_joint_torques() if tau_ext is None else np.asarray(tau_ext, float)
        mujoco.mj_jacSite(m, d, self._jacp, self._jacr, self._ft_site)
        jac = np.vstack([self._jacp[:, self._arm_dofs], self._jacr[:, self._arm_dofs]])
        world = np.linalg.solve(jac @ jac.T + JACOBIAN_DAMPING * np.eye(6), jac @ tau)
        rot = d.site_xmat[self._ft_site].reshape(3, 3)
        return np.concatenate([rot.T @ world[:3], rot.T @ world[3:]])

    def _joint_torque_reading(self) -> np.ndarray:
        tau = self.external_joint_torques() + self.joint_torque_bias
        if self.joint_torque_noise > 0:
            tau += self._noise_rng.normal(0.0, self.joint_torque_noise, tau.shape[0])
        return self.joint_torque_wrench(tau)

    def gripper_width(self) -> float:
        """Distance (m) between the fingers."""
        return float(self.data.qpos[self._finger_qpos].sum())

    def gripper_speed(self) -> float:
        return float(np.abs(self.data.qvel[self._finger_dofs]).max())

    #: Workspace of `reachable`: the TCP within this distance (m) of the shoulder (0, 0, 0.333)
    #: (the Panda's 0.855 m reach plus the hand) and no lower than the table top.
    reach = 0.95
    min_height = -0.01

    def contacts(self, min_force: float = TOUCH_FORCE) -> list[Contact]:
        """The pairs of bodies touching now with a normal force above `min_force` N (MuJoCo's
        contacts, by body; "world" is the table and the floor), sorted by name. What the ground
        truth (`disturbance_log`) does not hold: the hand meeting an object a push left in its
        way, a held object pressed onto the table."""
        m = self.model
        forces: dict[tuple[str, str], float] = {}
        for g1, g2, force in contact_forces(m, self.data):
            pair = tuple(sorted((m.body(m.geom_bodyid[g1]).name, m.body(m.geom_bodyid[g2]).name)))
            forces[pair] = forces.get(pair, 0.0) + force
        return [Contact(pair, force, bool(set(pair) & self._robot_bodies))
                for pair, force in sorted(forces.items()) if force > min_force]

    def reachable(self, pose: np.ndarray) -> bool:
        """Whether a goal pose lies in the arm's workspace (an object knocked off the table does not)."""
        p = np.asarray(pose, dtype=float).reshape(-1)[:3]
        return bool(np.all(np.isfinite(p)) and p[2] >= self.min_height
                    and np.linalg.norm(p - np.array([0.0, 0.0, 0.333])) <= self.reach)

    def tcp_pose(self) -> np.ndarray:
        """Noise-free TCP pose (7,)."""
        pos, quat = self.controller.site_pose(self.data)
        return np.concatenate([pos, wxyz_to_xyzw(quat)])

    def success(self) -> bool:
        """Whether the task's physical goal is reached now (see `outcome`)."""
        return self.outcome()["success"]

    def outcome(self) -> dict:
        """The physical check of the task with its measured quantities."""
        return self.scene.outcome(self.model, self.data, self.finger_geoms)

    # ------------------------------------------------------------------ disturbances
    def set_disturbances(self, disturbances: Sequence[dist.Disturbance] | None) -> None:
        """Replace the disturbances (kept across resets); random fields are drawn now."""
        self._disturbance_specs = list(disturbances or [])
        self._schedule = self._resolve_all()
        self._arm()

    def _arm(self) -> None:
        # One disturbance per run of a node: with several on one node ("many per node"), the
        # next waits for the node's next run (after the recovery), as in the paper's protocol.
        armed = False
        for s in self._schedule:
            if s.follows is not None:
                continue  # timed from its leader's firing, not armed by a node
            s.onset = None
            if s.node == self._node and not armed:
                s.onset, armed = self._node_start + s.at, True

    def disturbance_log(self) -> list[dict]:
        """Ground truth of the disturbances fired since reset (onset, node, kind, magnitude...)."""
        return [dict(e) for e in self._log]

    def _resolve_all(self) -> list[dist.ScheduledDisturbance]:
        durations = {name: node.duration for name, node in self.spec.nodes.items()}
        out: list[dist.ScheduledDisturbance] = []
        for i, x in enumerate(self._disturbance_specs):
            s = dist.resolve(x, durations, self._disturbance_rng)
            if s.link not in self._body_ids:
                raise ValidationError(f"disturbance {i} aims at {s.link!r}, which the {self.task} "
                                      f"scene does not have")
            if s.follows is not None:
                if not out:
                    raise ValidationError("the first disturbance cannot follow another (follows)")
                s.leader = out[-1]
            out.append(s)
        return out

    def _apply_disturbances(self) -> None:
        d = self.data
        t = float(d.time)
        for s in self._schedule:
            if s.leader is not None:
                if s.leader.fired and t >= s.leader.onset + s.follows:
                    self._fire(s, t)
            elif s.onset is not None and t >= s.onset and s.node == self._node:
                self._fire(s, t)
        self._schedule = [s for s in self._schedule if not s.fired]
        for b in self._pushed_bodies:
            d.xfrc_applied[b] = 0.0
        still = []
        for s in self._active:
            tau = t - s.onset
            if tau >= s.duration:
                if s.kind == "tool_collision":
                    self._place_tool(dist.TOOL_PARKED, np.zeros(3))
                continue
            still.append(s)
            body = self._body_ids[s.link]
            if s.kind == "human_collision":
                d.xfrc_applied[body, :3] += s.magnitude * dist.raised_cosine(tau, s.duration) * s.direction
                self._pushed_bodies.add(body)
            else:
                self._drive_tool(s, tau)
                s.log["peak_contact_force"] = max(s.log["peak_contact_force"], self._tool_force())
        self._active = still

    def _fire(self, s: dist.ScheduledDisturbance, t: float) -> None:
        s.fired = True
        s.onset = t
        entry = {
            "t": t, "type": s.kind, "kind": s.kind, "onset": t,
            "node": s.node if s.leader is None else self._node, "at": s.at,
            "link": s.link, "magnitude": s.magnitude,
            "unit": "N" if s.kind == "human_collision" else "m/s",
            "duration": s.duration, "direction": s.direction.tolist(),
        }
        if s.kind == "tool_collision":
            aim = self.data.xpos[self._body_ids[s.link]] + s.miss
            start = aim - s.direction * dist.TOOL_SWEEP / 2
            s.start = start
            self._place_tool(start, s.direction * s.magnitude)  # already swinging
            entry["start"] = start.tolist()
            entry["peak_contact_force"] = 0.0
        s.log = entry
        self._log.append(entry)
        self._active.append(s)

    def _place_tool(self, position: np.ndarray, velocity: np.ndarray) -> None:
        d, a, v = self.data, self._tool_qpos, self._tool_dof
        d.qpos[a:a + 3] = position
        d.qpos[a + 3:a + 7] = [1.0, 0.0, 0.0, 0.0]
        d.qvel[v:v + 6] = 0.0
        d.qvel[v:v + 3] = velocity
        d.xfrc_applied[self._tool_body] = 0.0

    def _drive_tool(self, s: dist.ScheduledDisturbance, tau: float) -> None:
        # The person's hand: a PD pull towards the swing line's point for now, capped in force,
        # so a link in the way slows the head down instead of being pinned by it.
        d, a, v = self.data, self._tool_qpos, self._tool_dof
        velocity = s.direction * s.magnitude
        error = s.start + velocity * tau - d.qpos[a:a + 3]
        force = dist.TOOL_KP * error + dist.TOOL_KD * (velocity - d.qvel[v:v + 3])
        norm = float(np.linalg.norm(force))
        if norm > dist.TOOL_MAX_FORCE:
            force *= dist.TOOL_MAX_FORCE / norm
        d.xfrc_applied[self._tool_body, :3] = force
        self._pushed_bodies.add(self._tool_body)

    @property
    def tool_position(self) -> np.ndarray:
        """Where the tool head is (parked far under the table when no strike is under way)."""
        return self.data.xpos[self._tool_body].copy()

    def _tool_force(self) -> float:
        d, m = self.data, self.model
        total = 0.0
        f6 = np.empty(6)
        for i in range(d.ncon):
            if self._tool_geom in (d.contact.geom1[i], d.contact.geom2[i]):
                mujoco.mj_contactForce(m, d, i, f6)
                total += abs(f6[0])
        return total

    # ------------------------------------------------------------------ expert
    def demonstrate(
        self,
        disturbances: Sequence[dist.Disturbance] | None = None,
        rng: np.random.Generator | int | None = None,
        until: str | None = None,
    ) -> Recording:
        """Run the scripted expert through the task; see `revertive.sim.expert.demonstrate`."""
        from revertive.sim.expert import demonstrate

        return demonstrate(self, disturbances=disturbances, rng=rng, until=until)


SimRobot = SimEnv


def make(task: str, seed: int | np.random.Generator | None = 0, rate_hz: float = 200.0,
         **options) -> SimEnv:
    """A reset `SimEnv` for `task` ("pick_and_place" or "drawer"); options go to `SimEnv`."""
    return SimEnv(task, seed=seed, rate_hz=rate_hz, **options)
