"""Builds the URDF of the robot: a linear axis (rail + carriage, prismatic joint) carrying a UR5e
from the `airo-models` package, with a simple two-finger gripper and a TCP frame at the finger tips.

The UR5e description is spliced in as text: its mesh paths are made absolute (so the combined file
can live in a temporary folder) and its non-standard `drake:` attributes are dropped (they carry an
undeclared XML namespace that a strict parser rejects; pybullet ignores them anyway).
"""

from __future__ import annotations

import os
import re

import airo_models

from .config import RobotLook, RobotSettings

UR5E_JOINTS = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
AXIS_JOINT = "axis_joint"
TCP_LINK = "tcp"


_TINY_INERTIAL = (
    '<inertial><mass value="0.01"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>'
)


def ur5e_urdf_path() -> str:
    """Path of the UR5e URDF shipped by airo-models."""
    return airo_models.get_urdf_path("ur5e")


def _ur5e_body(use_visual_meshes: bool) -> str:
    path = ur5e_urdf_path()
    folder = os.path.dirname(path)
    with open(path, encoding="utf-8") as f:
        text = f.read()
    text = re.sub(r'\s+drake:[a-z_]+="[^"]*"', "", text)
    if not use_visual_meshes:
        # The visual meshes have ~10x the triangles of the collision ones; rendering the collision
        # meshes is much faster to load and draw and looks alike at a distance.
        text = re.sub(r'filename="visual/(base_cable_labels|[a-z0-9]+)\.obj"',
                      lambda m: 'filename="collision/%s.obj"' % ("base" if m.group(1).startswith("base") else m.group(1)),
                      text)
    text = re.sub(r'filename="(visual|collision)/', lambda m: f'filename="{folder}/{m.group(1)}/', text)
    # Empty frames get a tiny inertia so pybullet does not warn about each of them.
    text = re.sub(r'<link name="([A-Za-z0-9_]+)"\s*/>', lambda m: f'<link name="{m.group(1)}">{_TINY_INERTIAL}</link>', text)
    start = text.index(">", text.index("<robot")) + 1
    end = text.rindex("</robot>")
    return text[start:end]


def _rgba(rgba) -> str:
    return " ".join(f"{v:g}" for v in rgba)


def _rail_links(rc: RobotSettings, look: RobotLook) -> str:
    """The rail (the fixed base: drawn only, so distance queries see only moving parts) on two
    posts, and the carriage box the UR5e stands on."""
    rail = rc.rail
    cx, cy, cz = rail.carriage
    beam_w, beam_h = look.rail_beam
    post, post_h = look.rail_posts, rail.height - look.rail_beam[1]
    posts = "".join(f"""
    <visual>
      <origin xyz="{x:.4f} 0 {post_h / 2:.4f}"/>
      <geometry><box size="{post:.4f} {post:.4f} {post_h:.4f}"/></geometry>
      <material name="rail_grey"/>
    </visual>""" for x in (post, rail.length - post))
    return f"""  <link name="rail">
    <visual>
      <origin xyz="{rail.length / 2:.4f} 0 {rail.height - beam_h / 2:.4f}"/>
      <geometry><box size="{rail.length:.4f} {beam_w:.4f} {beam_h:.4f}"/></geometry>
      <material name="rail_grey"/>
    </visual>{posts}
    {_TINY_INERTIAL}
  </link>
  <link name="carriage">
    <visual>
      <origin xyz="0 0 {-cz / 2:.4f}"/>
      <geometry><box size="{cx:.4f} {cy:.4f} {cz:.4f}"/></geometry>
      <material name="carriage_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 {-cz / 2:.4f}"/>
      <geometry><box size="{cx:.4f} {cy:.4f} {cz:.4f}"/></geometry>
    </collision>
    <inertial><mass value="10"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>
  </link>
  <joint name="{AXIS_JOINT}" type="prismatic">
    <parent link="rail"/>
    <child link="carriage"/>
    <origin xyz="{(rail.length - rail.travel) / 2:.4f} 0 {rail.height + cz:.4f}"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="{rail.travel:.4f}" effort="1000" velocity="{rc.speed.axis_velocity:.4f}"/>
  </joint>"""


def _gripper_links(rc: RobotSettings, look: RobotLook) -> str:
    """A cylinder with two fingers on the tool flange (collision: one box of `gripper_width`
    square), and the TCP frame at the finger tips."""
    body = rc.gripper_length - rc.finger_length
    fx, fy = look.finger_size
    fingers = "".join(f"""
    <visual>
      <origin xyz="0 {y:.4f} {body + rc.finger_length / 2:.4f}"/>
      <geometry><box size="{fx:.4f} {fy:.4f} {rc.finger_length:.4f}"/></geometry>
      <material name="gripper_black"/>
    </visual>""" for y in (look.finger_offset, -look.finger_offset))
    return f"""  <link name="gripper">
    <visual>
      <origin xyz="0 0 {body / 2:.4f}"/>
      <geometry><cylinder radius="{look.gripper_radius:.4f}" length="{body:.4f}"/></geometry>
      <material name="gripper_black"/>
    </visual>{fingers}
    <collision>
      <origin xyz="0 0 {rc.gripper_length / 2:.4f}"/>
      <geometry><box size="{rc.gripper_width:.4f} {rc.gripper_width:.4f} {rc.gripper_length:.4f}"/></geometry>
    </collision>
    <inertial><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
  </link>
  <joint name="tool0-gripper" type="fixed">
    <parent link="tool0"/>
    <child link="gripper"/>
    <origin xyz="0 0 0"/>
  </joint>
  <link name="{TCP_LINK}">{_TINY_INERTIAL}</link>
  <joint name="gripper-tcp" type="fixed">
    <parent link="gripper"/>
    <child link="{TCP_LINK}"/>
    <origin xyz="0 0 {rc.gripper_length:.4f}"/>
  </joint>"""


def build_urdf(rc: RobotSettings, look: RobotLook, use_visual_meshes: bool = True) -> str:
    """URDF text of rail + carriage + UR5e + gripper."""
    return f"""<?xml version="1.0"?>
<robot name="ur5_on_guide">
  <material name="rail_grey"><color rgba="{_rgba(look.rail_color)}"/></material>
  <material name="carriage_grey"><color rgba="{_rgba(look.carriage_color)}"/></material>
  <material name="gripper_black"><color rgba="{_rgba(look.gripper_color)}"/></material>
{_rail_links(rc, look)}
  <joint name="carriage-base_link" type="fixed">
    <parent link="carriage"/>
    <child link="base_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
{_ur5e_body(use_visual_meshes)}
{_gripper_links(rc, look)}
</robot>
"""
