<?xml version="1.0"?>
<robot name="arx_lift_analogue">
  <link name="world">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
  </link>
  <link name="base_x_link">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.01"/><inertia ixx="1e-05" ixy="0" ixz="0" iyy="1e-05" iyz="0" izz="1e-05"/></inertial>
  </link>
  <link name="base_y_link">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.01"/><inertia ixx="1e-05" ixy="0" ixz="0" iyy="1e-05" iyz="0" izz="1e-05"/></inertial>
  </link>
  <joint name="base_x" type="prismatic"><parent link="world"/><child link="base_x_link"/><origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/><limit lower="-50" upper="50" effort="2000" velocity="1"/><dynamics damping="0" friction="0"/></joint>
  <joint name="base_y" type="prismatic"><parent link="base_x_link"/><child link="base_y_link"/><origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-50" upper="50" effort="2000" velocity="1"/><dynamics damping="0" friction="0"/></joint>
  <link name="base_link">
    <inertial><origin xyz="0 0 0.15" rpy="0 0 0"/><mass value="30"/><inertia ixx="0.565" ixy="0" ixz="0" iyy="0.706" iyz="0" izz="1.109"/></inertial>
    <visual><origin xyz="0 0 0.15" rpy="0 0 0"/><geometry><box size="0.5 0.44 0.18"/></geometry><material name="c_0.15_0.15_0.17_1"><color rgba="0.15 0.15 0.17 1"/></material></visual>
    <collision><origin xyz="0 0 0.15" rpy="0 0 0"/><geometry><box size="0.5 0.44 0.18"/></geometry></collision>
    <visual><origin xyz="0.17 0.2 0.06" rpy="1.5708 0 0"/><geometry><cylinder radius="0.06" length="0.05"/></geometry><material name="c_0.05_0.05_0.05_1"><color rgba="0.05 0.05 0.05 1"/></material></visual>
    <visual><origin xyz="0.17 -0.2 0.06" rpy="1.5708 0 0"/><geometry><cylinder radius="0.06" length="0.05"/></geometry><material name="c_0.05_0.05_0.05_1"><color rgba="0.05 0.05 0.05 1"/></material></visual>
    <visual><origin xyz="-0.17 0.2 0.06" rpy="1.5708 0 0"/><geometry><cylinder radius="0.06" length="0.05"/></geometry><material name="c_0.05_0.05_0.05_1"><color rgba="0.05 0.05 0.05 1"/></material></visual>
    <visual><origin xyz="-0.17 -0.2 0.06" rpy="1.5708 0 0"/><geometry><cylinder radius="0.06" length="0.05"/></geometry><material name="c_0.05_0.05_0.05_1"><color rgba="0.05 0.05 0.05 1"/></material></visual>
    <visual><origin xyz="-0.12 0 0.49" rpy="0 0 0"/><geometry><box size="0.1 0.14 0.5"/></geometry><material name="c_0.85_0.86_0.88_1"><color rgba="0.85 0.86 0.88 1"/></material></visual>
    <collision><origin xyz="-0.12 0 0.49" rpy="0 0 0"/><geometry><box size="0.1 0.14 0.5"/></geometry></collision>
  </link>
  <joint name="base_yaw" type="revolute"><parent link="base_y_link"/><child link="base_link"/><origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-100" upper="100" effort="2000" velocity="2"/><dynamics damping="0" friction="0"/></joint>
  <link name="lift_link">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="3"/><inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.02"/></inertial>
    <visual><origin xyz="0.115 -0.06 -0.02" rpy="0 0 0"/><geometry><box size="0.23 0.28 0.04"/></geometry><material name="c_0.75_0.75_0.77_1"><color rgba="0.75 0.75 0.77 1"/></material></visual>
    <collision><origin xyz="0.115 -0.06 -0.02" rpy="0 0 0"/><geometry><box size="0.23 0.28 0.04"/></geometry></collision>
    <visual><origin xyz="0 0 0.15" rpy="0 0 0"/><geometry><box size="0.08 0.12 0.76"/></geometry><material name="c_0.75_0.75_0.77_1"><color rgba="0.75 0.75 0.77 1"/></material></visual>
    <collision><origin xyz="0 0 0.15" rpy="0 0 0"/><geometry><box size="0.08 0.12 0.76"/></geometry></collision>
  </link>
  <joint name="lift" type="prismatic"><parent link="base_link"/><child link="lift_link"/><origin xyz="-0.12 0 0.45" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="0" upper="0.38" effort="2000" velocity="0.1"/><dynamics damping="0" friction="0"/></joint>
  <link name="head_camera_link">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.05"/><inertia ixx="5e-05" ixy="0" ixz="0" iyy="5e-05" iyz="0" izz="5e-05"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.03 0.09 0.03"/></geometry><material name="c_0.15_0.15_0.17_1"><color rgba="0.15 0.15 0.17 1"/></material></visual>
  </link>
  <joint name="head_camera_joint" type="fixed"><parent link="lift_link"/><child link="head_camera_link"/><origin xyz="0.06 0 0.55" rpy="0 0.959931 0"/></joint>
  <link name="arm_base">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.44"/><inertia ixx="0.00044" ixy="0" ixz="0" iyy="0.00044" iyz="0" izz="0.00044"/></inertial>
    <visual><origin xyz="0 0 0.03" rpy="0 0 0"/><geometry><cylinder radius="0.05" length="0.06"/></geometry><material name="c_0.75_0.75_0.77_1"><color rgba="0.75 0.75 0.77 1"/></material></visual>
    <collision><origin xyz="0 0 0.03" rpy="0 0 0"/><geometry><cylinder radius="0.05" length="0.06"/></geometry></collision>
  </link>
  <joint name="arm_mount" type="fixed"><parent link="lift_link"/><child link="arm_base"/><origin xyz="0.18 -0.12 0" rpy="0 0 0"/></joint>
  <link name="link1">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.06"/><inertia ixx="6e-05" ixy="0" ixz="0" iyy="6e-05" iyz="0" izz="6e-05"/></inertial>
    <visual><origin xyz="0 0 0.015" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.05"/></geometry><material name="c_0.75_0.75_0.77_1"><color rgba="0.75 0.75 0.77 1"/></material></visual>
    <collision><origin xyz="0 0 0.015" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.05"/></geometry></collision>
  </link>
  <joint name="joint1" type="revolute"><parent link="arm_base"/><child link="link1"/><origin xyz="0 0 0.0603" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-3.14" upper="2.618" effort="30" velocity="4"/><dynamics damping="0" friction="0"/></joint>
  <link name="link2">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.07"/><inertia ixx="0.00107" ixy="0" ixz="0" iyy="0.00107" iyz="0" izz="0.00107"/></inertial>
    <visual><origin xyz="-0.132 0 0" rpy="0 0 0"/><geometry><box size="0.264 0.05 0.05"/></geometry><material name="c_0.85_0.86_0.88_1"><color rgba="0.85 0.86 0.88 1"/></material></visual>
    <collision><origin xyz="-0.132 0 0" rpy="0 0 0"/><geometry><box size="0.264 0.05 0.05"/></geometry></collision>
    <visual><origin xyz="0 0 0" rpy="1.5708 0 0"/><geometry><cylinder radius="0.035" length="0.07"/></geometry><material name="c_0.15_0.15_0.17_1"><color rgba="0.15 0.15 0.17 1"/></material></visual>
  </link>
  <joint name="joint2" type="revolute"><parent link="link1"/><child link="link2"/><origin xyz="0.02 0 0.0402" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-0.05" upper="3.14" effort="40" velocity="4"/><dynamics damping="0" friction="0"/></joint>
  <link name="link3">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.5"/><inertia ixx="0.0005" ixy="0" ixz="0" iyy="0.0005" iyz="0" izz="0.0005"/></inertial>
    <visual><origin xyz="0.1225 0 -0.028" rpy="0 0 0"/><geometry><box size="0.245 0.045 0.045"/></geometry><material name="c_0.85_0.86_0.88_1"><color rgba="0.85 0.86 0.88 1"/></material></visual>
    <collision><origin xyz="0.1225 0 -0.028" rpy="0 0 0"/><geometry><box size="0.245 0.045 0.045"/></geometry></collision>
    <visual><origin xyz="0 0 0" rpy="1.5708 0 0"/><geometry><cylinder radius="0.03" length="0.065"/></geometry><material name="c_0.15_0.15_0.17_1"><color rgba="0.15 0.15 0.17 1"/></material></visual>
  </link>
  <joint name="joint3" type="revolute"><parent link="link2"/><child link="link3"/><origin xyz="-0.264 0 0" rpy="3.14159 0 0"/><axis xyz="0 1 0"/><limit lower="-0.1" upper="3.24" effort="30" velocity="4.5"/><dynamics damping="0" friction="0"/></joint>
  <link name="link4">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.08"/><inertia ixx="8e-05" ixy="0" ixz="0" iyy="8e-05" iyz="0" izz="8e-05"/></inertial>
    <visual><origin xyz="0.035 0 -0.04" rpy="0 0 0"/><geometry><box size="0.07 0.04 0.04"/></geometry><material name="c_0.75_0.75_0.77_1"><color rgba="0.75 0.75 0.77 1"/></material></visual>
    <collision><origin xyz="0.035 0 -0.04" rpy="0 0 0"/><geometry><box size="0.07 0.04 0.04"/></geometry></collision>
  </link>
  <joint name="joint4" type="revolute"><parent link="link3"/><child link="link4"/><origin xyz="0.245 0 -0.056" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-1.6" upper="1.55" effort="15" velocity="4.5"/><dynamics damping="0" friction="0"/></joint>
  <link name="link5">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.6"/><inertia ixx="0.0006" ixy="0" ixz="0" iyy="0.0006" iyz="0" izz="0.0006"/></inertial>
    <visual><origin xyz="0 0 0.04" rpy="0 0 0"/><geometry><cylinder radius="0.03" length="0.08"/></geometry><material name="c_0.75_0.75_0.77_1"><color rgba="0.75 0.75 0.77 1"/></material></visual>
    <collision><origin xyz="0 0 0.04" rpy="0 0 0"/><geometry><cylinder radius="0.03" length="0.08"/></geometry></collision>
  </link>
  <joint name="joint5" type="revolute"><parent link="link4"/><child link="link5"/><origin xyz="0.06575 -0.001 -0.0825" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-1.57" upper="1.57" effort="10" velocity="5"/><dynamics damping="0" friction="0"/></joint>
  <link name="link6">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.4"/><inertia ixx="0.0004" ixy="0" ixz="0" iyy="0.0004" iyz="0" izz="0.0004"/></inertial>
    <visual><origin xyz="0.045 0 0" rpy="0 0 0"/><geometry><box size="0.06 0.09 0.04"/></geometry><material name="c_0.15_0.15_0.17_1"><color rgba="0.15 0.15 0.17 1"/></material></visual>
    <collision><origin xyz="0.045 0 0" rpy="0 0 0"/><geometry><box size="0.06 0.09 0.04"/></geometry></collision>
  </link>
  <joint name="joint6" type="revolute"><parent link="link5"/><child link="link6"/><origin xyz="0.02845 0 0.0825" rpy="3.14159 0 0"/><axis xyz="1 0 0"/><limit lower="-2" upper="2" effort="10" velocity="5"/><dynamics damping="0" friction="0"/></joint>
  <link name="wrist_camera_link">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.02"/><inertia ixx="2e-05" ixy="0" ixz="0" iyy="2e-05" iyz="0" izz="2e-05"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.02 0.05 0.02"/></geometry><material name="c_0.15_0.15_0.17_1"><color rgba="0.15 0.15 0.17 1"/></material></visual>
  </link>
  <joint name="wrist_camera_joint" type="fixed"><parent link="link6"/><child link="wrist_camera_link"/><origin xyz="0.03 0 0.06" rpy="0 0.436332 0"/></joint>
  <link name="finger_left">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.05"/><inertia ixx="5e-05" ixy="0" ixz="0" iyy="5e-05" iyz="0" izz="5e-05"/></inertial>
    <visual><origin xyz="0.0375 0.006 0" rpy="0 0 0"/><geometry><box size="0.075 0.012 0.03"/></geometry><material name="c_0.3_0.3_0.3_1"><color rgba="0.3 0.3 0.3 1"/></material></visual>
    <collision><origin xyz="0.0375 0.006 0" rpy="0 0 0"/><geometry><box size="0.075 0.012 0.03"/></geometry></collision>
  </link>
  <joint name="finger_left_joint" type="prismatic"><parent link="link6"/><child link="finger_left"/><origin xyz="0.075 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="0" upper="0.044" effort="40" velocity="0.1"/><dynamics damping="0" friction="0"/></joint>
  <link name="finger_right">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.05"/><inertia ixx="5e-05" ixy="0" ixz="0" iyy="5e-05" iyz="0" izz="5e-05"/></inertial>
    <visual><origin xyz="0.0375 -0.006 0" rpy="0 0 0"/><geometry><box size="0.075 0.012 0.03"/></geometry><material name="c_0.3_0.3_0.3_1"><color rgba="0.3 0.3 0.3 1"/></material></visual>
    <collision><origin xyz="0.0375 -0.006 0" rpy="0 0 0"/><geometry><box size="0.075 0.012 0.03"/></geometry></collision>
  </link>
  <joint name="finger_right_joint" type="prismatic"><parent link="link6"/><child link="finger_right"/><origin xyz="0.075 0 0" rpy="0 0 0"/><axis xyz="0 -1 0"/><limit lower="0" upper="0.044" effort="40" velocity="0.1"/><dynamics damping="0" friction="0"/></joint>
  <link name="ee_link">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
  </link>
  <joint name="ee_joint" type="fixed"><parent link="link6"/><child link="ee_link"/><origin xyz="0.135 0 0" rpy="0 0 0"/></joint>
</robot>
