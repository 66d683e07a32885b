"""Expert demonstrators for behaviour cloning: who drives the robot when demos are recorded.

An expert acts in an `ObjectNavEnv` built with ``semantic=True, expert=True`` and, unlike a
policy, may read the env's privileged state (``env.house``, ``env.nav``, ``env.goal_field``,
``env.follower``, ``env.pose``, ``env.episode``)::

    expert = make_expert("explore", seed=0)
    demo = run_expert_episode(env, expert, episode_index=3, on_step=writer)

- ``Expert``: ``reset(env, obs)`` after every ``env.reset``, ``act(env, obs) -> int`` (an
  rimbench.tasks.actions id) for the observation ``obs`` the env just returned.
- ``ShortestExpert`` ("shortest"): the env's shortest-path follower, ending with ``stop`` at
  the goal: short demos that never explore.
- ``ExploreExpert`` ("explore"): a human-like demonstrator (the RIM paper trains on human
  demos because they explore): frontier exploration with look-arounds and a room prior,
  then the follower once the goal is in view.
- ``run_expert_episode``: one episode, each step handed to ``on_step`` as it comes.
"""

from __future__ import annotations

import abc
import math
import time
import zlib
from typing import Callable, ClassVar

import cv2
import numpy as np
from scipy import ndimage

from rimbench.errors import RimbenchError
from rimbench.policies.base import PolicyContext
from rimbench.policies.fbe import FBEPolicy, SlotMap
from rimbench.scenes.navigability import segment_is_navigable
from rimbench.scenes.priors import PRIORS
from rimbench.tasks.actions import Action

MAX_ROOM_WEIGHT = 2            # rimbench.scenes.priors weights: 0 never, 1 sometimes, 2 typical
MAX_FACE_TURNS = 6             # half a revolution of 30 deg turns: any heading error is covered


# -- the interface --------------------------------------------------------------------------------
class Expert(abc.ABC):
    """A demonstrator with privileged access to the env."""

    name: ClassVar[str] = "expert"

    def __init__(self, seed: int = 0, face_goal: bool = False, inside_steps: int = 0):
        if int(inside_steps) != inside_steps or inside_steps < 0:
            raise RimbenchError(f"inside_steps={inside_steps!r}: a number of forward steps, >= 0")
        self.seed = int(seed)
        self.face_goal = bool(face_goal)
        self.inside_steps = int(inside_steps)
        self.walked_in = 0        # forward steps taken inside the success region at this stop
        self.mode = "idle"        # what the last act() did (recorded per step by run_expert_episode)
        self.face_turns = 0
        self.face_target: np.ndarray | None = None   # the goal centre being turned to

    @abc.abstractmethod
    def reset(self, env, obs: dict) -> None:
        """A new episode: called with the env and the observation env.reset returned."""

    @abc.abstractmethod
    def act(self, env, obs: dict) -> int:
        """The action id for `obs`, the observation the env returned last."""

    def executed(self, action: int) -> None:
        """The env ran `action` instead of the one act() returned (a demo perturbation)."""

    def follow(self, env, obs: dict) -> int:
        """The shortest-path follower's action, its `stop` passed through `face_or_stop`."""
        action = follower_action(env, obs)
        return self.face_or_stop(env, obs) if action == Action.STOP else action

    def face_or_stop(self, env, obs: dict) -> int:
        """The follower says `stop`: the robot is in the success region, where it first arrives,
        on the region's edge, so a policy that stops one step short fails. With
        `inside_steps`, the expert first walks on, up to that many forward steps, while each
        keeps it in the region (deeper in the view points' area); then it faces and stops."""
        if self.face_turns == 0 and self.walked_in < self.inside_steps and self._stays_inside(env):
            self.walked_in += 1
            self.mode = "inside"
            return int(Action.MOVE_FORWARD)
        action = self._face_then_stop(env, obs)
        if action == Action.STOP:
            self.walked_in = 0
        return action

    @staticmethod
    def _stays_inside(env) -> bool:
        x, y, yaw = env.pose
        ahead = np.array([x, y]) + env.benchmark.forward_step * np.array([math.cos(yaw), math.sin(yaw)])
        return (segment_is_navigable(env.nav, np.array([x, y]), ahead)
                and float(env.goal_field.distance_at(ahead)) < env.benchmark.success_distance)

    def _face_then_stop(self, env, obs: dict) -> int:
        """The follower says `stop` (a view point reached). With `face_goal`, first turn to the
        nearest goal object, as a person looks at what they found, until it is in view
        (`goal_in_view`) or the heading is within half a turn of its centre: the view points
        are positions, so without this 37% of the explore demos stopped with the goal out of
        the camera's view, a stop no policy could learn to see. Turning keeps the position,
        so the stop still succeeds."""
        if not self.face_goal:
            return int(Action.STOP)
        half_turn = math.radians(env.benchmark.turn_angle_deg) / 2
        x, y, yaw = env.pose
        if self.face_turns == 0:   # the nearest goal object, chosen once per stop
            centres = np.array([g.position[:2] for g in env.episode_set.goals(env.episode)])
            self.face_target = centres[np.argmin(np.hypot(*(centres - (x, y)).T))]
        tx, ty = self.face_target
        error = math.remainder(math.atan2(ty - y, tx - x) - yaw, math.tau)
        seen = "semantic" in obs and goal_in_view(obs)
        if seen or abs(error) <= half_turn + 1e-6 or self.face_turns >= MAX_FACE_TURNS:
            self.face_turns = 0
            return int(Action.STOP)
        self.face_turns += 1
        self.mode = "face"
        return int(Action.TURN_LEFT if error > 0 else Action.TURN_RIGHT)


