"""Third-party robots: placed with their lowest collision geometry on the floor, their camera
at their own mount height by default, and their URDF mistakes reported at the line.

The core behaviour is tested on hand-made files; pybullet's published robots (r2d2, husky)
are checked as well when pybullet_data is at hand (pip install pybullet, or a folder named
by PYBULLET_DATA, e.g. unzipped from `pip download pybullet --no-deps`)."""

import importlib.util
import os
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh

from rimbench.errors import RimbenchError
from rimbench.robots import mjcf_builder
from rimbench.robots.embodiment import get_embodiment
from rimbench.robots.mjcf_builder import build_mjcf
from rimbench.robots.urdf import load_urdf
from rimbench.sim.camera import CameraSpec, camera_preset
from rimbench.sim.contact import ROBOT_CONTYPE
from rimbench.sim.world import World
from tests.robots.urdf_fixtures import DROID_EYE_HEIGHT, DROID_LOWEST, write_droid


def _pybullet_data() -> Path | None:
    if os.environ.get("PYBULLET_DATA"):
        return Path(os.environ["PYBULLET_DATA"])
    spec = importlib.util.find_spec("pybullet_data")
    return Path(spec.origin).parent if spec else None


PYBULLET_DATA = _pybullet_data()
needs_pybullet_data = pytest.mark.skipif(
    PYBULLET_DATA is None or not (PYBULLET_DATA / "r2d2.urdf").is_file(),
    reason="pybullet_data not available (pip install pybullet, or set PYBULLET_DATA)")


def _floor_clearance(world: World) -> float:
    """Signed distance from the floor to the nearest robot collision geom (MuJoCo's own)."""
    model, data = world.model, world.data
    mujoco.mj_forward(model, data)
    floor = model.geom("empty_room/floor").id
    robot = np.flatnonzero(model.geom_contype == ROBOT_CONTYPE)
    return min(mujoco.mj_geomDistance(model, data, int(g), floor, 1.0, None) for g in robot)


def _settle(world: World, seconds: float = 1.0) -> float:
    """How far the base moves vertically in `seconds` of physics."""
    start = world.joint("base_z")
    mujoco.mj_step(world.model, world.data, nstep=int(seconds / world.model.opt.timestep))
    return world.joint("base_z") - start


def _world(toml: Path, **camera) -> World:
    embodiment = get_embodiment(toml)
    spec = CameraSpec(name="test", robot=embodiment.name, width=16, height=12, **camera)
    return World(spec, embodiment=embodiment)


# -- placement ---------------------------------------------------------------------------

def test_droid_stands_on_its_wheels_and_stays_put(tmp_path):
    world = _world(write_droid(tmp_path))
    root = world.model.body("robot/body")
    assert root.pos[2] == pytest.approx(-DROID_LOWEST, abs=1e-6)
    assert abs(_floor_clearance(world)) < 0.01
    assert abs(_settle(world)) < 0.02


def _one_geom_urdf(tmp_path, geometry: str, origin: str) -> Path:
    path = tmp_path / "one.urdf"
    path.write_text(f"""<robot name="one"><link name="base">
      <inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
      <collision><origin {origin}/><geometry>{geometry}</geometry></collision></link></robot>""")
    return path


ROTATION = (0.3, 0.5, -0.2)   # URDF rpy: fixed-axis x, y, z


@pytest.mark.parametrize("geometry, shape", [
    ('<box size="0.2 0.4 0.6"/>', trimesh.creation.box((0.2, 0.4, 0.6))),
    ('<cylinder radius="0.1" length="0.5"/>',
     trimesh.creation.cylinder(radius=0.1, height=0.5, sections=720)),
    ('<sphere radius="0.15"/>', trimesh.creation.icosphere(subdivisions=5, radius=0.15)),
    ('<mesh filename="part.stl"/>', trimesh.creation.annulus(0.05, 0.2, 0.1)),
])
@pytest.mark.parametrize("z", [-0.5, 0.3])   # below the root frame, or floating above the floor
def test_lowest_point_of_each_shape_rests_on_the_floor(tmp_path, geometry, shape, z):
    shape.export(tmp_path / "part.stl")
    origin = f'xyz="0.1 0 {z}" rpy="{" ".join(map(str, ROTATION))}"'
    root = build_mjcf(load_urdf(_one_geom_urdf(tmp_path, geometry, origin)))
    transform = trimesh.transformations.euler_matrix(*ROTATION, axes="sxyz")
    transform[:3, 3] = (0.1, 0, z)
    lowest = shape.copy().apply_transform(transform).bounds[0][2]
    assert root.find("body", "base").pos[2] == pytest.approx(-lowest, abs=1e-3)


