"""SimEnv as a Robot: construction, errors, observations, determinism."""

import numpy as np
import pytest

from revertive.exceptions import ValidationError
from revertive.robot import Command, Observation, Robot
from revertive.sim import HumanCollision, SimEnv, ToolCollision, make
from revertive.taskspec import load_task_spec

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def pick_env():
    return make("pick_and_place", seed=0)


def test_env_is_a_robot(pick_env):
    assert isinstance(pick_env, Robot)
    assert pick_env.robot is pick_env
    obs = pick_env.reset(np.random.default_rng(1))
    assert isinstance(obs, Observation)
    assert obs.t == 0.0
    nxt = pick_env.observe()
    assert nxt.t == pytest.approx(1.0 / 200.0)
    assert pick_env.time() == pytest.approx(nxt.t)
    assert nxt.pose.shape == (7,) and nxt.wrench.shape == (6,)
    assert np.linalg.norm(nxt.pose[3:]) == pytest.approx(1.0)


@pytest.mark.parametrize("task", ["pick_and_place", "drawer"])
def test_perceive_has_every_goal_frame_of_the_task(task):
    env = make(task, seed=0)
    world = env.perceive()
    spec = load_task_spec(task)
    for node in spec.nodes.values():
        pose = node.goal.resolve(world)
        assert pose.shape == (7,) and np.all(np.isfinite(pose))
    assert np.allclose(world["start"], env.reset(np.random.default_rng(0)).pose)


def test_bad_arguments_name_the_problem():
    with pytest.raises(ValidationError, match="unknown simulated task 'juggling'"):
        make("juggling")
    with pytest.raises(ValidationError, match="whole multiple of timestep"):
        make("pick_and_place", rate_hz=200, timestep=0.003)
    with pytest.raises(ValidationError, match="wrench_bias must be 6"):
        make("pick_and_place", wrench_bias=[1.0, 2.0])
    env = make("pick_and_place", seed=0)
    with pytest.raises(ValidationError, match="node name must be a string or None"):
        env.set_active_node(3)
    with pytest.raises(ValidationError, match="disturbance node 'grip'"):
        env.set_disturbances([HumanCollision(node="grip")])
    with pytest.raises(ValidationError, match="link 'elbow' is not one of the arm bodies"):
        HumanCollision(node="pick", link="elbow")
    with pytest.raises(ValidationError, match="HumanCollision.force must be >= 0"):
        HumanCollision(node="pick", force=-3.0)
    with pytest.raises(ValidationError, match="ToolCollision.speed must be > 0"):
        ToolCollision(node="pick", speed=0.0)
    with pytest.raises(ValidationError, match="takes a revertive.robot.Command"):
        env.command(np.zeros(7))


def _rollout(env: SimEnv, n: int = 300) -> tuple[np.ndarray, np.ndarray]:
    """Move the arm down and sideways while recording samples and joint positions."""
    start = env.tcp_pose()
    goal = start.copy()
    goal[:3] += [0.05, -0.05, -0.08]
    env.command(Command(pose=goal, gripper="close"))
    xs, qs = [], []
    for _ in range(n):
        xs.append(env.observe().as_array())
        qs.append(env.data.qpos.copy())
    return np.array(xs), np.array(qs)


def test_same_seed_is_bit_identical_and_different_seeds_differ():
    kwargs = dict(wrench_noise=0.1, pose_noise=1e-4, disturbances=[
        HumanCollision(node="pre_pick", at=0.3)])
    runs = []
    for seed in (7, 7, 8):
        env = make("pick_and_place", seed=seed, **kwargs)
        env.set_active_node("pre_pick")
        runs.append((_rollout(env), env.perceive()["object"], env.disturbance_log()))
    (x1, q1), obj1, log1 = runs[0]
    (x2, q2), obj2, log2 = runs[1]
    (x3, q3), obj3, log3 = runs[2]
    assert np.array_equal(x1, x2) and np.array_equal(q1, q2)
    assert np.array_equal(obj1, obj2)
    assert log1 == log2 and len(log1) == 1
    assert not np.array_equal(x1, x3)
    assert not np.allclose(obj1[:3], obj3[:3], atol=1e-3)
    assert log1[0]["magnitude"] != log3[0]["magnitude"]


