"""Motion generators: DMP accuracy and shape, interpolation, persistence."""

from __future__ import annotations

import json

import numpy as np
import pytest

from revertive.exceptions import FileFormatError, NotFittedError, ValidationError
from revertive.skills import (
    DMPMotion,
    InterpolatedMotion,
    minimum_jerk,
    motion_from_dict,
    quaternion_slerp,
)


def rot_z(angle: float) -> np.ndarray:
    return np.array([0.0, 0.0, np.sin(angle / 2), np.cos(angle / 2)])


def demo(n: int = 401, duration: float = 2.0, bump: float = 0.08):
    """A reach with a lift in the middle (z bump) and a 60 degree turn about z."""
    T = np.linspace(0.0, duration, n)
    s = minimum_jerk(T / duration)
    Y = np.zeros((n, 7))
    Y[:, 0] = 0.4 + 0.3 * s
    Y[:, 1] = -0.1 + 0.2 * s
    Y[:, 2] = 0.2 + bump * np.sin(np.pi * s)
    Y[:, 3:] = quaternion_slerp(rot_z(0.0), rot_z(np.pi / 3), s)
    return T, Y


def chord_profile(P: np.ndarray, n: int = 50) -> np.ndarray:
    """Deviation from the start-end chord (m), sampled at n evenly spaced chord fractions."""
    a, b = P[0], P[-1]
    u = (b - a) / np.linalg.norm(b - a)
    s = (P - a) @ u / np.linalg.norm(b - a)
    dev = (P - a) - np.outer((P - a) @ u, u)
    grid = np.linspace(0.02, 0.98, n)
    order = np.argsort(s)
    return np.stack([np.interp(grid, s[order], dev[order, k]) for k in range(3)], axis=1)


@pytest.mark.parametrize("shift", [(0.05, 0.05, -0.03), (-0.10, 0.08, 0.05), (0.15, -0.10, 0.0)])
def test_dmp_from_one_demo_reaches_a_new_goal_and_keeps_the_shape(shift):
    T, Y = demo()
    m = DMPMotion().imitate(T, Y)
    start = Y[0].copy()
    start[:3] += [0.02, -0.03, 0.01]
    goal = Y[-1].copy()
    goal[:3] += shift
    goal[3:] = rot_z(np.pi / 2)
    _, P = m.configure(start=start, goal=goal).open_loop()
    assert np.allclose(P[0], start)
    assert np.linalg.norm(P[-1, :3] - goal[:3]) < 0.005
    # orientation reached too: angle between quaternions below 1 degree
    assert 2 * np.degrees(np.arccos(min(1.0, abs(P[-1, 3:] @ goal[3:])))) < 1.0
    demo_dev, new_dev = chord_profile(Y[:, :3]), chord_profile(P[:, :3])
    corr = np.corrcoef(demo_dev[:, 2], new_dev[:, 2])[0, 1]
    assert corr > 0.95
    peak_demo = np.abs(demo_dev).max()
    assert abs(np.abs(new_dev).max() - peak_demo) < 0.3 * peak_demo
    # a plain straight-line motion to that goal would not have this shape
    _, L = InterpolatedMotion(2.0).configure(start, goal).open_loop()
    assert np.abs(chord_profile(L[:, :3])).max() < 1e-6


def test_dmp_reproduces_the_demo_with_its_own_start_and_goal():
    T, Y = demo()
    _, P = DMPMotion().imitate(T, Y).configure(start=Y[0], goal=Y[-1]).open_loop()
    err = np.linalg.norm(P[:, :3] - np.array([np.interp(np.linspace(0, 2, len(P)), T, Y[:, k]) for k in range(3)]).T,
                         axis=1)
    assert err.max() < 0.01


def test_dmp_from_several_demos_averages_them():
    (T1, Y1), (T2, Y2) = demo(bump=0.06), demo(n=301, duration=2.4, bump=0.10)
    m = DMPMotion().imitate([T1, T2], [Y1, Y2])
    assert m.n_demonstrations_ == 2 and np.isclose(m.execution_time_, 2.2)
    _, P = m.configure(start=Y1[0], goal=Y1[-1]).open_loop()
    peak = np.abs(chord_profile(P[:, :3])).max()
    assert 0.06 < peak < 0.10  # between the two demonstrations' lifts


