<?xml version="1.0"?>
<!-- An SO-101-class 5-DOF low-cost arm with a gripper (the open-hardware SO-ARM101 by
     TheRobotStudio, driven by Feetech STS3215 servos). Joint names and position limits
     are the SO-101's published ones (pan ±110°, lift ±100°, elbow ±97°, wrist flex ±95°,
     wrist roll −157°…+163°, gripper −10°…+100°); speeds are the STS3215's no-load
     0.222 s/60° at 12 V (4.7 rad/s) and efforts its 30 kg·cm stall torque (2.94 Nm).
     The geometry is simplified to straight links of the arm's proportions (base 0.116 m
     to the lift axis, upper arm 0.116 m with a 0.028 m offset, forearm 0.135 m, wrist
     0.06 m); it is not the vendor's CAD. At zero the upper arm points up, the forearm and
     hand forward (+x); lift, elbow and wrist flex turn about y (positive tips forward and
     down), roll about the hand's x, and the gripper's moving jaw about z.
     Kinematics only: no meshes or inertias. -->
<robot name="so101">
  <link name="base_link"/>
  <link name="shoulder_link"/>
  <link name="upper_arm_link"/>
  <link name="lower_arm_link"/>
  <link name="wrist_link"/>
  <link name="gripper_link"/>
  <link name="moving_jaw_link"/>
  <joint name="shoulder_pan" type="revolute">
    <parent link="base_link"/><child link="shoulder_link"/>
    <origin xyz="0 0 0.062" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-1.91986" upper="1.91986" effort="2.94" velocity="4.7"/>
  </joint>
  <joint name="shoulder_lift" type="revolute">
    <parent link="shoulder_link"/><child link="upper_arm_link"/>
    <origin xyz="0.03 0 0.054" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.74533" upper="1.74533" effort="2.94" velocity="4.7"/>
  </joint>
  <joint name="elbow_flex" type="revolute">
    <parent link="upper_arm_link"/><child link="lower_arm_link"/>
    <origin xyz="0.028 0 0.116" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.69" upper="1.69" effort="2.94" velocity="4.7"/>
  </joint>
  <joint name="wrist_flex" type="revolute">
    <parent link="lower_arm_link"/><child link="wrist_link"/>
    <origin xyz="0.135 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.65806" upper="1.65806" effort="2.94" velocity="4.7"/>
  </joint>
  <joint name="wrist_roll" type="revolute">
    <parent link="wrist_link"/><child link="gripper_link"/>
    <origin xyz="0.06 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-2.74385" upper="2.84121" effort="2.94" velocity="4.7"/>
  </joint>
  <joint name="gripper" type="revolute">
    <parent link="gripper_link"/><child link="moving_jaw_link"/>
    <origin xyz="0.02 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.17453" upper="1.74533" effort="2.94" velocity="4.7"/>
  </joint>
</robot>
