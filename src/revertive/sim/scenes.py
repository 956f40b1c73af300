"""The two task scenes: geometry, randomised layout, perceived frames and the physical success check.

World frame = robot base frame: origin at the base of link0, z up, x towards the workspace; the
table top is the plane z = 0. Randomised layouts (uniform, per reset):

- pick-and-place: a cylinder (radius 3 cm, height 10 cm, 0.4 kg, 70 % of it in a weighted base so that
  it slides rather than tips when a pushed arm drags it) stands upright at
  x in [0.45, 0.60] m, y in [-0.25, -0.10] m; the place zone (a 6 cm radius disc drawn on the table)
  is centred at x in [0.45, 0.60] m, y in [0.10, 0.25] m.
- drawer: a cabinet (0.2 m high) whose front face is at x in [0.60, 0.66] m, y in [-0.10, 0.10] m;
  the drawer slides out towards the robot (0 to 0.25 m); its handle is an upright post (9 cm long,
  centre 0.185 m above the table) on a bracket 6 cm in front of its face.

Frames (pose (7,): position, quaternion x y z w, world frame), as the task files use them:
"start" (the tool-centre-point pose at reset), "object" (cylinder centre), "place_zone" (disc
centre on the table surface), "handle" (handle post centre), "handle_closed" (the same with the
drawer shut); `SimEnv.perceive` adds "ee" (the tool-centre-point pose now).
"""

from __future__ import annotations

import mujoco
import numpy as np

from revertive.robot import wxyz_to_xyzw
from revertive.sim._assets import ROBOT_BIT, SCENE_BIT

GEOM = mujoco.mjtGeom


def mat_to_xyzw(xmat: np.ndarray) -> np.ndarray:
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.asarray(xmat, dtype=float).reshape(9))
    return wxyz_to_xyzw(quat)


def _add_table(spec: mujoco.MjSpec) -> None:
    spec.worldbody.add_geom(
        name="table", type=GEOM.mjGEOM_BOX, size=[0.75, 0.75, 0.02], pos=[0.45, 0.0, -0.02],
        rgba=[0.55, 0.45, 0.35, 1.0], contype=SCENE_BIT, conaffinity=SCENE_BIT | ROBOT_BIT,
        friction=[0.6, 0.005, 0.0001],
    )
    spec.worldbody.add_light(pos=[0.5, 0.0, 2.0], dir=[0.0, 0.0, -1.0], diffuse=[0.8, 0.8, 0.8])