def follower_action(env, obs: dict) -> int:
    """The shortest-path follower's action at the current pose.

    Read from ``obs["expert_action"]`` when the env computes it (calling the follower a
    second time at the same pose would re-plan from scratch), else asked of env.follower.
    """
    if "expert_action" in obs:
        return int(np.asarray(obs["expert_action"]).ravel()[0])
    x, y, yaw = env.pose
    return int(env.follower.action((x, y), yaw))


class ShortestExpert(Expert):
    """Follows the geodesic shortest path (in the action space) and stops at the goal."""

    name = "shortest"

    def reset(self, env, obs: dict) -> None:
        self.mode, self.face_turns, self.walked_in = "follow", 0, 0

    def act(self, env, obs: dict) -> int:
        self.mode = "follow"
        return self.follow(env, obs)


def goal_in_view(obs: dict, goal: int | None = None, fraction: float = 0.005,
                 max_depth: float = 5.0) -> bool:
    """At least `fraction` of the image shows the goal category (semantic observation) at a
    valid depth under `max_depth` m. goal: the category id (default obs["objectgoal"])."""
    if goal is None:
        goal = int(np.asarray(obs["objectgoal"]).ravel()[0])
    sem = np.asarray(obs["semantic"])
    sem = sem.reshape(sem.shape[:2])
    depth = np.asarray(obs["depth"]).reshape(sem.shape)
    mask = (sem == goal) & (depth > 0) & (depth < max_depth)
    return bool(mask.mean() >= fraction)


# -- the room prior -------------------------------------------------------------------------------
def goal_room_weights(category: str, room_types) -> list[float]:
    """The placement prior weight (0..2) of `category` in each room type; 1 where unknown
    (a category or room type rimbench.scenes.priors does not know, e.g. an imported scene)."""
    entry = PRIORS.get(category)
    out = []
    for room_type in room_types:
        try:
            out.append(float(entry.weight(room_type)) if entry is not None else 1.0)
        except RimbenchError:
            out.append(1.0)
    return out


def room_masks(fbe: FBEPolicy, polygons, start_xy, start_yaw: float):
    """Each room polygon (world x, y vertices) rasterised on FBE's map: a list of
    ((i0, i1, j0, j1), bool mask of that window); the start pose is the map frame's origin
    and x axis (the gps frame). Rooms off the map get an empty window."""
    c, s = math.cos(start_yaw), math.sin(start_yaw)
    shift, out = 3, []
    for polygon in polygons:
        p = np.asarray(polygon, np.float64).reshape(-1, 2) - np.asarray(start_xy, np.float64)
        gx, gy = c * p[:, 0] + s * p[:, 1], -s * p[:, 0] + c * p[:, 1]
        ui = (gx + fbe.half) / fbe.res - 0.5      # continuous cell coordinates (row i: x)
        uj = (gy + fbe.half) / fbe.res - 0.5
        i0, i1 = max(int(math.floor(ui.min())) - 1, 0), min(int(math.ceil(ui.max())) + 2, fbe.n)
        j0, j1 = max(int(math.floor(uj.min())) - 1, 0), min(int(math.ceil(uj.max())) + 2, fbe.n)
        if i1 <= i0 or j1 <= j0:
            out.append(((0, 0, 0, 0), np.zeros((0, 0), bool)))
            continue
        mask = np.zeros((i1 - i0, j1 - j0), np.uint8)
        pts = np.round(np.stack([uj - j0, ui - i0], axis=1) * (1 << shift)).astype(np.int32)
        cv2.fillPoly(mask, [pts], 1, lineType=cv2.LINE_8, shift=shift)
        out.append(((i0, i1, j0, j1), mask > 0))
    return out


