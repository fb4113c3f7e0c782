<?xml version="1.0"?>
<!--
  A small test robot for rh5opt's symbolic layer and robot loader. It exercises every joint
  kind Pinocchio makes of a URDF (with a free-flyer root added by rh5opt.load_robot):
    left leg    left_hip_roll      revolute, axis x              -> JointModelRX
                left_knee          revolute, axis (0.3, 0.5, 0.8) -> JointModelRevoluteUnaligned
                left_ankle         revolute, axis y              -> JointModelRY
                left_sole_joint    fixed, child frame left_sole
    right leg   right_hip_roll     revolute, axis x              -> JointModelRX
                right_knee         revolute, axis (0, 0, -1)     -> JointModelRevoluteUnaligned
                right_ankle        revolute, axis z              -> JointModelRZ
                right_sole_joint   fixed, child frame right_sole
    torso       torso_slide        prismatic, axis (0.2, -0.4, 0.9) -> JointModelPrismaticUnaligned
                torso_yaw          revolute, axis z              -> JointModelRZ
                arm_lift           prismatic, axis z             -> JointModelPZ
                tool_joint         fixed (rotated origin), child frame tool
  Inertias have off-diagonal terms and rotated, offset centres of mass. Every joint value 0
  puts both soles at the same height (mirrored leg origins), so load_robot(path,
  soles=("left_sole", "right_sole")) can stand the robot on z = 0.
