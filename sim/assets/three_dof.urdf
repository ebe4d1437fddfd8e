<?xml version="1.0"?>
<!-- Paper 002's 3-DOF writing arm (section 3.2, Fig. 3): three servos and a parallel linkage.
     Generated to match sim.kinematics.ThreeDofArm(l1=0.1, l2=0.16, l3=0.16, l4=0.07, l5=0.0):
     tests/test_kinematics.py holds the closed-form FK equal to pybullet's on this file.
     Frames: x forward, z up.  theta1 yaws the turret; theta2 is the angle between the base
     column (pointing down) and the upper arm (axis -y); theta3 the elbow's interior angle
     (axis +y, pi = stretched); pen_linkage is not a degree of freedom: it stands for the parallel linkage (a closed chain URDF cannot hold) and is driven to theta2 - theta3, which keeps the pen vertical.      Joint damping 0.02 N m s/rad: a geared servo's viscous friction (the dynamic arm, sim.dynamics). -->
<robot name="three_dof_writer">
  <material name="body"><color rgba="0.85 0.45 0.15 1"/></material>
  <material name="steel"><color rgba="0.6 0.6 0.65 1"/></material>
  <material name="ink"><color rgba="0.05 0.05 0.05 1"/></material>
  <link name="base">
    <inertial><origin xyz="0 0 0.02"/><mass value="1.0"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0 0 0.02"/><geometry><cylinder radius="0.06" length="0.04"/></geometry><material name="body"/></visual>
  </link>
  <joint name="theta1" type="revolute">
    <parent link="base"/><child link="turret"/>
    <origin xyz="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-1.570796" upper="1.570796" effort="2.0" velocity="6"/>
    <dynamics damping="0.02" friction="0.0"/>
  </joint>
  <link name="turret">
    <inertial><origin xyz="0 0 0.0500"/><mass value="0.3"/><inertia ixx="2.500e-04" ixy="0" ixz="0" iyy="2.500e-04" iyz="0" izz="3.000e-05"/></inertial>
    <visual><origin xyz="0 0 0.0500"/><geometry><cylinder radius="0.03" length="0.1000"/></geometry><material name="body"/></visual>
  </link>
  <joint name="theta2" type="revolute">
    <parent link="turret"/><child link="upper_arm"/>
    <origin xyz="0 0 0.1000"/><axis xyz="0 -1 0"/>
    <limit lower="0.150000" upper="2.900000" effort="2.0" velocity="6"/>
    <dynamics damping="0.02" friction="0.0"/>
  </joint>
  <link name="upper_arm">
    <inertial><origin xyz="0 0 -0.0800"/><mass value="0.12"/><inertia ixx="2.560e-04" ixy="0" ixz="0" iyy="2.560e-04" iyz="0" izz="1.200e-05"/></inertial>
    <visual><origin xyz="0 0 -0.0800"/><geometry><box size="0.02 0.025 0.1600"/></geometry><material name="body"/></visual>
  </link>
  <joint name="theta3" type="revolute">
    <parent link="upper_arm"/><child link="forearm"/>
    <origin xyz="0 0 -0.1600"/><axis xyz="0 1 0"/>
    <limit lower="0.250000" upper="2.950000" effort="2.0" velocity="6"/>
    <dynamics damping="0.02" friction="0.0"/>
  </joint>
  <link name="forearm">
    <inertial><origin xyz="0 0 0.0800"/><mass value="0.08"/><inertia ixx="1.707e-04" ixy="0" ixz="0" iyy="1.707e-04" iyz="0" izz="8.000e-06"/></inertial>
    <visual><origin xyz="0 0 0.0800"/><geometry><box size="0.016 0.02 0.1600"/></geometry><material name="body"/></visual>
  </link>
  <joint name="pen_linkage" type="revolute">
    <parent link="forearm"/><child link="pen_holder"/>
    <origin xyz="0 0 0.1600"/><axis xyz="0 1 0"/>
    <limit lower="-3.141593" upper="3.141593" effort="2.0" velocity="6"/>
    <dynamics damping="0.02" friction="0.0"/>
  </joint>
  <link name="pen_holder">
    <inertial><origin xyz="0.0000 0 -0.0350"/><mass value="0.02"/><inertia ixx="8.167e-06" ixy="0" ixz="0" iyy="8.167e-06" iyz="0" izz="2.000e-06"/></inertial>
    <visual><origin xyz="0.0000 0 -0.0350"/><geometry><cylinder radius="0.005" length="0.0700"/></geometry><material name="steel"/></visual>
  </link>
  <joint name="pen_tip_joint" type="fixed">
    <parent link="pen_holder"/><child link="pen_tip"/>
    <origin xyz="0.0000 0 -0.0700"/>
  </joint>
  <link name="pen_tip">
    <inertial><mass value="0.001"/><inertia ixx="1e-8" ixy="0" ixz="0" iyy="1e-8" iyz="0" izz="1e-8"/></inertial>
    <visual><geometry><sphere radius="0.002"/></geometry><material name="ink"/></visual>
    <collision><geometry><sphere radius="0.0005"/></geometry></collision>
  </link>
</robot>
