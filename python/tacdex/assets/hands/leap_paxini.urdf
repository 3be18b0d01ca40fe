<?xml version="1.0"?>
<!-- LEAP Hand with PaXini GEN2 fingertip and pad sensors, as used by 3DTacDex.
     Kinematics (joint origins, axes, limits) from the published LEAP Hand / 3DTacDex
     numbers; collision boxes and box inertias are simple shapes chosen for tacdex.
     Joint names are the URDF names "0".."15"; the driver order is in leap_paxini.toml.
     Each finger's first two are named the other way round from LEAP's official URDF: here
     "0" is palm_lower -> mcp_joint (MCP forward, flexion) and "1" mcp_joint -> pip (MCP
     side), where LEAP names each joint by its servo ("0" the side joint); the joint_order
     swaps them back (tacdex.rig.leap_joints checks that against the tree). The PIP limit is
     LEAP's 1.885 rad (LEAP_Hand_API's too). -->
<robot name="leap_paxini">
  <link name="palm_lower">
    <inertial>
      <origin xyz="-0.009 -0.036 -0.011" rpy="0 0 0"/>
      <mass value="0.237"/>
      <inertia ixx="2.8859e-04" ixy="0" ixz="0" iyy="3.2390e-05" iyz="0" izz="2.7531e-04"/>
    </inertial>
    <collision>
      <origin xyz="-0.009 -0.036 -0.011" rpy="0 0 0"/>
      <geometry><box size="0.022 0.116 0.034"/></geometry>
    </collision>
    <visual>
      <origin xyz="-0.009 -0.036 -0.011" rpy="0 0 0"/>
      <geometry><box size="0.022 0.116 0.034"/></geometry>
    </visual>
    <collision>
      <origin xyz="-0.048 -0.035 -0.0115" rpy="0 0 0"/>
      <geometry><box size="0.06 0.12 0.046"/></geometry>
    </collision>
    <visual>
      <origin xyz="-0.048 -0.035 -0.0115" rpy="0 0 0"/>
      <geometry><box size="0.06 0.12 0.046"/></geometry>
    </visual>
    <collision>
      <origin xyz="-0.078 -0.053 -0.0115" rpy="0 0 0"/>
      <geometry><box size="0.044 0.052 0.046"/></geometry>
    </collision>
    <visual>
      <origin xyz="-0.078 -0.053 -0.0115" rpy="0 0 0"/>
      <geometry><box size="0.044 0.052 0.046"/></geometry>
    </visual>
  </link>
  <link name="mcp_joint">
    <inertial>
      <origin xyz="-0.012 0.03 0.0147" rpy="0 0 0"/>
      <mass value="0.044"/>
      <inertia ixx="7.2307e-06" ixy="0" ixz="0" iyy="5.7787e-06" iyz="0" izz="8.0520e-06"/>
    </inertial>
    <collision>
      <origin xyz="-0.012 0.03 0.0147" rpy="0 0 0"/>
      <geometry><box size="0.03 0.036 0.026"/></geometry>
    </collision>
    <visual>
      <origin xyz="-0.012 0.03 0.0147" rpy="0 0 0"/>
      <geometry><box size="0.03 0.036 0.026"/></geometry>
    </visual>
  </link>
  <link name="pip">
    <inertial>
      <origin xyz="0.0075 -0.0002 -0.011" rpy="0 0 0"/>
      <mass value="0.032"/>
      <inertia ixx="3.0933e-06" ixy="0" ixz="0" iyy="4.3733e-06" iyz="0" izz="4.8853e-06"/>
    </inertial>
    <collision>
      <origin xyz="0.0075 -0.0002 -0.011" rpy="0 0 0"/>
      <geometry><box size="0.034 0.026 0.022"/></geometry>
    </collision>
    <visual>
      <origin xyz="0.0075 -0.0002 -0.011" rpy="0 0 0"/>
      <geometry><box size="0.034 0.026 0.022"/></geometry>
    </visual>
  </link>
  <link name="dip">
    <inertial>
      <origin xyz="0.0035 -0.028 0.0155" rpy="0 0 0"/>
      <mass value="0.037"/>
      <inertia ixx="5.3403e-06" ixy="0" ixz="0" iyy="4.5510e-06" iyz="0" izz="6.3393e-06"/>
    </inertial>
    <collision>
      <origin xyz="0.0035 -0.028 0.0155" rpy="0 0 0"/>
      <geometry><box size="0.03 0.034 0.024"/></geometry>
    </collision>
    <visual>
      <origin xyz="0.0035 -0.028 0.0155" rpy="0 0 0"/>
      <geometry><box size="0.03 0.034 0.024"/></geometry>
    </visual>
  </link>
  <link name="fingertip">
    <inertial>
      <origin xyz="-0.0045 -0.026 0.0159" rpy="0 0 0"/>
      <mass value="0.016"/>
      <inertia ixx="1.4773e-06" ixy="0" ixz="0" iyy="1.2000e-06" iyz="0" izz="1.8133e-06"/>
    </inertial>
    <collision>
      <origin xyz="-0.0045 -0.026 0.0159" rpy="0 0 0"/>
      <geometry><box size="0.024 0.028 0.018"/></geometry>
    </collision>
    <visual>
      <origin xyz="-0.0045 -0.026 0.0159" rpy="0 0 0"/>
      <geometry><box size="0.024 0.028 0.018"/></geometry>
    </visual>
  </link>
  <link name="mcp_joint_2">
    <inertial>
      <origin xyz="-0.012 0.03 0.0147" rpy="0 0 0"/>
      <mass value="0.044"/>
      <inertia ixx="7.2307e-06" ixy="0" ixz="0" iyy="5.7787e-06" iyz="0" izz="8.0520e-06"/>
    </inertial>
    <collision>
      <origin xyz="-0.012 0.03 0.0147" rpy="0 0 0"/>
      <geometry><box size="0.03 0.036 0.026"/></geometry>
    </collision>
    <visual>
      <origin xyz="-0.012 0.03 0.0147" rpy="0 0 0"/>
      <geometry><box size="0.03 0.036 0.026"/></geometry>
    </visual>
  </link>
  <link name="pip_2">
    <inertial>
      <origin xyz="0.0075 -0.0002 -0.011" rpy="0 0 0"/>
      <mass value="0.032"/>
      <inertia ixx="3.0933e-06" ixy="0" ixz="0" iyy="4.3733e-06" iyz="0" izz="4.8853e-06"/>
    </inertial>
    <collision>
      <origin xyz="0.0075 -0.0002 -0.011" rpy="0 0 0"/>
      <geometry><box size="0.034 0.026 0.022"/></geometry>
    </collision>
    <visual>
      <origin xyz="0.0075 -0.0002 -0.011" rpy="0 0 0"/>
      <geometry><box size="0.034 0.026 0.022"/></geometry>
    </visual>
  </link>
  <link name="dip_2">
    <inertial>
      <origin xyz="0.0035 -0.028 0.0155" rpy="0 0 0"/>
      <mass value="0.037"/>
      <inertia ixx="5.3403e-06" ixy="0" ixz="0" iyy="4.5510e-06" iyz="0" izz="6.3393e-06"/>
    </inertial>
    <collision>
      <origin xyz="0.0035 -0.028 0.0155" rpy="0 0 0"/>
      <geometry><box size="0.03 0.034 0.024"/></geometry>
    </collision>
    <visual>
      <origin xyz="0.0035 -0.028 0.0155" rpy="0 0 0"/>
      <geometry><box size="0.03 0.034 0.024"/></geometry>
    </visual>
  </link>
  <link name="fingertip_2">
    <inertial>
      <origin xyz="-0.0045 -0.026 0.0159" rpy="0 0 0"/>
      <mass value="0.016"/>
      <inertia ixx="1.4773e-06" ixy="0" ixz="0" iyy="1.2000e-06" iyz="0" izz="1.8133e-06"/>
    </inertial>
    <collision>
      <origin xyz="-0.0045 -0.026 0.0159" rpy="0 0 0"/>
      <geometry><box size="0.024 0.028 0.018"/></geometry>
    </collision>
    <visual>
      <origin xyz="-0.0045 -0.026 0.0159" rpy="0 0 0"/>
      <geometry><box size="0.024 0.028 0.018"/></geometry>
    </visual>
  </link>
  <link name="mcp_joint_3">
    <inertial>
      <origin xyz="-0.012 0.03 0.0147" rpy="0 0 0"/>
      <mass value="0.044"/>
      <inertia ixx="7.2307e-06" ixy="0" ixz="0" iyy="5.7787e-06" iyz="0" izz="8.0520e-06"/>
    </inertial>
    <collision>
      <origin xyz="-0.012 0.03 0.0147" rpy="0 0 0"/>
      <geometry><box size="0.03 0.036 0.026"/></geometry>
    </collision>
    <visual>
      <origin xyz="-0.012 0.03 0.0147" rpy="0 0 0"/>
      <geometry><box size="0.03 0.036 0.026"/></geometry>
    </visual>
  </link>
  <link name="pip_3">
    <inertial>
      <origin xyz="0.0075 -0.0002 -0.011" rpy="0 0 0"/>
      <mass value="0.032"/>
      <inertia ixx="3.0933e-06" ixy="0" ixz="0" iyy="4.3733e-06" iyz="0" izz="4.8853e-06"/>
    </inertial>
    <collision>
      <origin xyz="0.0075 -0.0002 -0.011" rpy="0 0 0"/>
      <geometry><box size="0.034 0.026 0.022"/></geometry>
    </collision>
    <visual>
      <origin xyz="0.0075 -0.0002 -0.011" rpy="0 0 0"/>
      <geometry><box size="0.034 0.026 0.022"/></geometry>
    </visual>
  </link>
  <link name="dip_3">
    <inertial>
      <origin xyz="0.0035 -0.028 0.0155" rpy="0 0 0"/>
      <mass value="0.037"/>
      <inertia ixx="5.3403e-06" ixy="0" ixz="0" iyy="4.5510e-06" iyz="0" izz="6.3393e-06"/>
    </inertial>
    <collision>
      <origin xyz="0.0035 -0.028 0.0155" rpy="0 0 0"/>
      <geometry><box size="0.03 0.034 0.024"/></geometry>
    </collision>
    <visual>
      <origin xyz="0.0035 -0.028 0.0155" rpy="0 0 0"/>
      <geometry><box size="0.03 0.034 0.024"/></geometry>
    </visual>
  </link>
  <link name="fingertip_3">
    <inertial>
      <origin xyz="-0.0045 -0.026 0.0159" rpy="0 0 0"/>
      <mass value="0.016"/>
      <inertia ixx="1.4773e-06" ixy="0" ixz="0" iyy="1.2000e-06" iyz="0" izz="1.8133e-06"/>
    </inertial>
    <collision>
      <origin xyz="-0.0045 -0.026 0.0159" rpy="0 0 0"/>
      <geometry><box size="0.024 0.028 0.018"/></geometry>
    </collision>
    <visual>
      <origin xyz="-0.0045 -0.026 0.0159" rpy="0 0 0"/>
      <geometry><box size="0.024 0.028 0.018"/></geometry>
    </visual>
  </link>
  <link name="pip_4">
    <inertial>
      <origin xyz="0.0075 -0.0002 -0.011" rpy="0 0 0"/>
      <mass value="0.032"/>
      <inertia ixx="3.0933e-06" ixy="0" ixz="0" iyy="4.3733e-06" iyz="0" izz="4.8853e-06"/>
    </inertial>
    <collision>
      <origin xyz="0.0075 -0.0002 -0.011" rpy="0 0 0"/>
      <geometry><box size="0.034 0.026 0.022"/></geometry>
    </collision>
    <visual>
      <origin xyz="0.0075 -0.0002 -0.011" rpy="0 0 0"/>
      <geometry><box size="0.034 0.026 0.022"/></geometry>
    </visual>
  </link>
  <link name="thumb_pip">
    <inertial>
      <origin xyz="0 0 -0.0015" rpy="0 0 0"/>
      <mass value="0.003"/>
      <inertia ixx="2.7625e-07" ixy="0" ixz="0" iyy="8.5000e-08" iyz="0" izz="3.5325e-07"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.0015" rpy="0 0 0"/>
      <geometry><box size="0.018 0.033 0.004"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 -0.0015" rpy="0 0 0"/>
      <geometry><box size="0.018 0.033 0.004"/></geometry>
    </visual>
  </link>
  <link name="thumb_dip">
    <inertial>
      <origin xyz="0 0.0105 -0.014" rpy="0 0 0"/>
      <mass value="0.038"/>
      <inertia ixx="6.8907e-06" ixy="0" ixz="0" iyy="3.0907e-06" iyz="0" izz="6.3333e-06"/>
    </inertial>
    <collision>
      <origin xyz="0 0.0105 -0.014" rpy="0 0 0"/>
      <geometry><box size="0.02 0.04 0.024"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0.0105 -0.014" rpy="0 0 0"/>
      <geometry><box size="0.02 0.04 0.024"/></geometry>
    </visual>
  </link>
  <link name="thumb_fingertip">
    <inertial>
      <origin xyz="-0.0045 -0.027 -0.0159" rpy="0 0 0"/>
      <mass value="0.049"/>
      <inertia ixx="1.1531e-05" ixy="0" ixz="0" iyy="3.6750e-06" iyz="0" izz="1.2560e-05"/>
    </inertial>
    <collision>
      <origin xyz="-0.0045 -0.027 -0.0159" rpy="0 0 0"/>
      <geometry><box size="0.024 0.05 0.018"/></geometry>
    </collision>
    <visual>
      <origin xyz="-0.0045 -0.027 -0.0159" rpy="0 0 0"/>
      <geometry><box size="0.024 0.05 0.018"/></geometry>
    </visual>
  </link>
  <joint name="0" type="revolute">
    <parent link="palm_lower"/>
    <child link="mcp_joint"/>
    <origin xyz="-0.007 0.023 -0.0187" rpy="1.57079 1.57079 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.314" upper="2.23" effort="0.95" velocity="8.48"/>
  </joint>
  <joint name="1" type="revolute">
    <parent link="mcp_joint"/>
    <child link="pip"/>
    <origin xyz="-0.0122 0.0381 0.0145" rpy="-1.57079 0 1.57079"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-1.047" upper="1.047" effort="0.95" velocity="8.48"/>
  </joint>
  <joint name="2" type="revolute">
    <parent link="pip"/>
    <child link="dip"/>
    <origin xyz="0.015 0.0143 -0.013" rpy="1.57079 -1.57079 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.506" upper="1.885" effort="0.95" velocity="8.48"/>
  </joint>
  <joint name="3" type="revolute">
    <parent link="dip"/>
    <child link="fingertip"/>
    <origin xyz="0 -0.0461 0.0002" rpy="0 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.366" upper="2.042" effort="0.95" velocity="8.48"/>
  </joint>
  <joint name="4" type="revolute">
    <parent link="palm_lower"/>
    <child link="mcp_joint_2"/>
    <origin xyz="-0.0071 -0.0224 -0.0187" rpy="1.57079 1.57079 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.314" upper="2.23" effort="0.95" velocity="8.48"/>
  </joint>
  <joint name="5" type="revolute">
    <parent link="mcp_joint_2"/>
    <child link="pip_2"/>
    <origin xyz="-0.0122 0.0381 0.0145" rpy="-1.57079 0 1.57079"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-1.047" upper="1.047" effort="0.95" velocity="8.48"/>
  </joint>
  <joint name="6" type="revolute">
    <parent link="pip_2"/>
    <child link="dip_2"/>
    <origin xyz="0.015 0.0143 -0.013" rpy="1.57079 -1.57079 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.506" upper="1.885" effort="0.95" velocity="8.48"/>
  </joint>
  <joint name="7" type="revolute">
    <parent link="dip_2"/>
    <child link="fingertip_2"/>
    <origin xyz="0 -0.0461 0.0002" rpy="0 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.366" upper="2.042" effort="0.95" velocity="8.48"/>
  </joint>
  <joint name="8" type="revolute">
    <parent link="palm_lower"/>
    <child link="mcp_joint_3"/>
    <origin xyz="-0.00709 -0.0678 -0.0187" rpy="1.57079 1.57079 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.314" upper="2.23" effort="0.95" velocity="8.48"/>
  </joint>
  <joint name="9" type="revolute">
    <parent link="mcp_joint_3"/>
    <child link="pip_3"/>
    <origin xyz="-0.0122 0.0381 0.0145" rpy="-1.57079 0 1.57079"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-1.047" upper="1.047" effort="0.95" velocity="8.48"/>
  </joint>
  <joint name="10" type="revolute">
    <parent link="pip_3"/>
    <child link="dip_3"/>
    <origin xyz="0.015 0.0143 -0.013" rpy="1.57079 -1.57079 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.506" upper="1.885" effort="0.95" velocity="8.48"/>
  </joint>
  <joint name="11" type="revolute">
    <parent link="dip_3"/>
    <child link="fingertip_3"/>
    <origin xyz="0 -0.04609 0.0002" rpy="0 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.366" upper="2.042" effort="0.95" velocity="8.48"/>
  </joint>
  <joint name="12" type="revolute">
    <parent link="palm_lower"/>
    <child link="pip_4"/>
    <origin xyz="-0.0693 -0.0012 -0.0216" rpy="0 1.57079 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.349" upper="2.094" effort="0.95" velocity="8.48"/>
  </joint>
  <joint name="13" type="revolute">
    <parent link="pip_4"/>
    <child link="thumb_pip"/>
    <origin xyz="0 0.0143 -0.013" rpy="1.57079 -1.57079 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.47" upper="2.443" effort="0.95" velocity="8.48"/>
  </joint>
  <joint name="14" type="revolute">
    <parent link="thumb_pip"/>
    <child link="thumb_dip"/>
    <origin xyz="0 0.0145 -0.017" rpy="-1.57079 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-1.2" upper="1.9" effort="0.95" velocity="8.48"/>
  </joint>
  <joint name="15" type="revolute">
    <parent link="thumb_dip"/>
    <child link="thumb_fingertip"/>
    <origin xyz="0 0.0466 0.0002" rpy="0 0 3.14159"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-1.34" upper="1.88" effort="0.95" velocity="8.48"/>
  </joint>
</robot>
