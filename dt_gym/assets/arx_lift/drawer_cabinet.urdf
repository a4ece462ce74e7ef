<?xml version="1.0"?>
<robot name="drawer_cabinet">
  <link name="cabinet">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
    <visual><origin xyz="0 0 0.01" rpy="0 0 0"/><geometry><box size="0.45 0.5 0.02"/></geometry><material name="c_0.55_0.40_0.25_1"><color rgba="0.55 0.40 0.25 1"/></material></visual>
    <collision><origin xyz="0 0 0.01" rpy="0 0 0"/><geometry><box size="0.45 0.5 0.02"/></geometry></collision>
    <visual><origin xyz="0 0 0.79" rpy="0 0 0"/><geometry><box size="0.45 0.5 0.02"/></geometry><material name="c_0.55_0.40_0.25_1"><color rgba="0.55 0.40 0.25 1"/></material></visual>
    <collision><origin xyz="0 0 0.79" rpy="0 0 0"/><geometry><box size="0.45 0.5 0.02"/></geometry></collision>
    <visual><origin xyz="0 0.24 0.4" rpy="0 0 0"/><geometry><box size="0.45 0.02 0.8"/></geometry><material name="c_0.55_0.40_0.25_1"><color rgba="0.55 0.40 0.25 1"/></material></visual>
    <collision><origin xyz="0 0.24 0.4" rpy="0 0 0"/><geometry><box size="0.45 0.02 0.8"/></geometry></collision>
    <visual><origin xyz="0 -0.24 0.4" rpy="0 0 0"/><geometry><box size="0.45 0.02 0.8"/></geometry><material name="c_0.55_0.40_0.25_1"><color rgba="0.55 0.40 0.25 1"/></material></visual>
    <collision><origin xyz="0 -0.24 0.4" rpy="0 0 0"/><geometry><box size="0.45 0.02 0.8"/></geometry></collision>
    <visual><origin xyz="0.215 0 0.4" rpy="0 0 0"/><geometry><box size="0.02 0.5 0.8"/></geometry><material name="c_0.55_0.40_0.25_1"><color rgba="0.55 0.40 0.25 1"/></material></visual>
    <collision><origin xyz="0.215 0 0.4" rpy="0 0 0"/><geometry><box size="0.02 0.5 0.8"/></geometry></collision>
    <visual><origin xyz="-0.01 0 0.565" rpy="0 0 0"/><geometry><box size="0.43 0.46 0.02"/></geometry><material name="c_0.55_0.40_0.25_1"><color rgba="0.55 0.40 0.25 1"/></material></visual>
    <collision><origin xyz="-0.01 0 0.565" rpy="0 0 0"/><geometry><box size="0.43 0.46 0.02"/></geometry></collision>
    <visual><origin xyz="-0.01 0 0.735" rpy="0 0 0"/><geometry><box size="0.43 0.46 0.02"/></geometry><material name="c_0.55_0.40_0.25_1"><color rgba="0.55 0.40 0.25 1"/></material></visual>
    <collision><origin xyz="-0.01 0 0.735" rpy="0 0 0"/><geometry><box size="0.43 0.46 0.02"/></geometry></collision>
  </link>
  <link name="drawer">
    <inertial><origin xyz="0.205 0 0" rpy="0 0 0"/><mass value="1.5"/><inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.02"/></inertial>
    <visual><origin xyz="0.205 0 -0.055" rpy="0 0 0"/><geometry><box size="0.41 0.45 0.02"/></geometry><material name="c_0.55_0.40_0.25_1"><color rgba="0.55 0.40 0.25 1"/></material></visual>
    <collision><origin xyz="0.205 0 -0.055" rpy="0 0 0"/><geometry><box size="0.41 0.45 0.02"/></geometry></collision>
    <visual><origin xyz="0.205 0.215 0" rpy="0 0 0"/><geometry><box size="0.41 0.02 0.13"/></geometry><material name="c_0.55_0.40_0.25_1"><color rgba="0.55 0.40 0.25 1"/></material></visual>
    <collision><origin xyz="0.205 0.215 0" rpy="0 0 0"/><geometry><box size="0.41 0.02 0.13"/></geometry></collision>
    <visual><origin xyz="0.205 -0.215 0" rpy="0 0 0"/><geometry><box size="0.41 0.02 0.13"/></geometry><material name="c_0.55_0.40_0.25_1"><color rgba="0.55 0.40 0.25 1"/></material></visual>
    <collision><origin xyz="0.205 -0.215 0" rpy="0 0 0"/><geometry><box size="0.41 0.02 0.13"/></geometry></collision>
    <visual><origin xyz="0.4 0 0" rpy="0 0 0"/><geometry><box size="0.02 0.45 0.13"/></geometry><material name="c_0.55_0.40_0.25_1"><color rgba="0.55 0.40 0.25 1"/></material></visual>
    <collision><origin xyz="0.4 0 0" rpy="0 0 0"/><geometry><box size="0.02 0.45 0.13"/></geometry></collision>
    <visual><origin xyz="-0.01 0 0" rpy="0 0 0"/><geometry><box size="0.02 0.496 0.15"/></geometry><material name="c_0.80_0.75_0.65_1"><color rgba="0.80 0.75 0.65 1"/></material></visual>
    <collision><origin xyz="-0.01 0 0" rpy="0 0 0"/><geometry><box size="0.02 0.496 0.15"/></geometry></collision>
    <visual><origin xyz="-0.045 0.06 0" rpy="0 0 0"/><geometry><box size="0.05 0.015 0.015"/></geometry><material name="c_0.15_0.15_0.17_1"><color rgba="0.15 0.15 0.17 1"/></material></visual>
    <collision><origin xyz="-0.045 0.06 0" rpy="0 0 0"/><geometry><box size="0.05 0.015 0.015"/></geometry></collision>
    <visual><origin xyz="-0.045 -0.06 0" rpy="0 0 0"/><geometry><box size="0.05 0.015 0.015"/></geometry><material name="c_0.15_0.15_0.17_1"><color rgba="0.15 0.15 0.17 1"/></material></visual>
    <collision><origin xyz="-0.045 -0.06 0" rpy="0 0 0"/><geometry><box size="0.05 0.015 0.015"/></geometry></collision>
    <visual><origin xyz="-0.07 0 0" rpy="0 0 0"/><geometry><box size="0.018 0.14 0.018"/></geometry><material name="c_0.15_0.15_0.17_1"><color rgba="0.15 0.15 0.17 1"/></material></visual>
    <collision><origin xyz="-0.07 0 0" rpy="0 0 0"/><geometry><box size="0.018 0.14 0.018"/></geometry></collision>
  </link>
  <joint name="drawer_joint" type="prismatic"><parent link="cabinet"/><child link="drawer"/><origin xyz="-0.205 0 0.65" rpy="0 0 0"/><axis xyz="-1 0 0"/><limit lower="0" upper="0.35" effort="200" velocity="1"/><dynamics damping="2" friction="0"/></joint>
  <link name="handle_link">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
  </link>
  <joint name="handle_joint" type="fixed"><parent link="drawer"/><child link="handle_link"/><origin xyz="-0.07 0 0" rpy="0 0 0"/></joint>
</robot>
