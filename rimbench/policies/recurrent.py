"""The recurrent-state baseline (reference card section 2): memory is a 2-layer GRU state.

o_t (the shared observation token, no step embedding) -> GRU(d, d, 2 layers) -> Linear(d, A).
State (2, B, d). Trained with L_AP only (the auxiliary terms of `loss` are zero; with
`goal_detector` its detector's own loss is added).
Padded steps (mask False) leave the state unchanged.
"""

from __future__ import annotations

import torch
from torch import nn

from rimbench.policies.config import ModelConfig
from rimbench.policies.layers import ObservationEncoder, PolicyNet
from rimbench.policies.registry import register_model

GRU_LAYERS = 2


@register_model("gru")
class GRUPolicyNet(PolicyNet):
    state_batch_dim = 1

    def __init__(self, config: ModelConfig):
        super().__init__()
        c = self.config = config
        self.encoder = ObservationEncoder(c)
        self.gru = nn.GRU(c.d_model, c.d_model, num_layers=GRU_LAYERS, batch_first=True,
                          dropout=c.dropout)
        self.action_head = nn.Linear(c.d_model, c.num_actions)

    def initial_state(self, batch: int) -> torch.Tensor:
        p = self.action_head.weight
        return p.new_zeros(GRU_LAYERS, batch, self.config.d_model)

    def reset_state(self, state: torch.Tensor, index: int) -> torch.Tensor:
        state = state.clone()
        state[:, index] = 0.0
        return state

    def forward_window(self, batch: dict, state: torch.Tensor | None = None, aux: bool = True) -> dict:
        B, T = batch["rgb"].shape[:2]
        mask = batch.get("mask")
        h = self.initial_state(B) if state is None else state
        token, _ = self.encoder(batch)
        if mask is None or bool(mask.all()):
            y, h = self.gru(token, h)
        else:   # keep the state of padded steps
            mask = mask.bool()
            ys = []
            for i in range(T):
                yi, hn = self.gru(token[:, i:i + 1], h)
                h = torch.where(mask[:, i][None, :, None], hn, h)
                ys.append(yi)
            y = torch.cat(ys, 1)
        out = {"logits": self.action_head(y), "state": h}
        if aux:
            out.update(self.encoder.detection_outputs(batch))
        return out

