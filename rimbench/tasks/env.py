"""The ObjectNav environment (gymnasium): `gymnasium.make("rimbench/ObjectNav-v0", ...)`.

Habitat's task rules (reference card §1): actions are Habitat's v1 ids (rimbench.tasks.
actions); move_forward steps 0.25 m and is blocked, not slid, when the robot's footprint
would leave the navigable space (the house's collision geometry between the floor and the
robot's height, inflated by its radius); turns are 30 deg; look_up/look_down tilt the head
camera 30 deg within the tilt joint's range; `stop` ends the episode, the step budget (500)
truncates it. Observations: `rgb` (H, W, 3) uint8, `depth` (H, W, 1) float32 metres,
`gps` (2) the position relative to the start in the start's frame (forward, left),
`compass` (1) the heading relative to the start in [-pi, pi], `objectgoal` (1) the category
id, and optionally `semantic` (H, W, 1) int32 category id per pixel (-1: none) and
`expert_action` (1) what the shortest-path follower would do. `info` carries the metrics,
and what the step did to the base: `moved_m` (distance between the positions before and
after it), `turned_deg` (signed heading change) and `blocked` (a move or turn that achieved
under half of its commanded 0.25 m / 30 deg: the learned policies' collision rule).

`base="velocity"` (or the benchmark TOML's `base`) drives the base by MuJoCo physics instead
of teleporting it (rimbench.sim.base, docs/velocity-base.md): the same discrete actions run
as 0.2 m/s / 0.2 rad/s velocity commands until done or stopped by contact, and
`continuous=True` (`rimbench/ObjectNavContinuous-v0`) takes a Box action (forward m/s, yaw
rad/s, stop flag) held for one control period per step. The robot-side contract of these observations
(units, frames, ranges, invalid values) is `rimbench.deploy.contract.Contract`, documented
in docs/robot-interface.md.
"""

from __future__ import annotations

import math
import multiprocessing
import signal
import zlib
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium import spaces

import rimbench
from rimbench.errors import RimbenchError
from rimbench.scenes.house import House, house_for_scene
from rimbench.scenes.navigability import GeodesicField, segment_is_navigable
from rimbench.sim.base import BASE_KINDS, Motion, WheelOdometry
from rimbench.sim.camera import CameraSpec
from rimbench.sim.render import Renderer, one_render_thread
from rimbench.sim.world import World
from rimbench.tasks.actions import ACTION_NAMES, NUM_ACTIONS, Action
from rimbench.tasks.benchmark import Benchmark, get_benchmark
from rimbench.tasks.episodes import Episode, EpisodeSet, goal_targets
from rimbench.tasks.expert import ShortestPathFollower, wrap_angle
from rimbench.tasks.metrics import StepState, default_measures

ENV_ID = rimbench.ENV_ID
CONTINUOUS_ENV_ID = rimbench.CONTINUOUS_ENV_ID
# the actions that move or turn the base (a blocked one is a collision)
POSE_ACTIONS = (Action.MOVE_FORWARD, Action.TURN_LEFT, Action.TURN_RIGHT)


@dataclass(frozen=True)
class Reward:
    """Habitat's ObjectNav reward (habitat-lab's objectnav configs): each step earns
    slack + distance_scale * (previous - current distance_to_goal), and the step whose
    `stop` succeeds earns success_reward on top. Pass `reward=Reward(...)` or a dict of its
    fields to the env to change it."""

    success_reward: float = 2.5
    slack_reward: float = -0.001
    distance_scale: float = 1.0


def load_episode_set(benchmark: Benchmark, split: str, episodes=None) -> EpisodeSet:
    """The benchmark split's committed episodes, a given EpisodeSet, or a path to one."""
    if isinstance(episodes, EpisodeSet):
        return episodes
    if episodes is not None:
        return EpisodeSet.load(episodes)
    path = benchmark.episode_file(split)
    if path is None:
        raise RimbenchError(f"benchmark {benchmark.name} ships no episodes for split '{split}'; "
                            f"generate them with `rimbench episodes generate --benchmark "
                            f"{benchmark.name} --split {split} --out FILE` and pass episodes=FILE")
    return EpisodeSet.load(path)