def room_index_map(fbe: FBEPolicy, masks) -> np.ndarray:
    """(n, n) int16 over FBE's map cells: the index (into `masks`) of the room holding the
    cell, -1 outside every room (cells on a shared wall line go to the later room)."""
    out = np.full((fbe.n, fbe.n), -1, np.int16)
    for k, ((i0, i1, j0, j1), mask) in enumerate(masks):
        if mask.size:
            out[i0:i1, j0:j1][mask] = k
    return out


class RoomPriorFBE(FBEPolicy):
    """FBE whose frontier choice prefers rooms where the goal is likely.

    score = path length (m) + room_penalty * (2 - w), w the value (``room_value``, by room
    index) of the room a frontier opens onto: the rooms of the unknown cells within
    ``reach`` m of the frontier's representative cell that connect to it through unknown
    space (what lies beyond a doorway, not behind a wall); the frontier cell's own room when
    there are none; ``outside`` off every room. Without rooms (``room_index`` None) it is
    plain FBE (nearest frontier).
    """

    name = "fbe-room-prior"

    def __init__(self, context: PolicyContext, room_penalty: float = 4.0, reach: float = 0.5,
                 outside: float = 0.0, **kwargs):
        super().__init__(context, **kwargs)
        self.room_penalty, self.reach, self.outside = float(room_penalty), float(reach), float(outside)
        self.room_index: np.ndarray | None = None     # (n, n) int16 room per cell, -1 none
        self.room_value: np.ndarray | None = None     # (rooms,) weight of each room (2 typical)

    def set_rooms(self, masks, values) -> None:
        """Rooms as room_masks() windows on this map and their weights."""
        self.room_index = room_index_map(self, masks)
        self.room_value = np.asarray(values, np.float64)

    def room_weight_at(self, slot: SlotMap, cell: tuple[int, int]) -> float:
        """The weight of what a frontier at `cell` opens onto (class docstring)."""
        i, j = int(cell[0]), int(cell[1])
        if not (0 <= i < self.n and 0 <= j < self.n):
            return self.outside
        r = max(int(round(self.reach / self.res)), 1)
        i0, i1, j0, j1 = max(i - r, 0), min(i + r + 1, self.n), max(j - r, 0), min(j + r + 1, self.n)
        unknown = ~slot.explored[i0:i1, j0:j1]
        rooms = self.room_index[i0:i1, j0:j1]
        if unknown.any():
            labels, _ = ndimage.label(unknown)      # 4-connected unknown regions
            ci, cj = i - i0, j - j0
            h, w = labels.shape
            touching = {int(labels[a, b]) for a, b in ((ci - 1, cj), (ci + 1, cj), (ci, cj - 1), (ci, cj + 1))
                        if 0 <= a < h and 0 <= b < w and labels[a, b] > 0}
            if touching:
                beyond = rooms[np.isin(labels, list(touching))]
                beyond = beyond[beyond >= 0]
                if beyond.size:
                    return float(self.room_value[np.unique(beyond)].max())
        own = int(self.room_index[i, j])
        return float(self.room_value[own]) if own >= 0 else self.outside

    def frontier_score(self, slot: SlotMap, cell: tuple[int, int], path_cost: float) -> float:
        if self.room_index is None or self.room_value is None:
            return path_cost
        return path_cost + self.room_penalty * (MAX_ROOM_WEIGHT - self.room_weight_at(slot, cell))


