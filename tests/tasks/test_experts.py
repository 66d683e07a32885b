"""Demo experts: the shortest-path and the exploring demonstrator, their room prior, the runner."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rimbench.errors import RimbenchError
from rimbench.policies import PolicyContext
from rimbench.scenes.categories import MP3D_CATEGORIES
from rimbench.sim.camera import CameraSpec
from rimbench.tasks.actions import Action
from rimbench.training.experts import (ExploreExpert, RoomPriorFBE, ShortestExpert,
                                       expert_names, goal_in_view, goal_room_weights,
                                       make_expert, room_index_map,
                                       room_masks, run_expert_episode)

EPISODES = range(6)        # the first house of the committed objectnav-habitat val split

CAM = CameraSpec(name="t", robot="habitat_agent", width=160, height=120, hfov_deg=79.0,
                 height_m=0.88, tilt_deg=0.0)


# -- registry and helpers ------------------------------------------------------------------------
def test_make_expert_and_unknown_name():
    assert expert_names() == ["explore", "shortest"]
    assert isinstance(make_expert("shortest"), ShortestExpert)
    explore = make_expert("explore", seed=3, budget_fraction=0.5)
    assert isinstance(explore, ExploreExpert) and explore.seed == 3
    assert explore.budget_fraction == 0.5
    with pytest.raises(RimbenchError) as err:
        make_expert("human")
    message = str(err.value)
    assert "\n" not in message and "unknown expert 'human'" in message
    assert "explore, shortest" in message


def test_goal_room_weights_follow_the_placement_priors():
    assert goal_room_weights("toilet", ["bathroom", "kitchen", "living_room"]) == [2.0, 0.0, 0.0]
    assert goal_room_weights("chair", ["dining_room", "bathroom"]) == [2.0, 0.0]
    # unknown room types or categories are neutral
    assert goal_room_weights("toilet", ["garage"]) == [1.0]
    assert goal_room_weights("spaceship", ["bathroom"]) == [1.0]


# -- the room prior on frontiers (a fake layout) ---------------------------------------------------
def corridor_map(policy):
    """A 1 m wide explored corridor from x = -3 to x = 2 (walls along y = +-0.55): two
    frontiers, the near one at x = 2 and the far one at x = -3."""
    policy.reset(0, MP3D_CATEGORIES.index("toilet"))
    slot = policy.slots[0]
    i0, j0 = policy.to_cell(-3.0, -0.55)
    i1, j1 = policy.to_cell(2.0, 0.55)
    slot.explored[i0:i1 + 1, j0:j1 + 1] = True
    slot.obstacle[i0:i1 + 1, j0] = True
    slot.obstacle[i0:i1 + 1, j1] = True
    policy._grow(slot, [i0, i1], [j0, j1])
    return slot


# kitchen east of x = 0.5 (the near frontier), bathroom west of it (the far one)
ROOMS = {"kitchen": [(0.5, -2.0), (5.0, -2.0), (5.0, 2.0), (0.5, 2.0)],
         "bathroom": [(-5.0, -2.0), (0.5, -2.0), (0.5, 2.0), (-5.0, 2.0)]}


def frontier_target_x(policy, slot):
    mode, target, _ = policy._plan(slot, np.zeros(2))
    assert mode == "explore"
    return target[0]


def test_room_masks_rasterise_rooms_in_the_start_frame():
    policy = RoomPriorFBE(PolicyContext(camera=CAM, categories=MP3D_CATEGORIES))
    # the start at world (10, 5) facing +y: start-frame (x', y') is world (10 - y', 5 + x')
    world = [[(10.0 - y, 5.0 + x) for x, y in poly] for poly in ROOMS.values()]
    index = room_index_map(policy, room_masks(policy, world, (10.0, 5.0), np.pi / 2))
    at = lambda x, y: index[tuple(int(v) for v in policy.to_cell(x, y))]   # noqa: E731
    assert at(2.0, 0.0) == 0 and at(-2.0, 0.0) == 1          # kitchen, bathroom
    assert at(4.9, 1.9) == 0 and at(5.2, 0.0) == -1 and at(-4.9, -1.9) == 1


def test_room_prior_changes_the_frontier_choice():
    ctx = PolicyContext(camera=CAM, categories=MP3D_CATEGORIES)
    plain = RoomPriorFBE(ctx, initial_spin=False)         # no rooms: plain FBE
    slot = corridor_map(plain)
    assert frontier_target_x(plain, slot) > 1.5           # the nearest frontier
    assert plain.frontier_score(slot, (0, 0), 3.5) == 3.5   # the default hook: path length
    prior = RoomPriorFBE(ctx, initial_spin=False, room_penalty=4.0)
    masks = room_masks(prior, ROOMS.values(), (0.0, 0.0), 0.0)
    prior.set_rooms(masks, goal_room_weights("toilet", list(ROOMS)))
    slot = corridor_map(prior)
    near, far = prior.to_cell(2.0, 0.0), prior.to_cell(-3.0, 0.0)
    assert prior.room_weight_at(slot, near) == 0.0 and prior.room_weight_at(slot, far) == 2.0
    assert frontier_target_x(prior, slot) < -2.5          # toilet: the bathroom's frontier
    prior.set_rooms(masks, goal_room_weights("counter", list(ROOMS)))
    slot = corridor_map(prior)
    assert frontier_target_x(prior, slot) > 1.5           # counter: the kitchen's
    # what counts is the room beyond the frontier: the bathroom wall moved to x = 2.2 puts
    # the near frontier's unknown side in the bathroom
    rooms = {"kitchen": [(2.2, -2.0), (5.0, -2.0), (5.0, 2.0), (2.2, 2.0)],
             "bathroom": [(-5.0, -2.0), (2.2, -2.0), (2.2, 2.0), (-5.0, 2.0)]}
    prior.set_rooms(room_masks(prior, rooms.values(), (0.0, 0.0), 0.0),
                    goal_room_weights("toilet", list(rooms)))
    slot = corridor_map(prior)
    assert prior.room_weight_at(slot, near) == 2.0
    assert frontier_target_x(prior, slot) > 1.5


# -- episodes in a house -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def env():
    from rimbench.tasks.env import ObjectNavEnv

    env = ObjectNavEnv("objectnav-habitat", split="val", semantic=True, expert=True)
    yield env
    env.close()


@pytest.fixture(scope="module")
def demos(env):
    out = {"shortest": [], "explore": []}
    for name in out:
        expert = make_expert(name, seed=0)
        for index in EPISODES:
            first = {}

            def on_step(obs, obs_info, action, info, first=first):
                if not first:
                    first.update(obs=obs, action=action, info=info)

            demo = run_expert_episode(env, expert, index, on_step=on_step)
            demo["goal_visible_at_start"] = goal_in_view(first["obs"])
            demo["first_action"] = first["action"]
            out[name].append(demo)
    return out


def test_run_expert_episode_records_per_step_lists(demos):
    for name, runs in demos.items():
        for demo in runs:
            n = demo["steps"]
            assert n == len(demo["actions"]) == len(demo["positions"]) == len(demo["yaws"])
            assert n == len(demo["collided"]) == len(demo["modes"]) == len(demo["act_seconds"])
            assert demo["first_action"] == demo["actions"][0]
            assert demo["actions"][-1] == Action.STOP
            assert demo["info"]["success"] == demo["success"]
            assert demo["expert"] == name


def test_both_experts_succeed_without_collisions(demos):
    for name, runs in demos.items():
        assert [d["success"] for d in runs] == [1.0] * len(runs), name
        assert not any(any(d["collided"]) for d in runs), name
    for demo in demos["shortest"]:
        assert set(demo["modes"]) == {"follow"}


def test_explore_looks_around_first_and_takes_longer_paths(demos):
    hidden = [k for k, d in enumerate(demos["explore"]) if not d["goal_visible_at_start"]]
    assert len(hidden) >= 3
    explore = sum(demos["explore"][k]["path_length"] for k in hidden)
    shortest = sum(demos["shortest"][k]["path_length"] for k in hidden)
    assert explore > 1.2 * shortest, (explore, shortest)
    assert np.mean([demos["explore"][k]["steps"] for k in hidden]) > np.mean(
        [demos["shortest"][k]["steps"] for k in hidden])
    for k in hidden:
        demo = demos["explore"][k]
        spin = min(12, demo["switch_step"])   # a full turn, unless the goal shows up during it
        assert demo["actions"][:spin] == [Action.TURN_LEFT] * spin
        assert demo["modes"][:spin] == ["look"] * spin
        assert demo["switch_reason"] in ("goal_seen", "fbe_stop", "budget")
        assert set(demo["modes"][demo["switch_step"]:]) == {"follow"}
    # look-arounds happen in rooms other than the start one too
    assert any(demo["modes"].count("look") > 12 for demo in demos["explore"])


def test_explore_is_deterministic_and_its_budget_hands_over(env, demos):
    k = next(k for k, d in enumerate(demos["explore"]) if not d["goal_visible_at_start"])
    again = run_expert_episode(env, make_expert("explore", seed=0), EPISODES[k])
    assert again["actions"] == demos["explore"][k]["actions"]
    # with no step budget it is the follower from the first step
    hurried = run_expert_episode(env, make_expert("explore", budget_fraction=0.0), EPISODES[k])
    assert hurried["switch_reason"] == "budget" and hurried["switch_step"] == 0
    assert hurried["actions"] == demos["shortest"][k]["actions"]


def test_explore_needs_the_semantic_observation(env):
    expert = make_expert("explore")
    obs, _ = env.reset(options={"episode_index": 0})
    obs = {k: v for k, v in obs.items() if k != "semantic"}
    with pytest.raises(RimbenchError, match="semantic=True"):
        expert.reset(env, obs)


def test_perturbed_explore_recovers_and_keeps_its_own_labels(env, demos):
    k = next(k for k, d in enumerate(demos["explore"]) if not d["goal_visible_at_start"])
    runs = [run_expert_episode(env, make_expert("explore", seed=0), EPISODES[k], perturb=0.3,
                               rng=np.random.default_rng(5)) for _ in range(2)]
    demo = runs[0]
    assert runs[1]["actions"] == demo["actions"]                  # seeded: reproducible
    assert demo["success"] == 1.0 and demo["actions"][-1] == Action.STOP
    actions, labels = np.array(demo["actions"]), np.array(demo["labels"])
    changed = np.flatnonzero(actions != labels)
    assert 0.1 < len(changed) / len(actions) < 0.4
    modes = np.array(demo["modes"])
    # never during a look-around, never instead of (or as) stop
    assert (modes[changed] != "look").all()
    assert (labels[changed] != Action.STOP).all() and (actions[changed] != Action.STOP).all()
    # the perturbations moved it off the unperturbed path
    assert demo["positions"] != demos["explore"][k]["positions"][: len(demo["positions"])]
    with pytest.raises(ValueError, match="rng"):
        run_expert_episode(env, make_expert("explore"), EPISODES[k], perturb=0.2)


def test_face_goal_turns_to_the_goal_before_the_stop():
    """On the TIAGo++ (head camera 1.2 m up, 20 deg down, 55 deg wide) the follower often
    reaches a view point with the goal out of the image; with face_goal the expert first turns
    to it: the same path, then only turns, then a stop that sees the goal (or faces it)."""
    from rimbench.tasks.env import ObjectNavEnv

    env = ObjectNavEnv("objectnav-tiago", split="val", semantic=True, expert=True)
    try:
        unseen = 0
        for index in range(8):
            runs = {}
            for face in (False, True):
                last = {}

                def on_step(obs, obs_info, action, info, last=last):
                    last["obs"] = obs

                demo = run_expert_episode(env, make_expert("shortest", face_goal=face), index,
                                          on_step=on_step)
                x, y = demo["final_position"]
                goal = min((g.position[:2] for g in env.episode_set.goals(env.episode)),
                           key=lambda p: math.hypot(p[0] - x, p[1] - y))
                error = math.remainder(math.atan2(goal[1] - y, goal[0] - x) - demo["final_yaw"],
                                       math.tau)
                runs[face] = (demo, goal_in_view(last["obs"]), abs(math.degrees(error)))
            (plain, plain_seen, _), (faced, faced_seen, faced_error) = runs[False], runs[True]
            assert plain["success"] == faced["success"] == 1.0
            n = plain["steps"] - 1
            assert faced["actions"][:n] == plain["actions"][:n]
            assert set(faced["actions"][n:-1]) <= {Action.TURN_LEFT, Action.TURN_RIGHT}
            assert faced["modes"][n:-1] == ["face"] * (faced["steps"] - 1 - n)
            assert faced["final_position"] == plain["final_position"]
            assert faced_seen or faced_error <= 15.0 + 1e-6
            if plain_seen:
                assert faced["actions"] == plain["actions"]
            unseen += not plain_seen
        assert unseen >= 2   # the case the option is for does occur
    finally:
        env.close()


def test_inside_steps_walk_on_into_the_success_region_before_the_stop():
    """The follower stops on the first state in the success region, its edge; with
    inside_steps the expert first walks on while each step stays in the region, so a stop
    one step short of the demo's would still succeed."""
    from rimbench.tasks.env import ObjectNavEnv

    env = ObjectNavEnv("objectnav-habitat", split="val")
    try:
        walked = 0
        for index in range(8):
            plain = run_expert_episode(env, make_expert("shortest"), index)
            inside = run_expert_episode(env, make_expert("shortest", inside_steps=2), index)
            assert plain["success"] == inside["success"] == 1.0
            n = plain["steps"] - 1                       # plain's actions before its stop
            assert inside["actions"][:n] == plain["actions"][:n]
            extra = inside["steps"] - 1 - n
            assert 0 <= extra <= 2
            assert inside["actions"][n:-1] == [Action.MOVE_FORWARD] * extra
            assert inside["modes"][n:-1] == ["inside"] * extra
            # every state it walked through was already a success, the plain stop's included
            for x, y in [plain["final_position"]] + [tuple(p) for p in inside["positions"][n + 1:]]:
                assert env.goal_field.distance_at((x, y)) < env.benchmark.success_distance
            walked += extra
        assert walked >= 2      # the region usually has room to walk on
    finally:
        env.close()
    with pytest.raises(RimbenchError, match="inside_steps"):
        make_expert("shortest", inside_steps=-1)
