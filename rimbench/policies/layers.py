"""Building blocks the learned models share: the observation token, the goal detector, the
step embedding, the transformer encoder, and `PolicyNet`, the models' common base.

- `ObservationEncoder`: the observation token o_t, a plain concatenation (no fusion layer) of
  depth -> Linear+ReLU (d/4), RGB -> Linear+ReLU (d/2), gps -> Linear (d/16),
  compass (cos, sin) -> Linear (d/16), goal -> Embedding (d/16), previous action ->
  Embedding(num_actions + 1) (d/16; id num_actions = "none" at step 0). For d = 512 this is
  the paper's 128/256/32/32/32/32 split; other d keep the same fractions (d must be a
  multiple of 16). With agent_pose=False the gps/compass slots are zeros.
- `GoalDetector` (goal_detector, beyond the paper): per-category presence and pixel fraction
  from the frozen features, supervised by the demos' semantic targets; the goal category's
  two scores are added to the goal slot.
- `goal_cells` (beyond the paper): where in the frame the goal is and how far
  (rimbench.policies.cells.goal_cell_features), through a Linear, added to the goal slot.
- `visit_map` (beyond the paper): the egocentric visit grid (rimbench.policies.visits),
  through a Linear, is added to the previous-action slot.
- `sinusoidal_embedding`: the step-index embedding added to o_t in the transformer models.
- `PositionalEncoderLayer` / `PositionalEncoder`: a post-LN transformer encoder layer (GELU,
  dropout) in which a position vector is added to the queries and keys, not the values, in
  every layer.
- `PolicyNet`: one inference step through `forward_window`, and the loss.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from rimbench.errors import RimbenchError
from rimbench.policies.cells import CELLS, goal_cell_features
from rimbench.policies.config import OPTIONAL_STEP_KEYS, STEP_KEYS, ModelConfig
from rimbench.policies.losses import combine_losses
from rimbench.policies.visits import FEATURES as VISIT_FEATURES


# ----------------------------------------------------------------------------- observation token

def sinusoidal_embedding(step: torch.Tensor, dim: int) -> torch.Tensor:
    """Transformer sinusoid of integer steps (...,) -> (..., dim): [sin(t w_i), cos(t w_i)]."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=step.device) / half)
    angles = step.to(torch.float32).unsqueeze(-1) * freqs
    return torch.cat([torch.sin(angles), torch.cos(angles)], dim=-1)