# -- the exploring demonstrator -------------------------------------------------------------------
class ExploreExpert(Expert):
    """Explores like a person (look around, frontiers in likely rooms first), then walks the
    shortest path to the goal once it is in view.

    It drives rimbench.policies.fbe's frontier exploration (``RoomPriorFBE``) with:

    * a 360 deg look-around at the start (FBE's initial spin);
    * a room prior on frontiers: a frontier's score is its path length plus
      ``room_penalty * (2 - w)`` m, w the weight of the room the frontier opens onto (from
      the house's room polygons: privileged, but what a person sees through a doorway). A
      room's weight is the placement prior (rimbench.scenes.priors: 0 never, 1 sometimes,
      2 typical) of the goal category for its type once the room is recognised
      (``recognise_area`` of it mapped, or the robot in it), ``unknown_weight`` before;
      corridors count at least ``unknown_weight`` (they lead elsewhere); a room it has
      looked around in counts ``visited_discount`` lower;
    * a look-around on entering a room it has not been in (at least ``room_margin`` inside
      its polygon; corridors excepted);
    * as soon as the goal category is in view (>= ``goal_fraction`` of the image closer than
      ``goal_max_depth``), or FBE would stop, or the step budget (``budget_fraction`` of
      max_steps, or fewer steps left than the follower needs) runs out, it hands over to the
      shortest-path follower for good: every demo succeeds unless the follower itself
      cannot reach the goal.

    A forward move the navmesh says is blocked is not taken: FBE is shown the same frame
    again as if the move had been blocked, and if it still wants to go forward it turns
    instead. Deterministic given the seed (FBE's random turns are seeded from it and the
    episode id).
    """

    name = "explore"

    def __init__(self, seed: int = 0, goal_fraction: float = 0.005, goal_max_depth: float = 5.0,
                 budget_fraction: float = 0.6, room_penalty: float = 4.0,
                 visited_discount: float = 1.0, room_margin: float = 0.5,
                 room_reach: float = 0.5, unknown_weight: float = 1.0,
                 recognise_area: float = 1.0, transit_rooms: tuple[str, ...] = ("corridor",),
                 no_look_rooms: tuple[str, ...] = ("corridor",), face_goal: bool = False,
                 inside_steps: int = 0, **fbe_options):
        super().__init__(seed, face_goal, inside_steps)
        if not 0.0 < goal_fraction <= 1.0:
            raise RimbenchError(f"explore expert: goal_fraction={goal_fraction} must be in (0, 1]")
        if not 0.0 <= budget_fraction <= 1.0:
            raise RimbenchError(f"explore expert: budget_fraction={budget_fraction} must be in [0, 1]")
        self.goal_fraction, self.goal_max_depth = float(goal_fraction), float(goal_max_depth)
        self.budget_fraction, self.room_penalty = float(budget_fraction), float(room_penalty)
        self.visited_discount, self.room_margin = float(visited_discount), float(room_margin)
        self.room_reach, self.no_look_rooms = float(room_reach), tuple(no_look_rooms)
        self.unknown_weight, self.recognise_area = float(unknown_weight), float(recognise_area)
        self.transit_rooms = tuple(transit_rooms)
        self.fbe_options = dict(fbe_options)
        self.fbe: RoomPriorFBE | None = None
        self._fbe_key = None
        self.switch_reason: str | None = None   # why it handed over to the follower
        self.switch_step: int | None = None

    # -- episode --------------------------------------------------------------------------------
    def _make_fbe(self, env) -> RoomPriorFBE:
        key = (env.benchmark.name, repr(env.camera))
        if self.fbe is None or self._fbe_key != key:
            context = PolicyContext.from_benchmark(env.benchmark, camera=env.camera, seed=self.seed)
            self.fbe = RoomPriorFBE(context, room_penalty=self.room_penalty,
                                    reach=self.room_reach, **self.fbe_options)
            self._fbe_key = key
        return self.fbe

    def reset(self, env, obs: dict) -> None:
        if "semantic" not in obs:
            raise RimbenchError("the explore expert needs the semantic observation; make the env "
                                "with semantic=True")
        fbe = self._make_fbe(env)
        self.goal = int(np.asarray(obs["objectgoal"]).ravel()[0])
        episode = env.episode
        fbe.reset(0, self.goal, seed=[self.seed, zlib.crc32(
            f"{episode.scene_id}/{episode.episode_id}".encode())])
        self.slot = fbe.slots[0]
        self.max_steps = int(env.benchmark.max_steps)
        self.forward_step = float(env.benchmark.forward_step)
        self.spin_turns = fbe._spin_turns()
        rooms = list(env.house.rooms)
        self.room_ids = [r.room_id for r in rooms]
        self.room_types = [r.room_type for r in rooms]
        self.room_polygons = [np.asarray(r.polygon, np.float32).reshape(-1, 1, 2) for r in rooms]
        self.base_weights = goal_room_weights(episode.object_category, self.room_types)
        self.start_xy = np.asarray(episode.start_position[:2], np.float64)
        self.start_yaw = float(episode.start_yaw)
        self.masks = room_masks(fbe, [p.reshape(-1, 2) for p in self.room_polygons],
                                self.start_xy, self.start_yaw)
        self.visited: set[int] = set()
        self.looked: set[int] = set()
        self.recognised: set[int] = set()
        self.steps = self.face_turns = self.walked_in = 0
        self.switch_reason = self.switch_step = None
        start_room = self.room_at(env.pose[0], env.pose[1])
        self._looking = None
        if start_room is not None:    # the initial spin is the start room's look-around
            self.visited.add(start_room[0])
            self.recognised.add(start_room[0])
            self._looking = start_room[0] if self.slot.spin_left > 0 else None
        fbe.set_rooms(self.masks, self.room_weights())
        self.mode = "look" if self.slot.spin_left > 0 else "explore"

    def room_weights(self) -> list[float]:
        """The weight each room's frontiers get now: the goal's prior for the room type once
        the room is recognised (it has been in view), `unknown_weight` before; transit rooms
        (corridors lead elsewhere) at least `unknown_weight`; a room looked around in
        `visited_discount` lower (below 0 for a room where the goal never is)."""
        out = []
        for rid, room_type, w in zip(self.room_ids, self.room_types, self.base_weights):
            if rid not in self.recognised:
                out.append(self.unknown_weight)
                continue
            if room_type in self.transit_rooms:
                w = max(w, self.unknown_weight)
            if rid in self.looked:
                w -= self.visited_discount
            out.append(w)
        return out

    def _update_weights(self) -> None:
        self.fbe.room_value = np.asarray(self.room_weights(), np.float64)

    def _recognise(self) -> bool:
        """Rooms with at least `recognise_area` of explored map inside: their type is known."""
        explored, changed = self.slot.explored, False
        for rid, ((i0, i1, j0, j1), mask) in zip(self.room_ids, self.masks):
            if rid in self.recognised or not mask.size:
                continue
            seen = np.count_nonzero(explored[i0:i1, j0:j1] & mask) * self.fbe.res ** 2
            if seen >= self.recognise_area:
                self.recognised.add(rid)
                changed = True
        return changed

    def room_at(self, x: float, y: float):
        """(room_id, distance inside its polygon, room_type) of the room holding world (x, y)
        (the one it is deepest in), or None outside every room."""
        best = None
        for k, poly in enumerate(self.room_polygons):
            d = cv2.pointPolygonTest(poly, (float(x), float(y)), True)
            if d >= 0 and (best is None or d > best[1]):
                best = (k, float(d))
        if best is None:
            return None
        return self.room_ids[best[0]], best[1], self.room_types[best[0]]

    # -- acting ---------------------------------------------------------------------------------
    def goal_in_view(self, obs: dict) -> bool:
        return goal_in_view(obs, self.goal, self.goal_fraction, self.goal_max_depth)

    def _handover_reason(self, env, obs: dict) -> str | None:
        if self.goal_in_view(obs):
            return "goal_seen"
        if self.steps >= self.budget_fraction * self.max_steps:
            return "budget"
        x, y, _ = env.pose
        d = float(env.goal_field.distance_at((x, y)))
        needed = 1.5 * d / self.forward_step + 2 * self.spin_turns if math.isfinite(d) else 0.0
        if self.max_steps - self.steps <= needed:
            return "budget"
        return None

    def _follow(self, env, obs: dict, reason: str | None = None) -> int:
        if self.switch_reason is None and self.mode not in ("follow", "face", "inside"):
            self.switch_reason, self.switch_step = reason, self.steps
        self.mode = "follow"
        return self.follow(env, obs)

    def _forward_ok(self, env) -> bool:
        x, y, yaw = env.pose
        target = (x + self.forward_step * math.cos(yaw), y + self.forward_step * math.sin(yaw))
        return bool(segment_is_navigable(env.nav, (x, y), target))

    def _update_rooms(self, env) -> None:
        slot = self.slot
        changed = self._recognise()
        if self._looking is not None and slot.spin_left == 0:   # a look-around is over
            self.looked.add(self._looking)
            self._looking = None
            changed = True
        room = self.room_at(env.pose[0], env.pose[1])
        if room is not None and room[0] not in self.recognised:
            self.recognised.add(room[0])
            changed = True
        if changed:
            self._update_weights()
        if room is None:
            return
        room_id, inside, room_type = room
        if room_id in self.visited or inside < self.room_margin:
            return
        self.visited.add(room_id)
        if room_type not in self.no_look_rooms and slot.spin_left == 0 and self._looking is None:
            slot.spin_left = self.spin_turns
            self._looking = room_id

    def executed(self, action: int) -> None:
        # FBE's blocked-move bookkeeping must judge the move that was really made
        if self.mode != "follow":
            self.slot.prev_action = int(action)

    def act(self, env, obs: dict) -> int:
        try:
            if self.mode in ("follow", "face", "inside"):
                return self._follow(env, obs)
            reason = self._handover_reason(env, obs)
            if reason is not None:
                return self._follow(env, obs, reason)
            self._update_rooms(env)
            # the tilt the frame was taken at: FBE never looks up or down, but a learner
            # driving (DAgger) may have
            self.slot.tilt_deg = float(env.world.camera_tilt_deg())
            batch = {k: np.asarray(v)[None] for k, v in obs.items()}
            action = int(self.fbe.act(batch)[0])
            # A forward move the navmesh says is blocked is not taken: FBE sees the same frame
            # again as after a blocked move (it marks the obstacle ahead and re-plans); after
            # six in a row it gives the target up and turns.
            for _ in range(8):
                if action != Action.MOVE_FORWARD or self._forward_ok(env):
                    break
                action = int(self.fbe.act(batch)[0])
            if action == Action.MOVE_FORWARD and not self._forward_ok(env):
                action = int(Action.TURN_LEFT)
                self.slot.prev_action = action      # not a blocked move for FBE's bookkeeping
            if action == Action.STOP:   # FBE saw a bit of the goal close by, or ran out of frontiers
                return self._follow(env, obs, "fbe_stop")
            self.mode = "look" if self.slot.mode == "spin" else "explore"
            return action
        finally:
            self.steps += 1


