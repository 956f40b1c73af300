"""StandUp: the waypoints that right a fallen cylinder (geometry only; the simulator test runs them)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from revertive.exceptions import ValidationError
from revertive.skills.standup import StandUp

TOP_DOWN = np.array([0.4, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0])  # hand z axis pointing down, fingers along y


def lying(yaw: float, top: int, at=(0.5, -0.2, 0.03)) -> np.ndarray:
    q = (Rotation.from_euler("z", yaw) * Rotation.from_euler("y", top * np.pi / 2)).as_quat()
    return np.r_[at, q]


@pytest.mark.parametrize("yaw", [0.0, 0.7, 1.6, -2.4, 3.1])
@pytest.mark.parametrize("top", [1, -1])
def test_grasp_across_the_axis_and_a_quarter_turn_that_puts_the_top_up(yaw, top):
    cyl = lying(yaw, top)
    wps = StandUp(radius=0.03, half_height=0.05).waypoints(cyl, TOP_DOWN)
    above, grasp, lift, turned, carried, down, back, clear = wps
    axis = Rotation.from_quat(cyl[3:]).apply([0, 0, 1])
    g = Rotation.from_quat(grasp.pose[3:])
    assert abs(np.dot(g.apply([0, 1, 0]), axis)) < 1e-9  # fingers close across the cylinder
    assert g.apply([0, 0, 1])[2] == pytest.approx(-1.0)  # from above
    assert np.allclose(grasp.pose[:3], cyl[:3]) and grasp.gripper == "close"
    assert above.gripper_before == "open" and down.gripper == "open"
    # the hand's turn from grasp to put-down carries the cylinder's top to the vertical
    turn = Rotation.from_quat(turned.pose[3:]) * g.inv()
    assert np.allclose(turn.apply(axis), [0, 0, 1], atol=1e-9)
    # set down on its base: the grasped middle half_height (+ clearance) above the table
    assert down.pose[2] == pytest.approx(0.0 + 0.05 + 0.008)
    assert lift.pose[2] - cyl[2] == pytest.approx(0.15)
    # backs away along its (now horizontal) approach axis, then clears upwards
    approach = Rotation.from_quat(down.pose[3:]).apply([0, 0, 1])
    assert abs(approach[2]) < 1e-9
    assert np.allclose(back.pose[:3], down.pose[:3] - 0.12 * approach)
    assert clear.pose[2] > back.pose[2]
    assert np.allclose(carried.pose, np.r_[cyl[:2], lift.pose[2], turned.pose[3:]])  # set down where it lay
    # the smaller of the two turns about the vertical that align the fingers
    yaw_turn = (g * Rotation.from_quat(TOP_DOWN[3:]).inv()).magnitude()
    assert yaw_turn <= np.pi / 2 + 1e-9


def test_it_can_be_carried_to_where_it_stood_before_it_fell():
    cyl = lying(0.4, 1)
    wps = StandUp(radius=0.03, half_height=0.05).waypoints(cyl, TOP_DOWN, place_at=[0.55, -0.15, 0.05])
    turned, carried, down = wps[3:6]
    assert np.allclose(carried.pose[:3], [0.55, -0.15, turned.pose[2]])
    assert np.allclose(down.pose[:3], [0.55, -0.15, 0.058]) and down.gripper == "open"
    with pytest.raises(ValidationError, match="place_at"):
        StandUp(0.03, 0.05).waypoints(cyl, TOP_DOWN, place_at=[np.nan, 0.0])


def test_a_cylinder_that_does_not_lie_and_bad_dimensions_are_rejected():
    upright = np.r_[0.5, -0.2, 0.05, 0.0, 0.0, 0.0, 1.0]
    with pytest.raises(ValidationError, match="not lying"):
        StandUp(0.03, 0.05).waypoints(upright, TOP_DOWN)
    with pytest.raises(ValidationError, match="shape"):
        StandUp(0.03, 0.05).waypoints(upright[:3], TOP_DOWN)
    with pytest.raises(ValidationError, match="radius"):
        StandUp(-0.03, 0.05)
    with pytest.raises(ValidationError, match="lift"):
        StandUp(0.03, 0.2, lift=0.1)


def test_the_task_file_declares_the_remedy_and_round_trips():
    from revertive.task import TaskGraph, load_task
    from revertive.taskspec import parse_task_spec

    task = load_task("pick_and_place")
    remedy = task["pre_pick"].requires.stand_up
    assert remedy == StandUp(radius=0.03, half_height=0.05)
    again = TaskGraph.from_spec(parse_task_spec(task.to_toml(), "again.toml"))
    assert again["pre_pick"].requires == task["pre_pick"].requires
    toml = task.to_toml()
    line = next(x for x in toml.splitlines() if "stand_up" in x)
    for bad, match in ((line.replace("radius", "radios"), "unknown key"),
                       (line.replace("half_height = 0.05", "half_height = -1"), "half_height"),
                       (line.replace(", half_height = 0.05", ""), "radius and half_height")):
        with pytest.raises(ValidationError, match=match):
            TaskGraph.from_spec(parse_task_spec(toml.replace(line, bad), "bad.toml"))


@pytest.mark.parametrize("radius", [0.027, 0.03, 0.033, 0.045])
def test_the_grasp_stops_the_fingertips_above_the_surface(radius):
    cyl = lying(0.7, 1, at=(0.5, -0.2, radius))  # lying on a table at z = 0
    plain = StandUp(radius, 0.05).waypoints(cyl, TOP_DOWN)[1]
    minded = StandUp(radius, 0.05, fingertip_depth=0.033).waypoints(cyl, TOP_DOWN)
    assert np.allclose(plain.pose[:3], cyl[:3])  # without it: the tool-centre point at the axis
    grasp = minded[1].pose
    # fingertips 3.3 cm below the tool-centre point end `clearance` (8 mm) above the table, or
    # the grasp stays at the axis where that is already high enough (a thick cylinder)
    assert grasp[2] == pytest.approx(max(radius, 0.033 + 0.008))
    assert np.allclose(grasp[:2], cyl[:2]) and np.allclose(grasp[3:], plain.pose[3:])
    # the rest of the motion is unchanged
    for a, b in zip(minded[2:], StandUp(radius, 0.05).waypoints(cyl, TOP_DOWN)[2:], strict=True):
        assert np.allclose(a.pose, b.pose)
    with pytest.raises(ValidationError, match="fingertip_depth"):
        StandUp(radius, 0.05, fingertip_depth=-0.01)
    assert "fingertip_depth" not in StandUp(radius, 0.05).to_dict()  # task dicts as before
    assert StandUp(radius, 0.05, fingertip_depth=0.033).to_dict()["fingertip_depth"] == 0.033
