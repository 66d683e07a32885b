"""The URDF loader and MuJoCo builder are generic: a second robot in another style loads,
compiles and moves under its own actuators; bad files fail with one line naming the spot."""


import mujoco
import numpy as np
import pytest

from rimbench.errors import RimbenchError
from rimbench.robots.embodiment import get_embodiment
from rimbench.robots.mjcf_builder import build_mjcf
from rimbench.robots.urdf import load_urdf
from rimbench.sim.camera import CameraSpec
from rimbench.sim.world import World
from tests.robots.urdf_fixtures import ROVER_URDF, rover_embodiment, write_rover


def test_rover_loads_with_meshes_from_package_and_relative_paths(tmp_path):
    description = load_urdf(write_rover(tmp_path))
    assert description.root_link == "base_footprint"
    assert {j.type for j in description.joints.values()} == {"fixed", "continuous", "prismatic"}
    resolved = {p.suffix for p in description.mesh_files.values()}
    assert resolved == {".obj", ".stl", ".dae"}
    assert all(p.is_file() for p in description.mesh_files.values())
    # Robot-level named material is followed.
    chassis_visual = description.links["chassis"].visuals[0]
    assert np.allclose(description.material_rgba(chassis_visual.material), [0.95, 0.5, 0.1, 1])


def test_rover_compiles_with_mesh_geoms_and_actuators(tmp_path):
    root = build_mjcf(load_urdf(write_rover(tmp_path)))
    model = mujoco.MjModel.from_xml_string(root.to_xml_string(), root.get_assets())
    assert model.nmesh == 3
    names = {model.actuator(i).name for i in range(model.nu)}
    assert names == {"left_wheel_joint", "right_wheel_joint", "mast_joint"}
    # Wheels are velocity-driven, the mast position-driven.
    assert model.actuator("left_wheel_joint").biastype == mujoco.mjtBias.mjBIAS_AFFINE
    assert model.actuator("left_wheel_joint").gainprm[0] > 0
    assert model.actuator("mast_joint").biasprm[1] < 0
    # The DAE mesh was scaled by 1.5 along z: 0.2 m tall becomes 0.3 m.
    mast = model.geom("mast_visual0")
    mesh_id = mast.dataid[0]
    start = model.mesh_vertadr[mesh_id]
    vertices = model.mesh_vert[start:start + model.mesh_vertnum[mesh_id]]
    assert np.ptp(vertices[:, 2]) == pytest.approx(0.3, abs=1e-3)


def test_rover_drives_forward_on_its_wheels_and_raises_its_mast(tmp_path):
    world = World(CameraSpec(name="rover-cam", robot="rover", width=32, height=24),
                  embodiment=get_embodiment(rover_embodiment(tmp_path)))
    model, data = world.model, world.data
    wheel_speed = 4.0  # rad/s
    data.ctrl[model.actuator("robot/left_wheel_joint").id] = wheel_speed
    data.ctrl[model.actuator("robot/right_wheel_joint").id] = wheel_speed
    data.ctrl[model.actuator("robot/mast_joint").id] = 0.15
    start = world.base_pose()
    mujoco.mj_step(model, data, nstep=int(2.0 / model.opt.timestep))
    moved = world.base_pose() - start
    # Rolling without slip would cover 4 rad/s * 0.08 m * 2 s = 0.64 m; allow for spin-up/slip.
    assert 0.3 < moved[0] < 0.7
    assert abs(moved[1]) < 0.05 and abs(moved[2]) < 0.1
    assert world.joint("mast_joint") == pytest.approx(0.15, abs=0.01)
    # Left wheel back, right forward: turns left in place (2 * 0.32 m/s / 0.36 m track = 1.8 rad/s).
    data.ctrl[model.actuator("robot/left_wheel_joint").id] = -wheel_speed
    before = world.base_pose()
    mujoco.mj_step(model, data, nstep=int(1.0 / model.opt.timestep))
    turned = world.base_pose() - before
    assert 1.0 < turned[2] < 1.9 and np.hypot(*turned[:2]) < 0.1


def test_camera_height_through_the_mast(tmp_path):
    spec = CameraSpec(name="rover-cam", robot="rover", width=32, height=24, height_m=0.8)
    world = World(spec, embodiment=get_embodiment(rover_embodiment(tmp_path)))
    assert world.camera_pose()[0][2] == pytest.approx(0.8, abs=0.005)
    with pytest.raises(RimbenchError, match=r"reachable range 0\.630\.\.0\.830 m at tilt 0 deg \(mast_joint 0\.\.0\.2 m\)"):
        World(spec.replace(height_m=1.2), embodiment=get_embodiment(rover_embodiment(tmp_path)))


def _broken(tmp_path, old, new):
    text = ROVER_URDF.replace("{wheels}", "")
    assert old in text
    return write_rover(tmp_path, text.replace(old, new, 1))


@pytest.mark.parametrize("old, new, message", [
    ("<robot name=\"rover\">", "<robot name=\"rover\"><link>", r"rover\.urdf:\d+: malformed URDF"),
    ('type="prismatic"', 'type="ball"', r"rover\.urdf:\d+: joint 'mast_joint': unknown joint type 'ball'"),
    ('type="prismatic"', 'type="floating"', r"joint 'mast_joint': joint type 'floating' is not supported"),
    ("meshes/mast.dae", "meshes/missing.dae",
     r"rover\.urdf:\d+: link 'mast' <visual> mesh 'meshes/missing\.dae' not found"),
    ('<child link="camera_link"/>', '<child link="chassis"/>',
     r"joint 'camera_joint': kinematic loop: link 'chassis' already has parent joint 'base_joint'"),
    ('<parent link="mast"/>', '<parent link="nowhere"/>', r"parent link 'nowhere' is not defined"),
    ('<limit lower="0" upper="0.2"', '<limit', r"prismatic joint 'mast_joint' needs <limit lower"),
])
def test_bad_urdf_gives_one_line_naming_file_and_element(tmp_path, old, new, message):
    path = _broken(tmp_path, old, new)
    with pytest.raises(RimbenchError, match=message) as info:
        load_urdf(path)
    assert "\n" not in str(info.value)


def test_cycle_without_root_is_a_kinematic_loop(tmp_path):
    text = """<robot name="loop"><link name="a"/><link name="b"/>
      <joint name="ab" type="fixed"><parent link="a"/><child link="b"/></joint>
      <joint name="ba" type="fixed"><parent link="b"/><child link="a"/></joint></robot>"""
    path = tmp_path / "loop.urdf"
    path.write_text(text)
    with pytest.raises(RimbenchError, match=r"loop\.urdf: kinematic loop"):
        load_urdf(path)


def test_missing_file(tmp_path):
    with pytest.raises(RimbenchError, match=r"nothere\.urdf: URDF file not found"):
        load_urdf(tmp_path / "nothere.urdf")