class PickAndPlaceScene:
    """A cylinder on the table, to be carried into a place zone."""

    name = "pick_and_place"
    #: Home tool-centre-point pose: 30 cm above the table, fingers pointing down (w x y z).
    home_pos = np.array([0.40, 0.0, 0.30])
    home_quat = np.array([0.0, 1.0, 0.0, 0.0])
    object_radius = 0.03
    object_half_height = 0.05
    object_mass = 0.4
    ballast_fraction = 0.7
    zone_radius = 0.06
    object_range = ((0.45, 0.60), (-0.25, -0.10))
    zone_range = ((0.45, 0.60), (0.10, 0.25))
    #: The object counts as placed if its centre is this close (m, horizontally) to the zone's.
    place_tolerance = 0.04

    def build(self, spec: mujoco.MjSpec) -> None:
        _add_table(spec)
        body = spec.worldbody.add_body(name="object", pos=[0.5, -0.2, self.object_half_height])
        body.add_freejoint(name="object_free")
        body.add_geom(
            name="object", type=GEOM.mjGEOM_CYLINDER,
            size=[self.object_radius, self.object_half_height, 0.0],
            mass=self.object_mass * (1.0 - self.ballast_fraction),
            rgba=[0.85, 0.2, 0.15, 1.0], contype=SCENE_BIT, conaffinity=SCENE_BIT | ROBOT_BIT,
            # condim 6: torsional and rolling friction. Without rolling friction a cylinder
            # knocked onto its side rolls on across the table for ever (seen at 1.7 cm/s).
            friction=[0.5, 0.005, 0.0001], condim=6,
        )
        # A weighted base (a non-colliding disc inside the bottom): the centre of mass sits low,
        # as in a bottle with liquid, so an object dragged by a pushed arm slides or rocks rather
        # than tipping over (a tipped cylinder cannot be re-grasped from above).
        body.add_geom(
            name="object_ballast", type=GEOM.mjGEOM_CYLINDER,
            size=[0.9 * self.object_radius, 0.1 * self.object_half_height, 0.0],
            pos=[0.0, 0.0, -0.85 * self.object_half_height],
            mass=self.object_mass * self.ballast_fraction, contype=0, conaffinity=0, group=3,
        )
        zone = spec.worldbody.add_body(name="place_zone", pos=[0.5, 0.2, 0.0])
        zone.add_geom(
            name="place_zone", type=GEOM.mjGEOM_CYLINDER, size=[self.zone_radius, 0.0005, 0.0],
            rgba=[0.2, 0.7, 0.3, 0.6], contype=0, conaffinity=0, mass=0.0, group=1,
        )

    def bind(self, model: mujoco.MjModel) -> None:
        self._obj_body = model.body("object").id
        self._obj_geom = model.geom("object").id
        self._ballast_geom = model.geom("object_ballast").id
        self._inertia0 = model.body_inertia[self._obj_body].copy()
        self._ipos0 = model.body_ipos[self._obj_body].copy()
        self._zone_body = model.body("place_zone").id
        joint = model.joint("object_free")
        self._obj_qpos = int(joint.qposadr[0])
        self._obj_qvel = int(joint.dofadr[0])

    def randomize(
        self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator
    ) -> dict:
        (x0, x1), (y0, y1) = self.object_range
        obj_xy = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
        (x0, x1), (y0, y1) = self.zone_range
        zone_xy = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
        a = self._obj_qpos
        data.qpos[a:a + 3] = [obj_xy[0], obj_xy[1], self.object_half_height]
        data.qpos[a + 3:a + 7] = [1.0, 0.0, 0.0, 0.0]
        data.qvel[self._obj_qvel:self._obj_qvel + 6] = 0.0
        model.body_pos[self._zone_body] = [zone_xy[0], zone_xy[1], 0.0]
        return {"object_xy": obj_xy.tolist(), "place_zone_xy": zone_xy.tolist()}

    def set_physics(self, model: mujoco.MjModel, values: dict[str, float]) -> None:
        """Give the object the drawn mass, friction and size (`revertive.sim.realism`)."""
        cls = type(self)
        r, h, mass = values["object_radius"], values["object_half_height"], values["object_mass"]
        self.object_radius, self.object_half_height = r, h
        model.geom_size[self._obj_geom] = [r, h, 0.0]
        model.geom_rbound[self._obj_geom] = np.hypot(r, h)
        model.geom_aabb[self._obj_geom] = [0.0, 0.0, 0.0, r, r, h]
        model.geom_friction[self._obj_geom, 0] = values["object_friction"]
        model.geom_size[self._ballast_geom] = [0.9 * r, 0.1 * h, 0.0]
        model.geom_pos[self._ballast_geom] = [0.0, 0.0, -0.85 * h]
        # A solid cylinder's inertia scales with m r^2 about its axis, m (3 r^2 + 4 h^2) across it.
        r0, h0, m0 = cls.object_radius, cls.object_half_height, cls.object_mass
        across = (3 * r * r + 4 * h * h) / (3 * r0 * r0 + 4 * h0 * h0)
        model.body_mass[self._obj_body] = mass
        model.body_inertia[self._obj_body] = (mass / m0) * self._inertia0 * np.array(
            [across, across, (r / r0) ** 2])
        model.body_ipos[self._obj_body] = self._ipos0 * (h / h0)

    def frames(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, np.ndarray]:
        obj = np.concatenate([data.xpos[self._obj_body], mat_to_xyzw(data.xmat[self._obj_body])])
        zone = np.concatenate([model.body_pos[self._zone_body], [0.0, 0.0, 0.0, 1.0]])
        return {"object": obj, "place_zone": zone}

    def update(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Called after every sample; nothing to track for this task."""

    def outcome(self, model: mujoco.MjModel, data: mujoco.MjData, finger_geoms: set) -> dict:
        pos = data.xpos[self._obj_body]
        zone = model.body_pos[self._zone_body]
        horizontal = float(np.hypot(*(pos[:2] - zone[:2])))
        tilt = float(np.arccos(np.clip(data.xmat[self._obj_body][8], -1.0, 1.0)))
        speed = float(np.linalg.norm(data.qvel[self._obj_qvel:self._obj_qvel + 3]))
        held = _touching(model, data, self._obj_geom, finger_geoms)
        in_zone = horizontal <= self.place_tolerance
        resting = abs(pos[2] - self.object_half_height) < 0.01 and tilt < 0.35 and speed < 0.05
        return {
            "success": bool(in_zone and resting and not held),
            "distance_to_zone": horizontal, "tilt": tilt, "speed": speed,
            "height": float(pos[2]), "released": not held,
        }


class DrawerScene:
    """A cabinet with a drawer to be opened by pulling its handle, then pushed shut.

    The handle is an upright post on a bracket in front of the drawer face, grasped from above.
    """

    name = "drawer"
    #: Home tool-centre-point pose: 30 cm above the table, fingers pointing down (w x y z).
    home_pos = np.array([0.40, 0.0, 0.30])
    home_quat = np.array([0.0, 1.0, 0.0, 0.0])
    front_range = ((0.60, 0.66), (-0.10, 0.10))
    bracket_height = 0.14
    post_half_length = 0.045
    handle_standoff = 0.06
    travel = 0.25
    #: The drawer must be opened at least this far (m) during the trial, then closed to within
    #: `closed_tolerance`.
    open_distance = 0.15
    closed_tolerance = 0.01
    cabinet_half = (0.16, 0.18, 0.10)

    def build(self, spec: mujoco.MjSpec) -> None:
        _add_table(spec)
        hx, hy, hz = self.cabinet_half
        wall = dict(type=GEOM.mjGEOM_BOX, rgba=[0.7, 0.7, 0.75, 1.0], contype=SCENE_BIT,
                    conaffinity=ROBOT_BIT, mass=0.0)
        cab = spec.worldbody.add_body(name="cabinet", pos=[0.63 + hx, 0.0, 0.0])
        t = 0.01
        cab.add_geom(name="cab_top", size=[hx, hy, t], pos=[0, 0, 2 * hz - t], **wall)
        cab.add_geom(name="cab_bottom", size=[hx, hy, t], pos=[0, 0, t], **wall)
        cab.add_geom(name="cab_left", size=[hx, t, hz - 2 * t], pos=[0, hy - t, hz], **wall)
        cab.add_geom(name="cab_right", size=[hx, t, hz - 2 * t], pos=[0, -hy + t, hz], **wall)
        cab.add_geom(name="cab_back", size=[t, hy - 2 * t, hz - 2 * t], pos=[hx - t, 0, hz], **wall)
        drawer = cab.add_body(name="drawer", pos=[0.0, 0.0, 0.0])
        joint = drawer.add_joint(
            name="drawer_slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[-1.0, 0.0, 0.0],
            range=[0.0, self.travel], limited=True, frictionloss=1.0, armature=0.05,
        )
        joint.damping = [8.0, 0.0, 0.0]  # a 3-vector in MuJoCo 4
        part = dict(type=GEOM.mjGEOM_BOX, rgba=[0.45, 0.3, 0.2, 1.0], contype=SCENE_BIT,
                    conaffinity=ROBOT_BIT)
        inner_z = 2 * t
        top_z = 2 * hz - 2 * t
        front_hz = (top_z - inner_z) / 2 - 0.003
        drawer.add_geom(name="drawer_front", size=[t, hy - 2 * t - 0.003, front_hz],
                        pos=[-hx + t, 0, inner_z + front_hz + 0.003], mass=0.6, **part)
        drawer.add_geom(name="drawer_floor", size=[hx - 2 * t, hy - 2 * t - 0.003, t / 2],
                        pos=[0, 0, inner_z + t / 2 + 0.002], mass=0.6, **part)
        # The handle: a bracket sticking out of the drawer face, an upright post at its end.
        bar = dict(rgba=[0.2, 0.2, 0.2, 1.0], contype=SCENE_BIT, conaffinity=ROBOT_BIT,
                   friction=[1.0, 0.01, 0.0001], condim=4)
        px, z0, half = -hx - self.handle_standoff, self.bracket_height, self.post_half_length
        drawer.add_geom(name="handle", type=GEOM.mjGEOM_CAPSULE, size=[0.011, half, 0.0],
                        pos=[px, 0, z0 + half], mass=0.1, **bar)
        drawer.add_geom(name="handle_bracket", type=GEOM.mjGEOM_CAPSULE, size=[0.008, 0.0, 0.0],
                        fromto=[px, 0, z0, -hx, 0, z0], mass=0.05, **bar)
        drawer.add_site(name="handle", pos=[px, 0, z0 + half], size=[0.01, 0.01, 0.01])
        spec.add_exclude(bodyname1="cabinet", bodyname2="drawer")

    def bind(self, model: mujoco.MjModel) -> None:
        self._cabinet = model.body("cabinet").id
        self._handle_site = model.site("handle").id
        self._handle_geoms = {model.geom(n).id for n in ("handle", "handle_bracket")}
        joint = model.joint("drawer_slide")
        self._slide_qpos = int(joint.qposadr[0])
        self._slide_qvel = int(joint.dofadr[0])
        self.max_opening = 0.0

    def set_physics(self, model: mujoco.MjModel, values: dict[str, float]) -> None:
        """Give the drawer's slide the drawn friction loss and damping (`revertive.sim.realism`)."""
        model.dof_frictionloss[self._slide_qvel] = values["drawer_friction"]
        model.dof_damping[self._slide_qvel] = values["drawer_damping"]

    def opening(self, data: mujoco.MjData) -> float:
        """How far (m) the drawer is pulled out."""
        return float(data.qpos[self._slide_qpos])

    def randomize(
        self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator
    ) -> dict:
        (x0, x1), (y0, y1) = self.front_range
        front = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
        model.body_pos[self._cabinet] = [front[0] + self.cabinet_half[0], front[1], 0.0]
        data.qpos[self._slide_qpos] = 0.0
        data.qvel[self._slide_qvel] = 0.0
        self.max_opening = 0.0
        return {"cabinet_front_xy": front.tolist()}

    def frames(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, np.ndarray]:
        quat = np.array([0.0, 0.0, 0.0, 1.0])
        handle = np.concatenate([data.site_xpos[self._handle_site], quat])
        closed = handle.copy()
        closed[0] += self.opening(data)  # the slide axis is -x
        return {"handle": handle, "handle_closed": closed}

    def update(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.max_opening = max(self.max_opening, self.opening(data))

    def outcome(self, model: mujoco.MjModel, data: mujoco.MjData, finger_geoms: set) -> dict:
        opening = self.opening(data)
        held = any(_touching(model, data, g, finger_geoms) for g in self._handle_geoms)
        opened = self.max_opening >= self.open_distance
        closed = opening <= self.closed_tolerance
        return {
            "success": bool(opened and closed and not held),
            "max_opening": float(self.max_opening), "opening": opening, "released": not held,
        }


def contact_forces(model: mujoco.MjModel, data: mujoco.MjData):
    """(geom1, geom2, normal force N) of each of MuJoCo's current contacts."""
    force = np.empty(6)
    for i in range(data.ncon):
        mujoco.mj_contactForce(model, data, i, force)
        yield int(data.contact.geom1[i]), int(data.contact.geom2[i]), float(force[0])


def _touching(model: mujoco.MjModel, data: mujoco.MjData, geom: int, others: set,
              min_force: float = 0.1) -> bool:
    """Whether `geom` presses on any geom of `others` (normal force above `min_force` N).

    A force threshold, not mere presence of a contact: the fingers have a 1 mm contact margin, so
    an open finger resting next to the object produces a contact that carries no force.
    """
    return any(((g1 == geom and g2 in others) or (g2 == geom and g1 in others)) and f > min_force
               for g1, g2, f in contact_forces(model, data))


SCENES = {"pick_and_place": PickAndPlaceScene, "drawer": DrawerScene}
