<?xml version="1.0"?>
<!--
  Doosan A0509 + camera bracket + Insta360 ONE X2, written by hand for the DHPVS twin.

  Every number comes from Doosan's public description packages R1/R2 and controller files C1 (named
  in robots/a0509/README.md, with the source of every number) or from calib/insta360_one_x2.yaml; no
  upstream URDF, xacro or mesh was copied.

  Units: m, rad, kg, kg m^2, N m, rad/s.
  Names follow R2 (base_link, link_1..link_6, joint_1..joint_6); J1 height is R1's 0.1555 m, so the
  flange (link_6 origin, on the flange face, +z out of the tool) is 1.0555 m above base_link at q = 0.
  Joint-origin rpy values are written 1.571 as in the upstream URDF (not pi/2).
  Collision: Doosan's own capsule model (C1 BV/MF_A0509.xml) for link_2..link_5 (PyBullet capsule:
  along local z, `length` = distance between the two hemisphere centres), cylinders for base_link,
  link_1 and link_6, boxes for the bracket and the camera body.
  Visual: primitives sized from the collision-mesh AABBs (R1 meshes).
  Camera: lens_c1 / lens_c2 are massless frames whose poses in link_6 equal T_flange_lens of
  calib/insta360_one_x2.yaml (composed through camera_mount and camera_body; rpy at 16 digits).
