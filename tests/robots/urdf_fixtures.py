"""A second robot description, written in another style than the shipped TIAGo++ URDF.

A small differential-drive rover: ROS-style rotated joint frames (wheels spin about their
own z after an rpy turn), robot-level named materials, mesh geometry in STL, OBJ and DAE
found through package:// and relative paths, a prismatic sensor mast and a fixed camera.
"""

from pathlib import Path

import trimesh

ROVER_URDF = """<?xml version="1.0"?>
<robot name="rover">
  <material name="orange"><color rgba="0.95 0.5 0.1 1"/></material>
  <material name="black"><color rgba="0.05 0.05 0.05 1"/></material>
  <link name="base_footprint"/>
  <joint name="base_joint" type="fixed">
    <parent link="base_footprint"/><child link="chassis"/>
    <origin xyz="0 0 0.08" rpy="0 0 0"/>
  </joint>
  <link name="chassis">
    <inertial><origin xyz="0 0 0.05" rpy="0 0 0.3"/><mass value="8.0"/>
      <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.15" iyz="0" izz="0.2"/></inertial>
    <visual><geometry><mesh filename="package://rover_description/meshes/chassis.obj"/></geometry>
      <material name="orange"/></visual>
    <collision><origin xyz="0 0 0.05"/><geometry><box size="0.4 0.3 0.1"/></geometry></collision>
  </link>
  {wheels}
  <link name="caster_roll"><inertial><mass value="0.05"/>
    <inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial></link>
  <joint name="caster_roll_joint" type="continuous">
    <parent link="chassis"/><child link="caster_roll"/><origin xyz="-0.15 0 -0.04"/><axis xyz="1 0 0"/>
  </joint>
  <link name="caster">
    <inertial><mass value="0.2"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
    <collision><geometry><sphere radius="0.04"/></geometry></collision>
    <visual><geometry><sphere radius="0.04"/></geometry><material name="black"/></visual>
  </link>
  <!-- A passive ball caster: two unactuated continuous joints (no effort limit). -->
  <joint name="caster_pitch_joint" type="continuous">
    <parent link="caster_roll"/><child link="caster"/><axis xyz="0 1 0"/>
  </joint>
  <link name="mast">
    <inertial><origin xyz="0 0 0.15"/><mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.001"/></inertial>
    <visual><geometry><mesh filename="meshes/mast.dae" scale="1 1 1.5"/></geometry></visual>
    <collision><origin xyz="0 0 0.15"/><geometry><cylinder radius="0.02" length="0.3"/></geometry></collision>
  </link>
  <joint name="mast_joint" type="prismatic">
    <parent link="chassis"/><child link="mast"/><origin xyz="0.1 0 0.1"/>
    <axis xyz="0 0 1"/><limit lower="0" upper="0.2" effort="50" velocity="0.1"/>
  </joint>
  <link name="camera_link"/>
  <joint name="camera_joint" type="fixed">
    <parent link="mast"/><child link="camera_link"/><origin xyz="0.03 0 0.45"/>
  </joint>
</robot>
"""

WHEEL = """
  <link name="{side}_wheel">
    <inertial><mass value="0.5"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="2e-3"/></inertial>
    <visual><geometry><mesh filename="package://rover_description/meshes/wheel.stl"/></geometry>
      <material name="black"/></visual>
    <collision><geometry><cylinder radius="0.08" length="0.04"/></geometry></collision>
  </link>
  <joint name="{side}_wheel_joint" type="continuous">
    <parent link="chassis"/><child link="{side}_wheel"/>
    <origin xyz="0.05 {y} 0" rpy="-1.5707963 0 0"/><axis xyz="0 0 1"/>
    <limit effort="20" velocity="20"/><dynamics damping="0.01"/>
  </joint>
"""

WHEEL_RADIUS = 0.08


def write_rover(root: Path, urdf_text: str | None = None) -> Path:
    """Lay out a ROS-style package tree under root; return the URDF path."""
    package = root / "rover_description"
    (package / "meshes").mkdir(parents=True, exist_ok=True)
    (package / "urdf").mkdir(exist_ok=True)
    (package / "package.xml").write_text("<package><name>rover_description</name></package>")
    chassis = trimesh.creation.box((0.4, 0.3, 0.1))
    chassis.apply_translation((0, 0, 0.05))
    chassis.export(package / "meshes" / "chassis.obj")
    wheel = trimesh.creation.cylinder(radius=WHEEL_RADIUS, height=0.04, sections=24)
    wheel.export(package / "meshes" / "wheel.stl")
    mast = trimesh.creation.cylinder(radius=0.02, height=0.2, sections=12)
    mast.apply_translation((0, 0, 0.1))
    # The DAE lives beside the URDF and is referenced by a relative path.
    (package / "urdf" / "meshes").mkdir(exist_ok=True)
    mast.export(package / "urdf" / "meshes" / "mast.dae")
    if urdf_text is None:
        wheels = "".join(WHEEL.format(side=s, y=y) for s, y in (("left", 0.18), ("right", -0.18)))
        urdf_text = ROVER_URDF.replace("{wheels}", wheels)
    path = package / "urdf" / "rover.urdf"
    path.write_text(urdf_text)
    return path


