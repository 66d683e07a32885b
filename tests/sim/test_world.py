"""The TIAGo++ in a MuJoCo world: tucked arms, lidar, collisions, the CLI's robot view."""

import math

import mujoco
import numpy as np
import pytest
from click.testing import CliRunner

from rimbench.cli import main
from rimbench.sim.camera import camera_preset
from rimbench.sim.world import World


@pytest.fixture(scope="module")
def tiago():
    return World(camera_preset("tiago-d435").replace(width=32, height=24))


def test_tucked_arms_stay_inside_the_footprint_in_mujoco(tiago):
    model, data = tiago.model, tiago.data
    mujoco.mj_forward(model, data)
    arm_geoms = [g for g in range(model.ngeom)
                 if any(k in model.geom(g).name for k in ("/arm_", "/gripper_"))]
    assert len(arm_geoms) > 20
    for g in arm_geoms:
        assert np.hypot(*data.geom_xpos[g][:2]) < 0.27, model.geom(g).name
    # The whole collision shape, via the corners of its bounding box in the world.
    for g in arm_geoms:
        if model.geom_contype[g] == 0:
            continue
        rotation = data.geom_xmat[g].reshape(3, 3)
        half = np.abs(rotation) @ model.geom_aabb[g, 3:]
        centre = data.geom_xpos[g] + rotation @ model.geom_aabb[g, :3]
        corners = np.array([[sx, sy] for sx in (-1, 1) for sy in (-1, 1)]) * half[:2] + centre[:2]
        assert np.hypot(corners[:, 0], corners[:, 1]).max() < 0.29, model.geom(g).name


def test_tuck_holds_under_physics(tiago):
    world = World(camera_preset("tiago-d435").replace(width=32, height=24))
    before = {j: world.joint(j) for j in world.embodiment.keyframes["navigation"]}
    mujoco.mj_step(world.model, world.data, nstep=500)
    for joint, value in before.items():
        assert world.joint(joint) == pytest.approx(value, abs=math.radians(1.0)), joint


def test_lidar_reads_the_walls_of_the_room(tiago):
    ranges = tiago.lidar_ranges()
    angles = np.array(tiago.embodiment.lidar.angles())
    assert len(ranges) == 111
    # The laser sits 0.202 m ahead of the base centre; the 8 m room's walls are 4 m away.
    forward = ranges[np.argmin(np.abs(angles))]
    assert forward == pytest.approx(4.0 - 0.202, abs=0.01)
    side = ranges[np.argmin(np.abs(angles - math.pi / 2))]
    assert side == pytest.approx(4.0, abs=0.01)
    tiago.set_base_pose(0.0, 0.0, math.pi / 2)
    assert tiago.lidar_ranges()[np.argmin(np.abs(angles))] == pytest.approx(4.0 - 0.202, abs=0.01)
    tiago.set_base_pose(0.0, 0.0, 0.0)


def test_base_pose_and_wall_collision(tiago):
    tiago.set_base_pose(1.0, -0.5, 0.3)
    assert np.allclose(tiago.base_pose(), [1.0, -0.5, 0.3])
    assert not tiago.robot_in_collision()
    tiago.set_base_pose(4.0 - 0.2, 0.0, 0.0)   # base radius 0.27 pushed into the wall
    assert tiago.robot_in_collision()
    tiago.set_base_pose(0.0, 0.0, 0.0)


def test_robot_show_writes_the_view_sheet(tmp_path):
    out = tmp_path / "view.png"
    result = CliRunner().invoke(main, ["robot", "show", "tiago_dual", "--camera", "tiago-d435-tilt20",
                                       "--width", "80", "--height", "60", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "at 1.200 m, tilt -20.0 deg" in result.output
    import cv2
    image = cv2.imread(str(out))
    assert image.shape[0] == 360 and image.shape[1] > 3 * 360


@pytest.mark.parametrize("args, message", [
    (["robot", "show", "r2d2"], "unknown robot 'r2d2'"),
    (["robot", "show", "tiago_dual", "--camera", "kinect"], "unknown camera preset 'kinect'"),
    (["robot", "show", "tiago_dual", "--camera-height", "2.0"], "reachable range"),
])
def test_cli_bad_input_is_one_line(tmp_path, args, message):
    result = CliRunner().invoke(main, args + ["--out", str(tmp_path / "v.png")])
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and message in lines[0]
    assert not (tmp_path / "v.png").exists()
