"""Wrench sources: the joint-torque estimate against the wrist F/T site; the paper regime's stream."""

import json
from pathlib import Path

import numpy as np
import pytest

from revertive.exceptions import ValidationError
from revertive.sim import HumanCollision, ToolCollision, make

DATA = Path(__file__).parent / "data"


def _world_forces(env, push, seconds):
    """Per sample: external force on the hand (world frame) from the F/T site and the estimate."""
    env.set_disturbances([push])
    env.set_active_node(push.node)
    ft, jt = [], []
    for _ in range(int(seconds * env.rate_hz)):
        env.observe()
        rot = env.data.site_xmat[env._ft_site].reshape(3, 3)
        ft.append(rot @ env.true_wrench()[:3])
        jt.append(rot @ env.joint_torque_wrench()[:3])
    return np.array(ft), np.array(jt)


def test_the_joint_torque_estimate_matches_a_push_on_the_hand():
    env = make("pick_and_place", seed=9001)
    push = HumanCollision(node="pre_pick", at=0.1, force=60.0, duration=1.0, link="hand",
                          direction=(0.0, 1.0, 0.0))
    ft, jt = _world_forces(env, push, seconds=0.6)
    peak = int(np.argmax(np.abs(ft[:, 1])))
    assert ft[peak, 1] > 40.0
    np.testing.assert_allclose(jt[peak], ft[peak], atol=0.1 * ft[peak, 1])


def test_a_push_on_the_elbow_shows_in_the_joint_torque_estimate_not_at_the_wrist():
    env = make("pick_and_place", seed=9001)
    push = HumanCollision(node="pre_pick", at=0.1, force=60.0, duration=1.0, link="panda0_link4",
                          direction=(0.0, 1.0, 0.0))
    ft, jt = _world_forces(env, push, seconds=0.6)
    assert np.abs(ft).max() < 1.0
    assert np.linalg.norm(jt, axis=1).max() > 8.0


def test_joint_torque_readings_carry_their_bias_and_unknown_sources_are_refused():
    quiet = make("pick_and_place", seed=9002, wrench_source="joint_torque", joint_torque_noise=0.0)
    biased = make("pick_and_place", seed=9002, wrench_source="joint_torque", joint_torque_noise=0.0,
                  joint_torque_bias=[0, 0, 0, 0, 0, 0, 0.5])
    a, b = quiet.observe().wrench, biased.observe().wrench
    assert np.linalg.norm(a) < 0.05 and np.linalg.norm(b - a) > 0.5
    with pytest.raises(ValidationError, match="wrench_source.*'ft', 'joint_torque'"):
        make("pick_and_place", wrench_source="wrist")
    with pytest.raises(ValidationError, match="joint_torque_bias must be 7"):
        make("pick_and_place", joint_torque_bias=[0.0] * 6)


def _stream():
    # Regenerate data/paper_regime_stream.json only on purpose: it pins the paper regime.
    out = []
    for task in ("pick_and_place", "drawer"):
        env = make(task, seed=9123)
        push_node, strike_node = (("pre_place", "pick") if task == "pick_and_place"
                                  else ("pull_to_open", "grip"))
        rec = env.demonstrate([HumanCollision(node=push_node, at=0.5, force=80.0),
                               ToolCollision(node=strike_node, at=0.3, speed=0.8, link="hand")])
        out.append(rec.X[::100].round(10).tolist())
        out.append([float(env.success())])
    return out


def test_the_paper_regime_observation_stream_is_unchanged():
    import mujoco

    expected = json.loads((DATA / "paper_regime_stream.json").read_text())
    got = _stream()
    for e, g in zip(expected, got, strict=True):
        np.testing.assert_allclose(
            np.array(g), np.array(e), rtol=0, atol=1e-8,
            err_msg=f"recorded with MuJoCo 4.1.0, run with {mujoco.__version__}")


def test_unstable_physics_steps_are_counted():
    import mujoco

    from revertive.sim import make

    env = make("pick_and_place", seed=1)
    env.reset()
    assert env.n_unstable_steps() == 0
    env.data.qvel[:] = 1e12  # a blown-up contact: MuJoCo warns and resets the state
    mujoco.mj_step(env.model, env.data)
    assert env.n_unstable_steps() >= 1
    env.reset()
    assert env.n_unstable_steps() == 0