def test_robot_already_on_the_floor_keeps_its_mjcf(tmp_path):
    path = _one_geom_urdf(tmp_path, '<sphere radius="0.1"/>', 'xyz="0 0 0.1"')
    assert build_mjcf(load_urdf(path)).find("body", "base").pos.tolist() == [0, 0, 0]


def test_robot_mujoco_cannot_compile_is_one_line(tmp_path):
    trimesh.Trimesh(vertices=[[0, 0, 0], [1, 0, 0], [0, 1, 0]], faces=[[0, 1, 2]]).export(
        tmp_path / "part.stl")
    path = _one_geom_urdf(tmp_path, '<mesh filename="part.stl"/>', 'xyz="0 0 0"')
    with pytest.raises(RimbenchError, match=r"one\.urdf: MuJoCo could not compile the robot: "
                                            r".*4 vertices") as info:
        build_mjcf(load_urdf(path))
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("name", ["tiago_dual", "habitat_agent"])
def test_shipped_robots_are_not_moved(name, monkeypatch):
    """The compiled MJCF with placement is the MJCF without it, byte for byte."""
    embodiment = get_embodiment(name)
    placed = embodiment.build_mjcf()
    assert abs(mjcf_builder.lowest_collision_z(placed, embodiment.load_urdf())) < 1e-6
    monkeypatch.setattr(mjcf_builder, "lowest_collision_z", lambda root, description: 0.0)
    unplaced = embodiment.build_mjcf()
    assert placed.to_xml_string() == unplaced.to_xml_string()
    assert placed.get_assets() == unplaced.get_assets()


@pytest.mark.parametrize("name, preset, camera_z", [
    ("tiago_dual", "tiago-d435-tilt20", 1.2), ("habitat_agent", "habitat", 0.88)])
def test_shipped_cameras_are_where_they_were(name, preset, camera_z):
    embodiment = get_embodiment(name)
    spec = camera_preset(preset)
    assert embodiment.carry_camera(spec) is spec
    world = World(spec, embodiment=embodiment)
    assert world.model.body(f"robot/{embodiment.load_urdf().root_link}").pos.tolist() == [0, 0, 0]
    assert world.camera_pose()[0][2] == pytest.approx(camera_z, abs=1e-9)


# -- camera height -----------------------------------------------------------------------

def test_robot_without_height_joint_carries_the_habitat_preset_at_its_mount(tmp_path):
    embodiment = get_embodiment(write_droid(tmp_path))
    spec = embodiment.carry_camera(camera_preset("habitat").replace(width=16, height=12))
    assert spec.height_m is None and spec.robot == "droid"
    assert spec.hfov_deg == camera_preset("habitat").hfov_deg
    world = World(spec, embodiment=embodiment)
    assert world.camera_pose()[0][2] == pytest.approx(DROID_EYE_HEIGHT, abs=1e-6)