def geom_category_map(house: House, model, categories) -> np.ndarray:
    """geom id -> goal category id (-1 for the building, clutter and the robot)."""
    geom_object = house.object_of_geom(model, attached=True)
    category_of_object = np.full(max([o.instance_id for o in house.objects] + [0]) + 2, -1,
                                 dtype=np.int32)
    ids = {c: i for i, c in enumerate(categories)}
    for obj in house.objects:
        category_of_object[obj.instance_id] = ids.get(obj.category, -1)
    return np.where(geom_object >= 0, category_of_object[geom_object], -1).astype(np.int32)


class ObjectNavEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, benchmark: str | Benchmark = "objectnav-tiago", split: str = "val",
                 camera: CameraSpec | dict | None = None, episodes=None, semantic: bool = False,
                 expert: bool = False, render_mode: str | None = None, lidar: bool = False,
                 reward: Reward | dict | None = None, base: str | None = None,
                 base_options: dict | None = None, continuous: bool = False):
        try:
            self.reward = reward if isinstance(reward, Reward) else Reward(**(reward or {}))
        except TypeError as exc:
            raise RimbenchError(f"reward: {exc}") from None
        self.benchmark = benchmark if isinstance(benchmark, Benchmark) else get_benchmark(benchmark)
        self.split = split
        self.embodiment = self.benchmark.embodiment
        if isinstance(camera, CameraSpec):
            self.camera = self.benchmark.check_camera(camera, self.embodiment)
        else:   # Benchmark.camera's keywords: preset=NAME and CameraSpec fields
            self.camera = self.benchmark.camera(**(camera or {}))
        self.episode_set = load_episode_set(self.benchmark, split, episodes)
        if self.episode_set.benchmark != self.benchmark.name:
            raise RimbenchError(f"episodes are for benchmark {self.episode_set.benchmark}, not "
                                f"{self.benchmark.name}")
        self.semantic, self.expert, self.render_mode = semantic, expert, render_mode
        if lidar and self.embodiment.lidar is None:
            raise RimbenchError(f"lidar=True: robot {self.embodiment.name} has no lidar")
        self.lidar = bool(lidar)
        self.categories = self.benchmark.categories
        h, w = self.camera.height, self.camera.width
        obs = {"rgb": spaces.Box(0, 255, (h, w, 3), np.uint8),
               "depth": spaces.Box(0.0, self.camera.depth_range[1], (h, w, 1), np.float32),
               "gps": spaces.Box(-np.inf, np.inf, (2,), np.float32),
               "compass": spaces.Box(-np.pi, np.pi, (1,), np.float32),
               "objectgoal": spaces.Box(0, len(self.categories) - 1, (1,), np.int64)}
        if semantic:
            obs["semantic"] = spaces.Box(-1, len(self.categories) - 1, (h, w, 1), np.int32)
        if expert:
            obs["expert_action"] = spaces.Box(0, NUM_ACTIONS - 1, (1,), np.int64)
        if self.lidar:
            obs["lidar"] = spaces.Box(0.0, np.inf, (self.embodiment.lidar.rays,), np.float32)
        self.observation_space = spaces.Dict(obs)
        self._configure_base(base, base_options, continuous)
        self._scene_id: str | None = None
        self.base = None   # the velocity base of the loaded scene (None: teleported)
        self._next_episode = 0
        self.episode: Episode | None = None
        self._noise_rng = np.random.default_rng(0)

    def _configure_base(self, base: str | None, options: dict | None, continuous: bool) -> None:
        """The base kind, its settings, the action space and the step budget."""
        self.base_kind = base if base is not None else self.benchmark.base
        if self.base_kind not in BASE_KINDS:
            raise RimbenchError(f"base = {self.base_kind!r}; expected one of {', '.join(BASE_KINDS)}")
        self.base_config = self.benchmark.velocity_base
        if options:
            self.base_config = self.base_config.replace(**options)
        if continuous and self.base_kind != "velocity":
            raise RimbenchError("continuous actions need base='velocity' (a teleported base has "
                                "no velocities to command)")
        self.continuous = bool(continuous)
        self.max_steps = self.benchmark.max_steps
        self.odometry = (WheelOdometry(self.base_config) if self.base_kind == "velocity"
                         and self.base_config.odometry == "wheel" else None)
        if not continuous:
            self.action_space = spaces.Discrete(NUM_ACTIONS)
            return
        c = self.base_config
        self.action_space = spaces.Box(np.array([-c.linear_speed, -c.angular_speed, 0.0], np.float32),
                                       np.array([c.linear_speed, c.angular_speed, 1.0], np.float32),
                                       dtype=np.float32)
        # the discrete budget's time: max_steps moves of forward_step at linear_speed
        seconds = self.benchmark.max_steps * self.benchmark.forward_step / c.linear_speed
        self.max_steps = math.ceil(seconds * c.control_hz - 1e-9)

    # -- scene -----------------------------------------------------------------------------
    def _load_scene(self, scene_id: str) -> None:
        if scene_id == self._scene_id:
            return
        house = house_for_scene(scene_id)
        self.episode_set.check_scene(house)
        if getattr(self, "renderer", None) is not None:
            self.renderer.close()
        self.house = house
        self.world = World(self.camera, embodiment=self.embodiment, scene=house.mjcf_model())
        self.renderer = Renderer(self.world.model, self.camera.width, self.camera.height)
        self.base = (self.world.velocity_base(self.base_config) if self.base_kind == "velocity"
                     else None)
        self.nav = house.navmesh(self.embodiment.radius, self.embodiment.height)
        self._geom_category = geom_category_map(house, self.world.model, self.categories)
        self._scene_id = scene_id

    # -- gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        if seed is not None:
            self._noise_rng = np.random.default_rng(seed)
        if "episode_id" in options:
            matches = [i for i, e in enumerate(self.episode_set.episodes)
                       if e.episode_id == str(options["episode_id"])]
            if not matches:
                raise RimbenchError(f"no episode '{options['episode_id']}' in "
                                    f"{self.benchmark.name}/{self.split}")
            index = matches[0]
        elif "episode_index" in options:
            index = int(options["episode_index"])
        elif seed is not None:   # a seeded reset draws its episode from the seed
            index = int(self.np_random.integers(len(self.episode_set.episodes)))
        else:                    # otherwise episodes come in file order
            index = self._next_episode
        index %= len(self.episode_set.episodes)
        self._next_episode = index + 1
        self.episode = episode = self.episode_set.episodes[index]
        self._load_scene(episode.scene_id)
        goals = self.episode_set.goals(episode)
        self.goal_field = GeodesicField(self.nav, goal_targets(goals))
        self.follower = ShortestPathFollower(self.nav, self.goal_field,
                                             self.benchmark.forward_step,
                                             math.radians(self.benchmark.turn_angle_deg),
                                             self.benchmark.success_distance)
        self._start = np.array(episode.start_position[:2], dtype=float)
        self._start_yaw = episode.start_yaw
        self._position, self._yaw = self._start.copy(), self._start_yaw
        self.world.place_camera(self.camera)   # tilt back to the camera's own
        self.world.set_base_pose(*self._position, self._yaw)
        if self.base is not None:
            self.base.set_pose(*self._position, self._yaw)
        if self.odometry is not None:   # its drift: from the odometry seed and the episode id
            self.odometry.reset((*self._start, self._start_yaw), zlib.crc32(episode.episode_id.encode()))
        self._reported = (self._position.copy(), self._yaw)
        self._steps = 0
        self._last = {"moved_m": 0.0, "turned_deg": 0.0, "blocked": False}
        self.measures = default_measures(self.benchmark.success_distance)
        self.measures.reset(self._state(stop=False, collided=False,
                                        contact=None if self.base is None else False))
        return self._observation(), self._info()

    def _checked_action(self, action) -> Action:
        """The Action an integer (Python or numpy scalar, or a 0-d array) in the action space
        stands for; anything else (2.5, "1", 7, True) is refused with the space named."""
        value = np.asarray(action) if isinstance(action, np.ndarray) else action
        if isinstance(value, np.ndarray) and value.ndim == 0:
            value = value[()]
        ok = (isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
              and self.action_space.contains(int(value)))
        if not ok:
            raise RimbenchError(f"action {action!r} ({type(action).__name__}) is not in the action "
                                f"space {self.action_space}: expected an integer 0-"
                                f"{self.action_space.n - 1} ({', '.join(ACTION_NAMES)})")
        return Action(int(value))

    def step(self, action):
        if self.episode is None:
            raise RuntimeError("call reset() before step()")
        before = (self._position.copy(), self._yaw)
        if self.continuous:
            linear, angular, stop = self._checked_command(action)
            motion = self._drive(linear, angular) if not stop else None
        else:
            action = self._checked_action(action)
            stop = action == Action.STOP
            motion = self._act(action)
        self.world.set_base_pose(*self._position, self._yaw)
        collided = self._record_motion(before, None if self.continuous else action)
        contact = None
        if motion is not None:   # a bump counts, and so does a blocked push into a wall touched
            contact = motion.new_contact or (collided and bool(motion.touched))
            collided = collided or (self.continuous and motion.new_contact)
        elif self.base is not None:
            contact = False
        self._steps += 1
        previous = self.measures.values()["distance_to_goal"]
        self.measures.update(self._state(stop=stop, collided=collided, contact=contact))
        values = self.measures.values()
        reward = (self.reward.slack_reward
                  + self.reward.distance_scale * (previous - values["distance_to_goal"])
                  + self.reward.success_reward * values["success"])   # success needs stop
        unseen = bool(motion is not None and motion.unseen_contact
                      and self.base_config.end_on_unseen_contact)
        terminated = stop or unseen
        truncated = not terminated and self._steps >= self.max_steps
        info = self._info()
        if self.base is not None:
            info.update(sim_seconds=motion.seconds if motion is not None else 0.0,
                        contact=bool(contact), unseen_contact=bool(motion and motion.unseen_contact),
                        ended_by_unseen_contact=unseen)
        return self._observation(), float(reward), terminated, truncated, info

    def _act(self, action: Action) -> Motion | None:
        """Carry out a discrete action: teleport the pose, or drive the velocity base."""
        if action in (Action.LOOK_UP, Action.LOOK_DOWN):
            sign = 1.0 if action == Action.LOOK_UP else -1.0
            tilt = self.world.camera_tilt_deg() + sign * self.benchmark.tilt_angle_deg
            lo, hi = self.world.tilt_range_deg()
            if lo - 1e-6 <= tilt <= hi + 1e-6:   # beyond the joint's range: nothing happens
                self.world.set_tilt_deg(tilt)
            return None
        if action not in POSE_ACTIONS:
            return None
        turn = math.radians(self.benchmark.turn_angle_deg)
        if self.base is not None:
            motion = (self.base.move(self.benchmark.forward_step) if action == Action.MOVE_FORWARD
                      else self.base.turn(turn if action == Action.TURN_LEFT else -turn))
            x, y, self._yaw = self.base.pose()
            self._position = np.array([x, y])
            return motion
        if action == Action.MOVE_FORWARD:
            target = self._position + self.benchmark.forward_step * np.array(
                [math.cos(self._yaw), math.sin(self._yaw)])
            if segment_is_navigable(self.nav, self._position, target):
                self._position = target
        else:
            sign = 1.0 if action == Action.TURN_LEFT else -1.0
            self._yaw = wrap_angle(self._yaw + sign * turn)
        return None

    def _drive(self, linear: float, angular: float) -> Motion:
        """One control period of a continuous command."""
        motion = self.base.drive(linear, angular)
        x, y, self._yaw = self.base.pose()
        self._position = np.array([x, y])
        return motion

    def _record_motion(self, before, action: Action | None) -> bool:
        """What the step did to the pose (info's moved_m, turned_deg, blocked), the odometry's
        update, and whether a move or turn was blocked: it achieved under half of what it was
        commanded (the teleported base: exactly the moves it refused)."""
        moved = float(np.hypot(*(self._position - before[0])))
        turned = math.degrees(wrap_angle(self._yaw - before[1]))
        blocked = False
        if action == Action.MOVE_FORWARD:
            blocked = moved < 0.5 * self.benchmark.forward_step
        elif action in (Action.TURN_LEFT, Action.TURN_RIGHT):
            blocked = abs(turned) < 0.5 * self.benchmark.turn_angle_deg
        self._last = {"moved_m": moved, "turned_deg": turned, "blocked": blocked}
        if self.odometry is not None:
            estimate = self.odometry.update((*before[0], before[1]), (*self._position, self._yaw))
            self._reported = (estimate[:2], float(estimate[2]))
        else:
            self._reported = (self._position.copy(), self._yaw)
        return blocked

    def _checked_command(self, action) -> tuple[float, float, bool]:
        """(forward m/s, yaw rad/s, stop) of a continuous action: three finite numbers, the
        velocities clipped to the action space's bounds (as RL wrappers expect), stop when
        the flag is over 0.5."""
        try:
            value = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError):
            value = None
        if value is None or value.shape != (3,) or not np.isfinite(value).all():
            raise RimbenchError(f"action {action!r} is not in the action space "
                                f"{self.action_space}: expected 3 finite numbers (forward m/s, "
                                f"yaw rad/s, stop flag)")
        low, high = self.action_space.low, self.action_space.high
        linear, angular = np.clip(value[:2], low[:2], high[:2])
        return float(linear), float(angular), bool(value[2] > 0.5)

    def render(self):
        if self.render_mode == "rgb_array":
            return self._last_rgb
        return None

    def close(self):
        if getattr(self, "renderer", None) is not None:
            self.renderer.close()
            self.renderer = None

    # -- helpers -------------------------------------------------------------------------------
    def _state(self, stop: bool, collided: bool, contact: bool | None = None) -> StepState:
        return StepState(position=self._position.copy(),
                         distance_to_goal=float(self.goal_field.distance_at(self._position)),
                         called_stop=stop, collided=collided, step=self._steps, contact=contact)

    def _observation(self) -> dict:
        frame = self.renderer.render(self.world.data, self.world.camera_id,
                                     depth_range=self.camera.depth_range,
                                     noise=self.camera.noise_model, rng=self._noise_rng,
                                     segmentation=self.semantic)
        self._last_rgb = frame.rgb
        c, s = math.cos(self._start_yaw), math.sin(self._start_yaw)
        position, yaw = self._reported   # the true pose, or the wheel odometry's estimate
        dx, dy = position - self._start
        obs = {"rgb": frame.rgb, "depth": frame.depth[..., None],
               "gps": np.array([c * dx + s * dy, -s * dx + c * dy], dtype=np.float32),
               "compass": np.array([wrap_angle(yaw - self._start_yaw)], dtype=np.float32),
               "objectgoal": np.array([self.categories.index(self.episode.object_category)],
                                      dtype=np.int64)}
        if self.semantic:
            seg = frame.segmentation
            obs["semantic"] = np.where(seg >= 0, self._geom_category[np.maximum(seg, 0)],
                                       -1).astype(np.int32)[..., None]
        if self.expert:
            obs["expert_action"] = np.array([int(self.follower.action(self._position, self._yaw))],
                                            dtype=np.int64)
        if self.lidar:
            obs["lidar"] = self.world.lidar_ranges().astype(np.float32)
        return obs

    def _info(self) -> dict:
        info = dict(self.measures.values())
        info.update(episode_id=self.episode.episode_id, scene_id=self.episode.scene_id,
                    object_category=self.episode.object_category,
                    position=self._position.tolist(), heading=float(self._yaw),
                    tilt_deg=float(self.world.camera_tilt_deg()), **self._last)
        return info

    # Privileged state for plots and the oracle, not part of the observation.
    @property
    def pose(self) -> tuple[float, float, float]:
        return float(self._position[0]), float(self._position[1]), float(self._yaw)