def rover_embodiment(root: Path) -> Path:
    urdf = write_rover(root)
    toml = urdf.parent / "embodiment.toml"
    toml.write_text('name = "rover"\nurdf = "rover.urdf"\nradius = 0.25\nheight = 0.7\n'
                    'camera_mount = "camera_link"\nheight_joint = "mast_joint"\n')
    return toml


# A droid in pybullet's r2d2 style: the root frame is the body's centre, legs hang 0.42 m
# below it to feet (STL meshes) on wheels, there is no height joint and the camera is on a
# head that swivels.
DROID_URDF = """<?xml version="1.0"?>
<robot name="droid">
  <link name="body">
    <inertial><mass value="10"/><inertia ixx="0.3" ixy="0" ixz="0" iyy="0.3" iyz="0" izz="0.2"/></inertial>
    <visual><geometry><cylinder radius="0.15" length="0.5"/></geometry></visual>
    <collision><geometry><cylinder radius="0.15" length="0.5"/></geometry></collision>
  </link>
  {legs}
  <link name="head">
    <inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <collision><geometry><sphere radius="0.13"/></geometry></collision>
  </link>
  <joint name="head_swivel" type="continuous">
    <parent link="body"/><child link="head"/><origin xyz="0 0 0.25"/><axis xyz="0 0 1"/>
  </joint>
  <link name="eye"/>
  <joint name="eye_joint" type="fixed">
    <parent link="head"/><child link="eye"/><origin xyz="0.1 0 0.05"/>
  </joint>
</robot>
"""

DROID_LEG = """
  <link name="{side}_leg">
    <inertial><origin xyz="0 0 -0.25"/><mass value="2"/>
      <inertia ixx="0.04" ixy="0" ixz="0" iyy="0.04" iyz="0" izz="0.01"/></inertial>
    <collision><origin xyz="0 0 -0.25" rpy="0 1.5707963 0"/><geometry><box size="0.5 0.1 0.08"/></geometry></collision>
  </link>
  <joint name="{side}_hip" type="fixed">
    <parent link="body"/><child link="{side}_leg"/><origin xyz="{x} 0 0.2"/>
  </joint>
  <link name="{side}_foot">
    <inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <collision><geometry><mesh filename="foot.stl"/></geometry></collision>
  </link>
  <joint name="{side}_ankle" type="fixed">
    <parent link="{side}_leg"/><child link="{side}_foot"/><origin xyz="0 0 -0.55"/>
  </joint>
  {wheels}
"""

DROID_WHEEL = """
  <link name="{side}_{end}_wheel">
    <inertial><mass value="0.2"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
    <collision><geometry><cylinder radius="0.03" length="0.05"/></geometry></collision>
  </link>
  <joint name="{side}_{end}_wheel_joint" type="continuous">
    <parent link="{side}_foot"/><child link="{side}_{end}_wheel"/>
    <origin xyz="0 {y} -0.04" rpy="0 1.5707963 0"/><axis xyz="0 0 1"/>
  </joint>
"""

# Wheel axles 0.2 + 0.55 + 0.04 m below the body's centre, wheel radius 0.03 m.
DROID_LOWEST = -0.42
DROID_EYE_HEIGHT = 0.25 + 0.05 - DROID_LOWEST


def write_droid(root: Path) -> Path:
    """The droid's URDF, its foot mesh and an embodiment.toml without a height joint."""
    root.mkdir(parents=True, exist_ok=True)
    trimesh.creation.box((0.1, 0.3, 0.06)).export(root / "foot.stl")
    legs = ""
    for side, x in (("left", 0.18), ("right", -0.18)):
        wheels = "".join(DROID_WHEEL.format(side=side, end=end, y=y)
                         for end, y in (("front", 0.1), ("back", -0.1)))
        legs += DROID_LEG.format(side=side, x=x, wheels=wheels)
    (root / "droid.urdf").write_text(DROID_URDF.replace("{legs}", legs))
    toml = root / "embodiment.toml"
    toml.write_text('name = "droid"\nurdf = "droid.urdf"\nradius = 0.3\nheight = 1.0\n'
                    'camera_mount = "eye"\n')
    return toml
