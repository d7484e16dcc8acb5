"""URDF models for the robot bottle-opening scene (thesis §4.3.4): arm + hand, and bottle.

The hand itself is :mod:`services.sim.hand`. pybullet cannot attach one URDF to another, so
:func:`write_arm_with_hand` merges the hand into pybullet_data's KUKA iiwa model at the flange
and writes the result to a directory the caller owns; the bottle is generated per bottle
height by :func:`bottle_urdf`. Lengths in m, masses in kg.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import pybullet_data

from services.sim.bottle.catalogue import CAPS
from services.sim.hand import hand_urdf_path

__all__ = [
    "BottleGeometry",
    "FLANGE_OFFSET_M",
    "MOUNT_RANGE_RAD",
    "bottle_urdf",
    "write_arm_with_hand",
]

# Joint 7's frame to the flange face of the iiwa (the link_7 mesh ends there), m.
FLANGE_OFFSET_M = 0.045
MOUNT_RANGE_RAD = 0.1

_KUKA_URDF = Path(pybullet_data.getDataPath()) / "kuka_iiwa" / "model.urdf"


def write_arm_with_hand(directory: Path) -> Path:
    """Write the KUKA iiwa with the hand fixed on its flange to ``directory``; return the path.

    The arm keeps its link and joint names (``lbr_iiwa_joint_1`` … ``_7``); a fixed joint
    ``flange_to_palm`` puts the palm frame on the flange face, its z along joint 7's axis.
    Unlike the hand's own URDF, ``finger3_mount`` is revolute about the palm axis
    (± ``MOUNT_RANGE_RAD``), to be held by a torsional spring like the two spread joints.
    """
    arm = ET.parse(_KUKA_URDF).getroot()
    for mesh in arm.iter("mesh"):
        # The merged file lives elsewhere, so the arm's relative mesh paths must be absolute.
        mesh.set("filename", str(_KUKA_URDF.parent / mesh.get("filename", "")))
    hand = ET.parse(hand_urdf_path()).getroot()
    for child in hand:
        if child.tag == "joint" and child.get("name") == "finger3_mount":
            # Finger 3 gets the same torsional freedom as the spread drives of fingers 1 and
            # 2, so that the world can give all three one compliance (hand_control.py).
            child.set("type", "revolute")
            ET.SubElement(child, "axis", xyz="0 0 1")
            ET.SubElement(child, "limit", lower=f"{-MOUNT_RANGE_RAD}", upper=f"{MOUNT_RANGE_RAD}",
                          effort="20", velocity="2")
        arm.append(child)
    joint = ET.SubElement(arm, "joint", name="flange_to_palm", type="fixed")
    ET.SubElement(joint, "parent", link="lbr_iiwa_link_7")
    ET.SubElement(joint, "child", link="palm")
    ET.SubElement(joint, "origin", xyz=f"0 0 {FLANGE_OFFSET_M}", rpy="0 0 0")
    path = Path(directory) / "iiwa_three_finger_hand.urdf"
    ET.ElementTree(arm).write(path, encoding="utf-8", xml_declaration=True)
    return path


@dataclass(frozen=True)
class BottleGeometry:
    """Sizes of the bottle body, m and kg.

    ``mouth_m`` is the height of the bottle mouth above the table (the cap's lower face);
    the cap is ``cap_radius_m`` × ``cap_height_m``, by default the thesis' c5 (110 mm).
    """

    mouth_m: float
    cap_radius_m: float = CAPS["c5"].radius_m
    cap_height_m: float = CAPS["c5"].height_m
    body_radius_m: float = 0.05
    plate_height_m: float = 0.01
    body_mass_kg: float = 0.5
    cap_mass_kg: float = 0.06
    lift_range_m: float = 0.10

    @property
    def cap_top_m(self) -> float:
        """Height of the cap's top face above the table, m."""
        return self.mouth_m + self.cap_height_m


def _cylinder_inertia(mass: float, radius: float, length: float) -> str:
    ixx = mass * (3.0 * radius**2 + length**2) / 12.0
    izz = 0.5 * mass * radius**2
    return f'<inertia ixx="{ixx:.4g}" ixy="0" ixz="0" iyy="{ixx:.4g}" iyz="0" izz="{izz:.4g}"/>'


def _cylinder_link(name: str, mass: float, radius: float, length: float, rgba: str) -> str:
    geometry = f'<geometry><cylinder radius="{radius}" length="{length}"/></geometry>'
    origin = f'<origin xyz="0 0 {0.5 * length:.4f}" rpy="0 0 0"/>'
    return f"""  <link name="{name}">
    <inertial>{origin}<mass value="{mass}"/>{_cylinder_inertia(mass, radius, length)}</inertial>
    <visual>{origin}{geometry}<material name="{name}_c"><color rgba="{rgba}"/></material></visual>
    <collision>{origin}{geometry}</collision>
  </link>
"""


def bottle_urdf(g: BottleGeometry) -> str:
    """URDF text of the bottle: sensor plate (fixed base) → bottle → lift carrier → cap.

    Joints: ``ft_sensor`` (fixed, plate → bottle; its reaction is the F/T reading, frame
    aligned with the world), ``cap_lift`` (prismatic +z, 0 … ``lift_range_m``; locked by a
    motor until the thread is undone), ``cap_thread`` (continuous about +z, positive = opening,
    counter-clockwise seen from above; carries the thread friction).
    """
    body_len = g.mouth_m - g.plate_height_m
    carrier = """  <link name="cap_carrier">
    <inertial><origin xyz="0 0 0"/><mass value="0.005"/>
      <inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
"""
    return f"""<?xml version="1.0"?>
<robot name="bottle">
{_cylinder_link("ft_plate", 0.2, 0.06, g.plate_height_m, "0.3 0.3 0.3 1")}
{_cylinder_link("bottle_body", g.body_mass_kg, g.body_radius_m, body_len, "0.6 0.8 0.9 1")}
{carrier}
{_cylinder_link("cap", g.cap_mass_kg, g.cap_radius_m, g.cap_height_m, "0.9 0.9 0.2 1")}
  <joint name="ft_sensor" type="fixed">
    <parent link="ft_plate"/><child link="bottle_body"/>
    <origin xyz="0 0 {g.plate_height_m}" rpy="0 0 0"/>
  </joint>
  <joint name="cap_lift" type="prismatic">
    <parent link="bottle_body"/><child link="cap_carrier"/>
    <origin xyz="0 0 {body_len:.4f}" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="0" upper="{g.lift_range_m}" effort="5000" velocity="1"/>
  </joint>
  <joint name="cap_thread" type="continuous">
    <parent link="cap_carrier"/><child link="cap"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
  </joint>
</robot>
"""
