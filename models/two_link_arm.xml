<!--
  Horizontal two-link arm of Benniran, "Integrated predictive reference governor for
  constrained 2-DOF robot operating under PD-controllers" (shared/paper), itself taken
  from Dixon et al., IEEE Trans. Robotics and Automation 16(6), 2000 (paper ref. [14]).

  The paper gives only the regrouped inertial parameters
      M(q) = [[p1 + 2 p3 cos q2, p2 + p3 cos q2], [p2 + p3 cos q2, p2]]
      p1 = 3.473, p2 = 0.193, p3 = 0.242 kg m^2,
  not a mass distribution. The one chosen here reproduces M(q) exactly:
      link 1: m1 = 5 kg, l1 = 0.5 m, CoM at 0.25 m, Izz1 = 0.4675 kg m^2, joint-1 armature 2.0
      link 2: m2 = 2 kg, CoM at lc2 = 0.242 m, Izz2 = 0.075872 kg m^2
      p1 = Izz1 + m1 0.25^2 + armature + Izz2 + m2 (l1^2 + lc2^2)
         = 0.4675 + 0.3125 + 2.0 + 0.075872 + 2 (0.25 + 0.058564) = 3.473
      p2 = Izz2 + m2 lc2^2 = 0.075872 + 0.117128 = 0.193
      p3 = m2 l1 lc2 = 2 * 0.5 * 0.242 = 0.242
  (tests/test_model.py checks M and qfrc_bias against the paper's formulas at random states.)

  Both joint axes are vertical (z) and gravity is along -z, so gravity does no work on the
  joints: G(q) = 0 as in the paper (horizontal motion).

  Joint limits: the paper's Table 1 ranges are declared with range="..." but
  limited="false": MuJoCo stores them (jnt_range) but does NOT enforce them, because a
  physical hard stop would hide the overshoot that the paper measures. refgov reads
  jnt_range and measures the violation instead (metrics.json: joint_violation_rad).
-->
<mujoco model="two_link_arm">
  <compiler angle="radian" autolimits="true"/>

  <!-- 1 ms physics step (refgov default); the PD layer runs at every physics step. -->
  <option timestep="0.001" integrator="Euler" gravity="0 0 -9.81"/>

  <!-- refgov's defaults for this arm (README, "Any arm"): the paper's case, Sec. 5 -->
  <custom>
    <text name="refgov_description"
          data="the paper's horizontal 2-link arm (Benniran; Dixon et al. 2000), torque motors"/>
    <!-- step to q_d = [1, 1] rad from rest at [0, 0] (paper, Sec. 5) -->
    <numeric name="refgov_target" data="1 1"/>
    <numeric name="refgov_initial" data="0 0"/>
    <!-- Kp = diag(450, 60), Kd = diag(10, 0.7) (paper, Sec. 5.1) -->
    <numeric name="refgov_kp" data="450 60"/>
    <numeric name="refgov_kd" data="10 0.7"/>
    <!-- psi = diag(18, 3), lambda = diag(0.003, 0.01) (paper, Sec. 5.3) -->
    <numeric name="refgov_psi" data="18 3"/>
    <numeric name="refgov_lam" data="0.003 0.01"/>
  </custom>

  <default>
    <default class="arm">
      <joint type="hinge" axis="0 0 1" limited="false"/>
      <geom type="capsule" contype="0" conaffinity="0" density="0" group="1"/>
      <motor gear="1" ctrllimited="true" forcelimited="false"/>
      <default class="link1">
        <!-- viscous fd1 = 1.3 N m s and Coulomb fs1 = 1.519 N m (paper, Sec. "Process model dynamics") -->
        <joint damping="1.3" frictionloss="1.519" armature="2.0"/>
        <geom size="0.04" rgba="0.25 0.45 0.75 1"/>
      </default>
      <default class="link2">
        <!-- viscous fd2 = 0.88 N m s and Coulomb fs2 = 0.932 N m (paper, Sec. "Process model dynamics") -->
        <joint damping="0.88" frictionloss="0.932" armature="0"/>
        <geom size="0.03" rgba="0.85 0.55 0.2 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <light pos="0 0 2" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="1 1 0.01" pos="0 0 -0.05" rgba="0.9 0.9 0.9 1"
          contype="0" conaffinity="0"/>
    <geom name="base" type="cylinder" size="0.06 0.03" rgba="0.3 0.3 0.3 1"
          contype="0" conaffinity="0"/>
    <body name="link1" pos="0 0 0" childclass="arm">
      <!-- q1 range (-25 deg, 60 deg) from the paper's Table 1 -->
      <joint name="shoulder" class="link1" range="-0.4363323129985824 1.0471975511965976"/>
      <!-- m1 = 5 kg, CoM at 0.25 m, Izz1 = 0.4675 kg m^2 (chosen, see header) -->
      <inertial pos="0.25 0 0" mass="5" diaginertia="0.001 0.4675 0.4675"/>
      <geom name="link1" class="link1" fromto="0 0 0 0.5 0 0"/>
      <body name="link2" pos="0.5 0 0">
        <!-- q2 range (-170 deg, 170 deg) from the paper's Table 1 -->
        <joint name="elbow" class="link2" range="-2.9670597283903604 2.9670597283903604"/>
        <!-- m2 = 2 kg, CoM at lc2 = 0.242 m, Izz2 = 0.075872 kg m^2 (chosen, see header) -->
        <inertial pos="0.242 0 0" mass="2" diaginertia="0.001 0.075872 0.075872"/>
        <geom name="link2" class="link2" fromto="0 0 0 0.4 0 0"/>
        <site name="tip" pos="0.4 0 0" size="0.01"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- torque limits +-225.2 N m and +-36.4 N m (paper, eq. 9) -->
    <motor name="shoulder" class="arm" joint="shoulder" ctrlrange="-225.2 225.2"/>
    <motor name="elbow" class="arm" joint="elbow" ctrlrange="-36.4 36.4"/>
  </actuator>
</mujoco>
