"""The model files and MJCF texts several test modules share, and the published facts of
the shipped arms."""

from __future__ import annotations

from pathlib import Path

MODELS = Path(__file__).resolve().parents[2] / "models"
"""The shipped models (``models/``: the paper's arm, the UR5e, the Panda)."""

TEST_MODELS = Path(__file__).resolve().parents[1] / "models"
"""Menagerie's FR3 and iiwa 14 as users bring them (``tests/models/``)."""

FR3 = TEST_MODELS / "fr3_capsules.xml"
IIWA = TEST_MODELS / "iiwa14_capsules.xml"

IIWA_LIMITS_NM = (320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0)
"""The iiwa 14's joint torque limits from KUKA's data sheet (its model states none), N m."""

# the published torque limits (MuJoCo Menagerie's forcerange) and home poses
PUBLISHED = {
    "ur5e": {
        "joints": 6,
        "torque": [150.0, 150.0, 150.0, 28.0, 28.0, 28.0],
        "home": [-1.5708, -1.5708, 1.5708, -1.5708, -1.5708, 0.0],
    },
    "panda": {
        "joints": 7,
        "torque": [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0],
        "home": [0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853],
    },
}


def write_model(folder: Path, name: str, xml: str) -> Path:
    """``xml`` written to ``folder / name``."""
    path = folder / name
    path.write_text(xml)
    return path


# a planar two-joint arm with Menagerie-style servo actuators (`{actuators}`)
SERVO_ARM = """
<mujoco model="servo_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast"/>
  <default>
    <default class="arm">
      <joint axis="0 1 0" range="-3 3" armature="0.1" damping="{damping}"/>
      <general gaintype="fixed" biastype="affine" ctrlrange="-3 3" gainprm="{kp}"
               biasprm="0 -{kp} -{kv}" forcerange="-{f1} {f1}"/>
      <geom type="capsule" size="0.03" contype="0" conaffinity="0"/>
    </default>
  </default>
  <worldbody>
    <body name="l1" childclass="arm">
      <joint name="j1"/>
      <inertial pos="0.2 0 0" mass="3" diaginertia="0.01 0.05 0.05"/>
      <geom fromto="0 0 0 0.4 0 0"/>
      <body name="l2" pos="0.4 0 0">
        <joint name="j2"/>
        <inertial pos="0.15 0 0" mass="1" diaginertia="0.005 0.02 0.02"/>
        <geom fromto="0 0 0 0.3 0 0"/>
        <site name="tip" pos="0.3 0 0"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    {actuators}
  </actuator>
  <keyframe>
    <key name="home" qpos="0.2 -0.4" ctrl="0.2 -0.4"/>
  </keyframe>
</mujoco>
"""

SERVO_ACTUATORS = """
    <general class="arm" name="a1" joint="j1"/>
    <position name="a2" joint="j2" kp="500" kv="20" forcerange="-{f2} {f2}"/>
"""

MOTOR_ACTUATORS = """
    <motor name="a1" joint="j1" ctrlrange="-{f1} {f1}"/>
    <motor name="a2" joint="j2" ctrlrange="-{f2} {f2}"/>
"""

# a continuous (unlimited) joint and a limited one, the integrator a parameter
CONTINUOUS = """
<mujoco model="continuous">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="{integrator}" gravity="0 0 -9.81"/>
  <default>
    <joint type="hinge" axis="0 0 1" damping="0.5"/>
    <geom type="capsule" size="0.03" contype="0" conaffinity="0"/>
    <motor ctrllimited="true" ctrlrange="-60 60"/>
  </default>
  <worldbody>
    <body name="l1">
      <joint name="turn" limited="false"/>
      <inertial pos="0.2 0 0" mass="3" diaginertia="0.01 0.05 0.05"/>
      <geom fromto="0 0 0 0.4 0 0"/>
      <body name="l2" pos="0.4 0 0">
        <joint name="bend" range="-2.5 2.5"/>
        <inertial pos="0.15 0 0" mass="1" diaginertia="0.005 0.02 0.02"/>
        <geom fromto="0 0 0 0.3 0 0"/>
        <site name="tip" pos="0.3 0 0"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="turn" joint="turn"/>
    <motor name="bend" joint="bend"/>
  </actuator>
</mujoco>
"""

# three links in a vertical plane, gravity on
THREE_LINK = """
<mujoco model="three_link_test">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="Euler" gravity="0 0 -9.81"/>
  <default>
    <!-- axes along y: the arm moves in the vertical x-z plane, so G(q) != 0 -->
    <joint type="hinge" axis="0 1 0" limited="false" damping="0.5" frictionloss="0.2"/>
    <geom type="capsule" size="0.03" contype="0" conaffinity="0"/>
    <motor ctrllimited="true" ctrlrange="-150 150"/>
  </default>
  <worldbody>
    <body name="l1">
      <joint name="j1" range="-1.5 1.5"/>
      <inertial pos="0.2 0 0" mass="3" diaginertia="0.01 0.05 0.05"/>
      <geom fromto="0 0 0 0.4 0 0"/>
      <body name="l2" pos="0.4 0 0">
        <joint name="j2" range="-2 2"/>
        <inertial pos="0.15 0 0" mass="2" diaginertia="0.005 0.02 0.02"/>
        <geom fromto="0 0 0 0.3 0 0"/>
        <body name="l3" pos="0.3 0 0">
          <joint name="j3" range="-2 2"/>
          <inertial pos="0.1 0 0" mass="1" diaginertia="0.002 0.005 0.005"/>
          <geom fromto="0 0 0 0.2 0 0"/>
          <site name="tip" pos="0.2 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="j1" joint="j1"/>
    <motor name="j2" joint="j2"/>
    <motor name="j3" joint="j3"/>
  </actuator>
</mujoco>
"""