# -- registry -------------------------------------------------------------------------------------
EXPERTS: dict[str, type[Expert]] = {"shortest": ShortestExpert, "explore": ExploreExpert}


def expert_names() -> list[str]:
    return sorted(EXPERTS)


def make_expert(name: str, seed: int = 0, **options) -> Expert:
    """An expert by name ("shortest", "explore") with its options (ExploreExpert's keywords)."""
    if name not in EXPERTS:
        raise RimbenchError(f"unknown expert '{name}'; expected one of {', '.join(expert_names())}")
    return EXPERTS[name](seed=seed, **options)


# -- episodes -------------------------------------------------------------------------------------
PERTURBATIONS = (int(Action.MOVE_FORWARD), int(Action.TURN_LEFT), int(Action.TURN_RIGHT))


def _free(expert: Expert) -> bool:
    """Whether another action may replace the expert's: not in a look-around, while it walks
    into the success region or turns to face the goal."""
    return expert.mode not in ("look", "face", "inside")


def _driven_action(expert: Expert, driver, obs: dict, label: int, rng, expert_share: float,
                   out: dict) -> int:
    """DAgger: the learner's action on a free step (the expert's with probability
    expert_share), except a stop the expert would not make (counted in out["false_stops"])."""
    action = label
    wanted = int(driver.act(obs))
    if _free(expert) and rng.random() >= expert_share:
        if wanted == Action.STOP and label != Action.STOP:
            out["false_stops"] += 1
        else:
            action = wanted
    driver.executed(action)
    if action != label:
        expert.executed(action)
    return action


