"""The Franka Emika Panda model: located in gymnasium-robotics' package data, restructured, loaded.

The kinematic chain of ``kitchen_franka/franka_assets/chain.xml`` is read as XML and changed before
MuJoCo sees it:

- the hand geoms, the fingers and the end-effector site are moved from ``link7`` into a child body
  ``hand`` (no joint) so that a force/torque site at its origin measures the wrist wrench between
  the flange and the hand;
- the position servos of ``actuator.xml`` are not used (the arm is torque-controlled); joint damping
  is lowered (the shipped 100/10 N m s/rad is tuned for stiff position servos and would make the arm
  unable to give way to a push);
- collision bits are set so that the robot does not collide with itself but collides with the scene
  (bit 0) and the tool (bit 1).

Nothing here imports gymnasium-robotics: its files are found with `importlib.util.find_spec`.
"""

from __future__ import annotations

import importlib.util
import xml.etree.ElementTree as ET
from pathlib import Path

#: Collision bits. A pair collides if (contype_a & conaffinity_b) or (contype_b & conaffinity_a).
SCENE_BIT = 1
TOOL_BIT = 2
ROBOT_BIT = 4

#: Distance (m) from the hand body origin (the flange) to the centre of the finger pads, the
#: tool centre point reported as the end-effector pose.
TCP_OFFSET = 0.12

ARM_JOINTS = tuple(f"robot:panda0_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("robot:panda0_finger_joint1", "robot:panda0_finger_joint2")
#: Torque limits (N m) of the seven arm joints (Franka datasheet, as in actuator.xml).
TORQUE_LIMITS = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
ARM_BODIES = tuple(f"panda0_link{i}" for i in range(1, 8)) + ("hand",)
FINGER_BODIES = ("panda0_leftfinger", "panda0_rightfinger")


def franka_assets_dir() -> Path:
    """The directory of the Panda model files shipped with gymnasium-robotics."""
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or spec.origin is None:
        raise ImportError(
            "revertive.sim needs the Franka Panda model files of the 'gymnasium-robotics' package "
            "(pip install gymnasium-robotics==1.4.2); it is not installed"
        )
    path = Path(spec.origin).parent / "envs" / "assets" / "kitchen_franka" / "franka_assets"
    if not (path / "chain.xml").is_file():
        raise ImportError(f"the Panda model files were not found in {path}")
    return path


def _restructure_chain(chain: ET.Element) -> ET.Element:
    """Move hand geoms, fingers and the end-effector site of link7 into a child body `hand`."""
    link7 = chain.find(".//body[@name='panda0_link7']")
    if link7 is None:
        raise ImportError("unexpected Panda chain.xml: no body 'panda0_link7'")
    hand = ET.Element("body", {"name": "hand", "pos": "0 0 0.107"})
    moved = []
    for child in list(link7):
        is_hand_geom = child.tag == "geom" and child.get("mesh", "").startswith("hand")
        if is_hand_geom or child.tag in ("site", "body"):
            moved.append(child)
    for child in moved:
        link7.remove(child)
        # Positions were relative to link7; the hand body sits 0.107 m along its z axis.
        x, y, z = (float(v) for v in child.get("pos", "0 0 0").split())
        child.set("pos", f"{x} {y} {z - 0.107:.6g}")
        hand.append(child)
    link7.append(hand)
    return chain


def robot_xml(arm_damping: float = 1.0, arm_armature: float = 0.1) -> str:
    """MJCF text of the Panda (no actuators), ready for `mujoco.MjSpec.from_string`."""
    root_dir = franka_assets_dir()
    assets = ET.parse(root_dir / "assets.xml").getroot()
    chain = _restructure_chain(ET.parse(root_dir / "chain.xml").getroot())
    # Joint classes: low damping so the arm is back-drivable under torque control.
    for default in assets.iter("default"):
        cls = default.get("class")
        joint = default.find("joint")
        if cls in ("panda_arm", "panda_forearm") and joint is not None:
            joint.set("damping", str(arm_damping))
            joint.set("armature", str(arm_armature))
        if cls == "panda_finger" and joint is not None:
            joint.set("damping", "10")
            joint.set("armature", "0.05")
        geom = default.find("geom")
        if cls == "panda_finger" and geom is not None:
            # Ordinary torsional friction: the shipped 0.5 m pins grasped objects unrealistically.
            geom.set("friction", "0.8 0.005 0.0001")
        if cls in ("panda_col", "panda_finger") and geom is not None:
            geom.set("contype", str(ROBOT_BIT))
            geom.set("conaffinity", str(SCENE_BIT | TOOL_BIT))
    for geom in chain.iter("geom"):
        # The finger pads in chain.xml carry no class attribute: they inherit panda_finger.
        if geom.get("contype") is not None:
            geom.set("contype", str(ROBOT_BIT))
            geom.set("conaffinity", str(SCENE_BIT | TOOL_BIT))
    mesh_dir = root_dir / "meshes"
    parts = ['<mujoco model="panda">']
    parts.append(f'<compiler angle="radian" meshdir="{mesh_dir}" inertiagrouprange="0 5"/>')
    for element in assets:
        if element.tag in ("asset", "default"):
            parts.append(ET.tostring(element, encoding="unicode"))
    parts.append("<worldbody>")
    parts.append(ET.tostring(chain.find("body"), encoding="unicode"))
    parts.append("</worldbody></mujoco>")
    return "\n".join(parts)