-->
<robot name="unaligned_prismatic">
  <link name="base">
    <inertial>
      <origin xyz="0.01 -0.02 0.03" rpy="0.1 -0.2 0.3"/>
      <mass value="5.0"/>
      <inertia ixx="0.12" ixy="0.004" ixz="-0.003" iyy="0.10" iyz="0.002" izz="0.08"/>
    </inertial>
  </link>

  <!-- left leg -->
  <joint name="left_hip_roll" type="revolute">
    <parent link="base"/>
    <child link="left_thigh"/>
    <origin xyz="0.0 0.1 -0.05" rpy="0.05 0.0 0.0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.8" upper="0.8" velocity="3.0" effort="120"/>
  </joint>
  <link name="left_thigh">
    <inertial>
      <origin xyz="0.01 0.005 -0.15" rpy="0.02 0.03 -0.01"/>
      <mass value="2.0"/>
      <inertia ixx="0.030" ixy="0.001" ixz="0.002" iyy="0.028" iyz="-0.0015" izz="0.006"/>
    </inertial>
  </link>
  <joint name="left_knee" type="revolute">
    <parent link="left_thigh"/>
    <child link="left_shank"/>
    <origin xyz="0.0 0.0 -0.3" rpy="0.0 0.1 0.0"/>
    <axis xyz="0.3 0.5 0.8"/>
    <limit lower="-1.0" upper="2.0" velocity="4.0" effort="150"/>
  </joint>
  <link name="left_shank">
    <inertial>
      <origin xyz="-0.01 0.0 -0.14" rpy="0.0 -0.05 0.04"/>
      <mass value="1.5"/>
      <inertia ixx="0.020" ixy="-0.0008" ixz="0.0012" iyy="0.019" iyz="0.0009" izz="0.004"/>
    </inertial>
  </link>
  <joint name="left_ankle" type="revolute">
    <parent link="left_shank"/>
    <child link="left_foot"/>
    <origin xyz="0.0 0.0 -0.28" rpy="0.0 -0.1 0.0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.9" upper="0.9" velocity="5.0" effort="80"/>
  </joint>
  <link name="left_foot">
    <inertial>
      <origin xyz="0.03 0.0 -0.03" rpy="0.0 0.0 0.0"/>
      <mass value="0.8"/>
      <inertia ixx="0.0015" ixy="0.0001" ixz="-0.0002" iyy="0.0030" iyz="0.00005" izz="0.0035"/>
    </inertial>
  </link>
  <joint name="left_sole_joint" type="fixed">
    <parent link="left_foot"/>
    <child link="left_sole"/>
    <origin xyz="0.02 0.0 -0.06" rpy="0.0 0.0 0.0"/>
  </joint>
  <link name="left_sole"/>

  <!-- right leg: origins mirrored in y -->
  <joint name="right_hip_roll" type="revolute">
    <parent link="base"/>
    <child link="right_thigh"/>
    <origin xyz="0.0 -0.1 -0.05" rpy="-0.05 0.0 0.0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.8" upper="0.8" velocity="3.0" effort="120"/>
  </joint>
  <link name="right_thigh">
    <inertial>
      <origin xyz="0.01 -0.005 -0.15" rpy="-0.02 0.03 0.01"/>
      <mass value="2.0"/>
      <inertia ixx="0.030" ixy="-0.001" ixz="0.002" iyy="0.028" iyz="0.0015" izz="0.006"/>
    </inertial>
  </link>
  <joint name="right_knee" type="revolute">
    <parent link="right_thigh"/>
    <child link="right_shank"/>
    <origin xyz="0.0 0.0 -0.3" rpy="0.0 0.1 0.0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-2.0" upper="1.0" velocity="4.0" effort="150"/>
  </joint>
  <link name="right_shank">
    <inertial>
      <origin xyz="-0.01 0.0 -0.14" rpy="0.0 -0.05 -0.04"/>
      <mass value="1.5"/>
      <inertia ixx="0.020" ixy="0.0008" ixz="0.0012" iyy="0.019" iyz="-0.0009" izz="0.004"/>
    </inertial>
  </link>
  <joint name="right_ankle" type="revolute">
    <parent link="right_shank"/>
    <child link="right_foot"/>
    <origin xyz="0.0 0.0 -0.28" rpy="0.0 -0.1 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.9" upper="0.9" velocity="5.0" effort="80"/>
  </joint>
  <link name="right_foot">
    <inertial>
      <origin xyz="0.03 0.0 -0.03" rpy="0.0 0.0 0.0"/>
      <mass value="0.8"/>
      <inertia ixx="0.0015" ixy="-0.0001" ixz="-0.0002" iyy="0.0030" iyz="-0.00005" izz="0.0035"/>
    </inertial>
  </link>
  <joint name="right_sole_joint" type="fixed">
    <parent link="right_foot"/>
    <child link="right_sole"/>
    <origin xyz="0.02 0.0 -0.06" rpy="0.0 0.0 0.0"/>
  </joint>
  <link name="right_sole"/>

  <!-- torso and arm -->
  <joint name="torso_slide" type="prismatic">
    <parent link="base"/>
    <child link="torso"/>
    <origin xyz="0.02 0.0 0.12" rpy="0.0 0.0 0.2"/>
    <axis xyz="0.2 -0.4 0.9"/>
    <limit lower="-0.1" upper="0.1" velocity="0.5" effort="300"/>
  </joint>
  <link name="torso">
    <inertial>
      <origin xyz="0.0 0.01 0.15" rpy="0.1 0.0 -0.1"/>
      <mass value="4.0"/>
      <inertia ixx="0.09" ixy="0.002" ixz="0.001" iyy="0.08" iyz="-0.003" izz="0.05"/>
    </inertial>
  </link>
  <joint name="torso_yaw" type="revolute">
    <parent link="torso"/>
    <child link="chest"/>
    <origin xyz="0.0 0.0 0.25" rpy="0.0 0.0 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.2" upper="1.2" velocity="2.5" effort="60"/>
  </joint>
  <link name="chest">
    <inertial>
      <origin xyz="0.02 -0.01 0.08" rpy="0.0 0.2 0.0"/>
      <mass value="2.5"/>
      <inertia ixx="0.04" ixy="-0.002" ixz="0.0015" iyy="0.035" iyz="0.001" izz="0.03"/>
    </inertial>
  </link>
  <joint name="arm_lift" type="prismatic">
    <parent link="chest"/>
    <child link="arm"/>
    <origin xyz="0.0 0.2 0.1" rpy="0.3 0.0 0.0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.15" upper="0.15" velocity="0.8" effort="200"/>
  </joint>
  <link name="arm">
    <inertial>
      <origin xyz="0.05 0.0 -0.02" rpy="0.0 0.0 0.5"/>
      <mass value="1.0"/>
      <inertia ixx="0.004" ixy="0.0003" ixz="-0.0002" iyy="0.006" iyz="0.0001" izz="0.005"/>
    </inertial>
  </link>
  <joint name="tool_joint" type="fixed">
    <parent link="arm"/>
    <child link="tool"/>
    <origin xyz="0.12 0.03 -0.04" rpy="0.4 -0.3 0.2"/>
  </joint>
  <link name="tool">
    <inertial>
      <origin xyz="0.02 0.01 0.0" rpy="0.0 0.0 0.0"/>
      <mass value="0.3"/>
      <inertia ixx="0.0004" ixy="0.00002" ixz="0.00001" iyy="0.0005" iyz="-0.00003" izz="0.0003"/>
    </inertial>
  </link>
</robot>