def test_dmp_errors():
    with pytest.raises(NotFittedError):
        DMPMotion().configure(start=np.r_[0, 0, 0, 0, 0, 0, 1.0], goal=np.r_[1, 0, 0, 0, 0, 0, 1.0])
    T, Y = demo()
    with pytest.raises(ValidationError, match=r"sequence 0 has shape \(401, 6\), expected \(n, 7\)"):
        DMPMotion().imitate(T, Y[:, :6])
    with pytest.raises(ValidationError, match=r"demonstration 0: T has shape \(400,\)"):
        DMPMotion().imitate(T[:-1], Y)
    m = DMPMotion().imitate(T, Y)
    with pytest.raises(ValidationError, match=r"goal has shape \(3,\)"):
        m.configure(goal=np.zeros(3))


def test_dmp_json_round_trip():
    T, Y = demo()
    m = DMPMotion(n_weights_per_dim=12).imitate(T, Y)
    m2 = motion_from_dict(json.loads(json.dumps(m.to_dict())))
    goal = Y[-1] + np.r_[0.05, 0, 0, 0, 0, 0, 0]
    _, P1 = m.configure(start=Y[0], goal=goal).open_loop()
    _, P2 = m2.configure(start=Y[0], goal=goal).open_loop()
    assert np.allclose(P1, P2)
    with pytest.raises(FileFormatError, match="weights_ has shape"):
        d = m.to_dict()
        d["fitted"]["weights_"] = [0.0] * 5
        motion_from_dict(d, "x.json")


def test_minimum_jerk_motion_boundary_conditions():
    start = np.r_[0.4, 0.0, 0.3, rot_z(0.0)]
    goal = np.r_[0.6, 0.1, 0.2, rot_z(np.pi / 2)]
    m = InterpolatedMotion(duration=1.0, dt=0.001).configure(start, goal)
    T, P = m.open_loop()
    v = np.gradient(P[:, :3], T, axis=0)
    assert np.allclose(P[0], start) and np.allclose(P[-1], goal)
    assert np.linalg.norm(v[0]) < 1e-2 and np.linalg.norm(v[-1]) < 1e-2
    # peak speed of a minimum-jerk profile is 1.875 * distance / duration, at mid-time
    assert np.isclose(np.linalg.norm(v, axis=1).max(), 1.875 * np.linalg.norm(goal[:3] - start[:3]), rtol=1e-3)
    mid = m.sample(0.5)
    assert np.allclose(mid[3:], rot_z(np.pi / 4), atol=1e-6)  # slerp half-way
    assert np.allclose(m.step(), m.sample(0.001))


def test_cubic_profile_passes_through_via_points():
    start = np.r_[0.0, 0.0, 0.0, 0, 0, 0, 1.0]
    goal = np.r_[1.0, 0.0, 0.0, 0, 0, 0, 1.0]
    m = InterpolatedMotion(duration=2.0, profile="cubic", via=[[0.0, 0.0, 0.2]]).configure(start, goal)
    assert np.allclose(m.sample(1.0)[:3], [0.5, 0.0, 0.2])
    assert np.allclose(m.sample(2.0), goal)
    with pytest.raises(ValidationError, match="profile must be"):
        InterpolatedMotion(profile="linear").configure(start, goal)


def test_slerp_short_way_and_unit_norm():
    q = quaternion_slerp(rot_z(0.1), -rot_z(0.3), np.linspace(0, 1, 5))
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    assert np.allclose(np.abs(q[2]), np.abs(rot_z(0.2)))


def test_raw_dmp_retargeting_also_reaches_the_goal():
    T, Y = demo()
    m = DMPMotion(generalization="raw").imitate(T, Y)
    goal = Y[-1] + np.r_[0.1, -0.05, 0.03, 0, 0, 0, 0]
    _, P = m.configure(start=Y[0], goal=goal).open_loop()
    assert np.linalg.norm(P[-1, :3] - goal[:3]) < 0.005