def test_same_seed_gives_identical_demonstrations():
    recs = [make("drawer", seed=3).demonstrate() for _ in range(2)]
    assert np.array_equal(recs[0].X, recs[1].X)
    assert np.array_equal(recs[0].t, recs[1].t)
    assert list(recs[0].skill) == list(recs[1].skill)
    other = make("drawer", seed=4).demonstrate()
    assert recs[0].metadata["layout"] != other.metadata["layout"]


def test_stop_holds_the_current_pose(pick_env):
    pick_env.reset(np.random.default_rng(0))
    goal = pick_env.tcp_pose()
    goal[:3] += [0.0, 0.0, -0.1]
    pick_env.command(Command(pose=goal))
    for _ in range(40):
        pick_env.observe()
    pick_env.stop()
    held = pick_env.tcp_pose()[:3]
    for _ in range(200):
        pick_env.observe()
    # The arm was moving when stopped: it overshoots a little, then settles where it was held.
    assert np.linalg.norm(pick_env.tcp_pose()[:3] - held) < 0.01


def test_stiffness_command_changes_compliance(pick_env):
    pick_env.command(Command(stiffness=300.0))
    assert pick_env.controller.stiffness == 300.0
    with pytest.raises(ValidationError, match="stiffness must be >= 0"):
        pick_env.command(Command(stiffness=-1.0))
    pick_env.command(Command(stiffness=800.0))


def test_sensor_bias_noise_and_perception_noise():
    quiet = make("pick_and_place", seed=2, wrench_noise=0.0, torque_noise=0.0,
                 perception_noise=0.0)
    biased = make("pick_and_place", seed=2, wrench_noise=0.0, torque_noise=0.0,
                  wrench_bias=[1, 2, 3, 0.1, 0.2, 0.3], perception_noise=0.01)
    w_quiet, w_biased = quiet.observe().wrench, biased.observe().wrench
    assert np.allclose(w_biased - w_quiet, [1, 2, 3, 0.1, 0.2, 0.3])
    true_obj = quiet.perceive()["object"][:3]
    errors = np.array([biased.perceive()["object"][:3] - true_obj for _ in range(200)])
    assert np.std(errors) == pytest.approx(0.01, rel=0.15)
    assert np.allclose(quiet.perceive()["object"], quiet.perceive()["object"])
    noisy = make("pick_and_place", seed=2, wrench_noise=0.5)
    forces = np.array([noisy.observe().wrench[:3] for _ in range(200)])
    assert np.std(forces[:, 0]) == pytest.approx(0.5, rel=0.2)


def test_other_rates_and_timesteps():
    env = make("drawer", seed=0, rate_hz=100, timestep=0.002)
    assert env.n_substeps == 5
    assert env.observe().t == pytest.approx(0.01)
    rec = env.demonstrate(until="pre_grip")
    assert np.allclose(np.diff(rec.t), 0.01)


def test_contacts_name_the_touching_bodies_with_their_force():
    env = make("pick_and_place", seed=0)
    env.reset(np.random.default_rng(0))
    for _ in range(40):
        env.observe()
    resting = env.contacts()
    assert [c.bodies for c in resting] == [("object", "world")] and not resting[0].robot
    mass = env.model.body("object").mass[0]
    assert resting[0].force == pytest.approx(mass * 9.81, rel=0.02)  # it carries its weight
    assert env.contacts(min_force=100.0) == []
    seen = []
    env.add_sample_callback(lambda obs: seen.append(env.contacts()))
    env.demonstrate()
    both = [s for s in seen if {("object", "panda0_leftfinger"), ("object", "panda0_rightfinger")}
            <= {c.bodies for c in s}]
    assert both and all(c.robot for s in both for c in s if "panda0_leftfinger" in c.bodies)
    # carried: the held object touches nothing but the fingers for part of the way, each finger
    # squeezing it harder than it weighs (the grip holds it by friction)
    carried = [s for s in both if ("object", "world") not in {c.bodies for c in s}]
    assert carried
    assert min(c.force for s in carried for c in s if c.robot) > mass * 9.81
    assert ("object", "world") in {c.bodies for c in seen[-1]}  # put down at the end
