<?xml version="1.0"?>
<!--
  A small walking robot for tests that build many problems (tests/test_case_mutations.py):
  a 10 kg body on two 3-joint legs, 0.6 m long. The left leg turns (hip yaw z, roll x,
  pitch y), the right one slides (prismatic x, y, z), so that with both soles held by 6D
  contacts the legs still span every relative motion (the contact Jacobian has full rank
  12, which two planar legs would not give). With the free-flyer root added by
  rh5opt.load_robot: nq 13, nv 12, nu 6. Joint value 0 puts both soles 0.6 m below the
  body's origin.
-->
<robot name="tiny_biped">
  <link name="body">
    <inertial>
      <origin xyz="0 0 0.05"/>
      <mass value="10.0"/>
      <inertia ixx="0.2" ixy="0" ixz="0" iyy="0.15" iyz="0" izz="0.1"/>
    </inertial>
  </link>
  <link name="left_link1">
    <inertial>
      <origin xyz="0 0 -0.1"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.004"/>
    </inertial>
  </link>
  <joint name="left_hip_yaw" type="revolute">
    <parent link="body"/>
    <child link="left_link1"/>
    <origin xyz="0 0.1 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.0" upper="1.0" effort="150" velocity="10"/>
  </joint>
  <link name="left_link2">
    <inertial>
      <origin xyz="0 0 -0.1"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.004"/>
    </inertial>
  </link>
  <joint name="left_hip_roll" type="revolute">
    <parent link="left_link1"/>
    <child link="left_link2"/>
    <origin xyz="0 0 -0.2"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.0" upper="1.0" effort="150" velocity="10"/>
  </joint>
  <link name="left_link3">
    <inertial>
      <origin xyz="0 0 -0.1"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.004"/>
    </inertial>
  </link>
  <joint name="left_hip_pitch" type="revolute">
    <parent link="left_link2"/>
    <child link="left_link3"/>
    <origin xyz="0 0 -0.2"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.0" upper="1.0" effort="150" velocity="10"/>
  </joint>
  <link name="left_sole"/>
  <joint name="left_sole_joint" type="fixed">
    <parent link="left_link3"/>
    <child link="left_sole"/>
    <origin xyz="0 0 -0.2"/>
  </joint>
  <link name="right_link1">
    <inertial>
      <origin xyz="0 0 -0.1"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.004"/>
    </inertial>
  </link>
  <joint name="right_slide_x" type="prismatic">
    <parent link="body"/>
    <child link="right_link1"/>
    <origin xyz="0 -0.1 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.1" upper="0.1" effort="400" velocity="2"/>
  </joint>
  <link name="right_link2">
    <inertial>
      <origin xyz="0 0 -0.1"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.004"/>
    </inertial>
  </link>
  <joint name="right_slide_y" type="prismatic">
    <parent link="right_link1"/>
    <child link="right_link2"/>
    <origin xyz="0 0 -0.2"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.1" upper="0.1" effort="400" velocity="2"/>
  </joint>
  <link name="right_link3">
    <inertial>
      <origin xyz="0 0 -0.1"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.004"/>
    </inertial>
  </link>
  <joint name="right_slide_z" type="prismatic">
    <parent link="right_link2"/>
    <child link="right_link3"/>
    <origin xyz="0 0 -0.2"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.1" upper="0.1" effort="400" velocity="2"/>
  </joint>
  <link name="right_sole"/>
  <joint name="right_sole_joint" type="fixed">
    <parent link="right_link3"/>
    <child link="right_sole"/>
    <origin xyz="0 0 -0.2"/>
  </joint>
</robot>