def _perturbed_action(expert: Expert, label: int, rng, perturb: float) -> int:
    """DART: with probability perturb on a free step, another move or turn than the label."""
    if label != Action.STOP and _free(expert) and rng.random() < perturb:
        action = int(rng.choice([a for a in PERTURBATIONS if a != label]))
        expert.executed(action)
        return action
    return label


def run_expert_episode(env, expert: Expert, episode_index: int,
                       on_step: Callable[[dict, dict, int, dict], None] | None = None,
                       seed: int | None = None, perturb: float = 0.0,
                       rng: np.random.Generator | None = None, driver=None,
                       expert_share: float = 1.0) -> dict:
    """Run one episode of `env` (episode `episode_index` of its set) with `expert`.

    on_step(obs, obs_info, action, info) is called after each step: obs is the observation the
    action was chosen from, obs_info the info that came with it, action the one executed, info
    what env.step returned after it. seed, when given, seeds the env's reset (its depth noise).

    perturb > 0 injects noise as in DART (Laskey et al. 2017): with that probability per step
    the env runs another move/turn than the expert's (never in a look-around, while it
    walks into the success region or turns to face the goal, never instead of stop), drawn
    from `rng`. ``labels`` keeps the
    expert's own choices, the training targets: a policy then also learns how the expert
    recovers from states off its path.

    Returns per step lists (``actions`` executed, ``labels`` the expert's choices,
    ``positions`` (x, y) and ``yaws`` of ``env.pose`` when the action was chosen,
    ``collided`` (a forward that left the pose unchanged), ``modes`` (what the expert was
    doing), ``act_seconds``) and the episode's outcome (``success``, ``spl``, ``soft_spl``,
    ``path_length``, ``distance_to_goal``, ``steps``, the final ``info``).

    driver (DAgger, Ross et al. 2011): a learner with ``act(obs) -> int`` and
    ``executed(action)``, shown every observation. Outside the expert's look-arounds, facing
    and walking inside, each step runs the learner's action, except with probability
    `expert_share` (drawn from `rng`) the expert's; the expert still labels every step from
    its own map of the trajectory driven. A learner's `stop` where the expert would not stop
    is not executed (the episode would end): the expert's action runs instead, and the step
    is a labelled negative (``false_stops`` counts them).
    """
    obs, info = env.reset(seed=seed, options={"episode_index": int(episode_index)})
    expert.reset(env, obs)
    episode = env.episode
    out = {"expert": expert.name, "episode_index": int(episode_index),
           "episode_id": episode.episode_id, "scene_id": episode.scene_id,
           "object_category": episode.object_category,
           "geodesic_distance": float(episode.info.get("geodesic_distance", info["distance_to_goal"])),
           "actions": [], "labels": [], "positions": [], "yaws": [], "collided": [], "modes": [],
           "act_seconds": []}
    if (perturb > 0 or driver is not None) and rng is None:
        raise ValueError("run_expert_episode: perturb > 0 or a driver needs an rng")
    out["false_stops"] = 0
    while True:
        x, y, yaw = env.pose
        t0 = time.perf_counter()
        label = action = int(expert.act(env, obs))
        out["act_seconds"].append(time.perf_counter() - t0)
        if driver is not None:
            action = _driven_action(expert, driver, obs, label, rng, expert_share, out)
        elif perturb > 0:
            action = _perturbed_action(expert, label, rng, perturb)
        out["labels"].append(label)
        obs_info = info
        next_obs, _, terminated, truncated, info = env.step(action)
        nx, ny, _ = env.pose
        out["actions"].append(action)
        out["positions"].append((x, y))
        out["yaws"].append(yaw)
        out["collided"].append(bool(action == Action.MOVE_FORWARD and math.hypot(nx - x, ny - y) < 1e-9))
        out["modes"].append(expert.mode)
        if on_step is not None:
            on_step(obs, obs_info, action, info)
        obs = next_obs
        if terminated or truncated:
            break
    x, y, yaw = env.pose
    out.update(final_position=(x, y), final_yaw=yaw, steps=len(out["actions"]),
               success=float(info["success"]), spl=float(info["spl"]),
               soft_spl=float(info["soft_spl"]), path_length=float(info["path_length"]),
               distance_to_goal=float(info["distance_to_goal"]),
               switch_reason=getattr(expert, "switch_reason", None),
               switch_step=getattr(expert, "switch_step", None), info=dict(info))
    return out
