<?xml version="1.0"?>
<!-- Universal Robots UR5. Kinematics as the public ur_description (shoulder_lift and wrist_1 origins pitched by pi/2: zero = arm horizontal); collision geometry: primitives fitted to enclose the public meshes of each link; written for warp_etaik. -->
<robot name="ur5">
  <material name="ur_grey"><color rgba="0.7 0.7 0.7 1"/></material>
  <link name="base_link">
    <inertial>
      <origin xyz="0 -0.01875 0.01075" rpy="0 0 0"/>
      <mass value="4"/>
      <inertia ixx="0.0208108" ixy="0" ixz="0" iyy="0.0166671" iyz="0" izz="0.0185497"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.01075" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0735" length="0.0215"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.01075" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0735" length="0.0215"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 -0.0915 0.0075" rpy="0 0 0"/>
      <geometry><box size="0.029 0.039 0.015"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <collision>
      <origin xyz="0 -0.0915 0.0075" rpy="0 0 0"/>
      <geometry><box size="0.029 0.039 0.015"/></geometry>
    </collision>
  </link>
  <link name="shoulder_link">
    <inertial>
      <origin xyz="0 0.0055 0.00175" rpy="0 0 0"/>
      <mass value="3.7"/>
      <inertia ixx="0.0395534" ixy="0" ixz="0" iyy="0.0245681" iyz="0" izz="0.0238653"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.00175" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.1355"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.00175" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.1355"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0.0055 0" rpy="-1.570796326795 0 0"/>
      <geometry><cylinder radius="0.0595" length="0.132"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0.0055 0" rpy="-1.570796326795 0 0"/>
      <geometry><cylinder radius="0.0595" length="0.132"/></geometry>
    </collision>
  </link>
  <link name="upper_arm_link">
    <inertial>
      <origin xyz="0 0.00175 0.21275" rpy="0 0 0"/>
      <mass value="8.4"/>
      <inertia ixx="0.256139" ixy="0" ixz="0" iyy="0.219005" iyz="0" izz="0.0600714"/>
    </inertial>
    <visual>
      <origin xyz="0 0.00175 0.0045" rpy="-1.570796326795 0 0"/>
      <geometry><cylinder radius="0.064" length="0.1355"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0.00175 0.0045" rpy="-1.570796326795 0 0"/>
      <geometry><cylinder radius="0.064" length="0.1355"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 0.2135" rpy="0 0 0"/>
      <geometry><capsule radius="0.0585" length="0.361" height="0.361"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.2135" rpy="0 0 0"/>
      <geometry><capsule radius="0.0585" length="0.361" height="0.361"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0.00175 0.4215" rpy="-1.570796326795 0 0"/>
      <geometry><cylinder radius="0.0635" length="0.1355"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0.00175 0.4215" rpy="-1.570796326795 0 0"/>
      <geometry><cylinder radius="0.0635" length="0.1355"/></geometry>
    </collision>
  </link>
  <link name="forearm_link">
    <inertial>
      <origin xyz="0 0.0075 0.1865" rpy="0 0 0"/>
      <mass value="2.3"/>
      <inertia ixx="0.0547149" ixy="0" ixz="0" iyy="0.0486429" iyz="0" izz="0.0113194"/>
    </inertial>
    <visual>
      <origin xyz="0 0.0075 0" rpy="-1.570796326795 0 0"/>
      <geometry><cylinder radius="0.0585" length="0.096"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0.0075 0" rpy="-1.570796326795 0 0"/>
      <geometry><cylinder radius="0.0585" length="0.096"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 0.20375" rpy="0 0 0"/>
      <geometry><capsule radius="0.0485" length="0.3185" height="0.3185"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.20375" rpy="0 0 0"/>
      <geometry><capsule radius="0.0485" length="0.3185" height="0.3185"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 -0.00475 0.3925" rpy="-1.570796326795 0 0"/>
      <geometry><cylinder radius="0.039" length="0.1065"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <collision>
      <origin xyz="0 -0.00475 0.3925" rpy="-1.570796326795 0 0"/>
      <geometry><cylinder radius="0.039" length="0.1065"/></geometry>
    </collision>
  </link>
  <link name="wrist_1_link">
    <inertial>
      <origin xyz="0 0.0815 -0.00475" rpy="0 0 0"/>
      <mass value="1.2"/>
      <inertia ixx="0.00538763" ixy="0" ixz="0" iyy="0.00538763" iyz="0" izz="0.0020808"/>
    </inertial>
    <visual>
      <origin xyz="0 0.0815 -0.00475" rpy="0 0 0"/>
      <geometry><cylinder radius="0.051" length="0.1065"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0.0815 -0.00475" rpy="0 0 0"/>
      <geometry><cylinder radius="0.051" length="0.1065"/></geometry>
    </collision>
  </link>
  <link name="wrist_2_link">
    <inertial>
      <origin xyz="0 -0.00475 0.083" rpy="0 0 0"/>
      <mass value="1.2"/>
      <inertia ixx="0.00538763" ixy="0" ixz="0" iyy="0.0020808" iyz="0" izz="0.00538763"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.00475 0.083" rpy="-1.570796326795 0 0"/>
      <geometry><cylinder radius="0.051" length="0.1065"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <collision>
      <origin xyz="0 -0.00475 0.083" rpy="-1.570796326795 0 0"/>
      <geometry><cylinder radius="0.051" length="0.1065"/></geometry>
    </collision>
  </link>
  <link name="wrist_3_link">
    <inertial>
      <origin xyz="0 0.0645 0.0025" rpy="0 0 0"/>
      <mass value="0.2"/>
      <inertia ixx="0.0003375" ixy="0" ixz="0" iyy="0.0002187" iyz="0" izz="0.0003375"/>
    </inertial>
    <visual>
      <origin xyz="0 0.0645 0.0025" rpy="-1.570796326795 0 0"/>
      <geometry><cylinder radius="0.0405" length="0.036"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0.0645 0.0025" rpy="-1.570796326795 0 0"/>
      <geometry><cylinder radius="0.0405" length="0.036"/></geometry>
    </collision>
  </link>
  <link name="tool0">
  </link>
  <joint name="shoulder_pan_joint" type="revolute">
    <origin xyz="0 0 0.089159" rpy="0 0 0"/>
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141593" upper="3.141593" effort="150" velocity="3.15"/>
  </joint>
  <joint name="shoulder_lift_joint" type="revolute">
    <origin xyz="0 0.13585 0" rpy="0 1.570796326795 0"/>
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.141593" upper="3.141593" effort="150" velocity="3.15"/>
  </joint>
  <joint name="elbow_joint" type="revolute">
    <origin xyz="0 -0.1197 0.425" rpy="0 0 0"/>
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.141593" upper="3.141593" effort="150" velocity="3.15"/>
  </joint>
  <joint name="wrist_1_joint" type="revolute">
    <origin xyz="0 0 0.39225" rpy="0 1.570796326795 0"/>
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.141593" upper="3.141593" effort="28" velocity="3.2"/>
  </joint>
  <joint name="wrist_2_joint" type="revolute">
    <origin xyz="0 0.093 0" rpy="0 0 0"/>
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141593" upper="3.141593" effort="28" velocity="3.2"/>
  </joint>
  <joint name="wrist_3_joint" type="revolute">
    <origin xyz="0 0 0.09465" rpy="0 0 0"/>
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.141593" upper="3.141593" effort="28" velocity="3.2"/>
  </joint>
  <joint name="wrist_3_link-tool0_fixed_joint" type="fixed">
    <origin xyz="0 0.0823 0" rpy="-1.570796326795 0 0"/>
    <parent link="wrist_3_link"/>
    <child link="tool0"/>
  </joint>
</robot>
