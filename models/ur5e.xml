<!--
  Universal Robots UR5e (6-DOF), vertical, gravity on, driven by joint torque motors.

  Written from MuJoCo Menagerie's model:
      google-deepmind/mujoco_menagerie, universal_robots_ur5e/ur5e.xml
      (revision 832d908f4acb54a3ea9d82eebe439c3fa8c3e4b8; "Menagerie" below),
  which Menagerie derives from the ROS-Industrial URDF description
      https://github.com/ros-industrial/universal_robot/tree/kinetic-devel/ur_e_description
  (Menagerie's universal_robots_ur5e/README.md). Kinematics (body positions and
  orientations), link masses, centres of mass, inertia tensors, joint ranges, armature
  and the torque limits are Menagerie's values, cited beside each one.

  What differs from Menagerie, and why:
  * Actuators: Menagerie drives each joint with a `general` position servo
    (gainprm 2000 / 500, biasprm "0 -2000 -400" / "0 -500 -100"). refgov's PD layer
    commands joint torque, so each joint has a torque `motor` whose ctrlrange is
    Menagerie's forcerange (150 N m shoulder/elbow, 28 N m wrists).
  * Joint damping: none. Menagerie's joints carry no damping; the servo's derivative
    term (biasprm[2]) was its only damping and is part of the servo that the motor
    replaces. Menagerie declares no frictionloss either, so this arm has no Coulomb
    friction (fs = 0, fd = 0).
  * Geometry: no meshes. The geoms are Menagerie's own collision primitives (capsules
    and one cylinder, class "collision" / "eef_collision" there, group 3), here visible
    (group 1) and without contacts (contype = conaffinity = 0: refgov does not model
    self-collision); plus a base cylinder sized here (Menagerie draws the base as a mesh).
    Explicit <inertial> elements give every mass, so the geoms add none.
  * Physics step 1 ms (refgov's step; Menagerie leaves MuJoCo's 2 ms default), with
    Menagerie's integrator, implicitfast. Gravity is MuJoCo's default, 9.81 m/s^2 along -z.
  * Joint limits are enforced by MuJoCo as in Menagerie (autolimits: a range makes a
    joint limited).

  refgov's defaults for this arm (see README, "Any arm"): initial pose = keyframe "home"
  (Menagerie's), target = custom numeric refgov_target, gains and weights from the
  bandwidth rule (no refgov_kp / refgov_kd / refgov_psi / refgov_lam here).
-->
<mujoco model="ur5e">
  <compiler angle="radian" autolimits="true"/>

  <!-- 1 ms physics step (refgov); integrator implicitfast (Menagerie) -->
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.81"/>

  <custom>
    <text name="refgov_description"
          data="UR5e-class 6-DOF arm (MuJoCo Menagerie parameters), vertical, gravity, torque motors"/>
    <!-- refgov's default move from home: shoulder pan +1.4 rad, shoulder lift -0.9 rad
         (the upper arm tilts from vertical towards horizontal, into a growing gravity
         load), elbow +0.6 rad, wrists +0.5, +0.6, +0.8 rad. With the default gains PD alone
         asks for 174 and 222 N m at the two shoulder joints, over their 150 N m limits. -->
    <numeric name="refgov_target" data="-0.1708 -2.4708 2.1708 -1.0708 -0.9708 0.8"/>
  </custom>

  <default>
    <default class="ur5e">
      <!-- range +-6.28319 rad, armature 0.1 kg m^2 (Menagerie, default class "ur5e") -->
      <joint type="hinge" axis="0 1 0" range="-6.28319 6.28319" armature="0.1"/>
      <geom contype="0" conaffinity="0" group="1" rgba="0.49 0.678 0.8 1"/>
      <motor gear="1" ctrllimited="true" forcelimited="false"/>
      <default class="size3">
        <!-- +-150 N m: Menagerie's forcerange of class "size3"; Menagerie's reference for the
             UR5e joint torques: https://www.universal-robots.com/articles/ur/robot-care-maintenance/max-joint-torques/ -->
        <motor ctrlrange="-150 150"/>
        <default class="size3_limited">
          <!-- elbow range +-3.1415 rad (Menagerie, class "size3_limited") -->
          <joint range="-3.1415 3.1415"/>
        </default>
      </default>
      <default class="size1">
        <!-- +-28 N m: Menagerie's forcerange of class "size1" (same reference as above) -->
        <motor ctrlrange="-28 28"/>
      </default>
      <!-- Menagerie's collision primitives: class "collision" is a capsule -->
      <default class="collision">
        <geom type="capsule"/>
        <!-- class "eef_collision" is a cylinder -->
        <default class="eef_collision">
          <geom type="cylinder" rgba="0.82 0.82 0.82 1"/>
        </default>
      </default>
    </default>
  </default>

  <worldbody>
    <light pos="0 -1 2" dir="0 0.5 -1"/>
    <geom name="floor" type="plane" size="1 1 0.01" rgba="0.9 0.9 0.9 1" contype="0" conaffinity="0"/>
    <!-- base orientation quat "0 0 0 -1" (Menagerie) -->
    <body name="base" quat="0 0 0 -1" childclass="ur5e">
      <!-- mass 4.0 kg, diaginertia (Menagerie; the base is fixed, so it does not enter M(q)) -->
      <inertial mass="4.0" pos="0 0 0" diaginertia="0.00443333156 0.00443333156 0.0072"/>
      <!-- base drum: sized here (Menagerie: mesh) -->
      <geom name="base" type="cylinder" size="0.075 0.045" pos="0 0 0.045" rgba="0.2 0.2 0.2 1"/>
      <!-- shoulder at 0.163 m above the base (Menagerie) -->
      <body name="shoulder_link" pos="0 0 0.163">
        <!-- mass 3.7 kg, CoM at the joint, diaginertia (Menagerie) -->
        <inertial mass="3.7" pos="0 0 0" diaginertia="0.0102675 0.0102675 0.00666"/>
        <!-- axis z, range +-6.28319 rad (Menagerie, class "size3") -->
        <joint name="shoulder_pan_joint" class="size3" axis="0 0 1"/>
        <geom name="shoulder" class="collision" size="0.06 0.06" pos="0 0 -0.04"/>
        <body name="upper_arm_link" pos="0 0.138 0" quat="1 0 1 0">
          <!-- mass 8.393 kg, CoM 0.2125 m along the link, diaginertia (Menagerie) -->
          <inertial mass="8.393" pos="0 0 0.2125" diaginertia="0.133886 0.133886 0.0151074"/>
          <!-- range +-6.28319 rad (Menagerie, class "size3") -->
          <joint name="shoulder_lift_joint" class="size3"/>
          <geom name="upper_arm_joint" class="collision" pos="0 -0.04 0" quat="1 1 0 0" size="0.06 0.06"/>
          <geom name="upper_arm" class="collision" size="0.05 0.2" pos="0 0 0.2" rgba="0.82 0.82 0.82 1"/>
          <body name="forearm_link" pos="0 -0.131 0.425">
            <!-- mass 2.275 kg, CoM 0.196 m along the link, diaginertia (Menagerie) -->
            <inertial mass="2.275" pos="0 0 0.196" diaginertia="0.0311796 0.0311796 0.004095"/>
            <!-- range +-3.1415 rad (Menagerie, class "size3_limited") -->
            <joint name="elbow_joint" class="size3_limited"/>
            <geom name="forearm_joint" class="collision" pos="0 0.08 0" quat="1 1 0 0" size="0.055 0.06"/>
            <geom name="forearm" class="collision" size="0.038 0.19" pos="0 0 0.2" rgba="0.82 0.82 0.82 1"/>
            <body name="wrist_1_link" pos="0 0 0.392" quat="1 0 1 0">
              <!-- mass 1.219 kg, CoM 0.127 m off the axis, diaginertia (Menagerie) -->
              <inertial mass="1.219" pos="0 0.127 0" diaginertia="0.0025599 0.0025599 0.0021942"/>
              <!-- range +-6.28319 rad (Menagerie, class "size1") -->
              <joint name="wrist_1_joint" class="size1"/>
              <geom name="wrist_1" class="collision" pos="0 0.05 0" quat="1 1 0 0" size="0.04 0.07"/>
              <body name="wrist_2_link" pos="0 0.127 0">
                <!-- mass 1.219 kg, CoM 0.1 m along z, diaginertia (Menagerie) -->
                <inertial mass="1.219" pos="0 0 0.1" diaginertia="0.0025599 0.0025599 0.0021942"/>
                <!-- axis z, range +-6.28319 rad (Menagerie, class "size1") -->
                <joint name="wrist_2_joint" class="size1" axis="0 0 1"/>
                <geom name="wrist_2" class="collision" size="0.04 0.06" pos="0 0 0.04"/>
                <geom name="wrist_2_head" class="collision" pos="0 0.02 0.1" quat="1 1 0 0" size="0.04 0.04"/>
                <body name="wrist_3_link" pos="0 0 0.1">
                  <!-- mass 0.1889 kg, CoM, inertia frame and diaginertia (Menagerie) -->
                  <inertial mass="0.1889" pos="0 0.0771683 0" quat="1 0 0 1"
                      diaginertia="0.000132134 9.90863e-05 9.90863e-05"/>
                  <!-- range +-6.28319 rad (Menagerie, class "size1") -->
                  <joint name="wrist_3_joint" class="size1"/>
                  <geom name="flange" class="eef_collision" pos="0 0.08 0" quat="1 1 0 0" size="0.04 0.02"/>
                  <!-- tool flange (Menagerie's attachment_site) -->
                  <site name="attachment_site" pos="0 0.1 0" quat="-1 1 0 0" size="0.01"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- torque motors, ctrlrange = Menagerie's forcerange (see the default classes) -->
    <motor name="shoulder_pan" class="size3" joint="shoulder_pan_joint"/>
    <motor name="shoulder_lift" class="size3" joint="shoulder_lift_joint"/>
    <motor name="elbow" class="size3" joint="elbow_joint"/>
    <motor name="wrist_1" class="size1" joint="wrist_1_joint"/>
    <motor name="wrist_2" class="size1" joint="wrist_2_joint"/>
    <motor name="wrist_3" class="size1" joint="wrist_3_joint"/>
  </actuator>

  <keyframe>
    <!-- Menagerie's home pose (its ctrl, servo set-points, has no meaning for motors) -->
    <key name="home" qpos="-1.5708 -1.5708 1.5708 -1.5708 -1.5708 0"/>
  </keyframe>
</mujoco>
