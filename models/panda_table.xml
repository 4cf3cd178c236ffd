<!--
  Franka-Panda-class 7-DOF arm (models/panda.xml) in front of a table: the arm's links
  collide with the table top, so the constrained governor keeps them --min-distance apart
  (refgov's collision constraints, README "Collision geometry").

  Everything of the arm is models/panda.xml's (MuJoCo Menagerie's franka_emika_panda,
  panda_nohand.xml, revision 9f1b308338c558aa3465c8190468524e783cfb21, each value cited
  beside it), except:
  * Contacts: the arm's primitive geoms (sized in models/panda.xml, no mass) have
    contype="1" conaffinity="0", the table contype="0" conaffinity="1", so MuJoCo
    collides every link with the table and no link with another (the capsules sized
    in panda.xml overlap at the joints, where Menagerie's meshes do not: self-collision
    of these primitives would be an artefact). link0 and the table are both fixed to the
    world, so MuJoCo never collides them.
  * The table (sized here, not a published object): a 0.4 x 0.6 x 0.3 m box in front of
    the arm, 0.4 to 0.8 m along x, its top 0.3 m above the arm's base, within the
    Panda's 0.855 m reach (Franka Emika's data sheet). A fixed body: no joint, no
    actuator, its mass irrelevant.
  * The default move (refgov_target) lowers the flange toward the table top from home
    to about 3 cm above it; `refgov compare` case panda-table asks for a pose 4 cm into
    the top.

  refgov's defaults for this arm: initial pose = keyframe "home" (Menagerie's), target =
  custom numeric refgov_target, gains and weights from the bandwidth rule.
