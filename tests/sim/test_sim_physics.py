"""Physical behaviour: compliance under a push, wrist F/T readings, knocked-out objects, tools."""

import numpy as np
import pytest

from revertive.sim import HumanCollision, ToolCollision, make

pytestmark = pytest.mark.sim


def _push_and_watch(env, push, seconds=3.0):
    env.set_active_node(push.node)
    env.set_disturbances([push])
    p0 = env.tcp_pose()[:3]
    dev, forces = [], []
    for _ in range(int(seconds * env.rate_hz)):
        obs = env.observe()
        dev.append(env.tcp_pose()[:3] - p0)
        rot = env.data.site_xmat[env._ft_site].reshape(3, 3)
        forces.append(rot @ obs.wrench[:3])  # external force on the hand, world frame
    return np.array(dev), np.array(forces)


def test_a_30N_push_on_the_hand_deflects_by_centimetres_and_the_arm_returns():
    env = make("pick_and_place", seed=0, wrench_noise=0.0, torque_noise=0.0)
    push = HumanCollision(node="pre_pick", at=0.2, force=30.0, duration=0.3, link="hand",
                          direction=(0.0, 1.0, 0.0))
    dev, forces = _push_and_watch(env, push)
    distance = np.linalg.norm(dev, axis=1)
    assert 0.01 < distance.max() < 0.08  # centimetres, not millimetres and not a flail
    assert dev[np.argmax(distance), 1] > 0  # it gives way in the push direction
    assert distance[-1] < 0.002
    (log,) = env.disturbance_log()
    assert log["onset"] == pytest.approx(0.2, abs=0.006)
    assert log["kind"] == "human_collision" and log["link"] == "hand" and log["magnitude"] == 30.0


def test_a_push_on_the_hand_reads_as_an_external_force_in_its_direction():
    env = make("pick_and_place", seed=0, wrench_noise=0.0, torque_noise=0.0)
    push = HumanCollision(node="pre_pick", at=0.0, force=30.0, duration=0.5, link="hand",
                          direction=(0.0, 1.0, 0.0))
    _, forces = _push_and_watch(env, push, seconds=0.5)
    peak = forces[np.argmax(np.abs(forces[:, 1]))]
    # The push is applied at the hand's centre of mass, beyond the sensor: the sensor feels it
    # (minus the part that accelerates the hand itself).
    assert 15.0 < peak[1] <= 31.0
    assert abs(peak[0]) < 5.0


def test_held_object_weight_is_read_within_5_percent():
    env = make("pick_and_place", seed=3, wrench_noise=0.05)
    env.demonstrate(until="pre_pick_again")
    env.stop()
    samples = [env.observe().wrench for _ in range(200)]
    mean = np.mean(samples[100:], axis=0)  # a still second half
    weight = env.scene.object_mass * 9.81
    assert np.linalg.norm(mean[:3]) == pytest.approx(weight, rel=0.05)
    # It pulls along the approach axis (hand z points down).
    assert mean[2] == pytest.approx(weight, rel=0.05)


def test_without_hand_compensation_the_hand_weight_shows():
    env = make("pick_and_place", seed=0, wrench_noise=0.0, torque_noise=0.0,
               compensate_hand_weight=False)
    hand = env.model.body_subtreemass[env._hand_body] * 9.81
    assert np.linalg.norm(env.observe().wrench[:3]) == pytest.approx(hand, rel=0.02)


def test_a_strong_push_in_transport_knocks_the_object_out():
    env = make("pick_and_place", seed=0)
    push = HumanCollision(node="pre_place", at=1.0, force=400.0, duration=0.3, link="hand",
                          direction=(1.0, 0.0, 0.0))
    rec = env.demonstrate([push])
    assert not env.success()
    assert rec.metadata["outcome"]["distance_to_zone"] > env.scene.place_tolerance
    kinds = [e["type"] for e in rec.events]
    assert "human_collision" in kinds


def test_a_tool_swung_at_the_hand_hits_it():
    env = make("pick_and_place", seed=1)
    rec = env.demonstrate([ToolCollision(node="pre_place", at=0.8, speed=1.0, link="hand")])
    (log,) = env.disturbance_log()
    assert log["kind"] == "tool_collision" and log["node"] == "pre_place"
    assert log["peak_contact_force"] > 10.0  # a real contact, computed by the solver
    during = (rec.t >= log["onset"]) & (rec.t <= log["onset"] + log["duration"])
    quiet = rec.skill == "pre_place"
    force = np.linalg.norm(rec.X[:, 7:10], axis=1)
    assert force[during].max() > 3 * np.percentile(force[quiet & ~during], 95)


def test_disturbances_fire_only_in_their_node_and_only_once():
    env = make("pick_and_place", seed=0)
    env.set_disturbances([HumanCollision(node="pick", at=0.1, force=40.0, duration=0.1)])
    env.set_active_node("pre_pick")
    for _ in range(60):
        env.observe()
    assert env.disturbance_log() == []
    env.set_active_node("pick")
    for _ in range(60):
        env.observe()
    assert len(env.disturbance_log()) == 1
    env.set_active_node("pick")  # a re-execution after a revert: already fired
    for _ in range(60):
        env.observe()
    assert len(env.disturbance_log()) == 1
    env.reset(np.random.default_rng(0))  # kept across resets, fired again in the new trial
    assert env.disturbance_log() == []
    env.set_active_node("pick")
    for _ in range(60):
        env.observe()
    assert len(env.disturbance_log()) == 1


def test_tool_parks_after_its_sweep_and_random_fields_are_in_range():
    env = make("pick_and_place", seed=4)
    env.set_disturbances([ToolCollision(node="pre_pick")])
    env.set_active_node("pre_pick")
    for _ in range(int(2.5 * env.rate_hz)):
        env.observe()
    (log,) = env.disturbance_log()
    assert 0.4 <= log["magnitude"] <= 1.0 and log["unit"] == "m/s"
    assert log["duration"] == pytest.approx(0.6 / log["magnitude"])
    assert 0.15 * 2.5 <= log["at"] <= 0.75 * 2.5
    assert env.tool_position[2] < -1.0  # parked under the table again


def test_one_push_per_node_run_and_overlapping_pushes_add_up():
    pushes = [HumanCollision(node="pick", at=0.0, force=20.0, duration=0.4, link="hand",
                             direction=(1.0, 0.0, 0.0)) for _ in range(2)]
    env = make("pick_and_place", seed=0, wrench_noise=0.0, torque_noise=0.0)
    env.set_disturbances(pushes)
    env.set_active_node("pick")
    for _ in range(5):
        env.observe()
    assert len(env.disturbance_log()) == 1  # the second waits for the node's next run
    env.set_active_node("pick")  # the node restarts while the first push still acts
    for _ in range(40):  # to the peak of the raised cosine
        env.observe()
    assert env.data.xfrc_applied[env._hand_body, 0] == pytest.approx(40.0, rel=0.03)
    assert len(env.disturbance_log()) == 2


def test_reachable_rejects_goals_off_the_table_or_beyond_reach():
    env = make("pick_and_place", seed=0)
    assert env.reachable(env.perceive()["object"])
    assert not env.reachable(np.array([0.5, 0.0, -2.0, 0, 0, 0, 1.0]))  # fell off the table
    assert not env.reachable(np.array([1.2, 0.7, 0.05, 0, 0, 0, 1.0]))  # far corner of the table
    assert not env.reachable(np.array([np.nan, 0.0, 0.1, 0, 0, 0, 1.0]))
