"""The learned policies `rim`, `gru` and `episodic` as rimbench policies.

Each wraps a behaviour-cloned checkpoint (rimbench.training.trainer) and the frozen encoder
its demonstrations were encoded with; without a `checkpoint` argument the shipped cpu-small
checkpoint of the benchmark is used (baselines/checkpoints/).

Per step and batch slot: encode RGB and depth, run one model step on them with gps, compass,
goal, previous action and step index, take the best action the rules allow
(rimbench.policies.inference):
- the collision rule: a move/turn that left the pose unchanged is masked and the next best is
  taken from the *same* logits (the model is not run, step and previous action do not advance);
- `lidar_guard` (m, 0.5; 0 off), on a robot with a 2D lidar (the TIAGo++): no move_forward
  while the lidar sees something in the path closer than that (the paper's real-robot rule;
  the head camera does not see the floor within about 1.4 m);
- `own_stop=False` withholds the model's stop (the evaluation's oracle stop uses it);
- `stop_threshold=tau` (0: plain argmax) takes an argmax stop only with softmax mass >= tau;
- `stop_gate=g` (0: off) takes an argmax stop only while the model's goal detector (a
  checkpoint trained with `--goal-detector`) gives P(goal in view) >= g;
- `stop_area=a` (0: off) takes an argmax stop only while that detector puts the goal's pixel
  fraction at >= a: a goal in view may still be metres away, and a near one fills more of
  the frame (objectnav-habitat demos: median 0.10 at the expert's stop, 0.008 where the
  goal is seen from more than 2 m);
- `stop_near=d` (m, 0: off), on a goal-cells checkpoint, takes an argmax stop only while a
  cell where the goal's share is >= NEAR_SHARE has a median depth <= d: the area rule
  guesses nearness, the cells measure it (objectnav-habitat demos, the shipped head's cells
  at the expert's stop: median 0.75 m, 90% within 1.3 m; five steps before it, 1.4 m);
- `sample=True` draws each move from the model's softmax (over the actions the rules
  allow, stop excluded) instead of taking the argmax, close to Habitat-web's and PIRLNav's
  behaviour-cloning evaluation (`act(..., deterministic=False)`), which samples stop too; a
  stop is taken only where it is the argmax. Each episode draws from its own generator
  seeded with the episode's policy seed, so a run stays reproducible;
- `sample_stop=True` (with `sample`) draws the stop too, wherever it is allowed: with a
  stop gate, only while the detector sees the goal;
- `no_reversal=True` never undoes a turn: after a turn the opposite one is not taken until
  the base has moved forward (`CollisionMask`).

A checkpoint may recommend its inference rules (`extra["inference"]`, written by
`set_inference_defaults`, e.g. {"sample": true, "stop_gate": 0.5} for the recipe it was
chosen with); a rule the caller leaves at None takes the checkpoint's value, else the
defaults above (the paper's plain argmax).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch

from rimbench.errors import RimbenchError
from rimbench.io import file_sha256
from rimbench.policies.base import Policy, PolicyContext, episode_rng
from rimbench.policies.cells import (depth_cells, from_uint8, goal_nearest, load_cell_detector,
                                     semantic_cells, to_uint8)
from rimbench.policies.checkpoint import load_checkpoint, update_checkpoint_extra
from rimbench.policies.encoders import load_encoder
from rimbench.policies.inference import (CollisionMask, LidarGuard, assign_state, extend_state,
                                         select_state)
from rimbench.policies.visits import VisitGrid
from rimbench.resources import data_path
from rimbench.tasks.actions import Action
from rimbench.tasks.benchmark import DEFAULT_BENCHMARK, recorded_camera
from rimbench.tasks.targets import semantic_targets


def shipped_checkpoint(name: str, benchmark: str = ""):
    """The default checkpoint NAME (e.g. 'rim-cpu-small') of a benchmark, in
    baselines/checkpoints/BENCHMARK/ (checkpoints are trained for one robot and camera;
    another benchmark's would run blind). The files directly in baselines/checkpoints/ are
    objectnav-tiago's first, paper-recipe checkpoints, run only when named."""
    return data_path("baselines", "checkpoints", benchmark or DEFAULT_BENCHMARK, f"{name}.safetensors")


# The inference rules a caller or a checkpoint may set, with their built-in defaults (the
# paper's: plain argmax, own stop, the real-robot lidar guard at 0.5 m).
INFERENCE_DEFAULTS = {"lidar_guard": 0.5, "stop_threshold": 0.0, "stop_gate": 0.0, "stop_area": 0.0,
                      "stop_near": 0.0, "sample": False, "sample_stop": False, "no_reversal": False}
# stop_near's "the goal is in this cell": a tenth of its pixels (the shipped head's cells show
# the goal at 76% of the expert's stops at this share, 61% at a quarter)
NEAR_SHARE = 0.1


def set_inference_defaults(path, **rules) -> None:
    """Record in checkpoint `path` the inference rules it is meant to run with (rules at None
    are removed), rewriting the file atomically with its tensors unchanged."""
    unknown = sorted(set(rules) - set(INFERENCE_DEFAULTS))
    if unknown:
        raise RimbenchError(f"unknown inference rule(s) {unknown}; known: {', '.join(INFERENCE_DEFAULTS)}")
    update_checkpoint_extra(path, inference={k: v for k, v in rules.items() if v is not None} or None)


@dataclass
class SlotStates:
    """What a learned policy carries per env slot between steps, grown and reset together."""

    none_action: int              # the previous-action input of an episode's first step
    goal: np.ndarray              # (N,) int64 goal category
    step_index: np.ndarray        # (N,) int64 model steps taken (not counting collisions)
    prev_action: np.ndarray       # (N,) int64 the previous-action input of the next step
    last_pose: list               # (x, y, heading) when the model last ran, or None
    last_logits: list             # the model's last logits (a collision re-chooses from them)
    goal_seen: list               # the stop gate's verdict on the slot's last frame
    visits: list                  # VisitGrid: where the episode's model steps stood

    @classmethod
    def create(cls, num_envs: int, none_action: int) -> "SlotStates":
        return cls(none_action, np.zeros(num_envs, np.int64), np.zeros(num_envs, np.int64),
                   np.full(num_envs, none_action, np.int64), [None] * num_envs,
                   [None] * num_envs, [True] * num_envs, [VisitGrid() for _ in range(num_envs)])

    def __len__(self) -> int:
        return len(self.goal)

    def grow(self, num_envs: int) -> None:
        extra = num_envs - len(self)
        if extra <= 0:
            return
        self.goal = np.concatenate([self.goal, np.zeros(extra, np.int64)])
        self.step_index = np.concatenate([self.step_index, np.zeros(extra, np.int64)])
        self.prev_action = np.concatenate([self.prev_action, np.full(extra, self.none_action, np.int64)])
        self.last_pose += [None] * extra
        self.last_logits += [None] * extra
        self.goal_seen += [True] * extra
        self.visits += [VisitGrid() for _ in range(extra)]

    def reset(self, index: int, goal: int) -> None:
        self.goal[index] = goal
        self.step_index[index] = 0
        self.prev_action[index] = self.none_action
        self.last_pose[index] = None
        self.last_logits[index] = None
        self.goal_seen[index] = True
        self.visits[index].reset()


class LearnedPolicy(Policy):
    """The policy of one model kind: `class RIMPolicy(LearnedPolicy, kind="rim")`."""

    kind: ClassVar[str] = ""
    SAMPLE_SALT: ClassVar[int] = 7    # an episode's sampling stream, apart from other policies'

    def __init_subclass__(cls, kind: str = "", **kwargs):
        super().__init_subclass__(**kwargs)
        if kind:
            cls.name = cls.kind = kind

    def __init__(self, context: PolicyContext, checkpoint: str | None = None, encoder: str | None = None,
                 threads: int | None = None, lidar_guard: float | None = None, own_stop: bool = True,
                 stop_threshold: float | None = None, stop_gate: float | None = None,
                 stop_area: float | None = None, stop_near: float | None = None,
                 sample: bool | None = None, sample_stop: bool | None = None, no_reversal: bool | None = None):

        super().__init__(context)
        # one thread by default: batch-1 steps gain nothing from more, and eval workers share cores
        self.threads = int(threads or 1)
        torch.set_num_threads(self.threads)
        self._load(context, checkpoint, encoder)
        rules = self._inference_rules(lidar_guard=lidar_guard, stop_threshold=stop_threshold,
                                      stop_gate=stop_gate, stop_area=stop_area, stop_near=stop_near, sample=sample,
                                      sample_stop=sample_stop, no_reversal=no_reversal)
        lidar_guard, stop_threshold = rules["lidar_guard"], rules["stop_threshold"]
        stop_gate, sample = rules["stop_gate"], rules["sample"]
        cfg = self.model.config
        self.num_envs = max(1, int(context.num_envs))
        self.no_reversal = bool(rules["no_reversal"])
        self.sample_stop = bool(rules["sample_stop"])     # acts only with sample (an argmax draws nothing)
        self.mask = CollisionMask(self.num_envs, context.forward_step, context.turn_angle_deg,
                                  self.no_reversal, self.sample_stop)
        self.state = self.model.initial_state(self.num_envs)
        self.slots = SlotStates.create(self.num_envs, cfg.num_actions)   # "none" before step 0
        self.withheld = frozenset() if own_stop else frozenset({int(Action.STOP)})
        if not 0.0 <= float(stop_threshold) < 1.0:
            raise RimbenchError(f"stop_threshold={stop_threshold}: a probability in [0, 1)")
        self.stop_threshold = float(stop_threshold)
        for name in ("stop_gate", "stop_area"):
            value = rules[name]
            if not 0.0 <= float(value) < 1.0:
                raise RimbenchError(f"{name}={value}: a fraction in [0, 1)")
            if value > 0 and self.model.encoder.detector is None:
                raise RimbenchError(f"{name}={value}: checkpoint {self.checkpoint} has no goal "
                                    f"detector (train it with --goal-detector)")
        self.stop_gate, self.stop_area = float(stop_gate), float(rules["stop_area"])
        self.stop_near = float(rules["stop_near"])
        if self.stop_near < 0:
            raise RimbenchError(f"stop_near={self.stop_near}: a distance in metres, 0 for off")
        if self.stop_near > 0 and not cfg.goal_cells:
            raise RimbenchError(f"stop_near={self.stop_near}: checkpoint {self.checkpoint} has no "
                                f"goal cells (train it on demos with cells)")
        self.sample = bool(sample)
        if lidar_guard < 0:
            raise RimbenchError(f"lidar_guard={lidar_guard}: a distance in metres, 0 for off")
        self.guard = None
        if lidar_guard > 0 and context.lidar_angles:
            self.guard = LidarGuard(context.lidar_angles, context.robot_radius, lidar_guard, self.num_envs)
            self.needs = frozenset({"lidar"})
        self.ground_truth_goal = cfg.goal_detector and cfg.detector_source == "ground-truth"
        self.ground_truth_cells = cfg.goal_cells and cfg.cell_source == "ground-truth"
        if self.ground_truth_goal or self.ground_truth_cells:   # privileged: the semantic frame, as FBE's
            self.needs = self.needs | {"semantic"}

    def _load(self, context: PolicyContext, checkpoint: str | None, encoder: str | None) -> None:
        """The model and its frozen encoder, checked against each other and the benchmark."""

        path = checkpoint or shipped_checkpoint(f"{self.kind}-cpu-small", context.benchmark)
        if checkpoint is None and not path.is_file():
            raise RimbenchError(f"no shipped {self.kind} checkpoint for benchmark "
                                f"{context.benchmark or 'objectnav-tiago'} ({path}); train one with "
                                f"`rimbench train --policy {self.kind}` and pass checkpoint=FILE")
        # an inference copy: its state (RIM's M_0 is computed from weights) then carries no
        # autograd graph, which would also stop it pickling into `--policy-in-workers` workers
        self.model = load_checkpoint(path, expected_kind=self.kind).requires_grad_(False)
        self.checkpoint = str(path)
        self.checkpoint_sha256 = file_sha256(path)
        extra = getattr(self.model, "checkpoint_extra", {}) or {}
        demo_config = extra.get("demo_config", {})
        # the camera its demos were rendered with (evaluate() compares it with its own); none
        # for a checkpoint not trained on a demo folder
        self.training_camera = (recorded_camera(demo_config.get("camera"),
                                                demo_config.get("benchmark")) if demo_config else None)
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
        self.cell_detector = None
        if cfg.goal_cells and cfg.cell_source == "learned":   # the head its demos were made with
            self.cell_detector = load_cell_detector(
                demo_config.get("cell_head") or None, self.encoder,
                expect=(demo_config.get("cell_head_fingerprint"), f"checkpoint {path}"))

    def _inference_rules(self, **given) -> dict:
        """Each rule as given, else as the checkpoint recommends, else the built-in default;
        `self.recommended` keeps the checkpoint's rules that were applied (for run.json)."""
        extra = getattr(self.model, "checkpoint_extra", {}) or {}
        recommended = extra.get("inference") or {}
        if not isinstance(recommended, dict) or set(recommended) - set(INFERENCE_DEFAULTS):
            raise RimbenchError(f"checkpoint {self.checkpoint}: bad inference rules {recommended!r} "
                                f"(known: {', '.join(INFERENCE_DEFAULTS)})")
        rules, self.recommended = {}, {}
        for name, default in INFERENCE_DEFAULTS.items():
            if given[name] is not None:
                rules[name] = given[name]
            elif name in recommended:
                rules[name] = self.recommended[name] = recommended[name]
            else:
                rules[name] = default
        return rules

    def executed(self, index: int, action: int) -> None:
        """Slot `index` ran `action` rather than the one act() chose (a DAgger collector's
        expert step or overridden stop): the next step's previous-action input is it, and
        the collision rule judges the next pose against it (a turn the expert ran instead of
        the chosen move_forward is not a blocked move)."""
        self.slots.prev_action[index] = int(action)
        self.mask.last_action[index] = int(action)

    def identity(self) -> dict:
        out = {"checkpoint": self.checkpoint, "checkpoint_sha256": self.checkpoint_sha256,
               "encoder": self.encoder.name, "encoder_fingerprint": self.encoder.fingerprint}
        if self.recommended:   # only then: run.json files of checkpoints without them stay as they were
            out["inference"] = dict(self.recommended)
        return out

    def __setstate__(self, state: dict) -> None:
        """Unpickled in an eval worker (runners.run_in_workers): the threads it was made with."""
        self.__dict__.update(state)
        torch.set_num_threads(self.threads)

    def _grow(self, batch: int) -> None:
        """More env slots than the context said: extend the per-slot state."""

        self.num_envs = max(self.num_envs, batch)
        self.slots.grow(self.num_envs)
        self.mask.grow(self.num_envs)
        if self.guard is not None:
            self.guard.grow(self.num_envs)
        self.state = extend_state(self.model, self.state, batch)

    def reset(self, index: int, objectgoal: int, seed: int | None = None) -> None:
        if index >= self.num_envs:
            self._grow(index + 1)
        self.state = self.model.reset_state(self.state, index)
        self.mask.reset(index)
        if self.sample:
            self.mask.rngs[index] = episode_rng(self.context, index, seed, salt=self.SAMPLE_SALT)
        if self.guard is not None:
            self.guard.reset(index)
        self.slots.reset(index, int(objectgoal))

    def act(self, observations: dict[str, np.ndarray]) -> np.ndarray:

        gps = np.asarray(observations["gps"], np.float32).reshape(-1, 2)
        compass = np.asarray(observations["compass"], np.float32).reshape(-1, 1)
        batch = len(gps)
        if batch > self.num_envs:
            self._grow(batch)
        slots = self.slots
        actions = np.zeros(batch, np.int64)
        run = []
        for i in range(batch):
            pose = np.array([gps[i, 0], gps[i, 1], compass[i, 0]])
            if slots.last_pose[i] is not None and slots.last_logits[i] is not None:
                # blocked (under half its command): next best from the same logits
                if self.mask.record_pose(i, slots.last_pose[i], pose):
                    logits = slots.last_logits[i]
                    actions[i] = self.mask.choose(i, logits, self._withheld(logits, slots.goal_seen[i]))
                    continue
            slots.last_pose[i] = pose
            run.append(i)
        if not run:
            return actions
        idx = np.asarray(run)
        obs_t = self._step_inputs(observations, idx, gps, compass)
        dim = self.model.state_batch_dim
        with torch.no_grad():
            logits, new = self.model.step(obs_t, select_state(self.state, idx, dim))
            seen = self._goal_in_view(obs_t)
        self.state = assign_state(self.state, idx, new, dim)
        for k, i in enumerate(run):
            slots.last_logits[i] = logits[k].clone()
            slots.goal_seen[i] = bool(seen[k])
            withheld = self._withheld(logits[k], slots.goal_seen[i])
            actions[i] = self.mask.choose(i, logits[k], withheld)
            if self.guard is not None:
                actions[i] = self.guard.filter(i, int(actions[i]), observations["lidar"][i],
                                               logits[k], self.mask, withheld)
            slots.prev_action[i] = actions[i]
            slots.step_index[i] += 1
        return actions

    def _step_inputs(self, observations: dict, idx: np.ndarray, gps: np.ndarray,
                     compass: np.ndarray) -> dict:
        """The model's step inputs (PolicyNet.step) for slots idx."""
        frames = (np.asarray(observations["rgb"])[idx], np.asarray(observations["depth"], np.float32)[idx])
        if self.cell_detector is not None:
            rgb, depth, cells = self.cell_detector.detect(*frames)
        else:
            rgb, depth = self.encoder.encode(*frames)
        obs_t = {"rgb": torch.from_numpy(rgb), "depth": torch.from_numpy(depth),
                 "gps": torch.from_numpy(gps[idx]), "compass": torch.from_numpy(compass[idx]),
                 "prev_action": torch.from_numpy(self.slots.prev_action[idx]),
                 "step": torch.from_numpy(self.slots.step_index[idx]),
                 "objectgoal": torch.from_numpy(self.slots.goal[idx])}
        if self.model.config.visit_map:   # the pose of each model step, as in training
            obs_t["visits"] = torch.from_numpy(np.stack(
                [self.slots.visits[i].step(gps[i], compass[i, 0]) for i in idx]))
        if self.ground_truth_goal or self.ground_truth_cells:
            if "semantic" not in observations:
                raise RimbenchError(f"checkpoint {self.checkpoint} reads the ground-truth goal: "
                                    "make the env with semantic=True")
            semantic = np.asarray(observations["semantic"])[idx]
        if self.ground_truth_goal:
            presence, area = semantic_targets(semantic, self.model.config.num_categories)
            obs_t["sem_presence"] = torch.from_numpy(presence.astype(np.float32))
            obs_t["sem_area"] = torch.from_numpy(area)
        if self.model.config.goal_cells:   # quantised as the demos store them
            if self.ground_truth_cells:
                cells = semantic_cells(semantic, self.model.config.num_categories)
            obs_t["cells"] = torch.from_numpy(from_uint8(to_uint8(cells)))
            obs_t["cell_depth"] = torch.from_numpy(from_uint8(to_uint8(
                depth_cells(frames[1], self.context.camera.depth_range[1]))))
        return obs_t

    def _goal_in_view(self, obs_t: dict) -> np.ndarray:
        """Per row of obs_t: do the stop gate, the area rule and the near rule pass (always,
        without them)?"""
        seen = np.ones(len(obs_t["rgb"]), bool)
        if self.stop_gate > 0 or self.stop_area > 0:
            scores = self.model.encoder.goal_scores(obs_t, obs_t["objectgoal"])   # [P, sqrt(area)]
            seen &= ((scores[:, 0] >= self.stop_gate) & (scores[:, 1] ** 2 >= self.stop_area)).numpy()
        if self.stop_near > 0:
            seen &= goal_nearest(obs_t["cells"], obs_t["cell_depth"], obs_t["objectgoal"],
                                 self.context.camera.depth_range[1], NEAR_SHARE).numpy() <= self.stop_near
        return seen

    def _withheld(self, logits, goal_seen: bool = True) -> frozenset[int]:
        """The actions not to take from these logits: the withheld stop (own_stop=False), a
        stop below the stop threshold, or a stop the gate refuses (goal not detected)."""
        stop = int(Action.STOP)
        if stop in self.withheld:
            return self.withheld
        if not goal_seen:
            return self.withheld | {stop}
        if self.stop_threshold > 0 and float(torch.softmax(logits.float(), -1)[stop]) < self.stop_threshold:
            return self.withheld | {stop}
        return self.withheld


class RIMPolicy(LearnedPolicy, kind="rim"):
    pass


class GRUPolicy(LearnedPolicy, kind="gru"):
    pass


class EpisodicPolicy(LearnedPolicy, kind="episodic"):
    pass
