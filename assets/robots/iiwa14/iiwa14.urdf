<?xml version="1.0"?>
<!-- KUKA LBR iiwa 14 R820. Kinematics as the public iiwa_description; velocity limit 10 rad/s (the ETA-IK paper's value); collision geometry: primitives fitted to enclose the public meshes of each link; written for warp_etaik. -->
<robot name="iiwa14">
  <material name="kuka_orange"><color rgba="1.0 0.42 0.04 1"/></material>
  <link name="iiwa_link_0">
    <inertial>
      <origin xyz="-0.0075 0 0.0725" rpy="0 0 0"/>
      <mass value="5"/>
      <inertia ixx="0.0873304" ixy="0" ixz="0" iyy="0.0904617" iyz="0" izz="0.0523388"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.1215" length="0.06"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.1215" length="0.06"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 0.109" rpy="0 0 0"/>
      <geometry><cylinder radius="0.1085" length="0.098"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.109" rpy="0 0 0"/>
      <geometry><cylinder radius="0.1085" length="0.098"/></geometry>
    </collision>
    <visual>
      <origin xyz="-0.111 0 0.0765" rpy="0 0 0"/>
      <geometry><box size="0.051 0.164 0.153"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="-0.111 0 0.0765" rpy="0 0 0"/>
      <geometry><box size="0.051 0.164 0.153"/></geometry>
    </collision>
  </link>
  <link name="iiwa_link_1">
    <inertial>
      <origin xyz="0 -0.0265 0.0905" rpy="0 0 0"/>
      <mass value="4"/>
      <inertia ixx="0.0732723" ixy="0" ixz="0" iyy="0.0650773" iyz="0" izz="0.0338057"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.011 0.055" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0965" length="0.132"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="0 -0.011 0.055" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0965" length="0.132"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 -0.0265 0.1905" rpy="-1.570796326795 0 0"/>
      <geometry><capsule radius="0.098" length="0.055" height="0.055"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="0 -0.0265 0.1905" rpy="-1.570796326795 0 0"/>
      <geometry><capsule radius="0.098" length="0.055" height="0.055"/></geometry>
    </collision>
  </link>
  <link name="iiwa_link_2">
    <inertial>
      <origin xyz="0.0005 0.1045 0.0295" rpy="0 0 0"/>
      <mass value="4"/>
      <inertia ixx="0.0670497" ixy="0" ixz="0" iyy="0.0310833" iyz="0" izz="0.0613163"/>
    </inertial>
    <visual>
      <origin xyz="0.0005 0.011 0.0295" rpy="0 0 0"/>
      <geometry><capsule radius="0.0975" length="0.04" height="0.04"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="0.0005 0.011 0.0295" rpy="0 0 0"/>
      <geometry><capsule radius="0.0975" length="0.04" height="0.04"/></geometry>
    </collision>
    <visual>
      <origin xyz="0.001 0.14225 0.021" rpy="-1.570796326795 0 0"/>
      <geometry><cylinder radius="0.09" length="0.1265"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="0.001 0.14225 0.021" rpy="-1.570796326795 0 0"/>
      <geometry><cylinder radius="0.09" length="0.1265"/></geometry>
    </collision>
  </link>
  <link name="iiwa_link_3">
    <inertial>
      <origin xyz="0 0.025 0.095" rpy="0 0 0"/>
      <mass value="3"/>
      <inertia ixx="0.0483773" ixy="0" ixz="0" iyy="0.04329" iyz="0" izz="0.0202253"/>
    </inertial>
    <visual>
      <origin xyz="0 0.015 0.06" rpy="0 0 0"/>
      <geometry><cylinder radius="0.083" length="0.142"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="0 0.015 0.06" rpy="0 0 0"/>
      <geometry><cylinder radius="0.083" length="0.142"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0.025 0.197" rpy="-1.570796326795 0 0"/>
      <geometry><capsule radius="0.087" length="0.051" height="0.051"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="0 0.025 0.197" rpy="-1.570796326795 0 0"/>
      <geometry><capsule radius="0.087" length="0.051" height="0.051"/></geometry>
    </collision>
  </link>
  <link name="iiwa_link_4">
    <inertial>
      <origin xyz="0 0.1015 0.02975" rpy="0 0 0"/>
      <mass value="2.7"/>
      <inertia ixx="0.0365563" ixy="0" ixz="0" iyy="0.0172027" iyz="0" izz="0.0326664"/>
    </inertial>
    <visual>
      <origin xyz="0 0.012 0.02975" rpy="0 0 0"/>
      <geometry><capsule radius="0.0805" length="0.0555" height="0.0555"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="0 0.012 0.02975" rpy="0 0 0"/>
      <geometry><capsule radius="0.0805" length="0.0555" height="0.0555"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0.12725 0.0175" rpy="-1.570796326795 0 0"/>
      <geometry><cylinder radius="0.086" length="0.1165"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="0 0.12725 0.0175" rpy="-1.570796326795 0 0"/>
      <geometry><cylinder radius="0.086" length="0.1165"/></geometry>
    </collision>
  </link>
  <link name="iiwa_link_5">
    <inertial>
      <origin xyz="-0.0005 0.037 0.08825" rpy="0 0 0"/>
      <mass value="1.7"/>
      <inertia ixx="0.0245145" ixy="0" ixz="0" iyy="0.021834" iyz="0" izz="0.00993381"/>
    </inertial>
    <visual>
      <origin xyz="-0.0005 0.0115 0.06" rpy="0 0 0"/>
      <geometry><cylinder radius="0.08" length="0.142"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="-0.0005 0.0115 0.06" rpy="0 0 0"/>
      <geometry><cylinder radius="0.08" length="0.142"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0.0645 0.193" rpy="-1.570796326795 0 0"/>
      <geometry><capsule radius="0.0745" length="0.007" height="0.007"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="0 0.0645 0.193" rpy="-1.570796326795 0 0"/>
      <geometry><capsule radius="0.0745" length="0.007" height="0.007"/></geometry>
    </collision>
  </link>
  <link name="iiwa_link_6">
    <inertial>
      <origin xyz="0 0.03075 0.00075" rpy="0 0 0"/>
      <mass value="1.8"/>
      <inertia ixx="0.0135514" ixy="0" ixz="0" iyy="0.00849169" iyz="0" izz="0.01172"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.013 0.00075" rpy="0 0 0"/>
      <geometry><capsule radius="0.0745" length="0.0365" height="0.0365"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="0 -0.013 0.00075" rpy="0 0 0"/>
      <geometry><capsule radius="0.0745" length="0.0365" height="0.0365"/></geometry>
    </collision>
    <visual>
      <origin xyz="-0.0005 0.05525 -0.0065" rpy="-1.570796326795 0 0"/>
      <geometry><cylinder radius="0.0675" length="0.0525"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="-0.0005 0.05525 -0.0065" rpy="-1.570796326795 0 0"/>
      <geometry><cylinder radius="0.0675" length="0.0525"/></geometry>
    </collision>
  </link>
  <link name="iiwa_link_7">
    <inertial>
      <origin xyz="0 0 0.01775" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.000914406" ixy="0" ixz="0" iyy="0.000914406" iyz="0" izz="0.0005408"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.01775" rpy="0 0 0"/>
      <geometry><cylinder radius="0.052" length="0.0565"/></geometry>
      <material name="kuka_orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.01775" rpy="0 0 0"/>
      <geometry><cylinder radius="0.052" length="0.0565"/></geometry>
    </collision>
  </link>
  <link name="iiwa_link_ee">
  </link>
  <joint name="iiwa_joint_1" type="revolute">
    <origin xyz="0 0 0.1575" rpy="0 0 0"/>
    <parent link="iiwa_link_0"/>
    <child link="iiwa_link_1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967" upper="2.967" effort="320" velocity="10"/>
  </joint>
  <joint name="iiwa_joint_2" type="revolute">
    <origin xyz="0 0 0.2025" rpy="1.570796326795 0 3.14159265359"/>
    <parent link="iiwa_link_1"/>
    <child link="iiwa_link_2"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.094" upper="2.094" effort="320" velocity="10"/>
  </joint>
  <joint name="iiwa_joint_3" type="revolute">
    <origin xyz="0 0.2045 0" rpy="1.570796326795 0 3.14159265359"/>
    <parent link="iiwa_link_2"/>
    <child link="iiwa_link_3"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967" upper="2.967" effort="176" velocity="10"/>
  </joint>
  <joint name="iiwa_joint_4" type="revolute">
    <origin xyz="0 0 0.2155" rpy="1.570796326795 0 0"/>
    <parent link="iiwa_link_3"/>
    <child link="iiwa_link_4"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.094" upper="2.094" effort="176" velocity="10"/>
  </joint>
  <joint name="iiwa_joint_5" type="revolute">
    <origin xyz="0 0.1845 0" rpy="-1.570796326795 3.14159265359 0"/>
    <parent link="iiwa_link_4"/>
    <child link="iiwa_link_5"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967" upper="2.967" effort="110" velocity="10"/>
  </joint>
  <joint name="iiwa_joint_6" type="revolute">
    <origin xyz="0 0 0.2155" rpy="1.570796326795 0 0"/>
    <parent link="iiwa_link_5"/>
    <child link="iiwa_link_6"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.094" upper="2.094" effort="40" velocity="10"/>
  </joint>
  <joint name="iiwa_joint_7" type="revolute">
    <origin xyz="0 0.081 0" rpy="-1.570796326795 3.14159265359 0"/>
    <parent link="iiwa_link_6"/>
    <child link="iiwa_link_7"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054" upper="3.054" effort="40" velocity="10"/>
  </joint>
  <joint name="iiwa_joint_ee" type="fixed">
    <origin xyz="0 0 0.045" rpy="0 0 0"/>
    <parent link="iiwa_link_7"/>
    <child link="iiwa_link_ee"/>
  </joint>
</robot>
