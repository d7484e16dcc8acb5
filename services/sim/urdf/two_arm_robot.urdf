<?xml version="1.0"?>
<!--
  two_arm_robot: a fixed torso with two 4-DOF arms for bi-manual box grasping (pbdlab,
  thesis ch. 5 §5.3). Units: m, kg, rad, N·m. Generated once, edited by hand since.

  World = base frame: origin on the ground under the torso, x forward, y left, z up. The body
  frame B of learning.arm_angles sits at (0, 0, 1.35): midway between the shoulders.

  Embodiment (the human demonstrator's in brackets): shoulders 1.35 m high (1.42, and the
  person leans), half-width 0.19 m (0.19), upper arm 0.29 m (0.29), forearm 0.26 m (0.26), then
  a palm pad on a gimbal instead of a hand. The torso and base collision shapes lie behind the
  shoulder line (front face at x = 0), out of the way of boxes held close to the chest.

  Joints, named and ordered as learning.arm_angles.ANGLE_NAMES (left arm):
    torso -[l_shoulder_yaw, axis +z, at (0, 0.19, 1.35)]-> l_shoulder_yaw_link
          -[l_shoulder_pitch, axis +y (the yawed y), positive lowers the arm]-> l_shoulder_pitch_link
          -[l_upper_arm_roll, axis +x (along the upper arm)]-> l_upper_arm (along +x, 0.29)
          -[l_elbow, at x = 0.29, axis -y (of the rolled frame)]-> l_forearm (along +x, 0.26)
          -[l_wrist, fixed, at x = 0.26]-> l_palm
  so that u = Rz(a) Ry(b) x and f = Rz(a) Ry(b) Rx(c) Ry(-e) x, exactly arm_angles' convention.
  The right arm is the mirror image through y -> -y: shoulder at (0, -0.19, 1.35), yaw axis -z,
  roll axis -x, pitch and elbow axes unchanged; equal angles give mirror-image poses, and at
  all-zero angles both arms point straight forward.

  Limits (both arms): yaw -0.6 … 2.0, pitch -2.0 … 1.6, roll -2.2 … 2.2, elbow 0 … 2.4 rad
  (the demonstrator's grasps reach roll 1.95 rad); efforts 30, 40, 20, 25 N·m. Masses: upper
  arm 1.8, forearm 1.1, palm mount 0.18, gimbal 0.02, pad 0.1 kg.

  Palm pad: a rubber box 0.10 x 0.02 x 0.08 m on a passive two-axis gimbal,
    l_palm -[l_pad_tilt_z, revolute, at the pad's inner face centre (0.0846, -0.0078, 0.0042)
             in the palm (wrist) frame, rpy (-0.4433, 0.2168, 0.4254), axis z]-> l_pad_gimbal
           -[l_pad_tilt_x, revolute, axis x]-> l_pad (box centred 0.01 behind the face, +y)
  both ±0.6 rad, sprung to 0 by box_world (no motors). At rest the inner face's outward normal
  (pad frame -y) is (0.4569, -0.7848, 0.4189) in the forearm frame: the mean direction of the
  demonstrator's palms on the box faces; pressed on a face, the pad turns flat onto it about the
  face centre, so that point (box_world.PALM_FACE_M) does not depend on the gimbal. The right
  pad is mirrored: face centre y +0.0078, rpy (0.4433, 0.2168, -0.4254), axes -z and -x, box
  0.01 towards -y. Lateral friction 1.2 (rubber), rolling 0.002, spinning 0.03 m.
  Collision shapes are shortened at the joints; self-collision is off (pybullet's default).
-->
<robot name="two_arm_robot">
  <material name="shell"><color rgba="0.85 0.85 0.88 1"/></material>
  <material name="metal"><color rgba="0.45 0.45 0.5 1"/></material>
  <material name="rubber"><color rgba="0.15 0.15 0.15 1"/></material>
  <link name="base">
    <inertial>
      <origin xyz="-0.08 0 0.45" rpy="0 0 0"/>
      <mass value="20.0"/>
      <inertia ixx="1.422" ixy="0" ixz="0" iyy="1.422" iyz="0" izz="0.144"/>
    </inertial>
    <visual><origin xyz="-0.08 0 0.45"/><geometry><cylinder radius="0.07" length="0.9"/></geometry><material name="metal"/></visual>
    <collision><origin xyz="-0.08 0 0.45"/><geometry><cylinder radius="0.07" length="0.9"/></geometry></collision>
  </link>
  <link name="torso">
    <inertial>
      <origin xyz="-0.07 0 1.15" rpy="0 0 0"/>
      <mass value="12.0"/>
      <inertia ixx="0.3076" ixy="0" ixz="0" iyy="0.29" iyz="0" izz="0.0976"/>
    </inertial>
    <visual><origin xyz="-0.07 0 1.15"/><geometry><box size="0.14 0.3 0.5"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="-0.07 0 1.5"/><geometry><sphere radius="0.1"/></geometry><material name="shell"/></visual>
    <collision><origin xyz="-0.07 0 1.15"/><geometry><box size="0.14 0.3 0.5"/></geometry></collision>
  </link>
  <joint name="base_to_torso" type="fixed">
    <parent link="base"/>
    <child link="torso"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="l_shoulder_yaw_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.000192" ixy="0" ixz="0" iyy="0.000192" iyz="0" izz="0.000192"/>
    </inertial>
  </link>
  <link name="l_shoulder_pitch_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.000192" ixy="0" ixz="0" iyy="0.000192" iyz="0" izz="0.000192"/>
    </inertial>
    <visual><geometry><sphere radius="0.045"/></geometry><material name="metal"/></visual>
  </link>
  <link name="l_upper_arm">
    <inertial>
      <origin xyz="0.145 0 0" rpy="0 0 0"/>
      <mass value="1.8"/>
      <inertia ixx="0.001103" ixy="0" ixz="0" iyy="0.01149" iyz="0" izz="0.01149"/>
    </inertial>
    <visual><origin xyz="0.145 0 0" rpy="0 1.5707963268 0"/><geometry><cylinder radius="0.035" length="0.29"/></geometry><material name="shell"/></visual>
    <collision><origin xyz="0.145 0 0" rpy="0 1.5707963268 0"/><geometry><cylinder radius="0.035" length="0.21"/></geometry></collision>
  </link>
  <link name="l_forearm">
    <inertial>
      <origin xyz="0.13 0 0" rpy="0 0 0"/>
      <mass value="1.1"/>
      <inertia ixx="0.0003438" ixy="0" ixz="0" iyy="0.005901" iyz="0" izz="0.005901"/>
    </inertial>
    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.035"/></geometry><material name="metal"/></visual>
    <visual><origin xyz="0.13 0 0" rpy="0 1.5707963268 0"/><geometry><cylinder radius="0.025" length="0.26"/></geometry><material name="shell"/></visual>
    <collision><origin xyz="0.135 0 0" rpy="0 1.5707963268 0"/><geometry><cylinder radius="0.025" length="0.2"/></geometry></collision>
  </link>
  <link name="l_palm">
    <inertial>
      <origin xyz="0.04 0 0" rpy="0 0 0"/>
      <mass value="0.18"/>
      <inertia ixx="0.00005" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0001"/>
    </inertial>
    <visual><origin xyz="0.015 0 0"/><geometry><box size="0.03 0.025 0.03"/></geometry><material name="metal"/></visual>
    <visual><origin xyz="0.05 -0.004 0"/><geometry><box size="0.06 0.012 0.012"/></geometry><material name="metal"/></visual>
  </link>
  <link name="l_pad_gimbal">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.02"/>
      <inertia ixx="0.000002" ixy="0" ixz="0" iyy="0.000002" iyz="0" izz="0.000002"/>
    </inertial>
  </link>
  <link name="l_pad">
    <inertial>
      <origin xyz="0 0.01 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="0.0000567" ixy="0" ixz="0" iyy="0.000137" iyz="0" izz="0.0000867"/>
    </inertial>
    <visual><origin xyz="0 0.01 0"/><geometry><box size="0.1 0.02 0.08"/></geometry><material name="rubber"/></visual>
    <collision><origin xyz="0 0.01 0"/><geometry><box size="0.1 0.02 0.08"/></geometry></collision>
    <contact><lateral_friction value="1.2"/><rolling_friction value="0.002"/><spinning_friction value="0.03"/></contact>
  </link>
  <joint name="l_pad_tilt_z" type="revolute">
    <parent link="l_palm"/>
    <child link="l_pad_gimbal"/>
    <origin xyz="0.0846 -0.0078 0.0042" rpy="-0.4433 0.2168 0.4254"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.6" upper="0.6" effort="2" velocity="20"/>
  </joint>
  <joint name="l_pad_tilt_x" type="revolute">
    <parent link="l_pad_gimbal"/>
    <child link="l_pad"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.6" upper="0.6" effort="2" velocity="20"/>
  </joint>
  <joint name="l_shoulder_yaw" type="revolute">
    <parent link="torso"/>
    <child link="l_shoulder_yaw_link"/>
    <origin xyz="0 0.19 1.35" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.6" upper="2" effort="30" velocity="3"/>
    <dynamics damping="0.1"/>
  </joint>
  <joint name="l_shoulder_pitch" type="revolute">
    <parent link="l_shoulder_yaw_link"/>
    <child link="l_shoulder_pitch_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2" upper="1.6" effort="40" velocity="3"/>
    <dynamics damping="0.1"/>
  </joint>
  <joint name="l_upper_arm_roll" type="revolute">
    <parent link="l_shoulder_pitch_link"/>
    <child link="l_upper_arm"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2.2" upper="2.2" effort="20" velocity="3"/>
    <dynamics damping="0.1"/>
  </joint>
  <joint name="l_elbow" type="revolute">
    <parent link="l_upper_arm"/>
    <child link="l_forearm"/>
    <origin xyz="0.29 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="2.4" effort="25" velocity="3"/>
    <dynamics damping="0.1"/>
  </joint>
  <joint name="l_wrist" type="fixed">
    <parent link="l_forearm"/>
    <child link="l_palm"/>
    <origin xyz="0.26 0 0" rpy="0 0 0"/>
  </joint>
  <link name="r_shoulder_yaw_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.000192" ixy="0" ixz="0" iyy="0.000192" iyz="0" izz="0.000192"/>
    </inertial>
  </link>
  <link name="r_shoulder_pitch_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.000192" ixy="0" ixz="0" iyy="0.000192" iyz="0" izz="0.000192"/>
    </inertial>
    <visual><geometry><sphere radius="0.045"/></geometry><material name="metal"/></visual>
  </link>
  <link name="r_upper_arm">
    <inertial>
      <origin xyz="0.145 0 0" rpy="0 0 0"/>
      <mass value="1.8"/>
      <inertia ixx="0.001103" ixy="0" ixz="0" iyy="0.01149" iyz="0" izz="0.01149"/>
    </inertial>
    <visual><origin xyz="0.145 0 0" rpy="0 1.5707963268 0"/><geometry><cylinder radius="0.035" length="0.29"/></geometry><material name="shell"/></visual>
    <collision><origin xyz="0.145 0 0" rpy="0 1.5707963268 0"/><geometry><cylinder radius="0.035" length="0.21"/></geometry></collision>
  </link>
  <link name="r_forearm">
    <inertial>
      <origin xyz="0.13 0 0" rpy="0 0 0"/>
      <mass value="1.1"/>
      <inertia ixx="0.0003438" ixy="0" ixz="0" iyy="0.005901" iyz="0" izz="0.005901"/>
    </inertial>
    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.035"/></geometry><material name="metal"/></visual>
    <visual><origin xyz="0.13 0 0" rpy="0 1.5707963268 0"/><geometry><cylinder radius="0.025" length="0.26"/></geometry><material name="shell"/></visual>
    <collision><origin xyz="0.135 0 0" rpy="0 1.5707963268 0"/><geometry><cylinder radius="0.025" length="0.2"/></geometry></collision>
  </link>
  <link name="r_palm">
    <inertial>
      <origin xyz="0.04 0 0" rpy="0 0 0"/>
      <mass value="0.18"/>
      <inertia ixx="0.00005" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0001"/>
    </inertial>
    <visual><origin xyz="0.015 0 0"/><geometry><box size="0.03 0.025 0.03"/></geometry><material name="metal"/></visual>
    <visual><origin xyz="0.05 0.004 0"/><geometry><box size="0.06 0.012 0.012"/></geometry><material name="metal"/></visual>
  </link>
  <link name="r_pad_gimbal">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.02"/>
      <inertia ixx="0.000002" ixy="0" ixz="0" iyy="0.000002" iyz="0" izz="0.000002"/>
    </inertial>
  </link>
  <link name="r_pad">
    <inertial>
      <origin xyz="0 -0.01 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="0.0000567" ixy="0" ixz="0" iyy="0.000137" iyz="0" izz="0.0000867"/>
    </inertial>
    <visual><origin xyz="0 -0.01 0"/><geometry><box size="0.1 0.02 0.08"/></geometry><material name="rubber"/></visual>
    <collision><origin xyz="0 -0.01 0"/><geometry><box size="0.1 0.02 0.08"/></geometry></collision>
    <contact><lateral_friction value="1.2"/><rolling_friction value="0.002"/><spinning_friction value="0.03"/></contact>
  </link>
  <joint name="r_pad_tilt_z" type="revolute">
    <parent link="r_palm"/>
    <child link="r_pad_gimbal"/>
    <origin xyz="0.0846 0.0078 0.0042" rpy="0.4433 0.2168 -0.4254"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.6" upper="0.6" effort="2" velocity="20"/>
  </joint>
  <joint name="r_pad_tilt_x" type="revolute">
    <parent link="r_pad_gimbal"/>
    <child link="r_pad"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-0.6" upper="0.6" effort="2" velocity="20"/>
  </joint>
  <joint name="r_shoulder_yaw" type="revolute">
    <parent link="torso"/>
    <child link="r_shoulder_yaw_link"/>
    <origin xyz="0 -0.19 1.35" rpy="0 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.6" upper="2" effort="30" velocity="3"/>
    <dynamics damping="0.1"/>
  </joint>
  <joint name="r_shoulder_pitch" type="revolute">
    <parent link="r_shoulder_yaw_link"/>
    <child link="r_shoulder_pitch_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2" upper="1.6" effort="40" velocity="3"/>
    <dynamics damping="0.1"/>
  </joint>
  <joint name="r_upper_arm_roll" type="revolute">
    <parent link="r_shoulder_pitch_link"/>
    <child link="r_upper_arm"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="-2.2" upper="2.2" effort="20" velocity="3"/>
    <dynamics damping="0.1"/>
  </joint>
  <joint name="r_elbow" type="revolute">
    <parent link="r_upper_arm"/>
    <child link="r_forearm"/>
    <origin xyz="0.29 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="2.4" effort="25" velocity="3"/>
    <dynamics damping="0.1"/>
  </joint>
  <joint name="r_wrist" type="fixed">
    <parent link="r_forearm"/>
    <child link="r_palm"/>
    <origin xyz="0.26 0 0" rpy="0 0 0"/>
  </joint>
</robot>
