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
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from rimbench.errors import RimbenchError
from rimbench.policies.base import Policy, PolicyContext
from rimbench.resources import data_path


def shipped_checkpoint(name: str):
    """baselines/checkpoints/NAME.safetensors (e.g. 'rim-cpu-small')."""
    return data_path("baselines", "checkpoints", f"{name}.safetensors")


class LearnedPolicy(Policy):
    kind: ClassVar[str] = ""
    default_checkpoint: ClassVar[str] = ""

    def __init__(self, context: PolicyContext, checkpoint: str | None = None, encoder: str | None = None,
                 threads: int | None = None):
        import torch

        from rimbench.policies.encoders import load_encoder
        from rimbench.policies.models import CollisionMask, load_checkpoint

        super().__init__(context)
        # one thread by default: batch-1 steps gain nothing from more, and eval workers share cores
        torch.set_num_threads(int(threads or 1))
        path = checkpoint or shipped_checkpoint(self.default_checkpoint)
        if checkpoint is None and not path.is_file():
            raise RimbenchError(f"no shipped checkpoint {path}; train one with `rimbench train "
                                f"--policy {self.kind}` and pass checkpoint=FILE")
        self.model = load_checkpoint(path, expected_kind=self.kind)
        self.checkpoint = str(path)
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
        self.state = _concat_state(self.model, self.state, batch)

    def reset(self, index: int, objectgoal: int) -> None:
        if index >= self.num_envs:
            self._grow(index + 1)
        self.state = self.model.reset_state(self.state, index)
        self.mask.reset(index)
        self.goal[index] = int(objectgoal)
        self.step_index[index] = 0
        self.prev_action[index] = self.model.config.num_actions
        self.last_pose[index] = None
        self.last_logits[index] = None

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
                    actions[i] = self.mask.choose(i, self.last_logits[i])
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
            dim = self.model.state_batch_dim
            sub = _select_state(self.state, idx, dim)
            with torch.no_grad():
                logits, new = self.model.step(obs_t, sub)
            self.state = _assign_state(self.state, idx, new, dim)
            for k, i in enumerate(run):
                self.last_logits[i] = logits[k].clone()
                actions[i] = self.mask.choose(i, logits[k])
                self.prev_action[i] = actions[i]
                self.step_index[i] += 1
        return actions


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
