"""RIM: the recursive implicit map model (Chen et al., IROS 2023), reference card section 2.

Read top to bottom; every hyper-parameter lives in `ModelConfig` (rimbench.policies.config;
the map and auxiliary fields there are RIM's), the shared blocks (observation token,
transformer encoder) in rimbench.policies.layers, the losses in rimbench.policies.losses.

Per step t, with the implicit map M_{t-1} = (m_11 .. m_hw), h x w latent cells of d dims:

    o_t   = ObservationEncoder(obs_t) + sinusoid(step_t)          # (B, d)
    x     = [m_11 .. m_hw, o_t (, q_t)]                           # q_t: visual-prediction query
    pos   = [cell_pos_11 .. cell_pos_hw, pose(o_t) (, pose(q_t))] # added to queries/keys only
    y     = PositionalEncoder(x, pos, mask)                       # `layers` post-LN layers, GELU
    M_t   = y[:hw]                                                # carried to step t+1
    logits_t = Linear(d, num_actions)(y[hw])

- Initial map: m0_ij = w0 + LayerNorm(Linear(2, d)(c_ij)), c_ij the cell coordinates in grid
  units centred on the map (i - (h-1)/2, j - (w-1)/2), i.e. {-1, 0, 1} for 3 x 3.
- Cell positions in attention: a second LayerNorm(Linear(2, d)) of the same coordinates
  (zeros with map_positions=False; the initial map keeps its coordinate term). The
  observation's position is its pose vector: the embedded gps/compass slots of o_t, zeros
  elsewhere (all zeros with agent_pose=False).
- Visual-feature prediction (aux_visual, training): for step t a target t' is drawn uniformly
  in [0, min(L, t + vp_horizon)) (window-relative, L = valid length of the window); q_t is the
  pose vector of t' (pose slots only, rest zeros), also its position. Mask: map and observation
  tokens cannot attend to q_t; q_t cannot attend to o_t (it reads the map). Note that with
  layers > 1 the map tokens q_t reads in layers 2.. have already attended to o_t; the mask
  blocks only q_t's direct access, exactly as in the reference. Head Linear(d, rgb_dim),
  L2-normalised, InfoNCE (temperature vp_temperature) against the window's RGB features.
- Explicit map (aux_map): per map token Linear(d, 64), flatten, Linear(h*w*64, 2*M*M) on M_t.
- Semantic (aux_semantic): presence / pixel fraction from the depth+RGB slots of o_t.
Padded steps (mask False) leave the map unchanged.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from rimbench.policies.config import ModelConfig
from rimbench.policies.layers import ObservationEncoder, PolicyNet, PositionalEncoder, sinusoidal_embedding
from rimbench.policies.registry import register_model


def cell_coordinates(h: int, w: int) -> torch.Tensor:
    """(h*w, 2) cell coordinates in grid units centred on the map, row-major."""
    ii, jj = torch.meshgrid(torch.arange(h, dtype=torch.float32) - (h - 1) / 2,
                            torch.arange(w, dtype=torch.float32) - (w - 1) / 2, indexing="ij")
    return torch.stack([ii.flatten(), jj.flatten()], dim=-1)


# ----------------------------------------------------------------------------- auxiliary heads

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


# ----------------------------------------------------------------------------- the model

@register_model("rim")
class RIM(PolicyNet):
    def __init__(self, config: ModelConfig):
        super().__init__()
        c = self.config = config
        d = c.d_model
        self.cells = c.map_h * c.map_w
        self.register_buffer("coords", cell_coordinates(c.map_h, c.map_w), persistent=False)
        # observation token
        self.encoder = ObservationEncoder(c)
        # implicit map: initial tokens and attention positions
        self.map_w0 = nn.Parameter(torch.randn(d) * 0.02)
        self.map_init = nn.Sequential(nn.Linear(2, d), nn.LayerNorm(d))
        self.cell_pos = nn.Sequential(nn.Linear(2, d), nn.LayerNorm(d)) if c.map_positions else None
        # map update
        self.transformer = PositionalEncoder(c)
        self.action_head = nn.Linear(d, c.num_actions)
        # auxiliary heads
        self.vp_head = nn.Linear(d, c.rgb_dim) if c.aux_visual else None
        self.map_head = ExplicitMapHead(c) if c.aux_map else None
        self.sem_head = SemanticHead(c) if c.aux_semantic else None

    # ------------------------------------------------------------------ state
    def initial_state(self, batch: int) -> torch.Tensor:
        """The initial map M_0, (B, h*w, d)."""
        m0 = self.map_w0 + self.map_init(self.coords)
        return m0.unsqueeze(0).expand(batch, -1, -1)

    def reset_state(self, state: torch.Tensor, index: int) -> torch.Tensor:
        """A copy of `state` with batch slot `index` back at M_0 (a new episode there)."""
        state = state.clone()
        state[index] = self.initial_state(1)[0]
        return state

    def _attention_mask(self, with_query: bool, device) -> torch.Tensor | None:
        if not with_query:
            return None
        n = self.cells + 2
        allow = torch.ones(n, n, dtype=torch.bool, device=device)
        allow[: self.cells + 1, self.cells + 1] = False   # map + observation -/-> query
        allow[self.cells + 1, self.cells] = False         # query -/-> current observation
        return allow

    # ------------------------------------------------------------------ forward
    def forward_window(self, batch: dict, state: torch.Tensor | None = None, aux: bool = True,
                       generator: torch.Generator | None = None) -> dict:
        c = self.config
        B, T = batch["rgb"].shape[:2]
        device = batch["rgb"].device
        mask = batch.get("mask")
        mask = torch.ones(B, T, dtype=torch.bool, device=device) if mask is None else mask.bool()
        M = self.initial_state(B) if state is None else state

        token, pose = self.encoder(batch)                                   # (B, T, d) each
        obs = token + sinusoidal_embedding(batch["step"], c.d_model)
        if self.cell_pos is not None:
            map_pos = self.cell_pos(self.coords).unsqueeze(0).expand(B, -1, -1)
        else:
            map_pos = M.new_zeros(B, self.cells, c.d_model)

        with_query = aux and self.vp_head is not None
        out = {}
        if with_query:   # visual prediction targets t' and their query tokens
            length = mask.sum(1, keepdim=True)                              # (B, 1)
            t = torch.arange(T, device=device).unsqueeze(0)
            hi = torch.minimum(length, t + c.vp_horizon).clamp_min(1)       # (B, T)
            u = torch.rand(B, T, device=device, generator=generator)
            target = torch.minimum((u * hi).long(), hi - 1)
            query = torch.gather(pose, 1, target.unsqueeze(-1).expand(-1, -1, c.d_model))
            out["vp_target"] = target
        attn_mask = self._attention_mask(with_query, device)

        obs_out, maps, q_out = [], [], []
        for i in range(T):
            x = [M, obs[:, i:i + 1]]
            p = [map_pos, pose[:, i:i + 1]]
            if with_query:
                x.append(query[:, i:i + 1])
                p.append(query[:, i:i + 1])
            y = self.transformer(torch.cat(x, 1), torch.cat(p, 1), attn_mask)
            M = torch.where(mask[:, i, None, None], y[:, : self.cells], M)
            maps.append(M)
            obs_out.append(y[:, self.cells])
            if with_query:
                q_out.append(y[:, self.cells + 1])

        out["logits"] = self.action_head(torch.stack(obs_out, 1))          # (B, T, A)
        out["state"] = M
        if aux:
            if with_query:
                out["vp_pred"] = F.normalize(self.vp_head(torch.stack(q_out, 1)), dim=-1)
            if self.map_head is not None:
                out["map_logits"] = self.map_head(torch.stack(maps, 1))     # (B, T, 2, M, M)
            if self.sem_head is not None:
                out["sem_presence"], out["sem_area"] = self.sem_head(token[..., self.encoder.visual_slice])
            out.update(self.encoder.detection_outputs(batch))
        return out