def make(**kwargs) -> gym.Env:
    """gymnasium's entry point: the env under a TimeLimit of its benchmark's max_steps, so
    wrappers see the step budget in `env.spec.max_episode_steps`."""
    env = ObjectNavEnv(**kwargs)
    return gym.wrappers.TimeLimit(env, env.benchmark.max_steps)


def make_continuous(**kwargs) -> gym.Env:
    """`rimbench/ObjectNavContinuous-v0`: the env on the velocity base with the Box action
    (forward m/s, yaw rad/s, stop flag), one control period per step, under a TimeLimit of
    the discrete budget's time in control periods."""
    kwargs.setdefault("base", "velocity")
    env = ObjectNavEnv(continuous=True, **kwargs)
    return gym.wrappers.TimeLimit(env, env.max_steps)


def make_worker_env(benchmark, split, camera, episodes, semantic, expert, lidar=False) -> ObjectNavEnv:
    """The env of one evaluation slot. In an AsyncVectorEnv worker, Ctrl-C is the main
    process's to handle (it stops the workers), so a worker does not die half-way through a
    step on its own."""
    if multiprocessing.parent_process() is not None:   # AsyncVectorEnv also calls it here once
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        one_render_thread()
    return ObjectNavEnv(benchmark=benchmark, split=split, camera=camera, episodes=episodes,
                        semantic=semantic, expert=expert, lidar=lidar)
