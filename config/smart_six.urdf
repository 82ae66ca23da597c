<?xml version="1.0"?>
<!-- Comau Smart SiX 6-1.4, written for this project from its public DH parameters
     (d1=0.450, a1=0.150, a2=0.590, a3=0.130, d4=0.64707, d6=0.095 m).
     Zero pose: upper arm vertical, forearm horizontal along +x, wrist straight.
     Mapping to Comau joint angles: J1=q1, J2=q2, J3=q3-90deg, J4=q4, J5=q5, J6=q6
     (so the URDF range of joint_3, -80..90 deg, is Comau J3 -170..0 deg).
     Masses and inertias are approximations (solid cylinders and boxes, total 168 kg):
     the manufacturer does not publish them. The fixed frame "tool" is the TCP, 0.255878 m
     beyond the flange along the flange axis, its z axis pointing back along that axis so that
     the paper's nominal orientation RPY [pi/2, 0, pi/2] puts the wrist singularity (q5=0)
     at [0, 0.83, 1.077] m (docs/robot-model.md derives it). -->
<robot name="comau_smart_six_6_1_4">
  <material name="comau_grey"><color rgba="0.55 0.57 0.60 1"/></material>
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.12" rpy="0 0 0"/>
      <mass value="45.0"/>
      <inertia ixx="0.66600" ixy="0" ixz="0" iyy="0.66600" iyz="0" izz="0.90000"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.12" rpy="0 0 0"/>
      <geometry><cylinder radius="0.2" length="0.24"/></geometry>
      <material name="comau_grey"/>
    </visual>
  </link>
  <link name="link_1">
    <inertial>
      <origin xyz="0.05 0 0.3" rpy="0 0 0"/>
      <mass value="45.0"/>
      <inertia ixx="0.66263" ixy="0" ixz="0" iyy="0.66263" iyz="0" izz="0.65025"/>
    </inertial>
    <visual>
      <origin xyz="0.05 0 0.3" rpy="0 0 0"/>
      <geometry><cylinder radius="0.17" length="0.3"/></geometry>
      <material name="comau_grey"/>
    </visual>
  </link>
  <link name="link_2">
    <inertial>
      <origin xyz="0 0 0.295" rpy="0 0 0"/>
      <mass value="35.0"/>
      <inertia ixx="1.08617" ixy="0" ixz="0" iyy="1.08617" iyz="0" izz="0.14175"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.295" rpy="0 0 0"/>
      <geometry><cylinder radius="0.09" length="0.59"/></geometry>
      <material name="comau_grey"/>
    </visual>
  </link>
  <link name="link_3">
    <inertial>
      <origin xyz="0.05 0 0.08" rpy="0 0 0"/>
      <mass value="25.0"/>
      <inertia ixx="0.23104" ixy="0" ixz="0" iyy="0.31771" iyz="0" izz="0.28833"/>
    </inertial>
    <visual>
      <origin xyz="0.05 0 0.08" rpy="0 0 0"/>
      <geometry><box size="0.3 0.22 0.25"/></geometry>
      <material name="comau_grey"/>
    </visual>
  </link>
  <link name="link_4">
    <inertial>
      <origin xyz="0.32 0 0" rpy="0 0 0"/>
      <mass value="12.0"/>
      <inertia ixx="0.02940" ixy="0" ixz="0" iyy="0.31720" iyz="0" izz="0.31720"/>
    </inertial>
    <visual>
      <origin xyz="0.32 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.07" length="0.55"/></geometry>
      <material name="comau_grey"/>
    </visual>
  </link>
  <link name="link_5">
    <inertial>
      <origin xyz="0.03 0 0" rpy="0 0 0"/>
      <mass value="4.5"/>
      <inertia ixx="0.00810" ixy="0" ixz="0" iyy="0.00780" iyz="0" izz="0.00780"/>
    </inertial>
    <visual>
      <origin xyz="0.03 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.06" length="0.1"/></geometry>
      <material name="comau_grey"/>
    </visual>
  </link>
  <link name="link_6">
    <inertial>
      <origin xyz="0.01 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.00125" ixy="0" ixz="0" iyy="0.00066" iyz="0" izz="0.00066"/>
    </inertial>
    <visual>
      <origin xyz="0.01 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.05" length="0.02"/></geometry>
      <material name="comau_grey"/>
    </visual>
  </link>
  <link name="tool">
    <inertial>
      <origin xyz="-0.12 0 0" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.00010" ixy="0" ixz="0" iyy="0.00245" iyz="0" izz="0.00245"/>
    </inertial>
    <visual>
      <origin xyz="-0.12 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.02" length="0.24"/></geometry>
      <material name="comau_grey"/>
    </visual>
  </link>
  <joint name="joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="link_1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967060" upper="2.967060" velocity="2.4435" effort="1000"/>
  </joint>
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0.15 0 0.45" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.483530" upper="2.705260" velocity="2.7925" effort="1000"/>
  </joint>
  <joint name="joint_3" type="revolute">
    <parent link="link_2"/>
    <child link="link_3"/>
    <origin xyz="0 0 0.59" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-1.396263" upper="1.570796" velocity="2.9671" effort="1000"/>
  </joint>
  <joint name="joint_4" type="revolute">
    <parent link="link_3"/>
    <child link="link_4"/>
    <origin xyz="0 0 0.13" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3.665191" upper="3.665191" velocity="7.8540" effort="1000"/>
  </joint>
  <joint name="joint_5" type="revolute">
    <parent link="link_4"/>
    <child link="link_5"/>
    <origin xyz="0.64707 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.268928" upper="2.268928" velocity="6.5450" effort="1000"/>
  </joint>
  <joint name="joint_6" type="revolute">
    <parent link="link_5"/>
    <child link="link_6"/>
    <origin xyz="0.095 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-47.123890" upper="47.123890" velocity="9.5993" effort="1000"/>
  </joint>
  <joint name="tool_joint" type="fixed">
    <parent link="link_6"/>
    <child link="tool"/>
    <origin xyz="0.255878 0 0" rpy="0 -1.5707963267948966 0"/>
  </joint>
</robot>
