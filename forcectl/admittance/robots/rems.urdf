<?xml version="1.0"?>
<!--
  REMS-like cooperatively controlled drilling robot (forcectl bundled model).

  The published REMS (Robotic ENT Microsurgery System) is built from three
  linear stages (X, Y, Z) and two rotations (roll and tilt) carrying a
  force-sensing drill. This file is a kinematic/dynamic stand-in, NOT the
  manufacturer's data. Every number below is an ASSUMPTION chosen to be
  plausible for a bench-top surgical robot; each one is documented where it
  appears and summarised in docs/readme/admittance.md.

  Frames and conventions
  - world = base_link = robot base; z points up, the patient lies below the
    robot, so the drill points down (-z) in the neutral configuration q = 0.
  - SI units: metres, radians, kilograms, m/s, rad/s.
  - Joint order (Pinocchio q / dq order): x_stage, y_stage, z_stage, roll, tilt.

  Assumed limits (all joints centred at 0, q = 0 is the middle of every range)
  - x/y/z stage travel: +-0.050 m (+-50 mm), speed 0.020 m/s (20 mm/s).
  - roll (about base x): +-0.5236 rad (+-30 deg), speed 0.25 rad/s (~14 deg/s).
  - tilt (about the rolled y axis): +-0.5236 rad (+-30 deg), speed 0.25 rad/s.
    With the 0.15 m tip lever arm, 0.25 rad/s moves the tip at <= 37.5 mm/s.
  - Effort limits: 200 N per stage, 10 N*m per rotation (assumed drive sizes).

  Assumed geometry
  - Z stage carriage rides 0.45 m above the base origin at q = 0.
  - roll and tilt axes intersect 0.05 m below the Z carriage (a remote
    wrist, so rotations do not translate the last joint origin).
  - wrist force/torque sensor frame "wrist_sensor": 0.03 m below the tilt
    axis, on the tool axis (6-axis F/T sensor between tilt link and handle).
  - drill handle "drill_handle": 0.045 m to 0.125 m below the tilt axis
    (below the 0.015 m thick sensor).
  - tool tip frame "tool_tip": the burr centre, 0.15 m below the tilt axis
    (the last joint), so the neutral tip position is (0, 0, 0.25) m.
  Assumed masses (solid boxes/cylinders; inertias from the usual formulas)
  - X carriage 3.0 kg, Y carriage 2.0 kg, Z carriage 1.5 kg, roll yoke
    0.6 kg, tilt link 0.4 kg, sensor 0.12 kg, drill handle 0.45 kg, burr
    shaft 0.02 kg.
