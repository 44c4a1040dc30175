<?xml version="1.0"?>
<!--
  tendonlab: two_link — planar 2-link tendon-driven arm in the vertical x-z plane, 3 tendons / actuators.
  World z is up, every arm joint axis is -y (so q > 0 lifts a link: counterclockwise seen from -y), every link extends along +x of its own frame.
  Arm links (shoulder: L = 0.3 m, m = 1.0 kg, elbow: L = 0.25 m, m = 0.6 kg) carry their TRUE inertial parameters: uniform solid cylinders
  of radius 0.02 m, com at L/2, Ixx = m r^2/2, Iyy = Izz = m (3 r^2 + L^2)/12 (about the com).
  <dynamics damping> of each arm joint is the viscous link friction F_d [N m s].
  rotor_1..rotor_3: visual-only actuator rotors (continuous joints, tiny inertia); their dynamics
  (J, B, R_a) come from the preset. Visual link radius (0.014 m) is thinner than the inertial one on purpose.
-->
<robot name="two_link">
  <material name="ground"><color rgba="0.20 0.20 0.22 1"/></material>
  <material name="pedestal"><color rgba="0.42 0.43 0.46 1"/></material>
  <material name="housing"><color rgba="0.12 0.12 0.14 1"/></material>
  <material name="rotor"><color rgba="0.80 0.80 0.83 1"/></material>
  <material name="marker"><color rgba="0.90 0.10 0.10 1"/></material>
  <material name="pulley"><color rgba="0.85 0.65 0.20 1"/></material>
  <material name="link_a"><color rgba="0.16 0.42 0.80 1"/></material>
  <material name="link_b"><color rgba="0.30 0.62 0.92 1"/></material>
  <material name="ee"><color rgba="0.95 0.40 0.10 1"/></material>

  <!-- ===== base: ground plate, pedestal column, motor housing (fixed to the world) ===== -->
  <link name="base">
    <inertial>
      <origin xyz="-0.05 0 0.1"/>
      <mass value="5.0"/>
      <inertia ixx="0.05" ixy="0" ixz="0" iyy="0.05" iyz="0" izz="0.05"/>
    </inertial>
    <visual name="ground_plate">
      <origin xyz="-0.1 0 0.01"/>
      <geometry><box size="0.4 0.24 0.02"/></geometry>
      <material name="ground"/>
    </visual>
    <visual name="pedestal">
      <origin xyz="0 0 0.245"/>
      <geometry><cylinder radius="0.04" length="0.45"/></geometry>
      <material name="pedestal"/>
    </visual>
    <visual name="shoulder_bracket">
      <origin xyz="0 0 0.465"/>
      <geometry><box size="0.05 0.05 0.012"/></geometry>
      <material name="pedestal"/>
    </visual>
    <visual name="motor_housing">
      <origin xyz="-0.18 0 0.06"/>
      <geometry><box size="0.2 0.06 0.08"/></geometry>
      <material name="housing"/>
    </visual>
  </link>

  <!-- ===== link1: L = 0.3 m, m = 1.0 kg, uniform solid cylinder r = 0.02 m ===== -->
  <link name="link1">
    <inertial>
      <origin xyz="0.15 0 0"/>
      <mass value="1"/>
      <inertia ixx="0.0002" ixy="0" ixz="0" iyy="0.0076" iyz="0" izz="0.0076"/>
    </inertial>
    <visual name="link1_pulley">
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.02" length="0.03"/></geometry>
      <material name="pulley"/>
    </visual>
    <visual name="link1_body">
      <origin xyz="0.15 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.014" length="0.3"/></geometry>
      <material name="link_a"/>
    </visual>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0.5" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="100.0" velocity="20.0"/>
    <dynamics damping="0.05" friction="0.0"/>
  </joint>

  <!-- ===== link2: L = 0.25 m, m = 0.6 kg, uniform solid cylinder r = 0.02 m ===== -->
  <link name="link2">
    <inertial>
      <origin xyz="0.125 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.00012" ixy="0" ixz="0" iyy="0.003185" iyz="0" izz="0.003185"/>
    </inertial>
    <visual name="link2_pulley">
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.02" length="0.03"/></geometry>
      <material name="pulley"/>
    </visual>
    <visual name="link2_body">
      <origin xyz="0.125 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.014" length="0.25"/></geometry>
      <material name="link_b"/>
    </visual>
  </link>
  <joint name="elbow" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="100.0" velocity="20.0"/>
    <dynamics damping="0.05" friction="0.0"/>
  </joint>

  <!-- actuator rotor 1 (visual only; turns with theta_1) -->
  <link name="rotor_1_link">
    <inertial>
      <mass value="1e-06"/>
      <inertia ixx="1e-10" ixy="0" ixz="0" iyy="1e-10" iyz="0" izz="1e-10"/>
    </inertial>
    <visual name="rotor_1_disc">
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.024" length="0.01"/></geometry>
      <material name="rotor"/>
    </visual>
    <visual name="rotor_1_marker">
      <origin xyz="0.012 -0.006 0"/>
      <geometry><box size="0.024 0.004 0.008"/></geometry>
      <material name="marker"/>
    </visual>
  </link>
  <joint name="rotor_1" type="continuous">
    <parent link="base"/>
    <child link="rotor_1_link"/>
    <origin xyz="-0.24 -0.036 0.1"/>
    <axis xyz="0 1 0"/>
  </joint>

  <!-- actuator rotor 2 (visual only; turns with theta_2) -->
  <link name="rotor_2_link">
    <inertial>
      <mass value="1e-06"/>
      <inertia ixx="1e-10" ixy="0" ixz="0" iyy="1e-10" iyz="0" izz="1e-10"/>
    </inertial>
    <visual name="rotor_2_disc">
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.024" length="0.01"/></geometry>
      <material name="rotor"/>
    </visual>
    <visual name="rotor_2_marker">
      <origin xyz="0.012 -0.006 0"/>
      <geometry><box size="0.024 0.004 0.008"/></geometry>
      <material name="marker"/>
    </visual>
  </link>
  <joint name="rotor_2" type="continuous">
    <parent link="base"/>
    <child link="rotor_2_link"/>
    <origin xyz="-0.18 -0.036 0.1"/>
    <axis xyz="0 1 0"/>
  </joint>

  <!-- actuator rotor 3 (visual only; turns with theta_3) -->
  <link name="rotor_3_link">
    <inertial>
      <mass value="1e-06"/>
      <inertia ixx="1e-10" ixy="0" ixz="0" iyy="1e-10" iyz="0" izz="1e-10"/>
    </inertial>
    <visual name="rotor_3_disc">
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.024" length="0.01"/></geometry>
      <material name="rotor"/>
    </visual>
    <visual name="rotor_3_marker">
      <origin xyz="0.012 -0.006 0"/>
      <geometry><box size="0.024 0.004 0.008"/></geometry>
      <material name="marker"/>
    </visual>
  </link>
  <joint name="rotor_3" type="continuous">
    <parent link="base"/>
    <child link="rotor_3_link"/>
    <origin xyz="-0.12 -0.036 0.1"/>
    <axis xyz="0 1 0"/>
  </joint>

  <!-- ===== end effector: frame at the tip of the last link (massless) ===== -->
  <link name="ee">
    <visual name="ee_marker">
      <geometry><sphere radius="0.018"/></geometry>
      <material name="ee"/>
    </visual>
  </link>
  <joint name="ee_joint" type="fixed">
    <parent link="link2"/>
    <child link="ee"/>
    <origin xyz="0.25 0 0" rpy="0 0 0"/>
  </joint>
</robot>
