<?xml version="1.0"?>
<!--
  Kinova Gen3 7-DoF arm with its wrist vision module and a two-finger Robotiq 2F-85 stand-in.

  Written for this project from the published numbers in shared/facts/gen3.md (Kinova's joint table, inertials and
  frame offsets; Kinova's link and joint names, so that a real arm's joint states map one to one). Geometry is ours:
  one primitive per link body (cylinders along the link, a cylinder "hub" where a bending joint sits) used for both
  visual and collision. The arm's collision shapes of non-adjacent links do not touch at the home pose or at the
  camera-looking-down drop pose (checked in tests/test_robot_description.py).

  Gripper: the real 2F-85 linkage (finger_joint 0..0.8 rad with mimic joints) is replaced by two prismatic fingers,
  because PyBullet has no mimic joints. Each finger joint value q is the distance of its pad's inner face from the
  gripper's centre plane, so the pad gap is 2 q: 0 = closed (pads touch), 0.0425 each = 85 mm open (the 85 mm stroke).
  The fingers move along end_effector_link's x axis (left_* towards +x, right_* towards -x); the camera sits at
  end_effector_link +y, so no finger comes between the camera and the table.
  The origin of left_pad / right_pad is the pad's centre (box 22 x 6.35 x 37.5 mm, 6.35 mm along the closing axis,
  37.5 mm along the approach axis); the finger links carry the finger bodies outside the pads.

  Frames (all fixed, massless in practice: mass 1e-5 kg, inertia 1e-9 kg m^2, because PyBullet turns a link without
  an <inertial> into a 1 kg body): end_effector_link (flange), tool_frame (0.120 m along end_effector_link z, Kinova's),
  camera_color_frame (Kinova's offset; its optical z axis equals end_effector_link z, the approach direction),
  grasp_frame (midway between the pads, 0.135 m along end_effector_link z, same axes as end_effector_link: a held
  object's centre sits here).
-->
<robot name="gen3_2f85">

  <material name="light_grey"><color rgba="0.78 0.78 0.80 1.0"/></material>
  <material name="dark_grey"><color rgba="0.22 0.22 0.24 1.0"/></material>

  <!-- ============================================ arm links ============================================ -->

  <link name="base_link">
    <inertial>
      <origin xyz="-0.000648 -0.000166 0.084487" rpy="0 0 0"/>
      <mass value="1.697"/>
      <inertia ixx="0.004622" ixy="9e-06" ixz="6e-05" iyy="0.004495" iyz="9e-06" izz="0.002079"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.075" rpy="0 0 0"/>
      <geometry><cylinder radius="0.050" length="0.150"/></geometry>
      <material name="light_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.075" rpy="0 0 0"/>
      <geometry><cylinder radius="0.050" length="0.150"/></geometry>
    </collision>
  </link>

  <!-- shoulder: its z axis points down at q = 0; the body runs up (-z) to joint_2 -->
  <link name="shoulder_link">
    <inertial>
      <origin xyz="-2.3e-05 -0.010364 -0.07336" rpy="0 0 0"/>
      <mass value="1.3773"/>
      <inertia ixx="0.00457" ixy="1e-06" ixz="2e-06" iyy="0.004831" iyz="0.000448" izz="0.001409"/>
    </inertial>
    <visual>
      <origin xyz="0 0.0027 -0.064" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.128"/></geometry>
      <material name="light_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0.0027 -0.064" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.128"/></geometry>
    </collision>
  </link>

  <!-- half arm 1: hub around joint_2 (its z), body along -y to joint_3 -->
  <link name="half_arm_1_link">
    <inertial>
      <origin xyz="-4.4e-05 -0.09958 -0.013278" rpy="0 0 0"/>
      <mass value="1.1636"/>
      <inertia ixx="0.011088" ixy="5e-06" ixz="0" iyy="0.001072" iyz="-0.000691" izz="0.011255"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.090"/></geometry>
      <material name="dark_grey"/>
    </visual>
    <visual>
      <origin xyz="0 -0.105 -0.0032" rpy="1.5707963267949 0 0"/>
      <geometry><cylinder radius="0.045" length="0.210"/></geometry>
      <material name="light_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.090"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 -0.105 -0.0032" rpy="1.5707963267949 0 0"/>
      <geometry><cylinder radius="0.045" length="0.210"/></geometry>
    </collision>
  </link>

  <!-- half arm 2: body along -z (the joint_3 roll axis) to joint_4 -->
  <link name="half_arm_2_link">
    <inertial>
      <origin xyz="-4.4e-05 -0.006641 -0.117892" rpy="0 0 0"/>
      <mass value="1.1636"/>
      <inertia ixx="0.010932" ixy="0" ixz="-7e-06" iyy="0.011127" iyz="0.000606" izz="0.001043"/>
    </inertial>
    <visual>
      <origin xyz="0 0.0032 -0.105" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.210"/></geometry>
      <material name="light_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0.0032 -0.105" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.210"/></geometry>
    </collision>
  </link>

  <!-- forearm: hub around joint_4 (its z), body along -y to joint_5 -->
  <link name="forearm_link">
    <inertial>
      <origin xyz="-1.8e-05 -0.075478 -0.015006" rpy="0 0 0"/>
      <mass value="0.9302"/>
      <inertia ixx="0.008147" ixy="-1e-06" ixz="0" iyy="0.000631" iyz="-0.0005" izz="0.008316"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.090"/></geometry>
      <material name="dark_grey"/>
    </visual>
    <visual>
      <origin xyz="0 -0.104 -0.0032" rpy="1.5707963267949 0 0"/>
      <geometry><cylinder radius="0.040" length="0.208"/></geometry>
      <material name="light_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.090"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 -0.104 -0.0032" rpy="1.5707963267949 0 0"/>
      <geometry><cylinder radius="0.040" length="0.208"/></geometry>
    </collision>
  </link>

  <!-- spherical wrist 1: body along -z (the joint_5 roll axis) to joint_6 -->
  <link name="spherical_wrist_1_link">
    <inertial>
      <origin xyz="1e-06 -0.009432 -0.063883" rpy="0 0 0"/>
      <mass value="0.6781"/>
      <inertia ixx="0.001596" ixy="0" ixz="0" iyy="0.001607" iyz="0.000256" izz="0.000399"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.053" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.106"/></geometry>
      <material name="light_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.053" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.106"/></geometry>
    </collision>
  </link>

  <!-- spherical wrist 2: hub around joint_6 (its z), body along -y to joint_7 -->
  <link name="spherical_wrist_2_link">
    <inertial>
      <origin xyz="1e-06 -0.045483 -0.00965" rpy="0 0 0"/>
      <mass value="0.6781"/>
      <inertia ixx="0.001641" ixy="0" ixz="0" iyy="0.00041" iyz="-0.000278" izz="0.001641"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.070"/></geometry>
      <material name="dark_grey"/>
    </visual>
    <visual>
      <origin xyz="0 -0.053 0" rpy="1.5707963267949 0 0"/>
      <geometry><cylinder radius="0.035" length="0.106"/></geometry>
      <material name="light_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.070"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 -0.053 0" rpy="1.5707963267949 0 0"/>
      <geometry><cylinder radius="0.035" length="0.106"/></geometry>
    </collision>
  </link>

  <!-- bracelet with the vision module: body along -z (joint_7 roll axis) to the flange; the module box sits on the
       camera side (-y here = end_effector_link +y) and ends just behind the camera's lens plane -->
  <link name="bracelet_link">
    <inertial>
      <origin xyz="0.000281 0.011402 -0.029798" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.000587" ixy="3e-06" ixz="3e-06" iyy="0.000369" iyz="-0.000118" izz="0.000609"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.02975" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.0595"/></geometry>
      <material name="light_grey"/>
    </visual>
    <visual>
      <origin xyz="0 -0.045 -0.0345" rpy="0 0 0"/>
      <geometry><box size="0.050 0.034 0.045"/></geometry>
      <material name="dark_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.02975" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.0595"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 -0.045 -0.0345" rpy="0 0 0"/>
      <geometry><box size="0.050 0.034 0.045"/></geometry>
    </collision>
  </link>

  <!-- ============================================ arm joints ============================================ -->

  <joint name="joint_1" type="continuous">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0.15643" rpy="3.14159265358979 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="39" velocity="1.3963"/>
  </joint>

  <joint name="joint_2" type="revolute">
    <parent link="shoulder_link"/>
    <child link="half_arm_1_link"/>
    <origin xyz="0 0.005375 -0.12838" rpy="1.5707963267949 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.24" upper="2.24" effort="39" velocity="1.3963"/>
  </joint>

  <joint name="joint_3" type="continuous">
    <parent link="half_arm_1_link"/>
    <child link="half_arm_2_link"/>
    <origin xyz="0 -0.21038 -0.006375" rpy="-1.5707963267949 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="39" velocity="1.3963"/>
  </joint>

  <joint name="joint_4" type="revolute">
    <parent link="half_arm_2_link"/>
    <child link="forearm_link"/>
    <origin xyz="0 0.006375 -0.21038" rpy="1.5707963267949 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.57" upper="2.57" effort="39" velocity="1.3963"/>
  </joint>

  <joint name="joint_5" type="continuous">
    <parent link="forearm_link"/>
    <child link="spherical_wrist_1_link"/>
    <origin xyz="0 -0.20843 -0.006375" rpy="-1.5707963267949 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="9" velocity="1.2218"/>
  </joint>

  <joint name="joint_6" type="revolute">
    <parent link="spherical_wrist_1_link"/>
    <child link="spherical_wrist_2_link"/>
    <origin xyz="0 0.00017505 -0.10593" rpy="1.5707963267949 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.09" upper="2.09" effort="9" velocity="1.2218"/>
  </joint>

  <joint name="joint_7" type="continuous">
    <parent link="spherical_wrist_2_link"/>
    <child link="bracelet_link"/>
    <origin xyz="0 -0.10593 -0.00017505" rpy="-1.5707963267949 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="9" velocity="1.2218"/>
  </joint>

  <!-- =========================================== flange frames =========================================== -->

  <link name="end_effector_link">
    <inertial>
      <mass value="1e-05"/>
      <inertia ixx="1e-09" ixy="0" ixz="0" iyy="1e-09" iyz="0" izz="1e-09"/>
    </inertial>
  </link>

  <joint name="end_effector" type="fixed">
    <parent link="bracelet_link"/>
    <child link="end_effector_link"/>
    <origin xyz="0 0 -0.061525" rpy="3.14159265358979 0 0"/>
  </joint>

  <link name="tool_frame">
    <inertial>
      <mass value="1e-05"/>
      <inertia ixx="1e-09" ixy="0" ixz="0" iyy="1e-09" iyz="0" izz="1e-09"/>
    </inertial>
  </link>

  <joint name="tool_frame_joint" type="fixed">
    <parent link="end_effector_link"/>
    <child link="tool_frame"/>
    <origin xyz="0 0 0.120" rpy="0 0 0"/>
  </joint>

  <!-- Kinova's colour-camera offset; rpy (pi, pi, 0) = diag(-1, -1, 1): optical z = end_effector_link z,
       image x = end_effector_link -x, image y = end_effector_link -y (OpenCV camera axes) -->
  <link name="camera_color_frame">
    <inertial>
      <mass value="1e-05"/>
      <inertia ixx="1e-09" ixy="0" ixz="0" iyy="1e-09" iyz="0" izz="1e-09"/>
    </inertial>
  </link>

  <joint name="camera_color_frame_joint" type="fixed">
    <parent link="end_effector_link"/>
    <child link="camera_color_frame"/>
    <origin xyz="0 0.05639 -0.00305" rpy="3.14159265358979 3.14159265358979 0"/>
  </joint>

  <link name="grasp_frame">
    <inertial>
      <mass value="1e-05"/>
      <inertia ixx="1e-09" ixy="0" ixz="0" iyy="1e-09" iyz="0" izz="1e-09"/>
    </inertial>
  </link>

  <joint name="grasp_frame_joint" type="fixed">
    <parent link="end_effector_link"/>
    <child link="grasp_frame"/>
    <origin xyz="0 0 0.135" rpy="0 0 0"/>
  </joint>

  <!-- ============================================== gripper ============================================== -->

  <!-- Mounted as Kinova mounts the 2F-85: at end_effector_link, rpy (0, 0, 1.57). Here x is (almost) end_effector_link
       +y and y is (almost) end_effector_link -x. Coupling disc plus housing box (85 mm along the closing axis,
       40 mm across, so it stays out of the camera's view); 0.227 kg (Robotiq/Kinova). -->
  <link name="robotiq_base_link">
    <inertial>
      <origin xyz="0 0 0.032" rpy="0 0 0"/>
      <mass value="0.227"/>
      <inertia ixx="2.048e-04" ixy="0" ixz="0" iyy="9.84e-05" iyz="0" izz="1.669e-04"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.007" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0375" length="0.010"/></geometry>
      <material name="dark_grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.037" rpy="0 0 0"/>
      <geometry><box size="0.040 0.085 0.050"/></geometry>
      <material name="dark_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.007" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0375" length="0.010"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.037" rpy="0 0 0"/>
      <geometry><box size="0.040 0.085 0.050"/></geometry>
    </collision>
  </link>

  <joint name="robotiq_base_joint" type="fixed">
    <parent link="end_effector_link"/>
    <child link="robotiq_base_link"/>
    <origin xyz="0 0 0" rpy="0 0 1.57"/>
  </joint>

  <!-- Fingers: 0.068 kg each (Robotiq: about 0.137 kg for both), split 0.058 kg finger body + 0.010 kg pad.
       Finger body: 22 x 10 x 90 mm box just outside its pad. Effort 235 N (2F-85 maximum grip force) and velocity
       0.075 m/s per finger (150 mm/s maximum closing speed, shared by two fingers): Robotiq's 2F-85 specification. -->
  <link name="left_finger_link">
    <inertial>
      <origin xyz="0 -0.01135 0.109" rpy="0 0 0"/>
      <mass value="0.058"/>
      <inertia ixx="3.963e-05" ixy="0" ixz="0" iyy="4.149e-05" iyz="0" izz="2.823e-06"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.01135 0.109" rpy="0 0 0"/>
      <geometry><box size="0.022 0.010 0.090"/></geometry>
      <material name="dark_grey"/>
    </visual>
    <collision>
      <origin xyz="0 -0.01135 0.109" rpy="0 0 0"/>
      <geometry><box size="0.022 0.010 0.090"/></geometry>
    </collision>
  </link>

  <joint name="left_finger_joint" type="prismatic">
    <parent link="robotiq_base_link"/>
    <child link="left_finger_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.0425" effort="235" velocity="0.075"/>
  </joint>

  <link name="left_pad">
    <inertial>
      <mass value="0.010"/>
      <inertia ixx="1.2055e-06" ixy="0" ixz="0" iyy="1.5752e-06" iyz="0" izz="4.369e-07"/>
    </inertial>
    <visual>
      <geometry><box size="0.022 0.00635 0.0375"/></geometry>
      <material name="light_grey"/>
    </visual>
    <collision>
      <geometry><box size="0.022 0.00635 0.0375"/></geometry>
    </collision>
  </link>

  <!-- pad centre: its inner face on the centre plane at q = 0, 0.135 m along the approach axis -->
  <joint name="left_pad_joint" type="fixed">
    <parent link="left_finger_link"/>
    <child link="left_pad"/>
    <origin xyz="0 -0.003175 0.135" rpy="0 0 0"/>
  </joint>

  <link name="right_finger_link">
    <inertial>
      <origin xyz="0 0.01135 0.109" rpy="0 0 0"/>
      <mass value="0.058"/>
      <inertia ixx="3.963e-05" ixy="0" ixz="0" iyy="4.149e-05" iyz="0" izz="2.823e-06"/>
    </inertial>
    <visual>
      <origin xyz="0 0.01135 0.109" rpy="0 0 0"/>
      <geometry><box size="0.022 0.010 0.090"/></geometry>
      <material name="dark_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0.01135 0.109" rpy="0 0 0"/>
      <geometry><box size="0.022 0.010 0.090"/></geometry>
    </collision>
  </link>

  <joint name="right_finger_joint" type="prismatic">
    <parent link="robotiq_base_link"/>
    <child link="right_finger_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.0425" effort="235" velocity="0.075"/>
  </joint>

  <link name="right_pad">
    <inertial>
      <mass value="0.010"/>
      <inertia ixx="1.2055e-06" ixy="0" ixz="0" iyy="1.5752e-06" iyz="0" izz="4.369e-07"/>
    </inertial>
    <visual>
      <geometry><box size="0.022 0.00635 0.0375"/></geometry>
      <material name="light_grey"/>
    </visual>
    <collision>
      <geometry><box size="0.022 0.00635 0.0375"/></geometry>
    </collision>
  </link>

  <joint name="right_pad_joint" type="fixed">
    <parent link="right_finger_link"/>
    <child link="right_pad"/>
    <origin xyz="0 0.003175 0.135" rpy="0 0 0"/>
  </joint>

</robot>
