"""The hyper-parameters of the learned ObjectNav models (RIM and its two baselines).

The models scale only through `ModelConfig`; `CONFIGS` names the three sets in use ("paper",
"cpu-small", "tiny"). Checkpoints store `ModelConfig.to_dict()`, one flat schema for every
model kind, so fields are added with defaults and never renamed.

Batch format (all models), a dict of tensors over a window of T steps:
`rgb` (B,T,rgb_dim), `depth` (B,T,depth_dim), `gps` (B,T,2), `compass` (B,T,1) radians,
`objectgoal` (B,) long, `prev_action` (B,T) long (num_actions = none), `step` (B,T) long,
`action` (B,T) long, `weight` (B,T) float, `mask` (B,T) bool (valid steps form a prefix);
optional `map_target` (B,T,2,M,M), `sem_presence` (B,T,C), `sem_area` (B,T,C), `visits`
(B,T,25) (rimbench.policies.visits), `cells` (B,T,C,G) and `cell_depth` (B,T,G)
(rimbench.policies.cells).
One step at inference (`PolicyNet.step`) takes the same keys without T.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from rimbench.errors import RimbenchError
from rimbench.tasks.actions import NUM_ACTIONS

# Where the goal slot's detection scores come from: the model's own detector on the frozen
# features, or the ground-truth semantic frame (privileged, like FBE's: an upper bound on what
# goal perception can buy, not a deployable policy).
DETECTOR_SOURCES = ("learned", "ground-truth")

# Per-step inputs every model reads (the goal is per episode).
STEP_KEYS = ("rgb", "depth", "gps", "compass", "prev_action", "step")
# read only by a ground-truth goal detector (sem_*), a visit_map model (visits) or a
# goal_cells model (cells, cell_depth)
OPTIONAL_STEP_KEYS = ("sem_presence", "sem_area", "visits", "cells", "cell_depth")


@dataclass(frozen=True)
class ModelConfig:
    # -- every model: sizes of the observation token and the transformer / GRU
    d_model: int = 512
    layers: int = 4
    heads: int = 8
    ffn: int = 2048
    dropout: float = 0.1
    agent_pose: bool = True        # ablation: gps/compass in o_t and as o_t's position
    prev_action_input: bool = True  # ablation: a_{t-1} in o_t (off: always the "none" token),
                                    # against copying the last action (causal confusion)
    goal_film: bool = False        # beyond the paper: the goal scales and shifts the visual slots
    goal_detector: bool = False    # beyond the paper: the goal's detected presence/area in o_t
    detector_source: str = "learned"   # "ground-truth": the env's semantic frame instead (a diagnosis)
    visit_map: bool = False        # beyond the paper: how often the cells around were visited, in o_t
    goal_cells: bool = False       # beyond the paper: where in the frame the goal is, how far, in o_t
    cell_source: str = "learned"   # "ground-truth": from the env's semantic frame (a diagnosis)
    rgb_dim: int = 2048            # frozen encoder feature sizes
    depth_dim: int = 2048
    num_categories: int = 21
    num_actions: int = NUM_ACTIONS
    max_steps: int = 500
    # -- RIM only (implicit map, auxiliary heads): the GRU and the episodic model ignore these
    map_h: int = 3                 # implicit map size
    map_w: int = 3
    map_positions: bool = True     # ablation: positions of map cells in attention
    aux_visual: bool = True        # auxiliary heads
    aux_map: bool = True
    aux_semantic: bool = True
    aux_weight: float = 0.3
    vp_horizon: int = 20           # visual prediction: t' in [start, min(T, t + k))
    vp_temperature: float = 0.1
    map_cells: int = 48            # explicit egocentric map target 2 x M x M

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
        for name in ("detector_source", "cell_source"):
            if getattr(self, name) not in DETECTOR_SOURCES:
                raise RimbenchError(f"ModelConfig.{name}={getattr(self, name)!r}: expected one of "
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