-->
<robot name="rems_like">
  <link name="base_link">
    <inertial>
      <!-- base plate 0.40 x 0.40 x 0.02 m, 8 kg (fixed; only for completeness) -->
      <origin xyz="0 0 0.01" rpy="0 0 0"/>
      <mass value="8.0"/>
      <inertia ixx="0.1069" ixy="0" ixz="0" iyy="0.1069" iyz="0" izz="0.2133"/>
    </inertial>
  </link>

  <!-- X linear stage: travel +-50 mm, 20 mm/s, 200 N (assumed) -->
  <joint name="x_stage" type="prismatic">
    <parent link="base_link"/>
    <child link="x_carriage"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.05" upper="0.05" velocity="0.02" effort="200"/>
  </joint>
  <link name="x_carriage">
    <inertial>
      <!-- 0.20 x 0.15 x 0.04 m box, 3.0 kg -->
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="3.0"/>
      <inertia ixx="0.006025" ixy="0" ixz="0" iyy="0.0104" iyz="0" izz="0.015625"/>
    </inertial>
  </link>

  <!-- Y linear stage: travel +-50 mm, 20 mm/s, 200 N (assumed) -->
  <joint name="y_stage" type="prismatic">
    <parent link="x_carriage"/>
    <child link="y_carriage"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.05" upper="0.05" velocity="0.02" effort="200"/>
  </joint>
  <link name="y_carriage">
    <inertial>
      <!-- 0.15 x 0.15 x 0.04 m box, 2.0 kg -->
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.004017" ixy="0" ixz="0" iyy="0.004017" iyz="0" izz="0.0075"/>
    </inertial>
  </link>

  <!-- Z linear stage (vertical column): travel +-50 mm, 20 mm/s, 200 N (assumed) -->
  <joint name="z_stage" type="prismatic">
    <parent link="y_carriage"/>
    <child link="z_carriage"/>
    <origin xyz="0 0 0.35" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.05" upper="0.05" velocity="0.02" effort="200"/>
  </joint>
  <link name="z_carriage">
    <inertial>
      <!-- 0.10 x 0.06 x 0.12 m box, 1.5 kg -->
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0.00225" ixy="0" ixz="0" iyy="0.003050" iyz="0" izz="0.00170"/>
    </inertial>
  </link>

  <!-- Roll about the base x axis: +-30 deg, 0.25 rad/s, 10 N*m (assumed) -->
  <joint name="roll" type="revolute">
    <parent link="z_carriage"/>
    <child link="roll_yoke"/>
    <origin xyz="0 0 -0.05" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.5236" upper="0.5236" velocity="0.25" effort="10"/>
  </joint>
  <link name="roll_yoke">
    <inertial>
      <!-- yoke approximated as a 0.08 x 0.08 x 0.03 m box, 0.6 kg -->
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.000365" ixy="0" ixz="0" iyy="0.000365" iyz="0" izz="0.00064"/>
    </inertial>
  </link>

  <!-- Tilt about the rolled y axis: +-30 deg, 0.25 rad/s, 10 N*m (assumed) -->
  <joint name="tilt" type="revolute">
    <parent link="roll_yoke"/>
    <child link="tilt_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.5236" upper="0.5236" velocity="0.25" effort="10"/>
  </joint>
  <link name="tilt_link">
    <inertial>
      <!-- 0.03 m long, 0.05 m wide block hanging below the tilt axis, 0.4 kg -->
      <origin xyz="0 0 -0.015" rpy="0 0 0"/>
      <mass value="0.4"/>
      <inertia ixx="0.000113" ixy="0" ixz="0" iyy="0.000113" iyz="0" izz="0.000167"/>
    </inertial>
  </link>

  <!-- Wrist 6-axis force/torque sensor, 0.03 m below the tilt axis (assumed) -->
  <joint name="wrist_sensor_mount" type="fixed">
    <parent link="tilt_link"/>
    <child link="wrist_sensor"/>
    <origin xyz="0 0 -0.03" rpy="0 0 0"/>
  </joint>
  <link name="wrist_sensor">
    <inertial>
      <!-- disc 0.045 m diameter, 0.015 m thick, 0.12 kg -->
      <origin xyz="0 0 -0.0075" rpy="0 0 0"/>
      <mass value="0.12"/>
      <inertia ixx="0.0000175" ixy="0" ixz="0" iyy="0.0000175" iyz="0" izz="0.0000304"/>
    </inertial>
  </link>

  <!-- Drill handle held by the surgeon: 0.08 m long, below the sensor (assumed) -->
  <joint name="drill_handle_mount" type="fixed">
    <parent link="wrist_sensor"/>
    <child link="drill_handle"/>
    <origin xyz="0 0 -0.015" rpy="0 0 0"/>
  </joint>
  <link name="drill_handle">
    <inertial>
      <!-- cylinder 0.025 m diameter, 0.08 m long along -z, 0.45 kg -->
      <origin xyz="0 0 -0.04" rpy="0 0 0"/>
      <mass value="0.45"/>
      <inertia ixx="0.000258" ixy="0" ixz="0" iyy="0.000258" iyz="0" izz="0.0000352"/>
    </inertial>
  </link>

  <!-- Burr shaft and tip: tool tip (burr centre) 0.15 m below the tilt axis -->
  <joint name="burr_mount" type="fixed">
    <parent link="drill_handle"/>
    <child link="burr_shaft"/>
    <origin xyz="0 0 -0.08" rpy="0 0 0"/>
  </joint>
  <link name="burr_shaft">
    <inertial>
      <!-- steel shaft 2.35 mm diameter, 0.025 m long, 0.02 kg -->
      <origin xyz="0 0 -0.0125" rpy="0 0 0"/>
      <mass value="0.02"/>
      <inertia ixx="0.00000105" ixy="0" ixz="0" iyy="0.00000105" iyz="0" izz="0.0000000138"/>
    </inertial>
  </link>
  <joint name="tool_tip_joint" type="fixed">
    <parent link="burr_shaft"/>
    <child link="tool_tip"/>
    <origin xyz="0 0 -0.025" rpy="0 0 0"/>
  </joint>
  <link name="tool_tip"/>
</robot>
