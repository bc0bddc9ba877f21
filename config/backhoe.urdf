<?xml version="1.0"?>
<!--
  Robotic backhoe of the paper (Tables 1 and 2): swing about the vertical axis, then boom,
  stick and bucket about parallel horizontal axes.  Frames: x forward, z up; every planar
  link frame sits on its joint with x along the link, and the planar joints turn about -y,
  so a positive angle lifts the link (counter-clockwise seen from +y... i.e. x towards +z).

  Masses, lengths and inertias about the centre of mass, axis parallel to the joint axis,
  are Table 2's.  What Table 2 does not give, chosen here (see README, "Chosen parameters"):
  the turret (swing link) body, the boom pivot offset (0.15 m forward, 0.80 m up), the
  centres of mass at mid-link, the two small principal inertias (10 % of the given one),
  joint limits and actuator torque limits.  The boxes of <visual> are for viewers only (the 3D
  panels of Foxglove and Lichtblick, docs/frontends.md); the model reads no geometry.
-->
<robot name="backhoe">
  <link name="base_link">
    <visual>
      <origin xyz="0 0 -0.1" rpy="0 0 0"/>
      <geometry><box size="1.2 1.0 0.2"/></geometry>
      <material name="grey"><color rgba="0.3 0.3 0.3 1"/></material>
    </visual>
  </link>

  <joint name="swing" type="revolute">
    <parent link="base_link"/>
    <child link="turret"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5708" upper="1.5708" effort="2000" velocity="1.0"/>
  </joint>
  <link name="turret">
    <inertial>
      <origin xyz="0 0 0.4" rpy="0 0 0"/>
      <mass value="60.0"/>
      <inertia ixx="5.0" ixy="0" ixz="0" iyy="5.0" iyz="0" izz="4.0"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.4" rpy="0 0 0"/>
      <geometry><box size="0.6 0.5 0.8"/></geometry>
      <material name="yellow"><color rgba="0.95 0.7 0.1 1"/></material>
    </visual>
  </link>

  <joint name="boom" type="revolute">
    <parent link="turret"/>
    <child link="boom_link"/>
    <origin xyz="0.15 0 0.80" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-1.20" upper="1.00" effort="3000" velocity="1.5"/>
  </joint>
  <link name="boom_link">
    <inertial>
      <origin xyz="0.71 0 0" rpy="0 0 0"/>
      <mass value="33.43"/>
      <inertia ixx="0.98" ixy="0" ixz="0" iyy="9.80" iyz="0" izz="9.80"/>
    </inertial>
    <visual>
      <origin xyz="0.71 0 0" rpy="0 0 0"/>
      <geometry><box size="1.42 0.12 0.16"/></geometry>
      <material name="yellow"><color rgba="0.95 0.7 0.1 1"/></material>
    </visual>
  </link>

  <joint name="stick" type="revolute">
    <parent link="boom_link"/>
    <child link="stick_link"/>
    <origin xyz="1.42 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.80" upper="-0.20" effort="1500" velocity="2.0"/>
  </joint>
  <link name="stick_link">
    <inertial>
      <origin xyz="0.3495 0 0" rpy="0 0 0"/>
      <mass value="10.1"/>
      <inertia ixx="0.621" ixy="0" ixz="0" iyy="6.21" iyz="0" izz="6.21"/>
    </inertial>
    <visual>
      <origin xyz="0.3495 0 0" rpy="0 0 0"/>
      <geometry><box size="0.699 0.10 0.12"/></geometry>
      <material name="yellow"><color rgba="0.95 0.7 0.1 1"/></material>
    </visual>
  </link>

  <joint name="bucket" type="revolute">
    <parent link="stick_link"/>
    <child link="bucket_link"/>
    <origin xyz="0.699 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.60" upper="0.60" effort="800" velocity="2.5"/>
  </joint>
  <link name="bucket_link">
    <inertial>
      <origin xyz="0.275 0 0" rpy="0 0 0"/>
      <mass value="2.45"/>
      <inertia ixx="0.2432" ixy="0" ixz="0" iyy="2.432" iyz="0" izz="2.432"/>
    </inertial>
    <visual>
      <origin xyz="0.275 0 0" rpy="0 0 0"/>
      <geometry><box size="0.55 0.30 0.15"/></geometry>
      <material name="yellow"><color rgba="0.95 0.7 0.1 1"/></material>
    </visual>
  </link>

  <joint name="bucket_tip_joint" type="fixed">
    <parent link="bucket_link"/>
    <child link="bucket_tip"/>
    <origin xyz="0.55 0 0" rpy="0 0 0"/>
  </joint>
  <link name="bucket_tip"/>
</robot>
