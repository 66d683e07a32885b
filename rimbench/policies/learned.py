"""The learned policies `rim`, `gru` and `episodic` as rimbench policies.

Each wraps a behaviour-cloned checkpoint (rimbench.training.trainer) and the frozen encoder
its demonstrations were encoded with. Without a `checkpoint` argument the shipped cpu-small
checkpoint for the default benchmark is used (baselines/checkpoints/), so
`rimbench run --policy rim` works on a fresh install.

Per step and batch slot: encode RGB and depth with the frozen encoder, build the model's step
inputs (gps, compass, goal, previous action, step index), run one model step and take the
argmax. The collision rule of the reference card: if the last move/turn left the pose
unchanged, that action is masked and the next best is taken from the *same* logits (the model
is not run, the step counter and previous action do not advance); masks accumulate while
collisions continue and reset after a successful move (rimbench.policies.models.CollisionMask).

On a robot with a 2D lidar (the TIAGo++) the paper's real-robot rule also applies
(`LidarGuard`, reference card section 3): a predicted move_forward is not taken while the
lidar sees something in the robot's path closer than `lidar_guard` m (0.5); the next best
action is taken instead. The head camera, 1.2 m up and tilted 20 deg down, does not see the
floor within about 1.4 m, so low furniture right in front is invisible to the policy.
`lidar_guard=0` turns the rule off.

`own_stop=False` withholds the model's `stop` (the next best action is taken instead); the
evaluation's oracle stop (rimbench.tasks.evaluation) uses it to ask how far the navigation
alone gets.

`stop_threshold=tau` (default 0: plain argmax, the paper's rule) takes the argmax `stop` only
when its softmax probability is at least tau, else the next best action. With six actions an
argmax stop can win on a fifth of the mass when the moves split the rest (an unfamiliar
state); tau = 0.5 asks that stopping be likelier than all moves together.

`stop_gate=g` (default 0: off; beyond the paper) takes the argmax `stop` only while the
model's goal detector (a checkpoint trained with `--goal-detector`) gives P(goal category in
view) >= g for the current frame, else the next best action. The expert stops facing the
goal (94% of its stops see it), and the goal-blind models stop in front of any object; the
gate asks the stop to agree with the detector, a rule like the lidar guard.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from rimbench.errors import RimbenchError
from rimbench.io import file_sha256
from rimbench.policies.base import Policy, PolicyContext
from rimbench.resources import data_path
from rimbench.tasks.actions import Action


def shipped_checkpoint(name: str, benchmark: str = ""):
    """The default checkpoint NAME (e.g. 'rim-cpu-small') of a benchmark: the default
    benchmark's in baselines/checkpoints/, another's in baselines/checkpoints/BENCHMARK/
    (checkpoints are trained for one robot and camera; another benchmark's would run blind)."""
    from rimbench.tasks.benchmark import DEFAULT_BENCHMARK

    if benchmark and benchmark != DEFAULT_BENCHMARK:
        return data_path("baselines", "checkpoints", benchmark, f"{name}.safetensors")
    return data_path("baselines", "checkpoints", f"{name}.safetensors")


class LearnedPolicy(Policy):
    kind: ClassVar[str] = ""
    default_checkpoint: ClassVar[str] = ""

    def __init__(self, context: PolicyContext, checkpoint: str | None = None, encoder: str | None = None,
                 threads: int | None = None, lidar_guard: float = 0.5, own_stop: bool = True,
                 stop_threshold: float = 0.0, stop_gate: float = 0.0):
        import torch

        from rimbench.policies.encoders import load_encoder
        from rimbench.policies.models import CollisionMask, load_checkpoint

        super().__init__(context)
        # one thread by default: batch-1 steps gain nothing from more, and eval workers share cores
        torch.set_num_threads(int(threads or 1))
        path = checkpoint or shipped_checkpoint(self.default_checkpoint, context.benchmark)
        if checkpoint is None and not path.is_file():
            raise RimbenchError(f"no shipped {self.kind} checkpoint for benchmark "
                                f"{context.benchmark or 'objectnav-tiago'} ({path}); train one with "
                                f"`rimbench train --policy {self.kind}` and pass checkpoint=FILE")
        self.model = load_checkpoint(path, expected_kind=self.kind)
        self.checkpoint = str(path)
        self.checkpoint_sha256 = file_sha256(path)
        extra = getattr(self.model, "checkpoint_extra", {}) or {}
        demo_config = extra.get("demo_config", {})
        spec = encoder or demo_config.get("encoder") or "small-cnn"
        self.encoder = load_encoder(spec)
        want = demo_config.get("encoder_fingerprint")
        if encoder is None and want and want != self.encoder.fingerprint:
            raise RimbenchError(f"checkpoint {path} was trained on features of encoder {spec!r} "
                                f"{want}, but that encoder is now {self.encoder.fingerprint}")
        cfg = self.model.config
        if (cfg.rgb_dim, cfg.depth_dim) != (self.encoder.rgb_dim, self.encoder.depth_dim):
            raise RimbenchError(f"checkpoint {path} expects features {cfg.rgb_dim}/{cfg.depth_dim}, "
                                f"encoder {spec!r} gives {self.encoder.rgb_dim}/{self.encoder.depth_dim}")
        if cfg.num_categories != len(context.categories):
            raise RimbenchError(f"checkpoint {path} knows {cfg.num_categories} categories, the "
                                f"benchmark has {len(context.categories)}")
        self.num_envs = max(1, int(context.num_envs))
        self.mask = CollisionMask(self.num_envs)
        self.state = self.model.initial_state(self.num_envs)
        self.goal = np.zeros(self.num_envs, np.int64)
        self.step_index = np.zeros(self.num_envs, np.int64)
        self.prev_action = np.full(self.num_envs, cfg.num_actions, np.int64)   # "none"
        self.last_pose: list[np.ndarray | None] = [None] * self.num_envs
        self.last_logits = [None] * self.num_envs
        self.withheld = frozenset() if own_stop else frozenset({int(Action.STOP)})
        if not 0.0 <= float(stop_threshold) < 1.0:
            raise RimbenchError(f"stop_threshold={stop_threshold}: a probability in [0, 1)")
        self.stop_threshold = float(stop_threshold)
        if not 0.0 <= float(stop_gate) < 1.0:
            raise RimbenchError(f"stop_gate={stop_gate}: a probability in [0, 1)")
        if stop_gate > 0 and self.model.encoder.detector is None:
            raise RimbenchError(f"stop_gate={stop_gate}: checkpoint {path} has no goal detector "
                                f"(train it with --goal-detector)")
        self.stop_gate = float(stop_gate)
        self.goal_seen = [True] * self.num_envs     # the gate's verdict on each slot's last frame
        if lidar_guard < 0:
            raise RimbenchError(f"lidar_guard={lidar_guard}: a distance in metres, 0 for off")
        self.guard = None
        if lidar_guard > 0 and context.lidar_angles:
            self.guard = LidarGuard(context.lidar_angles, context.robot_radius, lidar_guard, self.num_envs)
            self.needs = frozenset({"lidar"})
        self.ground_truth_goal = cfg.goal_detector and cfg.detector_source == "ground-truth"
        if self.ground_truth_goal:   # privileged: reads the semantic frame, as FBE does
            self.needs = self.needs | {"semantic"}

    def executed(self, index: int, action: int) -> None:
        """Slot `index` ran `action` rather than the one act() chose (a DAgger collector's
        expert step or overridden stop): the next step's previous-action input is it."""
        self.prev_action[index] = int(action)

    def identity(self) -> dict:
        return {"checkpoint": self.checkpoint, "checkpoint_sha256": self.checkpoint_sha256,
                "encoder": self.encoder.name, "encoder_fingerprint": self.encoder.fingerprint}

    def _grow(self, batch: int) -> None:
        """More env slots than the context said: extend the per-slot state."""
        while self.num_envs < batch:
            self.num_envs += 1
            self.mask.blocked.append(set())
            self.mask.last_action.append(None)
            self.goal = np.append(self.goal, 0)
            self.step_index = np.append(self.step_index, 0)
            self.prev_action = np.append(self.prev_action, self.model.config.num_actions)
            self.last_pose.append(None)
            self.last_logits.append(None)
            self.goal_seen.append(True)
            if self.guard is not None:
                self.guard.turn.append(None)
        self.state = _concat_state(self.model, self.state, batch)

    def reset(self, index: int, objectgoal: int, seed: int | None = None) -> None:
        if index >= self.num_envs:
            self._grow(index + 1)
        self.state = self.model.reset_state(self.state, index)
        self.mask.reset(index)
        if self.guard is not None:
            self.guard.turn[index] = None
        self.goal[index] = int(objectgoal)
        self.step_index[index] = 0
        self.prev_action[index] = self.model.config.num_actions
        self.last_pose[index] = None
        self.last_logits[index] = None
        self.goal_seen[index] = True

    def act(self, observations: dict[str, np.ndarray]) -> np.ndarray:
        import torch

        from rimbench.policies.models import CollisionMask

        gps = np.asarray(observations["gps"], np.float32).reshape(-1, 2)
        compass = np.asarray(observations["compass"], np.float32).reshape(-1, 1)
        batch = len(gps)
        if batch > self.num_envs:
            self._grow(batch)
        actions = np.zeros(batch, np.int64)
        run = []
        for i in range(batch):
            pose = np.array([gps[i, 0], gps[i, 1], compass[i, 0]])
            if self.last_pose[i] is not None and self.last_logits[i] is not None:
                moved = CollisionMask.pose_changed(self.last_pose[i], pose)
                if self.mask.record(i, moved):     # collision: next best from the same logits
                    actions[i] = self.mask.choose(i, self.last_logits[i],
                                                  self._withheld(self.last_logits[i], self.goal_seen[i]))
                    continue
            self.last_pose[i] = pose
            run.append(i)
        if run:
            idx = np.asarray(run)
            rgb, depth = self.encoder.encode(np.asarray(observations["rgb"])[idx],
                                             np.asarray(observations["depth"], np.float32)[idx])
            obs_t = {"rgb": torch.from_numpy(rgb), "depth": torch.from_numpy(depth),
                     "gps": torch.from_numpy(gps[idx]), "compass": torch.from_numpy(compass[idx]),
                     "prev_action": torch.from_numpy(self.prev_action[idx]),
                     "step": torch.from_numpy(self.step_index[idx]),
                     "objectgoal": torch.from_numpy(self.goal[idx])}
            if self.ground_truth_goal:
                from rimbench.training.targets import semantic_targets

                if "semantic" not in observations:
                    raise RimbenchError(f"checkpoint {self.checkpoint} reads the ground-truth goal: "
                                        "make the env with semantic=True")
                presence, area = semantic_targets(np.asarray(observations["semantic"])[idx],
                                                  self.model.config.num_categories)
                obs_t["sem_presence"] = torch.from_numpy(presence.astype(np.float32))
                obs_t["sem_area"] = torch.from_numpy(area)
            dim = self.model.state_batch_dim
            sub = _select_state(self.state, idx, dim)
            with torch.no_grad():
                logits, new = self.model.step(obs_t, sub)
                seen = self._goal_in_view(obs_t)
            self.state = _assign_state(self.state, idx, new, dim)
            for k, i in enumerate(run):
                self.last_logits[i] = logits[k].clone()
                self.goal_seen[i] = bool(seen[k])
                withheld = self._withheld(logits[k], self.goal_seen[i])
                actions[i] = self.mask.choose(i, logits[k], withheld)
                if self.guard is not None:
                    actions[i] = self.guard.filter(i, int(actions[i]), observations["lidar"][i],
                                                   logits[k], self.mask, withheld)
                self.prev_action[i] = actions[i]
                self.step_index[i] += 1
        return actions

    def _goal_in_view(self, obs_t: dict) -> np.ndarray:
        """Per row of obs_t: does the stop gate pass (always, without a gate)?"""
        if self.stop_gate <= 0:
            return np.ones(len(obs_t["rgb"]), bool)
        p = self.model.encoder.goal_scores(obs_t, obs_t["objectgoal"])[:, 0]
        return (p >= self.stop_gate).numpy()

    def _withheld(self, logits, goal_seen: bool = True) -> frozenset[int]:
        """The actions not to take from these logits: the withheld stop (own_stop=False), a
        stop below the stop threshold, or a stop the gate refuses (goal not detected)."""
        import torch

        stop = int(Action.STOP)
        if stop in self.withheld:
            return self.withheld
        if not goal_seen:
            return self.withheld | {stop}
        if self.stop_threshold > 0 and float(torch.softmax(logits.float(), -1)[stop]) < self.stop_threshold:
            return self.withheld | {stop}
        return self.withheld


class LidarGuard:
    """Vetoes move_forward while the 2D lidar sees an obstacle in the robot's path.

    A return counts when it lies ahead, within the footprint's half-width of the heading
    line, closer than `range_m` (measured from the lidar, along the heading). On a veto the
    next best action is taken from the same logits; while the vetoes go on, the turn first
    chosen is kept, so the robot turns away from the obstacle instead of swinging between
    left and right (the model tends to want forward again after each turn).
    """

    def __init__(self, angles, radius: float, range_m: float = 0.5, num_envs: int = 1):
        a = np.asarray(angles, np.float64)
        self.cos, self.sin = np.cos(a), np.sin(a)
        self.radius, self.range_m = float(radius), float(range_m)
        self.turn: list[int | None] = [None] * num_envs

    def blocked(self, ranges) -> bool:
        r = np.asarray(ranges, np.float64)
        ahead = np.isfinite(r) & (self.cos > 0)
        along, across = r[ahead] * self.cos[ahead], r[ahead] * self.sin[ahead]
        return bool(((along < self.range_m) & (np.abs(across) < self.radius)).any())

    def filter(self, index: int, action: int, ranges, logits, mask,
               withheld: frozenset[int] = frozenset()) -> int:
        """The action to take instead of `action` (chosen by `mask` from `logits`, never one
        of `withheld`)."""
        if not self.blocked(ranges):
            self.turn[index] = None
            return action
        if action != Action.MOVE_FORWARD:
            return action
        keep = self.turn[index]
        if keep is not None and keep not in mask.blocked[index]:
            mask.last_action[index] = keep
            return keep
        action = mask.choose(index, logits, also=withheld | {int(Action.MOVE_FORWARD)})
        self.turn[index] = action if action in (Action.TURN_LEFT, Action.TURN_RIGHT) else None
        return action


# -- per-slot model state: a tensor (B, ...) or a tuple of them (the episodic history) ---------

def _select_state(state, idx, dim: int):
    import torch

    index = torch.as_tensor(idx, dtype=torch.long)
    if isinstance(state, tuple):
        return tuple(s.index_select(0, index) for s in state)
    return state.index_select(dim, index)


def _assign_state(state, idx, new, dim: int):
    """Write the new state of slots idx back; the episodic history may have grown by one."""
    import torch

    index = torch.as_tensor(idx, dtype=torch.long)
    if isinstance(state, tuple):
        out = []
        for old, upd in zip(state, new):
            if upd.shape[1] > old.shape[1]:   # grown history: pad everyone, others invalid
                pad = upd.shape[1] - old.shape[1]
                old = torch.cat([old, old.new_zeros(old.shape[0], pad, *old.shape[2:])], 1)
            old = old.clone()
            old[index] = upd
            out.append(old)
        return tuple(out)
    return state.index_copy(dim, index, new)


def _concat_state(model, state, batch: int):
    import torch

    extra = batch - (state[0].shape[0] if isinstance(state, tuple) else state.shape[model.state_batch_dim])
    if extra <= 0:
        return state
    init = model.initial_state(extra)
    if isinstance(state, tuple):
        out = []
        for s, e in zip(state, init):
            if e.shape[1] < s.shape[1]:
                e = torch.cat([e, e.new_zeros(extra, s.shape[1] - e.shape[1], *e.shape[2:])], 1)
            out.append(torch.cat([s, e], 0))
        return tuple(out)
    return torch.cat([state, init], model.state_batch_dim)


class RIMPolicy(LearnedPolicy):
    name = "rim"
    kind = "rim"
    default_checkpoint = "rim-cpu-small"


class GRUPolicy(LearnedPolicy):
    name = "gru"
    kind = "gru"
    default_checkpoint = "gru-cpu-small"


class EpisodicPolicy(LearnedPolicy):
    name = "episodic"
    kind = "episodic"
    default_checkpoint = "episodic-cpu-small"
