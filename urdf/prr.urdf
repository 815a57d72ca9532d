<?xml version="1.0"?>
<!--
  The PRR arm of the RNEA course report (doc/model.md), with the report's
  parameters: a2 = a3 = 1 m, lc = 0.5 m, m = 50 kg, I = 10 kg m^2 (isotropic).

  Frames.  base_link is frame 0.  link1 is Siciliano's frame 1: it sits d1
  along z0 and is oriented by R_1^0 = [[-1, 0, 0], [0, 0, 1], [0, 1, 0]]
  (rpy = pi/2 0 pi), so the prismatic axis z0 is y1.  URDF link frames sit at
  the joints (proximal), Siciliano's at the distal end of each link: link2
  and link3 are Siciliano's frames 2 and 3 moved back by a2, a3 along their
  x axes, so each centre of mass is lc along x from its joint.  tool is
  Siciliano's frame 3 (the tip of link 3).  Joint torques are the same in
  either set of frames.

  Gravity.  URDF has no gravity element.  The PRR's gravity is
  [-9.81, 0, 0] m/s^2 in base_link (frame 0): in the plane of the arm, along
  +x1, so the arm hangs along gravity at q2 = q3 = 0.  Pass it when loading
  this file (load_urdf(..., gravity=[-9.81, 0, 0]); config/prr.yaml holds it).
-->
<robot name="prr">
  <material name="grey"><color rgba="0.6 0.6 0.6 1"/></material>
  <material name="blue"><color rgba="0.2 0.4 0.8 1"/></material>
  <material name="orange"><color rgba="0.9 0.5 0.1 1"/></material>

  <link name="base_link">
    <visual>
      <!-- the rail of the prismatic joint, along z0 -->
      <geometry><box size="0.1 0.1 2.0"/></geometry>
      <material name="grey"/>
    </visual>
  </link>

  <joint name="joint1" type="prismatic">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 3.141592653589793"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.0" upper="1.0" effort="5000.0" velocity="2.0"/>
  </joint>

  <link name="link1">
    <inertial>
      <!-- lc1 = 0.5 m behind frame 1 along the prismatic axis (it moves no torque) -->
      <origin xyz="0 -0.5 0" rpy="0 0 0"/>
      <mass value="50.0"/>
      <inertia ixx="10.0" ixy="0.0" ixz="0.0" iyy="10.0" iyz="0.0" izz="10.0"/>
    </inertial>
    <visual>
      <!-- the carriage: a1 = 1 m along the prismatic axis, ending at joint 2 -->
      <origin xyz="0 -0.5 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.06" length="1.0"/></geometry>
      <material name="grey"/>
    </visual>
  </link>

  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="3000.0"
           velocity="3.0"/>
  </joint>

  <link name="link2">
    <inertial>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <mass value="50.0"/>
      <inertia ixx="10.0" ixy="0.0" ixz="0.0" iyy="10.0" iyz="0.0" izz="10.0"/>
    </inertial>
    <visual>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <geometry><box size="1.0 0.08 0.08"/></geometry>
      <material name="blue"/>
    </visual>
  </link>

  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="1.0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="1500.0"
           velocity="3.0"/>
  </joint>

  <link name="link3">
    <inertial>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <mass value="50.0"/>
      <inertia ixx="10.0" ixy="0.0" ixz="0.0" iyy="10.0" iyz="0.0" izz="10.0"/>
    </inertial>
    <visual>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <geometry><box size="1.0 0.06 0.06"/></geometry>
      <material name="orange"/>
    </visual>
  </link>

  <joint name="tool_joint" type="fixed">
    <parent link="link3"/>
    <child link="tool"/>
    <origin xyz="1.0 0 0" rpy="0 0 0"/>
  </joint>

  <!-- Siciliano's frame 3, massless -->
  <link name="tool"/>
</robot>
