<?xml version="1.0"?>
<!--
  vitac-tracing: kinematics-only description of the ABB YuMi (IRB 14000), no meshes, no inertias.
  Joint origins, axes, limits and velocities: ../shared/reference/yumi-kinematics.md (figures read
  from OrebroUniversity/yumi yumi_description, BSD-2-Clause). Every arm joint is revolute about the
  child frame z axis. Physical joint order per arm: 1, 2, 7, 3, 4, 5, 6 (ABB names the third "7").
  Finger joints are left out: the gripper opening is a separate scalar of the state vector.
  TCP frames yumi_tcp_l / yumi_tcp_r: origin 0.130 m along the gripper_*_base z axis (between the
  finger pads), rotated pi about gripper_*_base x: TCP x = finger closing direction (= gripper x),
  TCP z points from the fingertips back towards the wrist. A gripper pointing straight down with its
  closing direction along world x therefore has TCP orientation = identity (qw = 1), far from the
  qw = 0 seam of the qw >= 0 quaternion convention (a z-out TCP pointing down sits exactly on it).
  Robot base frame = link "world" (table surface at z = 0).
-->
<robot name="yumi">
  <link name="world"/>
  <link name="yumi_base_link"/>
  <link name="yumi_body"/>
  <joint name="yumi_base_link_joint" type="fixed">
    <parent link="world"/>
    <child link="yumi_base_link"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
  </joint>
  <joint name="yumi_body_joint" type="fixed">
    <parent link="yumi_base_link"/>
    <child link="yumi_body"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <!-- left arm -->
  <link name="yumi_link_1_l"/>
  <link name="yumi_link_2_l"/>
  <link name="yumi_link_3_l"/>
  <link name="yumi_link_4_l"/>
  <link name="yumi_link_5_l"/>
  <link name="yumi_link_6_l"/>
  <link name="yumi_link_7_l"/>
  <joint name="yumi_joint_1_l" type="revolute">
    <parent link="yumi_body"/>
    <child link="yumi_link_1_l"/>
    <origin xyz="0.05355 0.0725 0.41492" rpy="0.9781 -0.5716 2.3180"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.94087978961" upper="2.94087978961" velocity="3.14159265359" effort="300"/>
  </joint>
  <joint name="yumi_joint_2_l" type="revolute">
    <parent link="yumi_link_1_l"/>
    <child link="yumi_link_2_l"/>
    <origin xyz="0.03 0 0.1" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.50454747661" upper="0.759218224618" velocity="3.14159265359" effort="300"/>
  </joint>
  <joint name="yumi_joint_7_l" type="revolute">
    <parent link="yumi_link_2_l"/>
    <child link="yumi_link_3_l"/>
    <origin xyz="-0.03 0.17283 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.94087978961" upper="2.94087978961" velocity="3.14159265359" effort="300"/>
  </joint>
  <joint name="yumi_joint_3_l" type="revolute">
    <parent link="yumi_link_3_l"/>
    <child link="yumi_link_4_l"/>
    <origin xyz="-0.04188 0 0.07873" rpy="1.5707963267948966 -1.5707963267948966 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.15548162621" upper="1.3962634016" velocity="3.14159265359" effort="300"/>
  </joint>
  <joint name="yumi_joint_4_l" type="revolute">
    <parent link="yumi_link_4_l"/>
    <child link="yumi_link_5_l"/>
    <origin xyz="0.0405 0.16461 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-5.06145483078" upper="5.06145483078" velocity="6.98131700798" effort="300"/>
  </joint>
  <joint name="yumi_joint_5_l" type="revolute">
    <parent link="yumi_link_5_l"/>
    <child link="yumi_link_6_l"/>
    <origin xyz="-0.027 0 0.10039" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.53588974176" upper="2.40855436775" velocity="6.98131700798" effort="300"/>
  </joint>
  <joint name="yumi_joint_6_l" type="revolute">
    <parent link="yumi_link_6_l"/>
    <child link="yumi_link_7_l"/>
    <origin xyz="0.027 0.029 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.99680398707" upper="3.99680398707" velocity="6.98131700798" effort="300"/>
  </joint>
  <link name="gripper_l_base"/>
  <joint name="yumi_link_7_l_joint" type="fixed">
    <parent link="yumi_link_7_l"/>
    <child link="gripper_l_base"/>
    <origin xyz="0 0 0.007" rpy="0 0 3.141592653589793"/>
  </joint>
  <link name="yumi_tcp_l"/>
  <joint name="yumi_tcp_l_joint" type="fixed">
    <parent link="gripper_l_base"/>
    <child link="yumi_tcp_l"/>
    <origin xyz="0 0 0.13" rpy="3.141592653589793 0 0"/>
  </joint>
  <!-- right arm -->
  <link name="yumi_link_1_r"/>
  <link name="yumi_link_2_r"/>
  <link name="yumi_link_3_r"/>
  <link name="yumi_link_4_r"/>
  <link name="yumi_link_5_r"/>
  <link name="yumi_link_6_r"/>
  <link name="yumi_link_7_r"/>
  <joint name="yumi_joint_1_r" type="revolute">
    <parent link="yumi_body"/>
    <child link="yumi_link_1_r"/>
    <origin xyz="0.05355 -0.0725 0.41492" rpy="-0.9795 -0.5682 -2.3155"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.94087978961" upper="2.94087978961" velocity="3.14159265359" effort="300"/>
  </joint>
  <joint name="yumi_joint_2_r" type="revolute">
    <parent link="yumi_link_1_r"/>
    <child link="yumi_link_2_r"/>
    <origin xyz="0.03 0 0.1" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.50454747661" upper="0.759218224618" velocity="3.14159265359" effort="300"/>
  </joint>
  <joint name="yumi_joint_7_r" type="revolute">
    <parent link="yumi_link_2_r"/>
    <child link="yumi_link_3_r"/>
    <origin xyz="-0.03 0.17283 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.94087978961" upper="2.94087978961" velocity="3.14159265359" effort="300"/>
  </joint>
  <joint name="yumi_joint_3_r" type="revolute">
    <parent link="yumi_link_3_r"/>
    <child link="yumi_link_4_r"/>
    <origin xyz="-0.04188 0 0.07873" rpy="1.5707963267948966 -1.5707963267948966 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.15548162621" upper="1.3962634016" velocity="3.14159265359" effort="300"/>
  </joint>
  <joint name="yumi_joint_4_r" type="revolute">
    <parent link="yumi_link_4_r"/>
    <child link="yumi_link_5_r"/>
    <origin xyz="0.0405 0.16461 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-5.06145483078" upper="5.06145483078" velocity="6.98131700798" effort="300"/>
  </joint>
  <joint name="yumi_joint_5_r" type="revolute">
    <parent link="yumi_link_5_r"/>
    <child link="yumi_link_6_r"/>
    <origin xyz="-0.027 0 0.10039" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.53588974176" upper="2.40855436775" velocity="6.98131700798" effort="300"/>
  </joint>
  <joint name="yumi_joint_6_r" type="revolute">
    <parent link="yumi_link_6_r"/>
    <child link="yumi_link_7_r"/>
    <origin xyz="0.027 0.029 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.99680398707" upper="3.99680398707" velocity="6.98131700798" effort="300"/>
  </joint>
  <link name="gripper_r_base"/>
  <joint name="yumi_link_7_r_joint" type="fixed">
    <parent link="yumi_link_7_r"/>
    <child link="gripper_r_base"/>
    <origin xyz="0 0 0.007" rpy="0 0 3.141592653589793"/>
  </joint>
  <link name="yumi_tcp_r"/>
  <joint name="yumi_tcp_r_joint" type="fixed">
    <parent link="gripper_r_base"/>
    <child link="yumi_tcp_r"/>
    <origin xyz="0 0 0.13" rpy="3.141592653589793 0 0"/>
  </joint>
</robot>
