"""The collision reflex, per-reset physics draws, sensor drift and the hard regime's schedules."""

import numpy as np
import pytest

from revertive.exceptions import ValidationError
from revertive.robot import Command
from revertive.sim import HumanCollision, make
from revertive.sim.realism import CollisionReflex, PhysicsRanges, SensorDrift


def _pushed(force, seconds=0.6, reflex=None, contact=False, **options):
    reflex = reflex or CollisionReflex(force_threshold=30.0, torque_threshold=100.0)
    env = make("pick_and_place", seed=9003, wrench_noise=0.0, torque_noise=0.0, reflex=reflex, **options)
    env.expect_contact(contact)
    env.set_disturbances([HumanCollision(node="pre_pick", at=0.05, force=force, duration=0.3,
                                         link="hand", direction=(0.0, 1.0, 0.0))])
    env.set_active_node("pre_pick")
    observations = [env.observe() for _ in range(int(seconds * env.rate_hz))]
    return env, observations


def test_the_reflex_stays_off_below_its_threshold():
    env, observations = _pushed(20.0)
    assert max(np.linalg.norm(o.wrench[:3]) for o in observations) > 10.0
    assert not any(o.reflex_active for o in observations) and env.reflex_log() == []


def test_the_reflex_stops_the_arm_above_its_threshold_until_it_is_recovered():
    env, observations = _pushed(50.0)
    first = next(i for i, o in enumerate(observations) if o.reflex_active)
    assert all(o.reflex_active for o in observations[first:])
    (entry,) = env.reflex_log()
    assert entry["force"] > 30.0 and entry["node"] == "pre_pick" and entry["recovered"] is None
    held = env._target_pos.copy()
    away = env.tcp_pose()
    away[0] += 0.1
    env.command(Command(pose=away))  # ignored while the reflex holds
    for _ in range(200):
        env.observe()
    assert np.linalg.norm(env.tcp_pose()[:3] - held) < 0.01
    env.recover_from_reflex()
    assert not env.reflex_active and env.reflex_log()[0]["recovered"] is not None
    start = env.tcp_pose()[:3]
    env.command(Command(pose=away))
    for _ in range(200):
        obs = env.observe()
    assert not obs.reflex_active
    assert env.tcp_pose()[0] - start[0] > 0.05


def test_a_contact_motion_raises_the_reflex_thresholds_only_while_it_runs():
    reflex = CollisionReflex(force_threshold=30.0, torque_threshold=100.0, contact_force_threshold=80.0)
    env, observations = _pushed(50.0, reflex=reflex, contact=True)
    assert max(np.linalg.norm(o.wrench[:3]) for o in observations) > 30.0
    assert not any(o.reflex_active for o in observations) and env.reflex_log() == []
    env, observations = _pushed(50.0, reflex=reflex, contact=False)  # the same push, no contact declared
    assert any(o.reflex_active for o in observations)
    assert env.reflex_log()[0]["contact_expected"] is False
    env, observations = _pushed(120.0, reflex=reflex, contact=True)  # above the contact threshold
    assert any(o.reflex_active for o in observations) and env.reflex_log()[0]["contact_expected"]
    assert reflex.thresholds(True) == (80.0, 100.0) and reflex.thresholds() == (30.0, 100.0)
    with pytest.raises(ValidationError, match="contact_force_threshold"):
        CollisionReflex(force_threshold=45.0, contact_force_threshold=40.0)


RANGES = PhysicsRanges(object_mass=(0.3, 0.55), object_friction=(0.4, 0.7),
                       object_radius=(0.027, 0.033), object_half_height=(0.045, 0.055),
                       grip_force=(5.5, 8.0), stiffness=(650.0, 950.0))


def test_physics_draws_stay_in_their_ranges_and_follow_the_seed():
    a = make("pick_and_place", seed=9004, physics=RANGES)
    b = make("pick_and_place", seed=9004, physics=RANGES)
    c = make("pick_and_place", seed=9005, physics=RANGES)
    assert a.drawn_physics == b.drawn_physics != c.drawn_physics
    for name, value in a.drawn_physics.items():
        lo, hi = getattr(RANGES, name)
        assert lo <= value <= hi, name
    values = a.drawn_physics
    geom = a.scene._obj_geom
    assert a.model.geom_size[geom, 0] == values["object_radius"]
    assert a.model.body_mass[a.scene._obj_body] == pytest.approx(values["object_mass"])
    assert a.model.actuator_forcerange[a._finger_act[0], 1] == values["grip_force"]
    assert a.controller.stiffness == values["stiffness"]
    assert a.perceive()["object"][2] == pytest.approx(values["object_half_height"], abs=0.003)
    with pytest.raises(ValidationError, match="PhysicsRanges.grip_force must be"):
        PhysicsRanges(grip_force=(8.0, 5.0))


def test_the_wrench_bias_drifts_reproducibly():
    def run(seed):
        env = make("pick_and_place", seed=seed, wrench_noise=0.0, torque_noise=0.0,
                   drift=SensorDrift(force_rate=0.5, torque_rate=0.05))
        return np.array([env.observe().wrench for _ in range(400)])

    w = run(9006)
    np.testing.assert_array_equal(w, run(9006))
    assert np.abs(w[-1, :3] - w[0, :3]).max() > 0.1  # 2 s at 0.5 N / sqrt(s)
    assert np.abs(np.diff(w[:, :3], axis=0)).max() < 0.2  # 0.035 N per sample: no jumps


def test_a_follower_fires_after_its_leader_whatever_node_runs():
    env = make("pick_and_place", seed=9007)
    env.set_disturbances([
        HumanCollision(node="pre_pick", at=0.1, force=10.0, duration=0.1, link="hand"),
        HumanCollision(node="pick", force=10.0, duration=0.1, link="panda0_link4", follows=0.3),
        HumanCollision(node="revert:pre_pick", at=0.1, force=10.0, duration=0.1, link="hand"),
    ])
    env.set_active_node("pre_pick")
    for _ in range(120):
        env.observe()
    log = env.disturbance_log()
    assert len(log) == 2  # no revert ran
    assert log[1]["onset"] - log[0]["onset"] == pytest.approx(0.3, abs=0.006)
    assert log[1]["node"] == "pre_pick"
    with pytest.raises(ValidationError, match="first disturbance cannot follow"):
        env.set_disturbances([HumanCollision(node="pick", follows=0.3)])
    drawer = make("drawer", seed=9007)
    with pytest.raises(ValidationError, match="'object', which the drawer scene does not have"):
        drawer.set_disturbances([HumanCollision(node="grip", link="object")])
