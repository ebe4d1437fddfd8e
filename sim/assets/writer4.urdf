<?xml version="1.0"?>
<!-- Paper 000's 4-axis writing arm (section IV-A, Fig. 5): yaw, shoulder, elbow and a wrist pitch holding a brush pen.
     Generated to match sim.kinematics.ThreeDofArm(l1=0.12, l2=0.2, l3=0.2, l4=0.09, l5=0.03):
     tests/test_kinematics.py holds the closed-form FK equal to pybullet's on this file.
     Frames: x forward, z up.  theta1 yaws the turret; theta2 is the angle between the base
     column (pointing down) and the upper arm (axis -y); theta3 the elbow's interior angle
     (axis +y, pi = stretched); theta4 is the fourth axis, the wrist pitch, commanded to theta2 - theta3 so that the pen stays vertical; the pen sits 0.03 m in front of the wrist.      Joint damping 0.02 N m s/rad: a geared servo's viscous friction (the dynamic arm, sim.dynamics). -->
<robot name="writer4">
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
    <limit lower="-1.570796" upper="1.570796" effort="4.0" velocity="6"/>
    <dynamics damping="0.02" friction="0.0"/>
  </joint>
  <link name="turret">
    <inertial><origin xyz="0 0 0.0600"/><mass value="0.3"/><inertia ixx="3.600e-04" ixy="0" ixz="0" iyy="3.600e-04" iyz="0" izz="3.000e-05"/></inertial>
    <visual><origin xyz="0 0 0.0600"/><geometry><cylinder radius="0.03" length="0.1200"/></geometry><material name="body"/></visual>
  </link>
  <joint name="theta2" type="revolute">
    <parent link="turret"/><child link="upper_arm"/>
    <origin xyz="0 0 0.1200"/><axis xyz="0 -1 0"/>
    <limit lower="0.150000" upper="2.900000" effort="4.0" velocity="6"/>
    <dynamics damping="0.02" friction="0.0"/>
  </joint>
  <link name="upper_arm">
    <inertial><origin xyz="0 0 -0.1000"/><mass value="0.12"/><inertia ixx="4.000e-04" ixy="0" ixz="0" iyy="4.000e-04" iyz="0" izz="1.200e-05"/></inertial>
    <visual><origin xyz="0 0 -0.1000"/><geometry><box size="0.02 0.025 0.2000"/></geometry><material name="body"/></visual>
  </link>
  <joint name="theta3" type="revolute">
    <parent link="upper_arm"/><child link="forearm"/>
    <origin xyz="0 0 -0.2000"/><axis xyz="0 1 0"/>
    <limit lower="0.250000" upper="2.950000" effort="4.0" velocity="6"/>
    <dynamics damping="0.02" friction="0.0"/>
  </joint>
  <link name="forearm">
    <inertial><origin xyz="0 0 0.1000"/><mass value="0.08"/><inertia ixx="2.667e-04" ixy="0" ixz="0" iyy="2.667e-04" iyz="0" izz="8.000e-06"/></inertial>
    <visual><origin xyz="0 0 0.1000"/><geometry><box size="0.016 0.02 0.2000"/></geometry><material name="body"/></visual>
  </link>
  <joint name="theta4" type="revolute">
    <parent link="forearm"/><child link="pen_holder"/>
    <origin xyz="0 0 0.2000"/><axis xyz="0 1 0"/>
    <limit lower="-3.141593" upper="3.141593" effort="4.0" velocity="6"/>
    <dynamics damping="0.02" friction="0.0"/>
  </joint>
  <link name="pen_holder">
    <inertial><origin xyz="0.0300 0 -0.0450"/><mass value="0.02"/><inertia ixx="1.350e-05" ixy="0" ixz="0" iyy="1.350e-05" iyz="0" izz="2.000e-06"/></inertial>
    <visual>
      <origin xyz="0.0150 0 0"/>
      <geometry><box size="0.0300 0.012 0.012"/></geometry>
      <material name="steel"/>
    </visual>
    <visual><origin xyz="0.0300 0 -0.0450"/><geometry><cylinder radius="0.005" length="0.0900"/></geometry><material name="steel"/></visual>
  </link>
  <joint name="pen_tip_joint" type="fixed">
    <parent link="pen_holder"/><child link="pen_tip"/>
    <origin xyz="0.0300 0 -0.0900"/>
  </joint>
  <link name="pen_tip">
    <inertial><mass value="0.001"/><inertia ixx="1e-8" ixy="0" ixz="0" iyy="1e-8" iyz="0" izz="1e-8"/></inertial>
    <visual><geometry><sphere radius="0.002"/></geometry><material name="ink"/></visual>
    <collision><geometry><sphere radius="0.0005"/></geometry></collision>
  </link>
</robot>
