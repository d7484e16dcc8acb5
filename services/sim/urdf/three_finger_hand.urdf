<?xml version="1.0"?>
<!--
  three_finger_hand: a Barrett-like three-finger hand for the KUKA iiwa flange (pbdlab,
  thesis ch. 4 §4.3.4; reused by grasp planning, ch. 3). Units: m, kg, rad.

  Frame of the root link `palm`: origin on the flange face, +z the approach direction (out of
  the palm, along the fingers when straight), +x towards finger 3.

  Kinematics (per finger i = 1, 2, 3):
    palm -[finger1_spread | finger2_spread | finger3_mount (fixed)]-> fingerI_knuckle_link
         -[fingerI_flex]-> fingerI_proximal_link -[fingerI_distal]-> fingerI_distal_link
         -[fingerI_tip (fixed)]-> fingerI_tip_link (high-friction spherical pad)
  * knuckle frames sit at the palm centre, turned about z to the finger's azimuth:
    finger 3 at 0, finger 1 at +2pi/3 + q_spread, finger 2 at -(2pi/3 + q_spread)
    (finger2_spread's axis is -z, so one spread command moves fingers 1 and 2 symmetrically,
    as the Barrett hand's coupled spread). q_spread = 0: tripod, fingers 120 deg apart;
    q_spread = -pi/6: fingers 1 and 2 opposed across the palm, perpendicular to finger 3;
    q_spread = +pi/4: fingers 1 and 2 side by side facing finger 3 (two-against-one).
    Simplification: the spread swings the finger about the palm axis, not about its knuckle.
  * fingerI_flex: at x = 0.0555, z = 0.06 in the knuckle frame (on the palm face), axis -y,
    so q_flex > 0 closes the finger towards the palm axis; q_flex = 0 is straight along +z.
    The finger's links lie outside (+x of) this joint line.
  * fingerI_distal: 0.065 along the proximal link, axis -y, coupled q_distal = q_flex / 3
    (the Barrett hand's fixed outer-link ratio; declared with <mimic>, which pybullet ignores,
    so services.sim.robot_hand enforces it in code).
  * fingerI_tip: pad centre at x = +0.008, z = 0.040 in the distal frame; pad sphere radius
    0.008 m, lateral friction 1.2 (rubber on plastic). Only the pads stick out inwards (by
    2 mm), so contacts with an object are pad contacts.
  With straight fingers the pads' inner surfaces lie on the joint line, a circle of radius
  0.0555 m, 0.165 m below the flange (pad centres at radius 0.0635 m). A pad pressing there
  has no lever about its flexion axis for vertical friction, so the flexion torque sets the
  normal force alone (a 110 mm cap is gripped with the fingers almost straight).
-->
<robot name="three_finger_hand">
  <material name="dark"><color rgba="0.2 0.2 0.22 1"/></material>
  <material name="metal"><color rgba="0.7 0.7 0.72 1"/></material>
  <material name="rubber"><color rgba="0.8 0.3 0.1 1"/></material>
  <link name="palm">
    <inertial>
      <origin xyz="0 0 0.030" rpy="0 0 0"/>
      <mass value="0.9"/>
      <inertia ixx="0.00137" ixy="0" ixz="0" iyy="0.00137" iyz="0" izz="0.00221"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.030" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.06"/></geometry>
      <material name="dark"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.030" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.06"/></geometry>
    </collision>
  </link>
  <joint name="finger1_spread" type="revolute">
    <parent link="palm"/>
    <child link="finger1_knuckle_link"/>
    <origin xyz="0 0 0" rpy="0 0 2.0943951024"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.523599" upper="0.785398" effort="20" velocity="2"/>
  </joint>
  <link name="finger1_knuckle_link">
    <inertial>
      <origin xyz="0.0555 0 0.050" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="4.07e-06" ixy="0" ixz="0" iyy="3.33e-06" iyz="0" izz="4.07e-06"/>
    </inertial>
    <visual>
      <origin xyz="0.0555 0 0.050" rpy="0 0 0"/>
      <geometry><box size="0.02 0.024 0.02"/></geometry>
      <material name="metal"/>
    </visual>
  </link>
  <joint name="finger1_flex" type="revolute">
    <parent link="finger1_knuckle_link"/>
    <child link="finger1_proximal_link"/>
    <origin xyz="0.0555 0 0.06" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-0.35" upper="2.0" effort="5" velocity="3"/>
  </joint>
  <link name="finger1_proximal_link">
    <inertial>
      <origin xyz="0.009 0 0.0325" rpy="0 0 0"/>
      <mass value="0.08"/>
      <inertia ixx="3.08e-05" ixy="0" ixz="0" iyy="2.99e-05" iyz="0" izz="4.37e-06"/>
    </inertial>
    <visual>
      <origin xyz="0.009 0 0.0325" rpy="0 0 0"/>
      <geometry><box size="0.016 0.02 0.065"/></geometry>
      <material name="metal"/>
    </visual>
    <collision>
      <origin xyz="0.009 0 0.0325" rpy="0 0 0"/>
      <geometry><box size="0.016 0.02 0.065"/></geometry>
    </collision>
  </link>
  <joint name="finger1_distal" type="revolute">
    <parent link="finger1_proximal_link"/>
    <child link="finger1_distal_link"/>
    <origin xyz="0 0 0.065" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-0.12" upper="0.7" effort="5" velocity="1"/>
    <mimic joint="finger1_flex" multiplier="0.3333333333" offset="0"/>
  </joint>
  <link name="finger1_distal_link">
    <inertial>
      <origin xyz="0.008 0 0.0225" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="1.01e-05" ixy="0" ixz="0" iyy="9.04e-06" iyz="0" izz="2.27e-06"/>
    </inertial>
    <visual>
      <origin xyz="0.008 0 0.0225" rpy="0 0 0"/>
      <geometry><box size="0.012 0.02 0.045"/></geometry>
      <material name="metal"/>
    </visual>
    <collision>
      <origin xyz="0.008 0 0.0225" rpy="0 0 0"/>
      <geometry><box size="0.012 0.02 0.045"/></geometry>
    </collision>
  </link>
  <joint name="finger1_tip" type="fixed">
    <parent link="finger1_distal_link"/>
    <child link="finger1_tip_link"/>
    <origin xyz="0.008 0 0.04" rpy="0 0 0"/>
  </joint>
  <link name="finger1_tip_link">
    <contact>
      <lateral_friction value="1.2"/>
    </contact>
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.01"/>
      <inertia ixx="2.6e-07" ixy="0" ixz="0" iyy="2.6e-07" iyz="0" izz="2.6e-07"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.008"/></geometry>
      <material name="rubber"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.008"/></geometry>
    </collision>
  </link>
  <joint name="finger2_spread" type="revolute">
    <parent link="palm"/>
    <child link="finger2_knuckle_link"/>
    <origin xyz="0 0 0" rpy="0 0 -2.0943951024"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.523599" upper="0.785398" effort="20" velocity="2"/>
  </joint>
  <link name="finger2_knuckle_link">
    <inertial>
      <origin xyz="0.0555 0 0.050" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="4.07e-06" ixy="0" ixz="0" iyy="3.33e-06" iyz="0" izz="4.07e-06"/>
    </inertial>
    <visual>
      <origin xyz="0.0555 0 0.050" rpy="0 0 0"/>
      <geometry><box size="0.02 0.024 0.02"/></geometry>
      <material name="metal"/>
    </visual>
  </link>
  <joint name="finger2_flex" type="revolute">
    <parent link="finger2_knuckle_link"/>
    <child link="finger2_proximal_link"/>
    <origin xyz="0.0555 0 0.06" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-0.35" upper="2.0" effort="5" velocity="3"/>
  </joint>
  <link name="finger2_proximal_link">
    <inertial>
      <origin xyz="0.009 0 0.0325" rpy="0 0 0"/>
      <mass value="0.08"/>
      <inertia ixx="3.08e-05" ixy="0" ixz="0" iyy="2.99e-05" iyz="0" izz="4.37e-06"/>
    </inertial>
    <visual>
      <origin xyz="0.009 0 0.0325" rpy="0 0 0"/>
      <geometry><box size="0.016 0.02 0.065"/></geometry>
      <material name="metal"/>
    </visual>
    <collision>
      <origin xyz="0.009 0 0.0325" rpy="0 0 0"/>
      <geometry><box size="0.016 0.02 0.065"/></geometry>
    </collision>
  </link>
  <joint name="finger2_distal" type="revolute">
    <parent link="finger2_proximal_link"/>
    <child link="finger2_distal_link"/>
    <origin xyz="0 0 0.065" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-0.12" upper="0.7" effort="5" velocity="1"/>
    <mimic joint="finger2_flex" multiplier="0.3333333333" offset="0"/>
  </joint>
  <link name="finger2_distal_link">
    <inertial>
      <origin xyz="0.008 0 0.0225" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="1.01e-05" ixy="0" ixz="0" iyy="9.04e-06" iyz="0" izz="2.27e-06"/>
    </inertial>
    <visual>
      <origin xyz="0.008 0 0.0225" rpy="0 0 0"/>
      <geometry><box size="0.012 0.02 0.045"/></geometry>
      <material name="metal"/>
    </visual>
    <collision>
      <origin xyz="0.008 0 0.0225" rpy="0 0 0"/>
      <geometry><box size="0.012 0.02 0.045"/></geometry>
    </collision>
  </link>
  <joint name="finger2_tip" type="fixed">
    <parent link="finger2_distal_link"/>
    <child link="finger2_tip_link"/>
    <origin xyz="0.008 0 0.04" rpy="0 0 0"/>
  </joint>
  <link name="finger2_tip_link">
    <contact>
      <lateral_friction value="1.2"/>
    </contact>
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.01"/>
      <inertia ixx="2.6e-07" ixy="0" ixz="0" iyy="2.6e-07" iyz="0" izz="2.6e-07"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.008"/></geometry>
      <material name="rubber"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.008"/></geometry>
    </collision>
  </link>
  <joint name="finger3_mount" type="fixed">
    <parent link="palm"/>
    <child link="finger3_knuckle_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="finger3_knuckle_link">
    <inertial>
      <origin xyz="0.0555 0 0.050" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="4.07e-06" ixy="0" ixz="0" iyy="3.33e-06" iyz="0" izz="4.07e-06"/>
    </inertial>
    <visual>
      <origin xyz="0.0555 0 0.050" rpy="0 0 0"/>
      <geometry><box size="0.02 0.024 0.02"/></geometry>
      <material name="metal"/>
    </visual>
  </link>
  <joint name="finger3_flex" type="revolute">
    <parent link="finger3_knuckle_link"/>
    <child link="finger3_proximal_link"/>
    <origin xyz="0.0555 0 0.06" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-0.35" upper="2.0" effort="5" velocity="3"/>
  </joint>
  <link name="finger3_proximal_link">
    <inertial>
      <origin xyz="0.009 0 0.0325" rpy="0 0 0"/>
      <mass value="0.08"/>
      <inertia ixx="3.08e-05" ixy="0" ixz="0" iyy="2.99e-05" iyz="0" izz="4.37e-06"/>
    </inertial>
    <visual>
      <origin xyz="0.009 0 0.0325" rpy="0 0 0"/>
      <geometry><box size="0.016 0.02 0.065"/></geometry>
      <material name="metal"/>
    </visual>
    <collision>
      <origin xyz="0.009 0 0.0325" rpy="0 0 0"/>
      <geometry><box size="0.016 0.02 0.065"/></geometry>
    </collision>
  </link>
  <joint name="finger3_distal" type="revolute">
    <parent link="finger3_proximal_link"/>
    <child link="finger3_distal_link"/>
    <origin xyz="0 0 0.065" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-0.12" upper="0.7" effort="5" velocity="1"/>
    <mimic joint="finger3_flex" multiplier="0.3333333333" offset="0"/>
  </joint>
  <link name="finger3_distal_link">
    <inertial>
      <origin xyz="0.008 0 0.0225" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="1.01e-05" ixy="0" ixz="0" iyy="9.04e-06" iyz="0" izz="2.27e-06"/>
    </inertial>
    <visual>
      <origin xyz="0.008 0 0.0225" rpy="0 0 0"/>
      <geometry><box size="0.012 0.02 0.045"/></geometry>
      <material name="metal"/>
    </visual>
    <collision>
      <origin xyz="0.008 0 0.0225" rpy="0 0 0"/>
      <geometry><box size="0.012 0.02 0.045"/></geometry>
    </collision>
  </link>
  <joint name="finger3_tip" type="fixed">
    <parent link="finger3_distal_link"/>
    <child link="finger3_tip_link"/>
    <origin xyz="0.008 0 0.04" rpy="0 0 0"/>
  </joint>
  <link name="finger3_tip_link">
    <contact>
      <lateral_friction value="1.2"/>
    </contact>
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.01"/>
      <inertia ixx="2.6e-07" ixy="0" ixz="0" iyy="2.6e-07" iyz="0" izz="2.6e-07"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.008"/></geometry>
      <material name="rubber"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.008"/></geometry>
    </collision>
  </link>
</robot>