-->
<mujoco model="panda_table">
  <compiler angle="radian" autolimits="true"/>

  <!-- 1 ms physics step (refgov); integrator implicit (Menagerie) -->
  <option timestep="0.001" integrator="implicit" gravity="0 0 -9.81"/>

  <custom>
    <text name="refgov_description"
          data="the Panda-class arm in front of a table its links can hit (collision constraints)"/>
    <!-- refgov's default move from home (0 0 0 -1.57079 0 1.57079 -0.7853): joint1 +0.3,
         joint2 +0.9 (leaning forward), joint4 +0.7 (opening the elbow), joint6 +0.3 rad:
         the flange ends about 3 cm above the table top. -->
    <numeric name="refgov_target" data="0.3 0.9 0 -0.87079 0 1.87079 -0.7853"/>
  </custom>

  <default>
    <default class="panda">
      <!-- armature 0.1 kg m^2, damping 1 N m s, axis z, range +-2.8973 rad (Menagerie, class "panda") -->
      <joint type="hinge" armature="0.1" damping="1" axis="0 0 1" range="-2.8973 2.8973"/>
      <!-- the links collide with the table, not with each other (see the header) -->
      <geom contype="1" conaffinity="0" group="1" rgba="0.95 0.95 0.95 1"/>
      <!-- +-87 N m: Menagerie's forcerange of class "panda" -->
      <motor gear="1" ctrllimited="true" forcelimited="false" ctrlrange="-87 87"/>
      <default class="link">
        <geom type="capsule" size="0.055"/>
      </default>
      <default class="housing">
        <geom type="cylinder" size="0.06" rgba="0.3 0.3 0.3 1"/>
      </default>
      <default class="wrist">
        <!-- +-12 N m: Menagerie's forcerange of actuators 5-7 -->
        <motor ctrlrange="-12 12"/>
      </default>
    </default>
  </default>

  <worldbody>
    <light pos="0 0 2" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="1 1 0.01" rgba="0.9 0.9 0.9 1" contype="0" conaffinity="0"/>
    <!-- the table (sized here): x 0.4..0.8 m, y -0.3..0.3 m, top at z = 0.3 m; it
         collides with the arm's links (conaffinity 1), not with the floor or link0 -->
    <body name="table" pos="0.6 0 0.15">
      <geom name="table" type="box" size="0.2 0.3 0.15" contype="0" conaffinity="1"
          rgba="0.6 0.45 0.3 1"/>
    </body>
    <body name="link0" childclass="panda">
      <!-- mass 0.629769 kg, CoM, fullinertia (Menagerie; link0 is fixed, so it does not enter M(q)) -->
      <inertial mass="0.629769" pos="-0.041018 -0.00014 0.049974"
          fullinertia="0.00315 0.00388 0.004285 8.2904e-7 0.00015 8.2299e-6"/>
      <geom name="base" type="cylinder" fromto="0 0 0 0 0 0.14" size="0.08" rgba="0.3 0.3 0.3 1"/>
      <geom name="link0" class="link" fromto="0 0 0.14 0 0 0.273"/>
      <!-- joint1 at 0.333 m above the base (Menagerie) -->
      <body name="link1" pos="0 0 0.333">
        <!-- mass 4.970684 kg, CoM, fullinertia (Menagerie) -->
        <inertial mass="4.970684" pos="0.003875 0.002081 -0.04762"
            fullinertia="0.70337 0.70661 0.0091170 -0.00013900 0.0067720 0.019169"/>
        <!-- range +-2.8973 rad (Menagerie, class "panda") -->
        <joint name="joint1"/>
        <geom name="joint1" class="housing" fromto="0 0 -0.06 0 0 0.0"/>
        <body name="link2" quat="1 -1 0 0">
          <!-- mass 0.646926 kg, CoM, fullinertia (Menagerie) -->
          <inertial mass="0.646926" pos="-0.003141 -0.02872 0.003495"
              fullinertia="0.0079620 2.8110e-2 2.5995e-2 -3.925e-3 1.0254e-2 7.04e-4"/>
          <!-- range +-1.7628 rad (Menagerie) -->
          <joint name="joint2" range="-1.7628 1.7628"/>
          <geom name="joint2" class="housing" fromto="0 0 -0.06 0 0 0.06"/>
          <geom name="link2" class="link" fromto="0 0 0 0 -0.316 0"/>
          <body name="link3" pos="0 -0.316 0" quat="1 1 0 0">
            <!-- mass 3.228604 kg, CoM, fullinertia (Menagerie) -->
            <inertial mass="3.228604" pos="2.7518e-2 3.9252e-2 -6.6502e-2"
                fullinertia="3.7242e-2 3.6155e-2 1.083e-2 -4.761e-3 -1.1396e-2 -1.2805e-2"/>
            <!-- range +-2.8973 rad (Menagerie, class "panda") -->
            <joint name="joint3"/>
            <geom name="joint3" class="housing" fromto="0 0 -0.06 0 0 0.06"/>
            <geom name="link3" class="link" fromto="0 0 0 0.0825 0 0"/>
            <body name="link4" pos="0.0825 0 0" quat="1 1 0 0">
              <!-- mass 3.587895 kg, CoM, fullinertia (Menagerie) -->
              <inertial mass="3.587895" pos="-5.317e-2 1.04419e-1 2.7454e-2"
                  fullinertia="2.5853e-2 1.9552e-2 2.8323e-2 7.796e-3 -1.332e-3 8.641e-3"/>
              <!-- range -3.0718 .. -0.0698 rad (Menagerie) -->
              <joint name="joint4" range="-3.0718 -0.0698"/>
              <geom name="joint4" class="housing" fromto="0 0 -0.06 0 0 0.06"/>
              <geom name="link4" class="link" fromto="0 0 0 -0.0825 0.384 0"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="1 -1 0 0">
                <!-- mass 1.225946 kg, CoM, fullinertia (Menagerie) -->
                <inertial mass="1.225946" pos="-1.1953e-2 4.1065e-2 -3.8437e-2"
                    fullinertia="3.5549e-2 2.9474e-2 8.627e-3 -2.117e-3 -4.037e-3 2.29e-4"/>
                <!-- range +-2.8973 rad (Menagerie, class "panda") -->
                <joint name="joint5"/>
                <geom name="joint5" class="housing" fromto="0 0 -0.05 0 0 0.05" size="0.05"/>
                <body name="link6" quat="1 1 0 0">
                  <!-- mass 1.666555 kg, CoM, fullinertia (Menagerie) -->
                  <inertial mass="1.666555" pos="6.0149e-2 -1.4117e-2 -1.0517e-2"
                      fullinertia="1.964e-3 4.354e-3 5.433e-3 1.09e-4 -1.158e-3 3.41e-4"/>
                  <!-- range -0.0175 .. 3.7525 rad (Menagerie) -->
                  <joint name="joint6" range="-0.0175 3.7525"/>
                  <geom name="joint6" class="housing" fromto="0 0 -0.05 0 0 0.05" size="0.05"/>
                  <geom name="link6" class="link" fromto="0 0 0 0.088 0 0" size="0.045"/>
                  <body name="link7" pos="0.088 0 0" quat="1 1 0 0">
                    <!-- mass 0.735522 kg, CoM, fullinertia (Menagerie) -->
                    <inertial mass="7.35522e-01" pos="1.0517e-2 -4.252e-3 6.1597e-2"
                        fullinertia="1.2516e-2 1.0027e-2 4.815e-3 -4.28e-4 -1.196e-3 -7.41e-4"/>
                    <!-- range +-2.8973 rad (Menagerie, class "panda") -->
                    <joint name="joint7"/>
                    <geom name="flange" class="link" fromto="0 0 0 0 0 0.107" size="0.04"
                        rgba="0.3 0.3 0.3 1"/>
                    <!-- tool flange (Menagerie's attachment_site) -->
                    <site name="attachment_site" pos="0 0 0.107" quat="0.3826834 0 0 0.9238795"
                        size="0.01"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- torque motors, ctrlrange = Menagerie's forcerange: 87 N m (class "panda"), 12 N m (5-7) -->
    <motor name="actuator1" class="panda" joint="joint1"/>
    <motor name="actuator2" class="panda" joint="joint2"/>
    <motor name="actuator3" class="panda" joint="joint3"/>
    <motor name="actuator4" class="panda" joint="joint4"/>
    <motor name="actuator5" class="wrist" joint="joint5"/>
    <motor name="actuator6" class="wrist" joint="joint6"/>
    <motor name="actuator7" class="wrist" joint="joint7"/>
  </actuator>

  <keyframe>
    <!-- Menagerie's home pose (its ctrl, servo set-points, has no meaning for motors) -->
    <key name="home" qpos="0 0 0 -1.57079 0 1.57079 -0.7853"/>
  </keyframe>
</mujoco>