class GoalDetector(nn.Module):
    """Per-category presence logits and pixel fraction of the current frame, from the frozen
    RGB + depth features (an MLP; the demos' presence bits and areas are its targets).

    Why: the behaviour-cloned models barely use the goal (docs/results-objectnav-tiago.md,
    "The stop ignores the goal"): "is the goal in view, and how large" needs a product of goal and features that
    one stop step per demo does not teach. This head learns it from every demo step.
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        c = config
        self.categories = c.num_categories
        self.net = nn.Sequential(nn.Linear(c.rgb_dim + c.depth_dim, 2 * c.d_model), nn.ReLU(),
                                 nn.Linear(2 * c.d_model, 2 * c.num_categories))

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        presence, area = self.net(torch.cat([rgb, depth], dim=-1)).split(self.categories, dim=-1)
        return presence, torch.sigmoid(area)

    @staticmethod
    def goal_scores(presence: torch.Tensor, area: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """(…, C) twice and goal (…) -> (…, 2): [P(goal in view), sqrt(goal's pixel fraction)]
        (the root spreads the small areas of far objects)."""
        return GoalDetector.target_scores(torch.sigmoid(presence), area, goal)

    @staticmethod
    def target_scores(presence: torch.Tensor, area: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """The same two scores from presence probabilities (or ground-truth bits) (…, C)."""
        g = goal.unsqueeze(-1)
        p = presence.to(area.dtype).gather(-1, g)
        a = area.gather(-1, g).clamp_min(0.0).sqrt()
        return torch.cat([p, a], dim=-1)


class ObservationEncoder(nn.Module):
    """o_t = [depth | rgb | gps | compass | goal | prev_action] (widths d/4, d/2, 4 x d/16).
    With `goal_film` the [depth | rgb] slots are scaled and shifted per goal category; with
    `goal_detector` the goal slot also carries the goal's detected presence and area (the
    detector's outputs are detached: only its own loss trains it, so it stays a detector).

    `forward` returns (token, pose): `pose` is the d-dim vector with only the gps and compass
    slots filled (zeros elsewhere, all zeros with agent_pose=False); it is the observation's
    position in attention and the input of the visual-prediction query token.
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        c = config
        self.config = c
        s = c.small_width
        self.depth = nn.Sequential(nn.Linear(c.depth_dim, c.depth_width), nn.ReLU())
        self.rgb = nn.Sequential(nn.Linear(c.rgb_dim, c.rgb_width), nn.ReLU())
        self.gps = nn.Linear(2, s)
        self.compass = nn.Linear(2, s)
        self.goal = nn.Embedding(c.num_categories, s)
        self.prev_action = nn.Embedding(c.num_actions + 1, s)
        if c.goal_film:
            # FiLM (Perez et al., 2018) on [depth | rgb]: a per-goal scale and shift, so that
            # "is this the goal?" is one multiplication away; zero-initialised (starts as off)
            self.film = nn.Embedding(c.num_categories, 2 * (c.depth_width + c.rgb_width))
            nn.init.zeros_(self.film.weight)
        self.detector = GoalDetector(c) if c.goal_detector else None
        self.detection = nn.Linear(2, s) if c.goal_detector else None
        self.visits = nn.Linear(VISIT_FEATURES, s) if c.visit_map else None
        self.cells = nn.Linear(2 * CELLS, s) if c.goal_cells else None
        # slot offsets in the token
        self.visual_slice = slice(0, c.depth_width + c.rgb_width)                     # depth + rgb
        self.pose_slice = slice(c.depth_width + c.rgb_width, c.depth_width + c.rgb_width + 2 * s)

    def pose_embedding(self, gps: torch.Tensor, compass: torch.Tensor) -> torch.Tensor:
        """(…,2), (…,1) -> (…, 2 * d/16) embedded gps and compass (zeros without agent_pose)."""
        g = self.gps(gps)
        h = compass.squeeze(-1) if compass.shape[-1] == 1 else compass
        k = self.compass(torch.stack([torch.cos(h), torch.sin(h)], dim=-1))
        out = torch.cat([g, k], dim=-1)
        return out if self.config.agent_pose else torch.zeros_like(out)

    def pose_token(self, gps: torch.Tensor, compass: torch.Tensor) -> torch.Tensor:
        """d-dim vector: the pose slots filled, the rest zeros."""
        pe = self.pose_embedding(gps, compass)
        d = self.config.d_model
        before = self.pose_slice.start
        pad_l = pe.new_zeros(*pe.shape[:-1], before)
        pad_r = pe.new_zeros(*pe.shape[:-1], d - self.pose_slice.stop)
        return torch.cat([pad_l, pe, pad_r], dim=-1)

    def forward(self, obs: dict) -> tuple[torch.Tensor, torch.Tensor]:
        rgb, depth = obs["rgb"], obs["depth"]
        lead = rgb.shape[:-1]
        goal = obs["objectgoal"]
        while goal.dim() < len(lead):
            goal = goal.unsqueeze(-1)
        goal = goal.expand(*lead)
        pose = self.pose_embedding(obs["gps"], obs["compass"])
        visual = torch.cat([self.depth(depth), self.rgb(rgb)], dim=-1)
        if self.config.goal_film:
            scale, shift = self.film(goal).chunk(2, dim=-1)
            visual = visual * (1 + scale) + shift
        goal_slot = self.goal(goal)
        if self.detector is not None:
            goal_slot = goal_slot + self.detection(self.goal_scores(obs, goal))
        if self.cells is not None:
            if "cells" not in obs or "cell_depth" not in obs:
                raise RimbenchError("a goal_cells model needs `cells` and `cell_depth` in its "
                                    "inputs (rimbench.policies.cells)")
            goal_slot = goal_slot + self.cells(goal_cell_features(obs["cells"], obs["cell_depth"], goal))
        prev = obs["prev_action"]
        if not self.config.prev_action_input:
            prev = torch.full_like(prev, self.config.num_actions)     # the "none" token
        prev_slot = self.prev_action(prev)
        if self.visits is not None:
            if "visits" not in obs:
                raise RimbenchError("a visit_map model needs `visits` in its inputs "
                                    "(rimbench.policies.visits)")
            prev_slot = prev_slot + self.visits(obs["visits"])
        token = torch.cat([visual, pose, goal_slot, prev_slot], dim=-1)
        return token, self.pose_token(obs["gps"], obs["compass"])

    def goal_scores(self, obs: dict, goal: torch.Tensor) -> torch.Tensor:
        """(…, 2) [P(goal in view), sqrt(its pixel fraction)]: detected (detached, so only the
        detector's own loss trains it), or read from `sem_presence`/`sem_area` (ground truth)."""
        if self.config.detector_source == "ground-truth":
            if "sem_presence" not in obs or "sem_area" not in obs:
                raise RimbenchError("a ground-truth goal detector needs sem_presence/sem_area in the "
                                    "observation (the env's semantic frame)")
            return GoalDetector.target_scores(obs["sem_presence"], obs["sem_area"], goal)
        presence, area = self.detector(obs["rgb"], obs["depth"])
        return GoalDetector.goal_scores(presence.detach(), area.detach(), goal)

    def detection_outputs(self, obs: dict) -> dict:
        """{"det_presence", "det_area"} (…, C) for the detector's loss; {} without one."""
        if self.detector is None:
            return {}
        presence, area = self.detector(obs["rgb"], obs["depth"])
        return {"det_presence": presence, "det_area": area}

# ----------------------------------------------------------------------------- transformer

class PositionalEncoderLayer(nn.Module):
    """Post-LN encoder layer; `pos` is added to queries and keys only (DETR style).

    x = LN(x + Drop(Attn(q=x+pos, k=x+pos, v=x, mask)));  x = LN(x + Drop(FFN_GELU(x))).
    `attn_mask` is a bool (…, N, N) tensor, True = may attend.
    """

    def __init__(self, d: int, heads: int, ffn: int, dropout: float):
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(d, d)
        self.k = nn.Linear(d, d)
        self.v = nn.Linear(d, d)
        self.out = nn.Linear(d, d)
        self.attn_drop = nn.Dropout(dropout)
        self.drop1 = nn.Dropout(dropout)
        self.norm1 = nn.LayerNorm(d)
        self.ff = nn.Sequential(nn.Linear(d, ffn), nn.GELU(), nn.Dropout(dropout), nn.Linear(ffn, d))
        self.drop2 = nn.Dropout(dropout)
        self.norm2 = nn.LayerNorm(d)

    def forward(self, x: torch.Tensor, pos: torch.Tensor, attn_mask: torch.Tensor | None = None):
        B, N, D = x.shape
        H = self.heads
        qk_in = x + pos
        q = self.q(qk_in).view(B, N, H, D // H).transpose(1, 2)
        k = self.k(qk_in).view(B, N, H, D // H).transpose(1, 2)
        v = self.v(x).view(B, N, H, D // H).transpose(1, 2)
        scores = (q @ k.transpose(-2, -1)) / math.sqrt(D // H)
        if attn_mask is not None:
            m = attn_mask if attn_mask.dim() == 4 else attn_mask.unsqueeze(-3)
            scores = scores.masked_fill(~m, float("-inf"))
        att = self.attn_drop(torch.softmax(scores, dim=-1))
        y = (att @ v).transpose(1, 2).reshape(B, N, D)
        x = self.norm1(x + self.drop1(self.out(y)))
        return self.norm2(x + self.drop2(self.ff(x)))


class PositionalEncoder(nn.Module):
    def __init__(self, config: ModelConfig):
        super().__init__()
        self.layers = nn.ModuleList(
            PositionalEncoderLayer(config.d_model, config.heads, config.ffn, config.dropout)
            for _ in range(config.layers))

    def forward(self, x, pos, attn_mask=None):
        for layer in self.layers:
            x = layer(x, pos, attn_mask)
        return x


# ----------------------------------------------------------------------------- the models' base

def detach_state(state):
    """Detach a model state (tensor or tuple of tensors) for truncated BPTT."""
    if isinstance(state, torch.Tensor):
        return state.detach()
    if isinstance(state, (tuple, list)):
        return type(state)(detach_state(s) for s in state)
    return state


class PolicyNet(nn.Module):
    """What the three models share: one inference step through forward_window, the loss."""

    kind = ""             # set by @register_model (rimbench.policies.registry)
    state_batch_dim = 0   # the batch dimension of the memory tensor(s) (the GRU's is 1)

    def step(self, obs_t: dict, state):
        """One inference step: obs_t holds the step keys without T; -> (logits (B, A), state)."""
        batch = {k: obs_t[k].unsqueeze(1) for k in STEP_KEYS}
        batch.update({k: obs_t[k].unsqueeze(1) for k in OPTIONAL_STEP_KEYS if k in obs_t})
        batch["objectgoal"] = obs_t["objectgoal"]
        out = self.forward_window(batch, state, aux=False)
        return out["logits"][:, 0], out["state"]

    def loss(self, batch: dict, outputs: dict) -> dict[str, torch.Tensor]:
        return combine_losses(self.config, batch, outputs)
