<?xml version="1.0"?>
<!-- Franka Emika Panda with hand (fingers fixed open at 0.04 m). Kinematics from the public franka_description; collision geometry: primitives fitted to enclose the public meshes of each link; written for warp_etaik. -->
<robot name="panda">
  <material name="panda_white"><color rgba="0.9 0.9 0.9 1"/></material>
  <link name="panda_link0">
    <inertial>
      <origin xyz="-0.0395 0 0.07" rpy="0 0 0"/>
      <mass value="3"/>
      <inertia ixx="0.036581" ixy="0" ixz="0" iyy="0.043432" iyz="0" izz="0.024901"/>
    </inertial>
    <visual>
      <origin xyz="-0.0085 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.095" length="0.142"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="-0.0085 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.095" length="0.142"/></geometry>
    </collision>
    <visual>
      <origin xyz="-0.0775 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.088" length="0.142"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="-0.0775 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.088" length="0.142"/></geometry>
    </collision>
  </link>
  <link name="panda_link1">
    <inertial>
      <origin xyz="0 -0.041 -0.10025" rpy="0 0 0"/>
      <mass value="2.7"/>
      <inertia ixx="0.0314357" ixy="0" ixz="0" iyy="0.0262348" iyz="0" izz="0.0131609"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.0115 -0.10025" rpy="0 0 0"/>
      <geometry><capsule radius="0.0665" length="0.1815" height="0.1815"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 -0.0115 -0.10025" rpy="0 0 0"/>
      <geometry><capsule radius="0.0665" length="0.1815" height="0.1815"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 -0.041 -0.011" rpy="-1.570796326795 0 0"/>
      <geometry><capsule radius="0.0665" length="0.069" height="0.069"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 -0.041 -0.011" rpy="-1.570796326795 0 0"/>
      <geometry><capsule radius="0.0665" length="0.069" height="0.069"/></geometry>
    </collision>
  </link>
  <link name="panda_link2">
    <inertial>
      <origin xyz="0 -0.10125 0.03975" rpy="0 0 0"/>
      <mass value="2.7"/>
      <inertia ixx="0.0319483" ixy="0" ixz="0" iyy="0.0133896" iyz="0" izz="0.0265188"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.011 0.03975" rpy="0 0 0"/>
      <geometry><capsule radius="0.0665" length="0.0715" height="0.0715"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 -0.011 0.03975" rpy="0 0 0"/>
      <geometry><capsule radius="0.0665" length="0.0715" height="0.0715"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 -0.10125 0.011" rpy="1.570796326795 0 0"/>
      <geometry><capsule radius="0.0665" length="0.1835" height="0.1835"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 -0.10125 0.011" rpy="1.570796326795 0 0"/>
      <geometry><capsule radius="0.0665" length="0.1835" height="0.1835"/></geometry>
    </collision>
  </link>
  <link name="panda_link3">
    <inertial>
      <origin xyz="0.04025 0.033 -0.05425" rpy="0 0 0"/>
      <mass value="3.2"/>
      <inertia ixx="0.0276497" ixy="0" ixz="0" iyy="0.0284327" iyz="0" izz="0.0204438"/>
    </inertial>
    <visual>
      <origin xyz="0.004 0.0075 -0.05425" rpy="0 0 0"/>
      <geometry><capsule radius="0.0635" length="0.1315" height="0.1315"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0.004 0.0075 -0.05425" rpy="0 0 0"/>
      <geometry><capsule radius="0.0635" length="0.1315" height="0.1315"/></geometry>
    </collision>
    <visual>
      <origin xyz="0.0765 0.033 -0.0055" rpy="-1.570796326795 0 0"/>
      <geometry><capsule radius="0.0635" length="0.065" height="0.065"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0.0765 0.033 -0.0055" rpy="-1.570796326795 0 0"/>
      <geometry><capsule radius="0.0635" length="0.065" height="0.065"/></geometry>
    </collision>
  </link>
  <link name="panda_link4">
    <inertial>
      <origin xyz="-0.04225 0.065 0.032" rpy="0 0 0"/>
      <mass value="3.5"/>
      <inertia ixx="0.0284025" ixy="0" ixz="0" iyy="0.0223604" iyz="0" izz="0.0292589"/>
    </inertial>
    <visual>
      <origin xyz="-0.006 0.0055 0.032" rpy="0 0 0"/>
      <geometry><capsule radius="0.0635" length="0.065" height="0.065"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="-0.006 0.0055 0.032" rpy="0 0 0"/>
      <geometry><capsule radius="0.0635" length="0.065" height="0.065"/></geometry>
    </collision>
    <visual>
      <origin xyz="-0.0785 0.0695 0.0075" rpy="-1.570796326795 0 0"/>
      <geometry><capsule radius="0.0635" length="0.11" height="0.11"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="-0.0785 0.0695 0.0075" rpy="-1.570796326795 0 0"/>
      <geometry><capsule radius="0.0635" length="0.11" height="0.11"/></geometry>
    </collision>
  </link>
  <link name="panda_link5">
    <inertial>
      <origin xyz="0 0.063 -0.13225" rpy="0 0 0"/>
      <mass value="1.8"/>
      <inertia ixx="0.0304152" ixy="0" ixz="0" iyy="0.0241142" iyz="0" izz="0.0104078"/>
    </inertial>
    <visual>
      <origin xyz="0 0.0035 -0.18425" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0585" length="0.1625"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 0.0035 -0.18425" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0585" length="0.1625"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0.0775 -0.09975" rpy="0 0 0"/>
      <geometry><capsule radius="0.0535" length="0.2115" height="0.2115"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 0.0775 -0.09975" rpy="0 0 0"/>
      <geometry><capsule radius="0.0535" length="0.2115" height="0.2115"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0.07325 0" rpy="-1.570796326795 0 0"/>
      <geometry><cylinder radius="0.0505" length="0.1145"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 0.07325 0" rpy="-1.570796326795 0 0"/>
      <geometry><cylinder radius="0.0505" length="0.1145"/></geometry>
    </collision>
  </link>
  <link name="panda_link6">
    <inertial>
      <origin xyz="0.0405 0.004 0.0135" rpy="0 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0.0096165" ixy="0" ixz="0" iyy="0.00797063" iyz="0" izz="0.0100181"/>
    </inertial>
    <visual>
      <origin xyz="0.007 0.0065 0.0135" rpy="0 0 0"/>
      <geometry><capsule radius="0.058" length="0.058" height="0.058"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0.007 0.0065 0.0135" rpy="0 0 0"/>
      <geometry><capsule radius="0.058" length="0.058" height="0.058"/></geometry>
    </collision>
    <visual>
      <origin xyz="0.079 0.004 0.001" rpy="-1.570796326795 0 0"/>
      <geometry><capsule radius="0.053" length="0.11" height="0.11"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0.079 0.004 0.001" rpy="-1.570796326795 0 0"/>
      <geometry><capsule radius="0.053" length="0.11" height="0.11"/></geometry>
    </collision>
  </link>
  <link name="panda_link7">
    <inertial>
      <origin xyz="0.019904 0.019904 0.07925" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.00236565" ixy="0" ixz="0" iyy="0.00236565" iyz="0" izz="0.00215528"/>
    </inertial>
    <visual>
      <origin xyz="-0.0015 -0.0015 0.07925" rpy="0 0 0"/>
      <geometry><cylinder radius="0.052" length="0.0565"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="-0.0015 -0.0015 0.07925" rpy="0 0 0"/>
      <geometry><cylinder radius="0.052" length="0.0565"/></geometry>
    </collision>
    <visual>
      <origin xyz="0.047 0.047 0.079" rpy="0 0 0.785398163397"/>
      <geometry><box size="0.045 0.072 0.037"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0.047 0.047 0.079" rpy="0 0 0.785398163397"/>
      <geometry><box size="0.045 0.072 0.037"/></geometry>
    </collision>
  </link>
  <link name="panda_link8">
  </link>
  <link name="panda_hand">
    <inertial>
      <origin xyz="0 -0.0015 0.028" rpy="0 0 0"/>
      <mass value="0.7"/>
      <inertia ixx="0.00281237" ixy="0" ixz="0" iyy="0.000575867" iyz="0" izz="0.00271437"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.0015 0.028" rpy="0 0 0"/>
      <geometry><box size="0.064 0.206 0.076"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 -0.0015 0.028" rpy="0 0 0"/>
      <geometry><box size="0.064 0.206 0.076"/></geometry>
    </collision>
  </link>
  <link name="panda_leftfinger">
    <inertial>
      <origin xyz="0 0.013 0.027" rpy="0 0 0"/>
      <mass value="0.02"/>
      <inertia ixx="5.98667e-06" ixy="0" ixz="0" iyy="5.66667e-06" iyz="0" izz="1.93333e-06"/>
    </inertial>
    <visual>
      <origin xyz="0 0.013 0.027" rpy="0 0 0"/>
      <geometry><box size="0.022 0.026 0.054"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 0.013 0.027" rpy="0 0 0"/>
      <geometry><box size="0.022 0.026 0.054"/></geometry>
    </collision>
  </link>
  <link name="panda_rightfinger">
    <inertial>
      <origin xyz="0 0.013 0.027" rpy="0 0 0"/>
      <mass value="0.02"/>
      <inertia ixx="5.98667e-06" ixy="0" ixz="0" iyy="5.66667e-06" iyz="0" izz="1.93333e-06"/>
    </inertial>
    <visual>
      <origin xyz="0 0.013 0.027" rpy="0 0 0"/>
      <geometry><box size="0.022 0.026 0.054"/></geometry>
      <material name="panda_white"/>
    </visual>
    <collision>
      <origin xyz="0 0.013 0.027" rpy="0 0 0"/>
      <geometry><box size="0.022 0.026 0.054"/></geometry>
    </collision>
  </link>
  <link name="panda_tcp">
  </link>
  <joint name="panda_joint1" type="revolute">
    <origin xyz="0 0 0.333" rpy="0 0 0"/>
    <parent link="panda_link0"/>
    <child link="panda_link1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="87" velocity="2.175"/>
  </joint>
  <joint name="panda_joint2" type="revolute">
    <origin xyz="0 0 0" rpy="-1.570796326795 0 0"/>
    <parent link="panda_link1"/>
    <child link="panda_link2"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.7628" upper="1.7628" effort="87" velocity="2.175"/>
  </joint>
  <joint name="panda_joint3" type="revolute">
    <origin xyz="0 -0.316 0" rpy="1.570796326795 0 0"/>
    <parent link="panda_link2"/>
    <child link="panda_link3"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="87" velocity="2.175"/>
  </joint>
  <joint name="panda_joint4" type="revolute">
    <origin xyz="0.0825 0 0" rpy="1.570796326795 0 0"/>
    <parent link="panda_link3"/>
    <child link="panda_link4"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0718" upper="-0.0698" effort="87" velocity="2.175"/>
  </joint>
  <joint name="panda_joint5" type="revolute">
    <origin xyz="-0.0825 0.384 0" rpy="-1.570796326795 0 0"/>
    <parent link="panda_link4"/>
    <child link="panda_link5"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="12" velocity="2.61"/>
  </joint>
  <joint name="panda_joint6" type="revolute">
    <origin xyz="0 0 0" rpy="1.570796326795 0 0"/>
    <parent link="panda_link5"/>
    <child link="panda_link6"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.0175" upper="3.7525" effort="12" velocity="2.61"/>
  </joint>
  <joint name="panda_joint7" type="revolute">
    <origin xyz="0.088 0 0" rpy="1.570796326795 0 0"/>
    <parent link="panda_link6"/>
    <child link="panda_link7"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="12" velocity="2.61"/>
  </joint>
  <joint name="panda_joint8" type="fixed">
    <origin xyz="0 0 0.107" rpy="0 0 0"/>
    <parent link="panda_link7"/>
    <child link="panda_link8"/>
  </joint>
  <joint name="panda_hand_joint" type="fixed">
    <origin xyz="0 0 0" rpy="0 0 -0.785398163397"/>
    <parent link="panda_link8"/>
    <child link="panda_hand"/>
  </joint>
  <joint name="panda_finger_joint1" type="fixed">
    <origin xyz="0 0.04 0.0584" rpy="0 0 0"/>
    <parent link="panda_hand"/>
    <child link="panda_leftfinger"/>
  </joint>
  <joint name="panda_finger_joint2" type="fixed">
    <origin xyz="0 -0.04 0.0584" rpy="0 0 3.14159265359"/>
    <parent link="panda_hand"/>
    <child link="panda_rightfinger"/>
  </joint>
  <joint name="panda_hand_tcp_joint" type="fixed">
    <origin xyz="0 0 0.1034" rpy="0 0 0"/>
    <parent link="panda_hand"/>
    <child link="panda_tcp"/>
  </joint>
</robot>
