"""The scripted FakeRobot used by the executor tests."""

from __future__ import annotations

import numpy as np

from revertive.robot import Command, Robot
from revertive.testing import FakeRobot, WrenchBurst


def test_fake_robot_is_a_robot_and_tracks_commands_first_order():
    r = FakeRobot(dt=0.01, tracking_time=0.05)
    assert isinstance(r, Robot)
    obs0 = r.reset(np.random.default_rng(0))
    target = obs0.pose.copy()
    target[0] += 0.1
    r.command(Command(pose=target))
    xs = [r.observe().pose[0] - obs0.pose[0] for _ in range(50)]
    assert np.isclose(xs[0], 0.1 * 0.2)  # dt / tracking_time of the error per sample
    assert np.all(np.diff(xs) > 0) and abs(xs[-1] - 0.1) < 1e-4
    assert np.isclose(r.time(), 0.5)
    r.stop()
    assert np.allclose(r.target, r.pose)


def test_bursts_are_timed_from_the_active_node_and_fire_once():
    burst = WrenchBurst(node="pick", after=0.05, duration=0.03, wrench=(0, 0, 20.0, 0, 0, 0))
    r = FakeRobot(bursts=[burst])
    r.reset(np.random.default_rng(0))
    forces = [r.observe().wrench[2] for _ in range(10)]
    assert max(forces) == 0.0  # pick not active yet
    r.set_active_node("pick")
    forces = [r.observe().wrench[2] for _ in range(20)]
    assert forces.count(20.0) == 3 and forces[4] == 20.0
    r.set_active_node("pick")
    assert max(r.observe().wrench[2] for _ in range(20)) == 0.0


def test_grasp_carry_release_and_knock_out():
    obj = np.r_[0.4, 0.0, 0.5, 0, 0, 0, 1.0]
    r = FakeRobot({"object": obj}, bursts=[WrenchBurst(node="carry", after=0.02, drop_object=True)])
    r.reset(np.random.default_rng(0))
    r.command(Command(gripper="close"))
    assert r.holding
    r.command(Command(pose=obj + np.r_[0.1, 0, 0, 0, 0, 0, 0]))
    for _ in range(3):
        r.observe()
    assert np.allclose(r.perceive()["object"][:3], r.pose[:3])  # carried
    r.set_active_node("carry")
    for _ in range(5):
        r.observe()
    assert not r.holding and r.perceive()["object"][2] == 0.0  # knocked out to the table
    noisy = FakeRobot(noise=1.0)
    a = [noisy.reset(np.random.default_rng(3)) and noisy.observe().wrench for _ in range(2)]
    assert np.allclose(a[0], a[1]) and not np.allclose(a[0], 0)  # seeded noise


def test_per_channel_follows_the_channel_layout():
    from revertive.robot import CHANNELS, per_channel

    values = dict(zip(CHANNELS, per_channel(position=1.0, orientation=2.0, force=3.0, torque=4.0),
                      strict=True))
    assert [values[c] for c in ("x", "qw", "fz", "tx")] == [1.0, 2.0, 3.0, 4.0]
    assert values["qx"] == values["qy"] == 2.0 and values["tz"] == 4.0
