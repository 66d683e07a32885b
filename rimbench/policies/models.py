"""Shared pieces of the learned ObjectNav models (RIM and its two baselines).

Everything follows section 2 of the reference card; the models scale only through
`ModelConfig` (see `CONFIGS`).

- `ModelConfig` / `CONFIGS`: one visible set of hyper-parameters ("paper", "cpu-small", "tiny").
- `ObservationEncoder`: the observation token o_t, a plain concatenation (no fusion layer) of
  depth -> Linear+ReLU (d/4), RGB -> Linear+ReLU (d/2), gps -> Linear (d/16),
  compass (cos, sin) -> Linear (d/16), goal -> Embedding (d/16), previous action ->
  Embedding(num_actions + 1) (d/16; id num_actions = "none" at step 0). For d = 512 this is
  the paper's 128/256/32/32/32/32 split; other d keep the same fractions (d must be a
  multiple of 16). With agent_pose=False the gps/compass slots are zeros.
- `GoalDetector` (goal_detector, beyond the paper): per-category presence and pixel fraction
  from the frozen features, supervised by the demos' semantic targets; the goal category's
  two scores are added to the goal slot.
- `sinusoidal_embedding`: the step-index embedding added to o_t in the transformer models.
- `PositionalEncoderLayer` / `PositionalEncoder`: a post-LN transformer encoder layer (GELU,
  dropout) in which a position vector is added to the queries and keys, not the values, in
  every layer.
- `inflection_weights`, `inflection_coefficient`, `action_loss`: the inflection-weighted
  behaviour-cloning loss L_AP.
- `masked_argmax`, `CollisionMask`: the inference-time collision rule.
- `save_checkpoint` / `load_checkpoint`: safetensors (or torch.save) + JSON config.

Batch format (all models), a dict of tensors over a window of T steps:
`rgb` (B,T,rgb_dim), `depth` (B,T,depth_dim), `gps` (B,T,2), `compass` (B,T,1) radians,
`objectgoal` (B,) long, `prev_action` (B,T) long (num_actions = none), `step` (B,T) long,
`action` (B,T) long, `weight` (B,T) float, `mask` (B,T) bool (valid steps form a prefix);
optional `map_target` (B,T,2,M,M), `sem_presence` (B,T,C), `sem_area` (B,T,C).
One step at inference (`step()`) takes the same keys without T.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from rimbench.errors import RimbenchError
from rimbench.io import atomic_write_bytes

STOP = 0
# Actions that move or turn the base: the only ones that can "collide" (pose unchanged).
POSE_ACTIONS = (1, 2, 3)


# ----------------------------------------------------------------------------- config

# Where the goal slot's detection scores come from: the model's own detector on the frozen
# features, or the ground-truth semantic frame (privileged, like FBE's: an upper bound on what
# goal perception can buy, not a deployable policy).
DETECTOR_SOURCES = ("learned", "ground-truth")

# Per-step inputs every model reads (the goal is per episode).
STEP_KEYS = ("rgb", "depth", "gps", "compass", "prev_action", "step")
OPTIONAL_STEP_KEYS = ("sem_presence", "sem_area")   # read only by a ground-truth goal detector

@dataclass(frozen=True)
class ModelConfig:
    d_model: int = 512
    layers: int = 4
    heads: int = 8
    ffn: int = 2048
    dropout: float = 0.1
    map_h: int = 3                 # implicit map size (rim)
    map_w: int = 3
    map_positions: bool = True     # ablation: positions of map cells in attention
    agent_pose: bool = True        # ablation: gps/compass in o_t and as o_t's position
    goal_film: bool = False        # beyond the paper: the goal scales and shifts the visual slots
    goal_detector: bool = False    # beyond the paper: the goal's detected presence/area in o_t
    detector_source: str = "learned"   # "ground-truth": the env's semantic frame instead (a diagnosis)
    rgb_dim: int = 2048            # frozen encoder feature sizes
    depth_dim: int = 2048
    num_categories: int = 21
    num_actions: int = 6
    aux_visual: bool = True
    aux_map: bool = True
    aux_semantic: bool = True
    aux_weight: float = 0.3
    vp_horizon: int = 20           # visual prediction: t' in [start, min(T, t + k))
    vp_temperature: float = 0.1
    map_cells: int = 48            # explicit egocentric map target 2 x M x M
    max_steps: int = 500

    def __post_init__(self):
        if self.d_model % 16 or self.d_model <= 0:
            raise RimbenchError(f"ModelConfig.d_model={self.d_model}: must be a positive multiple of 16")
        if self.d_model % self.heads:
            raise RimbenchError(f"ModelConfig.heads={self.heads} does not divide d_model={self.d_model}")
        for name in ("layers", "ffn", "map_h", "map_w", "rgb_dim", "depth_dim", "num_categories",
                     "num_actions", "vp_horizon", "map_cells", "max_steps"):
            if int(getattr(self, name)) < 1:
                raise RimbenchError(f"ModelConfig.{name}={getattr(self, name)}: must be >= 1")
        if not 0.0 <= self.dropout < 1.0:
            raise RimbenchError(f"ModelConfig.dropout={self.dropout}: must be in [0, 1)")
        if self.detector_source not in DETECTOR_SOURCES:
            raise RimbenchError(f"ModelConfig.detector_source={self.detector_source!r}: expected one of "
                                f"{', '.join(DETECTOR_SOURCES)}")

    # token slot widths: paper split 128/256/32/32/32/32 for d = 512, same fractions otherwise
    @property
    def depth_width(self) -> int:
        return self.d_model // 4

    @property
    def rgb_width(self) -> int:
        return self.d_model // 2

    @property
    def small_width(self) -> int:   # gps, compass, goal, previous action
        return self.d_model // 16

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "ModelConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise RimbenchError(f"model config: unknown field(s) {unknown}")
        return cls(**data)


CONFIGS = {
    "paper": ModelConfig(),
    # feature sizes a small CNN encoder gives (RGB 256, depth 128)
    "cpu-small": ModelConfig(d_model=128, layers=2, heads=4, ffn=512, rgb_dim=256, depth_dim=128),
    "tiny": ModelConfig(d_model=32, layers=1, heads=2, ffn=64, rgb_dim=16, depth_dim=16, map_cells=8),
}


def get_config(name: str, **overrides) -> ModelConfig:
    if name not in CONFIGS:
        raise RimbenchError(f"unknown model config {name!r}; known: {', '.join(CONFIGS)}")
    return dataclasses.replace(CONFIGS[name], **overrides) if overrides else CONFIGS[name]


# ----------------------------------------------------------------------------- encoding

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
        token = torch.cat([visual, pose, goal_slot, self.prev_action(obs["prev_action"])], dim=-1)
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


# ----------------------------------------------------------------------------- action loss

def _as_long(actions) -> torch.Tensor:
    return actions.long() if isinstance(actions, torch.Tensor) else torch.as_tensor(list(actions), dtype=torch.long)


def inflection_weights(actions, coefficient: float, previous: int | torch.Tensor = STOP) -> torch.Tensor:
    """Per-step weights over (…, T) demo actions: `coefficient` where a*_t != a*_{t-1}, else 1.

    Step 0 compares with `previous` (stop by default). The public code's convention: the
    weight at an inflection is the coefficient itself (not 1 + gamma).
    """
    a = _as_long(actions)
    prev = torch.as_tensor(previous, dtype=torch.long)
    prev = prev.reshape(*a.shape[:-1], 1) if prev.dim() else prev.expand(*a.shape[:-1], 1)
    shifted = torch.cat([prev, a[..., :-1]], dim=-1)
    w = torch.ones(a.shape, dtype=torch.float32)
    w[a != shifted] = float(coefficient)
    return w


def count_inflections(actions, previous: int = STOP) -> int:
    a = _as_long(actions)
    if a.numel() == 0:
        return 0
    shifted = torch.cat([torch.tensor([previous]), a[:-1]])
    return int((a != shifted).sum())


def inflection_coefficient(sequences: Iterable[Sequence[int]]) -> float:
    """Total actions / number of inflections over demonstrations (Habitat-web: 3.48)."""
    total = infl = 0
    for seq in sequences:
        a = _as_long(seq)
        total += a.numel()
        infl += count_inflections(a)
    if infl == 0:
        raise RimbenchError("inflection_coefficient: the demonstrations have no inflections (no actions?)")
    return total / infl


def episode_weighted_mean(per_step: torch.Tensor, weight: torch.Tensor,
                          mask: torch.Tensor) -> torch.Tensor:
    """Per episode sum(w * x) / sum(w) over valid steps (B, T), averaged over episodes."""
    w = weight * mask.to(weight.dtype)
    per_ep_w = w.sum(dim=1)
    has = per_ep_w > 0
    if not bool(has.any()):
        return per_step.sum() * 0.0
    return ((w * per_step).sum(dim=1)[has] / per_ep_w[has]).mean()


def action_loss(logits: torch.Tensor, actions: torch.Tensor, weight: torch.Tensor,
                mask: torch.Tensor) -> torch.Tensor:
    """L_AP: per episode sum(w * CE) / sum(w) over valid steps, averaged over episodes."""
    ce = F.cross_entropy(logits.flatten(0, 1), actions.flatten(), reduction="none").view_as(weight)
    return episode_weighted_mean(ce, weight, mask)


def action_accuracy(logits: torch.Tensor, actions: torch.Tensor, mask: torch.Tensor) -> float:
    ok = (logits.argmax(-1) == actions) & mask
    return float(ok.sum()) / max(1, int(mask.sum()))


# ----------------------------------------------------------------------------- aux heads

class SemanticHead(nn.Module):
    """From the depth+RGB slots of o_t: per-category presence logits and pixel fraction."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        width = config.depth_width + config.rgb_width
        self.presence = nn.Linear(width, config.num_categories)
        self.area = nn.Linear(width, config.num_categories)

    def forward(self, visual: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.presence(visual), torch.sigmoid(self.area(visual))


class ExplicitMapHead(nn.Module):
    """Per map token Linear(d, 64), flatten, Linear(h*w*64, 2*M*M) -> logits (…, 2, M, M)."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.cells = config.map_cells
        self.per_token = nn.Linear(config.d_model, 64)
        self.out = nn.Linear(config.map_h * config.map_w * 64, 2 * config.map_cells ** 2)

    def forward(self, map_tokens: torch.Tensor) -> torch.Tensor:   # (…, hw, d)
        z = self.per_token(map_tokens).flatten(-2)
        return self.out(z).unflatten(-1, (2, self.cells, self.cells))


def _valid_mean(per_step: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    m = mask.to(per_step.dtype)
    return (per_step * m).sum() / m.sum().clamp_min(1.0)


def visual_prediction_loss(pred: torch.Tensor, rgb: torch.Tensor, target_index: torch.Tensor,
                           mask: torch.Tensor, temperature: float) -> torch.Tensor:
    """InfoNCE: pred (B,T,F) L2-normalised vs the RGB features of the window (B,T,F).

    The positive for (b, t) is step target_index[b, t]; negatives are the other valid steps
    of the same window.
    """
    feats = F.normalize(rgb, dim=-1)
    sims = pred @ feats.transpose(1, 2) / temperature                       # (B, T, T)
    cols = mask.clone()
    cols[:, 0] |= ~mask.any(1)          # a window without valid steps: avoid an all -inf row
    sims = sims.masked_fill(~cols.unsqueeze(1), float("-inf"))
    ce = F.cross_entropy(sims.flatten(0, 1), target_index.flatten().clamp_min(0),
                         reduction="none").view_as(mask.to(pred.dtype))
    ce = torch.where(mask, ce, torch.zeros_like(ce))
    return _valid_mean(ce, mask)


def explicit_map_loss(map_logits: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    bce = F.binary_cross_entropy_with_logits(map_logits, target.to(map_logits.dtype), reduction="none")
    return _valid_mean(bce.flatten(2).mean(-1), mask)


def semantic_loss(presence_logits, area, presence_target, area_target, mask) -> torch.Tensor:
    bce = F.binary_cross_entropy_with_logits(presence_logits, presence_target.to(presence_logits.dtype),
                                             reduction="none").mean(-1)
    reg = F.smooth_l1_loss(area, area_target.to(area.dtype), reduction="none", beta=0.1).mean(-1)
    return _valid_mean(bce + reg, mask)


def combine_losses(config: ModelConfig, batch: dict, outputs: dict) -> dict[str, torch.Tensor]:
    """{"total", "action", "visual", "map", "semantic", "detector"}:
    L = L_AP + aux_weight * (enabled aux) + the goal detector's loss (its own parameters only)."""
    mask = batch["mask"].bool()
    l_ap = action_loss(outputs["logits"], batch["action"], batch["weight"], mask)
    zero = l_ap.new_zeros(())
    losses = {"action": l_ap, "visual": zero, "map": zero, "semantic": zero, "detector": zero}
    if "vp_pred" in outputs:
        losses["visual"] = visual_prediction_loss(outputs["vp_pred"], batch["rgb"], outputs["vp_target"],
                                                  mask, config.vp_temperature)
    if "map_logits" in outputs and "map_target" in batch:
        losses["map"] = explicit_map_loss(outputs["map_logits"], batch["map_target"], mask)
    if "sem_presence" in outputs and "sem_presence" in batch and "sem_area" in batch:
        losses["semantic"] = semantic_loss(outputs["sem_presence"], outputs["sem_area"],
                                           batch["sem_presence"], batch["sem_area"], mask)
    if "det_presence" in outputs and "sem_presence" in batch and "sem_area" in batch:
        losses["detector"] = semantic_loss(outputs["det_presence"], outputs["det_area"],
                                           batch["sem_presence"], batch["sem_area"], mask)
    losses["total"] = (l_ap + config.aux_weight * (losses["visual"] + losses["map"] + losses["semantic"])
                       + losses["detector"])
    return losses


# ----------------------------------------------------------------------------- inference

def masked_argmax(logits, blocked: set[int] | Sequence[set[int]] = frozenset()):
    """The best action not in `blocked`. logits (A,) -> int; (B, A) -> LongTensor (B,).

    `blocked` is one set (for every row) or one set per row. If every action were blocked
    the plain argmax is returned (cannot happen with the collision rule: stop never blocks).
    """
    x = torch.as_tensor(logits)
    single = x.dim() == 1
    x = x.reshape(1, -1) if single else x
    sets = [blocked] * x.shape[0] if isinstance(blocked, (set, frozenset)) else list(blocked)
    out = []
    for row, bl in zip(x, sets):
        row = row.clone()
        idx = [int(a) for a in bl if 0 <= int(a) < row.numel()]
        if idx and len(set(idx)) < row.numel():
            row[idx] = float("-inf")
        out.append(int(torch.argmax(row)))
    return out[0] if single else torch.tensor(out, dtype=torch.long)


class CollisionMask:
    """The reference card's collision rule at inference, per environment slot.

    If the last move/turn did not change the pose (a collision), that action is masked to
    -inf and the next best action is taken from the *same* logits (the model is not run
    again); masks accumulate while collisions continue and reset after a successful move.
    On a collision step the policy wrapper must not advance the step counter or the
    previous action fed to the model.

        cm = CollisionMask(num_envs)
        a = cm.choose(i, logits)           # argmax over unblocked actions, remembered
        ...env step...
        if cm.record(i, moved):            # True: collision -> choose again from the same logits
            a = cm.choose(i, logits)
    """

    def __init__(self, num_envs: int = 1):
        self.blocked: list[set[int]] = [set() for _ in range(num_envs)]
        self.last_action: list[int | None] = [None] * num_envs

    def reset(self, index: int | None = None) -> None:
        for i in (range(len(self.blocked)) if index is None else [index]):
            self.blocked[i] = set()
            self.last_action[i] = None

    def choose(self, index: int, logits, also: frozenset[int] = frozenset()) -> int:
        """The best action not blocked (nor in `also`), remembered as the slot's last action."""
        a = masked_argmax(logits, self.blocked[index] | also)
        self.last_action[index] = a
        return a

    def record(self, index: int, moved: bool) -> bool:
        """After the env step: was the last action a move/turn that left the pose unchanged?"""
        a = self.last_action[index]
        if a in POSE_ACTIONS and not moved:
            self.blocked[index].add(a)
            return True
        if a in POSE_ACTIONS:
            self.blocked[index].clear()
        return False

    @staticmethod
    def pose_changed(before, after, tol: float = 1e-4) -> bool:
        """Did (x, y, heading) change by more than tol (heading compared on the circle)?"""
        b = [float(v) for v in before]
        c = [float(v) for v in after]
        dpos = max(abs(b[0] - c[0]), abs(b[1] - c[1]))
        dh = abs(math.atan2(math.sin(b[2] - c[2]), math.cos(b[2] - c[2]))) if len(b) > 2 else 0.0
        return dpos > tol or dh > tol


# ----------------------------------------------------------------------------- checkpoints

def model_kinds() -> dict[str, type]:
    from rimbench.policies.episodic import EpisodicTransformer
    from rimbench.policies.recurrent import GRUPolicyNet
    from rimbench.policies.rim import RIM

    return {"rim": RIM, "gru": GRUPolicyNet, "episodic": EpisodicTransformer}


def make_model(kind: str, config: ModelConfig | str) -> nn.Module:
    kinds = model_kinds()
    if kind not in kinds:
        raise RimbenchError(f"unknown model kind {kind!r}; known: {', '.join(kinds)}")
    cfg = get_config(config) if isinstance(config, str) else config
    return kinds[kind](cfg)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def _kind_of(model: nn.Module) -> str:
    for name, cls in model_kinds().items():
        if type(model) is cls:
            return name
    raise RimbenchError(f"save_checkpoint: {type(model).__name__} is not a rimbench model")


def save_checkpoint(path, model: nn.Module, config: ModelConfig, extra: dict | None = None,
                    dtype: torch.dtype | None = None) -> Path:
    """Write the weights (safetensors if installed, else torch.save) with kind/config/extra JSON
    inside (safetensors metadata or a string entry), atomically. `dtype` (e.g. torch.float16,
    for shipped checkpoints) stores floating tensors in that type; loading casts them back."""
    meta = {"format": "rimbench-model-1", "kind": _kind_of(model), "config": config.to_dict(),
            "extra": extra or {}}
    meta_json = json.dumps(meta, sort_keys=True)
    tensors = {k: v.detach().cpu().contiguous().clone() for k, v in model.state_dict().items()}
    if dtype is not None:
        tensors = {k: v.to(dtype) if v.is_floating_point() else v for k, v in tensors.items()}
    try:
        from safetensors.torch import save as st_save
    except ImportError:   # pragma: no cover - safetensors is normally installed
        buf = io.BytesIO()
        torch.save({"state_dict": tensors, "rimbench_meta": meta_json}, buf)
        data = buf.getvalue()
    else:
        data = st_save(tensors, metadata={"rimbench_meta": meta_json})
    return atomic_write_bytes(path, data)


def _read_checkpoint(path) -> tuple[dict, dict]:
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise RimbenchError(f"checkpoint {path}: cannot read ({exc.strerror or exc})") from None
    meta_json = None
    state = None
    if len(raw) >= 8:
        (n,) = struct.unpack("<Q", raw[:8])
        if 0 < n <= len(raw) - 8 and raw[8:9] == b"{":
            try:
                header = json.loads(raw[8:8 + n])
                meta_json = header.get("__metadata__", {}).get("rimbench_meta")
                from safetensors.torch import load as st_load
                state = st_load(raw)
            except Exception as exc:   # noqa: BLE001 - any parse failure is a corrupt file
                raise RimbenchError(f"checkpoint {path}: corrupt safetensors file ({type(exc).__name__})") from None
    if state is None:
        try:
            obj = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
            state, meta_json = obj["state_dict"], obj["rimbench_meta"]
        except Exception as exc:   # noqa: BLE001
            raise RimbenchError(f"checkpoint {path}: not a rimbench model checkpoint or corrupt "
                                f"({type(exc).__name__})") from None
    try:
        meta = json.loads(meta_json)
    except (TypeError, ValueError):   # TypeError: no metadata entry at all
        meta = None
    if not isinstance(meta, dict) or meta.get("format") != "rimbench-model-1":
        raise RimbenchError(f"checkpoint {path}: missing or bad rimbench metadata")
    # what load_checkpoint builds the model from, checked here so that a damaged field is
    # an error naming this file rather than a traceback (or an unnamed one) later
    if not isinstance(meta.get("kind"), str) or meta["kind"] not in model_kinds():
        raise RimbenchError(f"checkpoint {path}: unknown model kind {meta.get('kind')!r}")
    if not isinstance(meta.get("config"), dict) or not isinstance(meta.get("extra", {}), dict):
        raise RimbenchError(f"checkpoint {path}: bad rimbench metadata (config or extra is not "
                            f"an object)")
    try:
        ModelConfig.from_dict(meta["config"])
    except RimbenchError as exc:
        raise RimbenchError(f"checkpoint {path}: {exc}") from None
    except (TypeError, ValueError) as exc:   # a value of the wrong type
        raise RimbenchError(f"checkpoint {path}: bad model config ({exc})") from None
    return meta, state


def read_checkpoint_meta(path) -> dict:
    """{"kind", "config" (dict), "extra"} of a checkpoint without building the model."""
    return _read_checkpoint(path)[0]


def load_state_strict(module: nn.Module, state: dict, where: str) -> None:
    """Load `state` into `module` only if the keys and shapes match exactly (dtypes are cast:
    shipped files may hold float16); else a one-line error naming `where`."""
    own = module.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing or unexpected:
        raise RimbenchError(f"{where}: architecture mismatch ({len(missing)} missing keys, "
                            f"e.g. {missing[:2]}; {len(unexpected)} unexpected, e.g. {unexpected[:2]})")
    for k, v in state.items():
        if tuple(own[k].shape) != tuple(v.shape):
            raise RimbenchError(f"{where}: architecture mismatch at {k}: "
                                f"file {tuple(v.shape)} vs model {tuple(own[k].shape)}")
    module.load_state_dict({k: v.to(own[k].dtype) for k, v in state.items()}, strict=True)


def load_checkpoint(path, expected_kind: str | None = None, expected_config: ModelConfig | None = None,
                    into: nn.Module | None = None) -> nn.Module:
    """Build the model a checkpoint describes (or fill `into`) and load its weights (eval mode).

    Raises a one-line RimbenchError on a corrupt file, another kind than `expected_kind`, a
    config different from `expected_config`, or missing/unexpected/mis-shaped tensors.
    """
    meta, state = _read_checkpoint(path)
    kind = meta["kind"]
    if expected_kind is not None and kind != expected_kind:
        raise RimbenchError(f"checkpoint {path}: holds a {kind!r} model, expected {expected_kind!r}")
    config = ModelConfig.from_dict(meta["config"])
    if expected_config is not None and expected_config != config:
        diff = [k for k, v in config.to_dict().items() if expected_config.to_dict()[k] != v]
        raise RimbenchError(f"checkpoint {path}: config mismatch in {', '.join(diff)}")
    if into is not None:
        model = into
        if expected_kind is None and _kind_of(into) != kind:
            raise RimbenchError(f"checkpoint {path}: holds a {kind!r} model, not {_kind_of(into)!r}")
    else:
        model = make_model(kind, config)
    load_state_strict(model, state, f"checkpoint {path}")
    model.checkpoint_extra = meta.get("extra", {})
    return model.eval()


def detach_state(state):
    """Detach a model state (tensor or tuple of tensors) for truncated BPTT."""
    if isinstance(state, torch.Tensor):
        return state.detach()
    if isinstance(state, (tuple, list)):
        return type(state)(detach_state(s) for s in state)
    return state


class PolicyNet(nn.Module):
    """What the three models share: one inference step through forward_window, the loss."""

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
