<?xml version="1.0"?>
<!-- Habitat ObjectNav virtual agent: a 0.18 m radius, 0.88 m tall cylinder with a camera on
     top. Frames follow rimbench's conventions: base_footprint on the floor, x forward,
     y left, z up; camera_link looks along its +x with +z up; camera_tilt_joint has axis
     (0, -1, 0) so a positive angle looks up. Hand-written. -->
<robot name="habitat_agent">
  <material name="agent_blue">
    <color rgba="0.2 0.4 0.8 1" />
  </material>
  <material name="camera_black">
    <color rgba="0.08 0.08 0.08 1" />
  </material>

  <link name="base_footprint" />

  <!-- Solid cylinder, 30 kg: ixx = iyy = m (3 r^2 + h^2) / 12, izz = m r^2 / 2. -->
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.44" rpy="0 0 0" />
      <mass value="30" />
      <inertia ixx="2.179" ixy="0" ixz="0" iyy="2.179" iyz="0" izz="0.486" />
    </inertial>
    <visual>
      <origin xyz="0 0 0.44" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.18" length="0.88" />
      </geometry>
      <material name="agent_blue" />
    </visual>
    <collision>
      <origin xyz="0 0 0.44" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.18" length="0.88" />
      </geometry>
    </collision>
  </link>

  <joint name="base_footprint_joint" type="fixed">
    <parent link="base_footprint" />
    <child link="base_link" />
    <origin xyz="0 0 0" rpy="0 0 0" />
  </joint>

  <!-- Camera body: a small box just behind the optical centre (the link origin), 0.1 kg:
       ixx = m (b^2 + c^2) / 12 etc. for 0.02 x 0.06 x 0.02 m. Visual only. -->
  <link name="camera_link">
    <inertial>
      <origin xyz="-0.0105 0 0" rpy="0 0 0" />
      <mass value="0.1" />
      <inertia ixx="3.33333e-05" ixy="0" ixz="0" iyy="6.66667e-06" iyz="0" izz="3.33333e-05" />
    </inertial>
    <visual>
      <origin xyz="-0.0105 0 0" rpy="0 0 0" />
      <geometry>
        <box size="0.02 0.06 0.02" />
      </geometry>
      <material name="camera_black" />
    </visual>
  </link>

  <!-- A virtual sensor mast: Habitat moves the sensor freely, and the RIM paper's camera
       study raises it to 1.20 m on this same 0.88 m agent. At 0 the camera is at 0.88 m. -->
  <link name="camera_mast_link">
    <inertial>
      <mass value="0.05" />
      <inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5" />
    </inertial>
  </link>

  <joint name="camera_mast_joint" type="prismatic">
    <parent link="base_link" />
    <child link="camera_mast_link" />
    <origin xyz="0 0 0.88" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="-0.68" upper="0.62" effort="100" velocity="1" />
  </joint>

  <joint name="camera_tilt_joint" type="revolute">
    <parent link="camera_mast_link" />
    <child link="camera_link" />
    <origin xyz="0 0 0" rpy="0 0 0" />
    <axis xyz="0 -1 0" />
    <limit lower="-1.5708" upper="1.5708" effort="10" velocity="3" />
    <dynamics damping="0.1" friction="0.01" />
  </joint>
</robot>