-->
<robot name="a0509_one_x2">

  <material name="doosan_white"><color rgba="0.93 0.93 0.92 1"/></material>
  <material name="doosan_grey"><color rgba="0.55 0.57 0.60 1"/></material>
  <material name="doosan_blue"><color rgba="0.25 0.50 0.80 1"/></material>
  <material name="x2_black"><color rgba="0.08 0.08 0.09 1"/></material>
  <material name="bracket_alu"><color rgba="0.72 0.73 0.75 1"/></material>
  <material name="lens_glass"><color rgba="0.15 0.18 0.25 1"/></material>

  <link name="base_link">
    <visual>
      <origin xyz="0 0 0.04225" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.091 0.091 0.0845"/></geometry>
      <material name="doosan_white"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.0895" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.0905 0.0905 0.01"/></geometry>
      <material name="doosan_grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.003" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.092 0.092 0.006"/></geometry>
      <material name="doosan_grey"/>
    </visual>
    <!-- mesh 0_0 AABB: r 0.091, z 0..0.0945 -->
    <collision>
      <origin xyz="0 0 0.04725" rpy="0 0 0"/>
      <geometry><cylinder radius="0.091" length="0.0945"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-1e-06 -0.001096 0.058957" rpy="0 0 0"/>
      <mass value="2.198"/>
      <inertia ixx="0.010511" ixy="4.9786e-06" ixz="7.1839e-06" iyy="0.012033" iyz="-2.3529e-05" izz="0.012481"/>
    </inertial>
  </link>
  <joint name="joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="link_1"/>
    <origin xyz="0 0 0.1555" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="194" velocity="3.1416"/>
    <dynamics damping="0" friction="0"/>
  </joint>

  <link name="link_1">
    <visual>
      <origin xyz="0 0 -0.044" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.0587 0.0587 0.034"/></geometry>
      <material name="doosan_grey"/>
    </visual>
    <visual>
      <origin xyz="0 0.00165 0.03" rpy="0 0 0"/>
      <geometry><box size="0.1222 0.1247 0.08"/></geometry>
      <material name="doosan_white"/>
    </visual>
    <visual>
      <origin xyz="0 0.00165 0" rpy="-1.57079632679 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.0611 0.0611 0.1247"/></geometry>
      <material name="doosan_white"/>
    </visual>
    <visual>
      <origin xyz="0 0.07225 0" rpy="-1.57079632679 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.0587 0.0587 0.0165"/></geometry>
      <material name="doosan_blue"/>
    </visual>
    <visual>
      <origin xyz="0 -0.0087 0.0894" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.05 0.05 0.04"/></geometry>
      <material name="doosan_white"/>
    </visual>
    <!-- link1 AABB x +-0.0611, y -0.0607..0.0805, z -0.061..0.1094: enclosing cylinder about z, r = larger half-extent 0.0706 -->
    <collision>
      <origin xyz="0 0.0099 0.0242" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0706" length="0.1704"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-6.9e-05 0.024423 -0.007375" rpy="0 0 0"/>
      <mass value="3.715"/>
      <inertia ixx="0.01899" ixy="7.8574e-07" ixz="1.865e-05" iyy="0.013731" iyz="-0.00072828" izz="0.01686"/>
    </inertial>
  </link>
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0 0 0" rpy="0 -1.571 -1.571"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="194" velocity="3.1416"/>
    <dynamics damping="0" friction="0"/>
  </joint>

  <link name="link_2">
    <visual>
      <origin xyz="0.0017 0 0.1727" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.0611 0.0611 0.1564"/></geometry>
      <material name="doosan_white"/>
    </visual>
    <visual>
      <origin xyz="0.0017 0 0.0875" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.0615 0.0615 0.014"/></geometry>
      <material name="doosan_blue"/>
    </visual>
    <visual>
      <origin xyz="0.2045 0 0.1415" rpy="0 1.57079632679 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.0588 0.0588 0.281"/></geometry>
      <material name="doosan_white"/>
    </visual>
    <visual>
      <origin xyz="0.4074 0 0.1657" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.0611 0.0611 0.1704"/></geometry>
      <material name="doosan_white"/>
    </visual>
    <!-- Doosan capsule (C1 BV/MF_A0509.xml) shoulder housing: A (0.0195,0,0.025) B (0.0195,0,0.155) r 0.100 -->
    <collision name="shoulder_housing">
      <origin xyz="0.0195 0 0.09" rpy="0 0 0"/>
      <geometry><capsule radius="0.1" length="0.13"/></geometry>
    </collision>
    <!-- Doosan capsule upper-arm tube: A (0.0945,0,0.140) B (0.3645,0,0.140) r 0.060 -->
    <collision name="upper_arm_tube">
      <origin xyz="0.2295 0 0.14" rpy="-0 1.57079632679 0"/>
      <geometry><capsule radius="0.06" length="0.27"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.20449 0 0.13271" rpy="0 0 0"/>
      <mass value="6.837"/>
      <inertia ixx="0.019399" ixy="0.00010317" ixz="4.2985e-06" iyy="0.25627" iyz="5.1674e-06" izz="0.25442"/>
    </inertial>
  </link>
  <joint name="joint_3" type="revolute">
    <parent link="link_2"/>
    <child link="link_3"/>
    <origin xyz="0.409 0 0" rpy="0 0 1.571"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.7925" upper="2.7925" effort="163" velocity="3.1416"/>
    <dynamics damping="0" friction="0"/>
  </joint>

  <link name="link_3">
    <visual>
      <origin xyz="0 0 0.00705" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.0578 0.0578 0.1139"/></geometry>
      <material name="doosan_white"/>
    </visual>
    <visual>
      <origin xyz="0 0.0406 0.00705" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.0578 0.0578 0.1139"/></geometry>
      <material name="doosan_white"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.07225" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.0587 0.0587 0.0165"/></geometry>
      <material name="doosan_blue"/>
    </visual>
    <!-- Doosan capsule elbow: A (0,0.0095,0.015) B (0,0.0095,0.170) r 0.090 -->
    <collision name="elbow">
      <origin xyz="0 0.0095 0.0925" rpy="0 0 0"/>
      <geometry><capsule radius="0.09" length="0.155"/></geometry>
    </collision>
    <inertial>
      <origin xyz="7.1e-05 -0.005123 0.033009" rpy="0 0 0"/>
      <mass value="2.769"/>
      <inertia ixx="0.012526" ixy="-7.1869e-06" ixz="1.3345e-05" iyy="0.013868" iyz="-0.00047287" izz="0.0088186"/>
    </inertial>
  </link>
  <joint name="joint_4" type="revolute">
    <parent link="link_3"/>
    <child link="link_4"/>
    <origin xyz="0 -0.367 0" rpy="1.571 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="50" velocity="6.2832"/>
    <dynamics damping="0" friction="0"/>
  </joint>

  <link name="link_4">
    <visual>
      <origin xyz="0 0 -0.2788" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.0452 0.0452 0.06"/></geometry>
      <material name="doosan_white"/>
    </visual>
    <visual>
      <origin xyz="0 0.061 -0.1519" rpy="-2.10652732396 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.0452 0.0452 0.246159379265"/></geometry>
      <material name="doosan_white"/>
    </visual>
    <visual>
      <origin xyz="0 0.134 0" rpy="-1.57079632679 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.0504 0.0504 0.14"/></geometry>
      <material name="doosan_white"/>
    </visual>
    <visual>
      <origin xyz="0 0.2115 0" rpy="-1.57079632679 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.0506 0.0506 0.015"/></geometry>
      <material name="doosan_blue"/>
    </visual>
    <!-- Doosan capsule forearm (diagonal): A (0,0,-0.2815) B (0,0.170,0.0085) r 0.060 -->
    <collision name="forearm">
      <origin xyz="0 0.085 -0.1365" rpy="-0.530215772777 0 0"/>
      <geometry><capsule radius="0.06" length="0.336154726279"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-8.6e-05 0.086348 -0.086031" rpy="0 0 0"/>
      <mass value="2.679"/>
      <inertia ixx="0.056068" ixy="2.2109e-05" ixz="1.4522e-05" iyy="0.047122" iyz="-0.014997" izz="0.013329"/>
    </inertial>
  </link>
  <joint name="joint_5" type="revolute">
    <parent link="link_4"/>
    <child link="link_5"/>
    <origin xyz="0 0 0" rpy="-1.571 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="50" velocity="6.2832"/>
    <dynamics damping="0" friction="0"/>
  </joint>

  <link name="link_5">
    <visual>
      <origin xyz="0 0 0.0004" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.0504 0.0504 0.1012"/></geometry>
      <material name="doosan_white"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.0575" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.0451 0.0451 0.013"/></geometry>
      <material name="doosan_blue"/>
    </visual>
    <visual>
      <origin xyz="0 -0.029 0" rpy="-1.57079632679 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.045 0.045 0.058"/></geometry>
      <material name="doosan_white"/>
    </visual>
    <visual>
      <origin xyz="0 0.0475 0.0004" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.0504 0.0504 0.1012"/></geometry>
      <material name="doosan_white"/>
    </visual>
    <!-- Doosan capsule wrist (also covers link6): A (0,0.0465,0) B (0,-0.0785,0) r 0.055 -->
    <collision name="wrist">
      <origin xyz="0 -0.016 0" rpy="1.57079632679 0 0"/>
      <geometry><capsule radius="0.055" length="0.125"/></geometry>
    </collision>
    <inertial>
      <origin xyz="9.1e-05 -0.006457 0.015434" rpy="0 0 0"/>
      <mass value="2.051"/>
      <inertia ixx="0.0090788" ixy="-5.3997e-06" ixz="8.3955e-06" iyy="0.0084721" iyz="-0.0001816" izz="0.010453"/>
    </inertial>
  </link>
  <joint name="joint_6" type="revolute">
    <parent link="link_5"/>
    <child link="link_6"/>
    <origin xyz="0 -0.124 0" rpy="1.571 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="50" velocity="6.2832"/>
    <dynamics damping="0" friction="0"/>
  </joint>

  <link name="link_6">
    <visual>
      <origin xyz="0 0 -0.038" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.0434 0.0434 0.056"/></geometry>
      <material name="doosan_white"/>
    </visual>
    <visual>
      <origin xyz="0 0 -0.005" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.0436 0.0436 0.01"/></geometry>
      <material name="doosan_grey"/>
    </visual>
    <!-- mesh 6_0: r 0.0434, z -0.066..0 -->
    <collision>
      <origin xyz="0 0 -0.033" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0434" length="0.066"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-2.2e-05 -7e-06 -0.051746" rpy="0 0 0"/>
      <mass value="0.773"/>
      <inertia ixx="0.0087483" ixy="7.9428e-06" ixz="1.7034e-06" iyy="0.0078566" iyz="9.6857e-06" izz="0.0044452"/>
    </inertial>
  </link>

  <!-- ============ Camera rig: bracket + Insta360 ONE X2 (fixed to the flange) ============ -->
  <joint name="camera_mount_joint" type="fixed">
    <parent link="link_6"/>
    <child link="camera_mount"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="camera_mount">
    <visual>
      <origin xyz="0.0145 0 0.005" rpy="0 0 0"/>
      <geometry><box size="0.109 0.05 0.01"/></geometry>
      <material name="bracket_alu"/>
    </visual>
    <visual>
      <origin xyz="0.0589 -0.00522 0.045" rpy="0 0 0"/>
      <geometry><box size="0.0198 0.013 0.07"/></geometry>
      <material name="bracket_alu"/>
    </visual>
    <!-- flange plate, z 0..0.010 -->
    <collision name="flange_plate">
      <origin xyz="0.0145 0 0.005" rpy="0 0 0"/>
      <geometry><box size="0.109 0.05 0.01"/></geometry>
    </collision>
    <!-- post holding the camera's bottom face -->
    <collision name="post">
      <origin xyz="0.0589 -0.00522 0.045" rpy="0 0 0"/>
      <geometry><box size="0.0198 0.013 0.07"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.0255317328112 -0.00129697399266 0.0149384980281" rpy="0 0 0"/>
      <mass value="0.46"/>
      <inertia ixx="0.000262955346069" ixy="1.99077763731e-05" ixz="-0.000152550010522" iyy="0.000702326330145" iyz="1.79349336695e-05" izz="0.000591315943866"/>
    </inertial>
  </link>

  <joint name="camera_body_joint" type="fixed">
    <parent link="camera_mount"/>
    <child link="camera_body"/>
    <origin xyz="0.16007 -0.00522 0.06513" rpy="0.0436 0.00086 -0.0197"/>
  </joint>
  <link name="camera_body">
    <visual>
      <origin xyz="-0.0345 0 0" rpy="0 0 0"/>
      <geometry><box size="0.113 0.013 0.046"/></geometry>
      <material name="x2_black"/>
    </visual>
    <!-- ONE X2 body 0.113 x 0.046, thinned to 13 mm along the optical axes (behind both lens planes) -->
    <collision>
      <origin xyz="-0.0345 0 0" rpy="0 0 0"/>
      <geometry><box size="0.113 0.013 0.046"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.0345 0 0" rpy="0 0 0"/>
      <mass value="0.149"/>
      <inertia ixx="2.83720833333e-05" ixy="0" ixz="0" iyy="0.000184822083333" iyz="0" izz="0.000160646833333"/>
    </inertial>
  </link>

  <joint name="lens_c1_joint" type="fixed">
    <parent link="camera_body"/>
    <child link="lens_c1"/>
    <origin xyz="0.002212183568666565 -0.009535451170717281 0.001154029022297567" rpy="1.672136272862727 -1.55257706122378 -0.0997835167598411"/>
  </joint>
  <link name="lens_c1">
    <visual>
      <origin xyz="0 0 -0.00251772996226" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.009 0.009 0.00303545992452"/></geometry>
      <material name="lens_glass"/>
    </visual>
    <visual>
      <origin xyz="0 0 -0.00328545992452" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.0115 0.0115 0.0015"/></geometry>
      <material name="doosan_grey"/>
    </visual>
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>

  <joint name="lens_c2_joint" type="fixed">
    <parent link="camera_body"/>
    <child link="lens_c2"/>
    <origin xyz="-0.002215212491738561 0.009528261204779301 -0.001148715872876974" rpy="1.683377447193792 1.554560779557804 -3.030557236163582"/>
  </joint>
  <link name="lens_c2">
    <visual>
      <origin xyz="0 0 -0.00251413489531" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.009 0.009 0.00302826979062"/></geometry>
      <material name="lens_glass"/>
    </visual>
    <visual>
      <origin xyz="0 0 -0.00327826979062" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/cylinder12.obj" scale="0.0115 0.0115 0.0015"/></geometry>
      <material name="doosan_grey"/>
    </visual>
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>

</robot>
