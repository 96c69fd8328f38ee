<?xml version="1.0"?>
<!-- A 12-joint robot hand: the seed-002 hand, two bones per finger.
     Joints (12 actuated): finger_spread (index and pinky abduct symmetrically; ring
     follows at half, through URDF mimic joints), thumb_opposition (the thumb's
     metacarpal swings across the palm), thumb_mcp and thumb_ip (thumb flexion), and
     <finger>_mcp and <finger>_pip for index, middle, ring and pinky (10 flexion joints
     with the thumb's two). A right hand. Palm frame: origin at the wrist, y along the fingers,
     x towards the index side, z = x × y out of the palm; flexion turns about each joint's
     x and curls the finger towards +z (into the palm). Proportions are an adult hand's (palm 9-10 cm,
     fingers 7-10 cm). Kinematics only: no meshes or inertias. -->
<robot name="hand12">
  <link name="palm"/>
  <link name="index_base"/>
  <joint name="finger_spread" type="revolute">
    <parent link="palm"/><child link="index_base"/>
    <origin xyz="0.03 0.09 0.0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.05" upper="0.35" effort="1.0" velocity="6.0"/>
  </joint>
  <link name="index_proximal"/>
  <joint name="index_mcp" type="revolute">
    <parent link="index_base"/><child link="index_proximal"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.1" upper="1.6" effort="1.0" velocity="6.0"/>
  </joint>
  <link name="index_distal"/>
  <joint name="index_pip" type="revolute">
    <parent link="index_proximal"/><child link="index_distal"/>
    <origin xyz="0 0.045 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0.0" upper="2.0" effort="1.0" velocity="6.0"/>
  </joint>
  <link name="index_tip"/>
  <joint name="index_tip_joint" type="fixed">
    <parent link="index_distal"/><child link="index_tip"/><origin xyz="0 0.045 0" rpy="0 0 0"/>
  </joint>
  <link name="middle_proximal"/>
  <joint name="middle_mcp" type="revolute">
    <parent link="palm"/><child link="middle_proximal"/>
    <origin xyz="0.008 0.095 0.0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.1" upper="1.6" effort="1.0" velocity="6.0"/>
  </joint>
  <link name="middle_distal"/>
  <joint name="middle_pip" type="revolute">
    <parent link="middle_proximal"/><child link="middle_distal"/>
    <origin xyz="0 0.05 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0.0" upper="2.0" effort="1.0" velocity="6.0"/>
  </joint>
  <link name="middle_tip"/>
  <joint name="middle_tip_joint" type="fixed">
    <parent link="middle_distal"/><child link="middle_tip"/><origin xyz="0 0.05 0" rpy="0 0 0"/>
  </joint>
  <link name="ring_base"/>
  <joint name="ring_spread" type="revolute">
    <parent link="palm"/><child link="ring_base"/>
    <origin xyz="-0.014 0.09 0.0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.05" upper="0.35" effort="1.0" velocity="6.0"/>
    <mimic joint="finger_spread" multiplier="-0.5"/>
  </joint>
  <link name="ring_proximal"/>
  <joint name="ring_mcp" type="revolute">
    <parent link="ring_base"/><child link="ring_proximal"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.1" upper="1.6" effort="1.0" velocity="6.0"/>
  </joint>
  <link name="ring_distal"/>
  <joint name="ring_pip" type="revolute">
    <parent link="ring_proximal"/><child link="ring_distal"/>
    <origin xyz="0 0.046 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0.0" upper="2.0" effort="1.0" velocity="6.0"/>
  </joint>
  <link name="ring_tip"/>
  <joint name="ring_tip_joint" type="fixed">
    <parent link="ring_distal"/><child link="ring_tip"/><origin xyz="0 0.046 0" rpy="0 0 0"/>
  </joint>
  <link name="pinky_base"/>
  <joint name="pinky_spread" type="revolute">
    <parent link="palm"/><child link="pinky_base"/>
    <origin xyz="-0.034 0.08 0.0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.05" upper="0.35" effort="1.0" velocity="6.0"/>
    <mimic joint="finger_spread" multiplier="-1.0"/>
  </joint>
  <link name="pinky_proximal"/>
  <joint name="pinky_mcp" type="revolute">
    <parent link="pinky_base"/><child link="pinky_proximal"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.1" upper="1.6" effort="1.0" velocity="6.0"/>
  </joint>
  <link name="pinky_distal"/>
  <joint name="pinky_pip" type="revolute">
    <parent link="pinky_proximal"/><child link="pinky_distal"/>
    <origin xyz="0 0.036 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0.0" upper="2.0" effort="1.0" velocity="6.0"/>
  </joint>
  <link name="pinky_tip"/>
  <joint name="pinky_tip_joint" type="fixed">
    <parent link="pinky_distal"/><child link="pinky_tip"/><origin xyz="0 0.036 0" rpy="0 0 0"/>
  </joint>
  <link name="thumb_metacarpal"/>
  <joint name="thumb_opposition" type="revolute">
    <parent link="palm"/><child link="thumb_metacarpal"/>
    <origin xyz="0.025 0.025 0.01" rpy="0 0 -0.7"/><axis xyz="0.644218 -0.764842 0"/>
    <limit lower="0.0" upper="1.6" effort="1.0" velocity="6.0"/>
  </joint>
  <link name="thumb_proximal"/>
  <joint name="thumb_mcp" type="revolute">
    <parent link="thumb_metacarpal"/><child link="thumb_proximal"/>
    <origin xyz="0 0.045 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.2" upper="1.2" effort="1.0" velocity="6.0"/>
  </joint>
  <link name="thumb_distal"/>
  <joint name="thumb_ip" type="revolute">
    <parent link="thumb_proximal"/><child link="thumb_distal"/>
    <origin xyz="0 0.035 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.2" upper="1.6" effort="1.0" velocity="6.0"/>
  </joint>
  <link name="thumb_tip"/>
  <joint name="thumb_tip_joint" type="fixed">
    <parent link="thumb_distal"/><child link="thumb_tip"/><origin xyz="0 0.030 0" rpy="0 0 0"/>
  </joint>
</robot>