def test_robot_show_renders_a_robot_without_height_joint(tmp_path):
    from click.testing import CliRunner

    from rimbench.cli import main

    out = tmp_path / "view.png"
    result = CliRunner().invoke(main, ["robot", "show", str(write_droid(tmp_path)), "--width", "32",
                                       "--height", "24", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.stat().st_size > 1000


def test_unreachable_explicit_height_is_one_line(tmp_path):
    message = (r"camera height 1\.5 m is not reachable: droid has no height joint and its "
               r"camera sits at 0\.720 m")
    with pytest.raises(RimbenchError, match=message) as info:
        _world(write_droid(tmp_path), height_m=1.5)
    assert "\n" not in str(info.value)


# -- URDF errors -------------------------------------------------------------------------

GOOD = """<?xml version="1.0"?>
<robot name="bot">
  <link name="base">
    <inertial><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>
    <collision><origin xyz="0 0 0.1" rpy="0 0 0"/><geometry><box size="0.2 0.2 0.2"/></geometry></collision>
  </link>
  <link name="arm"/>
  <joint name="arm_joint" type="revolute">
    <parent link="base"/><child link="arm"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="10" velocity="1"/>
  </joint>
</robot>
"""
HINT = r"run xacro first \(xacro bot\.urdf\.xacro > bot\.urdf\)"


@pytest.mark.parametrize("old, new, message", [
    ('rpy="0 0 0"', 'rpy="$(optenv BOT_RPY 0 0 0)"',
     r"bot\.urdf:5: <origin rpy='\$\(optenv BOT_RPY 0 0 0\)'>: unexpanded xacro expression: "
     + HINT),
    ('upper="1"', 'upper="${pi/2}"', r"bot\.urdf:10: <limit upper='\$\{pi/2\}'>: unexpanded xacro"),
    ('<robot name="bot">', '<robot name="bot" xmlns:xacro="http://www.ros.org/wiki/xacro">\n'
     '  <xacro:include filename="arm.xacro"/>',
     r"bot\.urdf:3: <xacro:include> is xacro, not URDF: " + HINT),
    ('<link name="arm"/>', '<xacro:arm/>',
     r"bot\.urdf:7: malformed URDF: Namespace prefix xacro on arm is not defined.*; " + HINT),
    ('rpy="0 0 0"', 'rpy="0 zero 0"', r"bot\.urdf:5: <origin> rpy='0 zero 0': expected 3 numbers"),
    ('xyz="0 0 1"', 'xyz="0 1"', r"bot\.urdf:9: <axis> xyz='0 1': expected 3 numbers"),
    ('<mass value="1"/>', '<mass value="heavy"/>',
     r"bot\.urdf:4: <mass> value='heavy': expected 1 number"),
    ('effort="10"', 'effort=""', r"bot\.urdf:10: <limit> effort='': expected 1 number"),
    ('<box size="0.2 0.2 0.2"/>', '<box/>', r"bot\.urdf:5: <box> has no size="),
    ('<box size="0.2 0.2 0.2"/>', '<capsule radius="0.1" length="0.2"/>',
     r"bot\.urdf:5: <geometry> holds <capsule>; expected one of box, cylinder, sphere, mesh"),
])
def test_bad_value_names_file_line_element_and_attribute(tmp_path, old, new, message):
    assert old in GOOD
    path = tmp_path / "bot.urdf"
    path.write_text(GOOD.replace(old, new, 1))
    with pytest.raises(RimbenchError, match=message) as info:
        load_urdf(path)
    assert str(info.value).startswith(str(path)) and "\n" not in str(info.value)


def test_xacro_in_a_comment_and_extra_numbers_pass(tmp_path):
    # Published URDFs keep xacro remarks in comments and write rpy="r p y 0"; yourdfpy reads both.
    path = tmp_path / "bot.urdf"
    path.write_text(GOOD.replace('rpy="0 0 0"', 'rpy="0 0 0 0"')
                    .replace("<link name=\"arm\"/>", "<!-- $(arg prefix) --><link name=\"arm\"/>"))
    assert load_urdf(path).root_link == "base"


# -- pybullet's robots -------------------------------------------------------------------

@needs_pybullet_data
def test_r2d2_rests_on_the_floor_and_stays_there(tmp_path):
    toml = tmp_path / "embodiment.toml"
    toml.write_text(f'name = "r2d2"\nurdf = "{PYBULLET_DATA / "r2d2.urdf"}"\nradius = 0.35\n'
                    f'height = 1.0\ncamera_mount = "box"\n')
    embodiment = get_embodiment(toml)
    world = World(embodiment.carry_camera(camera_preset("habitat").replace(width=16, height=12)),
                  embodiment=embodiment)
    # Its wheels hang 0.47 m below base_link's origin.
    assert world.model.body("robot/base_link").pos[2] == pytest.approx(0.47, abs=1e-3)
    assert abs(_floor_clearance(world)) < 0.01
    assert world.camera_pose()[0][2] == pytest.approx(0.47 + 0.3 + 0.1214, abs=1e-3)
    assert abs(_settle(world)) < 0.02


@needs_pybullet_data
def test_husky_xacro_leftover_is_reported_at_its_line():
    message = (r"husky\.urdf:97: <origin rpy='\$\(optenv HUSKY_IMU_RPY .*: unexpanded xacro "
               r"expression: run xacro first \(xacro husky\.urdf\.xacro > husky\.urdf\)")
    with pytest.raises(RimbenchError, match=message):
        load_urdf(PYBULLET_DATA / "husky" / "husky.urdf")
