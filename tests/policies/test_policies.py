"""Policies: the registry, random/oracle, and FBE's mapping, frontiers, goal and stop logic."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rimbench.errors import RimbenchError
from rimbench.policies import (FBEPolicy, Policy, PolicyContext, make_policy, policy_names,
                               policy_needs, register_policy)
from rimbench.policies.fbe import frontier_clusters, frontier_mask
from rimbench.scenes.categories import MP3D_CATEGORIES
from rimbench.sim.camera import CameraSpec
from rimbench.tasks.actions import NUM_ACTIONS, Action

HABITAT_CAM = CameraSpec(name="t", robot="habitat_agent", width=160, height=120, hfov_deg=79.0,
                         height_m=0.88, tilt_deg=0.0)
TILTED_CAM = CameraSpec(name="t2", robot="tiago_dual", width=160, height=120, hfov_deg=55.0,
                        vfov_deg=42.0, height_m=1.2, tilt_deg=-20.0)


def context(camera=HABITAT_CAM, num_envs=1, seed=0, **kw):
    return PolicyContext(camera=camera, categories=MP3D_CATEGORIES, num_envs=num_envs, seed=seed,
                         **kw)


class MyPolicy(Policy):
    name = "mine"

    def __init__(self, context, action: int = 1):
        self.context, self.action = context, action

    def reset(self, index, objectgoal):
        pass

    def act(self, observations):
        return np.full(len(observations["gps"]), self.action, np.int64)


class NotAPolicy:
    pass


def obs_batch(b=1, h=120, w=160, depth=2.0, goal=0):
    return {"rgb": np.zeros((b, h, w, 3), np.uint8),
            "depth": np.full((b, h, w, 1), depth, np.float32),
            "gps": np.zeros((b, 2), np.float32), "compass": np.zeros((b, 1), np.float32),
            "objectgoal": np.full((b, 1), goal, np.int64),
            "semantic": np.full((b, h, w, 1), -1, np.int32)}


# -- registry -------------------------------------------------------------------------------------
def test_builtin_names_and_needs():
    assert {"random", "oracle", "fbe"} <= set(policy_names())
    assert policy_needs("oracle") == {"expert"} and policy_needs("fbe") == {"semantic"}
    assert policy_needs("random") == frozenset()


def test_module_class_path_loads_user_policy():
    policy = make_policy("tests.policies.test_policies:MyPolicy", context(), action=2)
    assert isinstance(policy, MyPolicy)
    assert policy.act(obs_batch(3)).tolist() == [2, 2, 2]


@pytest.mark.parametrize("name, message", [
    ("nope", "unknown policy 'nope'; expected one of"),
    ("no_such_module_xyz:Thing", "cannot import policy module 'no_such_module_xyz'"),
    ("tests.policies.test_policies:Missing", "has no 'Missing'"),
    ("tests.policies.test_policies:NotAPolicy", "is not a Policy"),
    ("tests.policies.test_policies:", "bad policy path"),
])
def test_bad_names_are_one_line_errors(name, message):
    with pytest.raises(RimbenchError) as err:
        make_policy(name, context())
    assert message in str(err.value) and "\n" not in str(err.value)


def test_bad_kwargs_and_registration():
    with pytest.raises(RimbenchError, match="bad arguments"):
        make_policy("random", context(), bogus=1)
    with pytest.raises(RimbenchError, match="already registered"):
        register_policy("random", MyPolicy)
    with pytest.raises(RimbenchError, match="not a Policy"):
        register_policy("thing", NotAPolicy)
    register_policy("lazy-mine", "tests.policies.test_policies:MyPolicy")
    assert isinstance(make_policy("lazy-mine", context()), MyPolicy)


# -- random and oracle ----------------------------------------------------------------------------
def run_random(seed, steps=300, batch=2):
    policy = make_policy("random", context(seed=seed, num_envs=batch))
    for i in range(batch):
        policy.reset(i, 0)
    return np.stack([policy.act(obs_batch(batch)) for _ in range(steps)])


def test_random_is_deterministic_and_valid():
    a, b, c = run_random(3), run_random(3), run_random(4)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert a.dtype == np.int64 and a.min() >= 0 and a.max() < NUM_ACTIONS
    counts = np.bincount(a.ravel(), minlength=NUM_ACTIONS) / a.size
    assert 0.002 < counts[Action.STOP] < 0.06
    assert all(counts[x] > 0.25 for x in (Action.MOVE_FORWARD, Action.TURN_LEFT, Action.TURN_RIGHT))


def test_random_without_its_own_stop_never_stops():
    policy = make_policy("random", context(seed=3, num_envs=2), own_stop=False)
    actions = np.stack([policy.act(obs_batch(2)) for _ in range(500)])
    assert not (actions == Action.STOP).any()
    assert all((actions == a).mean() > 0.28 for a in (Action.MOVE_FORWARD, Action.TURN_LEFT,
                                                       Action.TURN_RIGHT))


def test_oracle_passes_expert_action_through():
    policy = make_policy("oracle", context(num_envs=3))
    obs = obs_batch(3)
    obs["expert_action"] = np.array([[1], [0], [3]], np.int64)
    out = policy.act(obs)
    assert out.dtype == np.int64 and out.tolist() == [1, 0, 3]
    del obs["expert_action"]
    with pytest.raises(RimbenchError, match="expert=True"):
        policy.act(obs)


# -- FBE --------------------------------------------------------------------------------------------
def synthetic_depth(camera, wall: float):
    """Planar depth of a flat floor and a wall `wall` m ahead (normal along the view axis)."""
    fx, fy, cx, cy = camera.intrinsics
    v = (np.arange(camera.height) + 0.5 - cy) / fy
    u = np.zeros(camera.width)
    b = v[:, None] + u[None, :]
    t = math.radians(camera.tilt_deg)
    c, s = math.cos(t), math.sin(t)
    with np.errstate(divide="ignore"):
        floor = np.where(b * c - s > 1e-6, camera.height_m / (b * c - s), np.inf)
        to_wall = np.where(c + b * s > 1e-6, wall / (c + b * s), np.inf)
    depth = np.minimum(floor, to_wall)
    near, far = camera.depth_range
    return np.clip(depth, near, far).astype(np.float32)


@pytest.mark.parametrize("camera", [HABITAT_CAM, TILTED_CAM])
def test_fbe_maps_wall_and_free_floor(camera):
    policy = FBEPolicy(context(camera))
    policy.reset(0, 0)
    slot = policy.slots[0]
    depth = synthetic_depth(camera, 2.0)
    policy.integrate(slot, depth, None, np.zeros(2), 0.0)
    i, j = np.nonzero(slot.obstacle)
    x, y = policy.to_world(i, j)
    assert len(x) > 20
    assert np.all(np.abs(x - 2.0) < 0.1), (x.min(), x.max())   # the wall, and nothing else
    assert np.abs(y).max() > 0.5                                 # spread across the view
    free = slot.explored & ~slot.obstacle
    for d in (0.3, 1.0, 1.8):
        ci, cj = policy.to_cell(d, 0.0)
        assert free[ci, cj], d
    ci, cj = policy.to_cell(2.5, 0.0)
    assert not slot.explored[ci, cj]                             # behind the wall: unknown
    ci, cj = policy.to_cell(-1.0, 0.0)
    assert not slot.explored[ci, cj]                             # behind the camera: unknown


def test_fbe_map_follows_pose():
    policy = FBEPolicy(context())
    policy.reset(0, 0)
    slot = policy.slots[0]
    policy.integrate(slot, synthetic_depth(HABITAT_CAM, 2.0), None, np.array([1.0, -0.5]),
                     math.pi / 2)   # facing +y (left of the start)
    x, y = policy.to_world(*np.nonzero(slot.obstacle))
    assert np.all(np.abs(y - 1.5) < 0.1) and np.all(np.abs(x - 1.0) < 1.8)


def test_frontier_detection_on_hand_made_map():
    explored = np.zeros((40, 40), bool)
    obstacle = np.zeros((40, 40), bool)
    explored[10:30, 10:30] = True
    obstacle[10:30, 10] = True            # a wall along the left edge
    explored[20, 35] = True               # a lone explored cell far away
    frontier = frontier_mask(explored, obstacle)
    assert frontier[10, 11:30].all() and frontier[29, 11:30].all() and frontier[11:29, 29].all()
    assert not frontier[:, 10].any()                             # wall cells are not free
    assert not frontier[15:25, 15:25].any()                      # interior
    labels, clusters = frontier_clusters(frontier, min_cells=5)
    assert len(clusters) == 1                                    # the U-shaped edge; lone cell dropped
    cells, centroid = clusters[0]
    assert len(cells) == 19 + 19 + 18


def goal_scene(distance):
    """Wall `distance` ahead with a 20x20 block of goal pixels (category 5) in the middle."""
    obs = obs_batch(goal=5)
    obs["depth"][0, ..., 0] = synthetic_depth(HABITAT_CAM, distance)
    obs["semantic"][0, 50:70, 70:90, 0] = 5
    return obs


def test_fbe_projects_goal_and_stops_within_reach():
    policy = make_policy("fbe", context())
    policy.reset(0, 5)
    obs = goal_scene(3.0)
    assert policy.act(obs)[0] != Action.STOP
    slot = policy.slots[0]
    x, y = policy.to_world(*np.nonzero(slot.goal_cells))
    assert len(x) and np.all(np.abs(x - 3.0) < 0.1) and np.all(np.abs(y) < 0.4)
    # Walk up to it: at 2.4 m from the start the goal is 0.6 m away and in view.
    near = goal_scene(0.6)
    near["gps"][0] = (2.4, 0.0)
    assert policy.act(near)[0] == Action.STOP
    # A goal of another category is not a goal.
    policy.reset(0, 6)
    assert policy.act(goal_scene(0.6))[0] != Action.STOP


def test_fbe_plans_towards_frontier_and_marks_collisions():
    policy = make_policy("fbe", context(), initial_spin=False)
    policy.reset(0, 0)
    obs = obs_batch()
    obs["depth"][0, ..., 0] = synthetic_depth(HABITAT_CAM, 4.0)
    action = policy.act(obs)[0]
    slot = policy.slots[0]
    assert action in (Action.MOVE_FORWARD, Action.TURN_LEFT, Action.TURN_RIGHT)
    assert slot.mode == "explore" and slot.target is not None and slot.last_path
    slot.prev_action = int(Action.MOVE_FORWARD)   # as if it had moved and been blocked
    before = slot.obstacle.sum()
    policy.act(obs)                               # gps unchanged after move_forward
    assert slot.collisions == 1 and slot.obstacle.sum() > before
    x, y = policy.to_world(*np.nonzero(slot.obstacle))
    assert np.any((x > 0.15) & (x < 0.35) & (np.abs(y) < 0.15))


def test_fbe_options_are_its_config():
    from rimbench.policies.fbe import FBEConfig

    by_keyword = make_policy("fbe", context(), initial_spin=False, lookahead=0.7)
    by_config = FBEPolicy(context(), FBEConfig(initial_spin=False, lookahead=0.7))
    assert by_keyword.config == by_config.config == FBEConfig(initial_spin=False, lookahead=0.7)
    assert FBEPolicy(context(), FBEConfig(lookahead=0.7), lookahead=0.9).config.lookahead == 0.9
    with pytest.raises(RimbenchError, match="unknown option"):
        make_policy("fbe", context(), look_ahead=0.7)


def test_fbe_stops_when_nothing_is_left():
    policy = make_policy("fbe", context(), initial_spin=False)
    policy.reset(0, 0)
    slot = policy.slots[0]
    slot.explored[...] = True                 # all known, no frontier anywhere
    assert policy.act(obs_batch(depth=0.5))[0] == Action.STOP


# -- integration: one episode in a real house ----------------------------------------------------
@pytest.fixture(scope="module")
def habitat_episodes():
    from rimbench.tasks.benchmark import get_benchmark
    from rimbench.tasks.episodes import generate_episode_set

    return generate_episode_set(get_benchmark("objectnav-habitat"), "val", seeds=[7],
                                per_house=2, progress=False)


def test_fbe_runs_an_episode_in_a_house(habitat_episodes):
    from rimbench.tasks.env import ObjectNavEnv

    env = ObjectNavEnv("objectnav-habitat", "val", episodes=habitat_episodes, semantic=True)
    ctx = PolicyContext.from_benchmark("objectnav-habitat")
    policy = make_policy("fbe", ctx)
    obs, info = env.reset(options={"episode_index": 0})
    policy.reset(0, int(obs["objectgoal"][0]))
    for step in range(200):
        action = policy.act({k: v[None] for k, v in obs.items()})
        assert action.shape == (1,) and 0 <= action[0] < NUM_ACTIONS
        obs, _, terminated, truncated, info = env.step(int(action[0]))
        if terminated or truncated:
            break
    slot = policy.slots[0]
    assert slot.obstacle.sum() > 100 and slot.explored.sum() > 2000
    assert len(policy.step_seconds) == step + 1     # timed per step (benchmarks/planner_speed.py)
    env.close()
