"""The physics-driven base (rimbench.sim.base, docs/velocity-base.md): discrete moves and
turns as velocity commands, contacts with walls and with what the lidar cannot see, the
continuous action, wheel odometry, and the displacement rule of the collision mask."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from rimbench.errors import RimbenchError
from rimbench.policies.inference import CollisionMask
from rimbench.resources import data_path
from rimbench.scenes.empty_room import empty_room
from rimbench.scenes.navigability import segment_is_navigable
from rimbench.sim.base import VelocityBaseConfig, WheelOdometry
from rimbench.sim.camera import camera_preset
from rimbench.sim.contact import WORLD_CONAFFINITY, WORLD_CONTYPE
from rimbench.sim.world import World
from rimbench.tasks.actions import Action
from rimbench.tasks.benchmark import get_benchmark
from rimbench.tasks.env import CONTINUOUS_ENV_ID, ObjectNavEnv
from rimbench.tasks.episodes import generate_episode_set

ROOM = 4.0          # m: walls at +-2 m
TABLE = (0.0, 1.2)  # a table top (0.55..0.60 m high) the 10 cm lidar plane passes under


def _room():
    scene = empty_room(size=ROOM)
    scene.worldbody.add("geom", name="table_top", type="box", pos=[*TABLE, 0.575],
                        size=[0.4, 0.3, 0.025], contype=WORLD_CONTYPE,
                        conaffinity=WORLD_CONAFFINITY)
    return scene


@pytest.fixture(scope="module", params=["habitat_agent", "tiago_dual"])
def room_base(request):
    preset = "habitat" if request.param == "habitat_agent" else "tiago-d435"
    world = World(camera_preset(preset).replace(width=16, height=12), scene=_room())
    return world, world.velocity_base(VelocityBaseConfig())


def test_forward_move_in_open_floor_covers_the_step_along_the_heading(room_base):
    world, base = room_base
    base.set_pose(-0.5, -0.5, 0.4)
    motion = base.move(0.25)
    x, y, yaw = base.pose()
    assert math.hypot(x + 0.5, y + 0.5) == pytest.approx(0.25, abs=1e-3)
    assert math.atan2(y + 0.5, x + 0.5) == pytest.approx(0.4, abs=1e-3)   # straight ahead
    assert yaw == pytest.approx(0.4, abs=1e-3)
    assert not (motion.stalled or motion.touched or motion.new_contact)
    # 0.25 m at 0.2 m/s is 1.25 s; accelerating and braking at 1 m/s^2 add 0.2 s
    assert 1.25 < motion.seconds < 1.65


def test_turn_reaches_the_turn_angle_on_the_spot(room_base):
    _, base = room_base
    base.set_pose(0.3, -0.4, 3.0)
    motion = base.turn(-math.radians(30))
    x, y, yaw = base.pose()
    assert math.degrees(math.atan2(math.sin(yaw - 3.0), math.cos(yaw - 3.0))) == pytest.approx(-30, abs=0.1)
    assert (x, y) == pytest.approx((0.3, -0.4), abs=1e-3)
    assert not motion.stalled and 2.62 < motion.seconds < 3.0    # 30 deg at 0.2 rad/s: 2.62 s


def test_move_into_a_wall_stops_short_and_is_a_blocked_contact(room_base):
    world, base = room_base
    gap = 0.08   # between the footprint and the east wall (inner face at x = 2)
    start = (ROOM / 2 - world.embodiment.radius - gap, 0.0, 0.0)
    base.set_pose(*start)
    motion = base.move(0.25)
    after = base.pose()
    assert after[0] - start[0] == pytest.approx(gap, abs=2e-3)   # stopped at the wall
    assert motion.stalled and motion.new_contact and not motion.unseen_contact
    assert CollisionMask.blocked_move(Action.MOVE_FORWARD, start, after)
    again = base.move(0.25)          # pressing on: the same wall, no new contact
    assert again.stalled and not again.new_contact and again.touched


def test_contact_with_what_the_lidar_cannot_see(room_base):
    world, base = room_base
    if world.embodiment.height < 0.6:
        pytest.skip("the robot passes under the table top")
    # towards the table's south edge (y = 0.9): the footprint reaches it after 0.1 m
    base.set_pose(TABLE[0], 0.9 - world.embodiment.radius - 0.1, math.pi / 2)
    motion = base.move(0.25)
    assert motion.touched and motion.unseen_contact and motion.stalled


def test_continuous_command_integrates_v_dt(room_base):
    _, base = room_base
    config = base.config
    base.set_pose(-1.0, -1.0, 0.0)
    base.drive(0.15, 0.1, periods=5)          # past the acceleration ramp
    before = base.pose()
    base.drive(0.15, 0.1, periods=1)
    after = base.pose()
    dt = config.control_period
    assert math.hypot(*(after[:2] - before[:2])) == pytest.approx(0.15 * dt, rel=0.02)
    assert after[2] - before[2] == pytest.approx(0.1 * dt, rel=0.02)


def test_odometry_drift_is_reproducible_by_seed_and_zero_when_off():
    path = [(0.0, 0.0, 0.0), (0.25, 0.0, 0.0), (0.25, 0.0, 0.5), (0.45, 0.11, 0.5),
            (0.45, 0.11, -0.2)]

    def run(config, seed):
        odo = WheelOdometry(config)
        odo.reset(path[0], seed)
        return np.array([odo.update(a, b) for a, b in zip(path, path[1:])])

    exact = VelocityBaseConfig(odometry="wheel", odometry_linear_drift=0.0,
                               odometry_angular_drift=0.0, odometry_heading_drift=0.0)
    assert run(exact, 1) == pytest.approx(np.array(path[1:]), abs=1e-12)
    drifting = VelocityBaseConfig(odometry="wheel", odometry_linear_drift=0.05)
    first, again, other = run(drifting, 1), run(drifting, 1), run(drifting, 2)
    assert np.array_equal(first, again)
    assert not np.allclose(first, other) and not np.allclose(first, np.array(path[1:]))


# ------------------------------------------------------------------------------ in a house

@pytest.fixture(scope="module")
def episodes(tmp_path_factory):
    episodes = generate_episode_set(get_benchmark("objectnav-habitat"), "val", seeds=[7],
                                    per_house=3, progress=False)
    return episodes.save(tmp_path_factory.mktemp("velocity") / "val.json.gz")


def _face_open_floor(env, clear=0.75):
    """Turn (teleport-free: by the env's own turns) until `clear` m ahead are navigable."""
    for _ in range(12):
        x, y, yaw = env.pose
        ahead = np.array([x, y]) + clear * np.array([math.cos(yaw), math.sin(yaw)])
        if segment_is_navigable(env.nav, np.array([x, y]), ahead):
            return
        env.step(Action.TURN_LEFT)
    pytest.skip("no open heading at this start")


def test_velocity_env_moves_turns_and_counts_blocked_contacts(episodes):
    env = ObjectNavEnv("objectnav-habitat", "val", episodes=episodes, base="velocity")
    obs, info = env.reset(options={"episode_index": 0})
    assert info["collisions"] == 0 and env.base is not None
    _face_open_floor(env)
    start = np.array(env.pose)
    _, _, _, _, info = env.step(Action.MOVE_FORWARD)
    assert info["moved_m"] == pytest.approx(0.25, abs=5e-3) and not info["blocked"]
    assert info["sim_seconds"] > 1.25 and not info["contact"]
    assert np.array(env.pose) == pytest.approx(env.base.pose())     # the rendered robot too
    assert env.world.base_pose() == pytest.approx(env.base.pose())
    _, _, _, _, info = env.step(Action.TURN_RIGHT)
    assert info["turned_deg"] == pytest.approx(-30, abs=0.3) and not info["blocked"]
    # drive ahead until something stops a move
    for _ in range(120):
        _, _, terminated, truncated, info = env.step(Action.MOVE_FORWARD)
        if info["blocked"] or terminated or truncated:
            break
    assert info["blocked"] and info["moved_m"] < 0.125 and info["contact"]
    assert info["collisions"] >= 1
    assert np.hypot(*(np.array(env.pose[:2]) - start[:2])) > 0.25
    env.close()


def test_episode_ends_on_a_contact_the_lidar_cannot_see(episodes):
    """With the scan plane above every wall (3 m), the first bump is an unseen obstacle."""
    env = ObjectNavEnv("objectnav-habitat", "val", episodes=episodes, base="velocity",
                       base_options={"end_on_unseen_contact": True, "lidar_height": 3.0})
    env.reset(options={"episode_index": 0})
    for _ in range(120):
        _, _, terminated, truncated, info = env.step(Action.MOVE_FORWARD)
        if terminated or truncated:
            break
    assert terminated and info["ended_by_unseen_contact"] and info["unseen_contact"]
    assert info["success"] == 0.0 and info["collisions"] == 1
    env.close()


def test_teleport_env_is_unchanged_by_default(episodes):
    """The default base teleports: moves are exactly forward_step or nothing, a refused move
    is the collision, and info reports the same displacement rule."""
    env = ObjectNavEnv("objectnav-habitat", "val", episodes=episodes)
    env.reset(options={"episode_index": 1})
    assert env.base_kind == "teleport" and env.base is None
    rng = np.random.default_rng(3)
    blocked = 0
    for action in rng.choice([1, 1, 1, 2, 3], size=40):
        x, y, yaw = env.pose
        _, _, _, _, info = env.step(int(action))
        moved = math.hypot(env.pose[0] - x, env.pose[1] - y)
        if action == Action.MOVE_FORWARD:
            assert moved == pytest.approx(0.0, abs=1e-12) or moved == pytest.approx(0.25, abs=1e-9)
            blocked += moved < 0.1
        else:
            assert moved == 0.0 and abs(info["turned_deg"]) == pytest.approx(30.0)
        assert info["blocked"] == (action == Action.MOVE_FORWARD and moved < 0.1)
        assert "sim_seconds" not in info
    assert info["collisions"] == blocked
    env.close()


def test_continuous_env_box_action_and_budget(episodes):
    env = gym.make(CONTINUOUS_ENV_ID, benchmark="objectnav-habitat", split="val",
                   episodes=episodes)
    inner = env.unwrapped
    space = env.action_space
    assert space.shape == (3,) and space.high[:2] == pytest.approx([0.2, 0.2])
    # the discrete budget's time: 500 moves of 0.25 m at 0.2 m/s, in 0.1 s control periods
    assert env.spec.max_episode_steps == inner.max_steps == 6250
    check_env(inner, skip_render_check=True)
    env.reset(options={"episode_index": 0})
    yaw0 = inner.pose[2]
    for _ in range(6):                          # turning on the spot never touches anything
        _, _, terminated, _, info = env.step(np.array([0.0, 0.2, 0.0]))
    assert info["moved_m"] < 1e-3 and info["turned_deg"] == pytest.approx(0.2 * 0.1 * 180 / math.pi, rel=0.05)
    turned = math.atan2(math.sin(inner.pose[2] - yaw0), math.cos(inner.pose[2] - yaw0))
    assert 0.9 < turned / (6 * 0.1 * 0.2) < 1.0       # v dt, less the acceleration ramp
    with pytest.raises(RimbenchError, match="3 finite numbers"):
        env.step(np.array([0.1, 0.0]))
    _, _, terminated, _, _ = env.step(np.array([0.0, 0.0, 1.0]))    # the stop flag
    assert terminated
    env.close()


def test_odometry_gps_drifts_reproducibly_and_is_ground_truth_without_drift(episodes):
    def gps_tracks(runs: int, **options):
        env = ObjectNavEnv("objectnav-habitat", "val", episodes=episodes, base="velocity",
                           base_options={"odometry": "wheel", **options})
        tracks = []
        for _ in range(runs):       # the same episode again: the same drift
            env.reset(options={"episode_index": 2})
            track, truth = [], []
            for action in (Action.TURN_LEFT, Action.MOVE_FORWARD, Action.TURN_LEFT):
                obs, *_ = env.step(action)
                track.append(np.r_[obs["gps"], obs["compass"]])
                c, s = math.cos(env._start_yaw), math.sin(env._start_yaw)
                dx, dy = np.array(env.pose[:2]) - env._start
                truth.append([c * dx + s * dy, -s * dx + c * dy,
                              math.remainder(env.pose[2] - env._start_yaw, math.tau)])
            tracks.append((np.array(track), np.array(truth)))
        env.close()
        return tracks

    off = dict(odometry_linear_drift=0.0, odometry_angular_drift=0.0, odometry_heading_drift=0.0)
    [(track, truth)] = gps_tracks(1, **off)
    assert track == pytest.approx(truth, abs=1e-4)
    (first, truth), (again, _) = gps_tracks(2, odometry_angular_drift=0.1)
    assert np.array_equal(first, again) and not np.allclose(first, truth, atol=1e-3)


def test_collision_mask_uses_the_displacement_rule():
    cm = CollisionMask(1, forward_step=0.25, turn_angle_deg=30.0)
    cm.last_action[0] = int(Action.MOVE_FORWARD)
    assert cm.record_pose(0, (0, 0, 0), (0.1, 0, 0))            # 0.1 of 0.25 m: blocked
    assert Action.MOVE_FORWARD in cm.blocked[0]
    cm.last_action[0] = int(Action.MOVE_FORWARD)
    assert not cm.record_pose(0, (0, 0, 0), (0.14, 0.05, 0))    # over half: a move
    assert not cm.blocked[0]
    cm.last_action[0] = int(Action.TURN_LEFT)
    wrapped = math.atan2(math.sin(3.1 + math.radians(10)), math.cos(3.1 + math.radians(10)))
    assert cm.record_pose(0, (0, 0, 3.1), (0, 0, wrapped))      # 10 of 30 deg, across +-pi
    assert not CollisionMask.blocked_move(Action.TURN_LEFT, (0, 0, 3.1), (0, 0, 3.1 + math.radians(20)))
    assert not CollisionMask.blocked_move(Action.LOOK_UP, (0, 0, 0), (0, 0, 0))


def test_benchmark_toml_base_fields(tmp_path):
    toml = data_path("tasks", "objectnav-habitat.toml").read_text()
    assert get_benchmark("objectnav-habitat").base == "teleport"
    good = tmp_path / "good.toml"
    good.write_text('base = "velocity"\n' + toml + '\n[velocity_base]\ncontrol_hz = 20\n'
                    'odometry = "wheel"\n')
    bench = get_benchmark(str(good))
    assert bench.base == "velocity" and bench.velocity_base.control_hz == 20.0
    assert bench.velocity_base.substeps == 5
    for extra, message in (('base = "wheels"\n', "base = 'wheels'"),
                           ('[velocity_base]\nspeed = 1\n', "unknown field"),
                           ('[velocity_base]\ncontrol_hz = 30\n', "whole number"),
                           ('[velocity_base]\nlinear_speed = -1\n', "linear_speed")):
        bad = tmp_path / "bad.toml"
        bad.write_text(extra + toml if extra.startswith("base") else toml + "\n" + extra)
        with pytest.raises(RimbenchError, match=message):
            get_benchmark(str(bad))
