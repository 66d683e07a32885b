"""The episodic-sequence baseline (reference card section 2): attend over the whole history.

Tokens o_1 .. o_t (shared observation token + sinusoid of the step index), the same
`layers`-layer post-LN encoder as RIM (positions = the observation's pose vector, added to
queries/keys), a causal mask over all past observation tokens, Linear(d, A) on each output.
At inference `step()` appends o_t to the history and re-encodes the whole history (memory
T x d, per-step cost grows with t), as in the paper.

State: (tokens (B, L, d), positions (B, L, d), valid (B, L) bool); `initial_state` has L = 0.
Padded steps and slots reset with `reset_state` are kept but marked invalid (never attended).
Trained with L_AP only (the auxiliary terms of `loss` are zero).
"""

from __future__ import annotations

import torch
from torch import nn

from rimbench.policies.config import ModelConfig
from rimbench.policies.layers import ObservationEncoder, PolicyNet, PositionalEncoder, sinusoidal_embedding
from rimbench.policies.registry import register_model


@register_model("episodic")
class EpisodicTransformer(PolicyNet):

    def __init__(self, config: ModelConfig):
        super().__init__()
        c = self.config = config
        self.encoder = ObservationEncoder(c)
        self.transformer = PositionalEncoder(c)
        self.action_head = nn.Linear(c.d_model, c.num_actions)

    def initial_state(self, batch: int):
        p = self.action_head.weight
        d = self.config.d_model
        return (p.new_zeros(batch, 0, d), p.new_zeros(batch, 0, d),
                torch.zeros(batch, 0, dtype=torch.bool, device=p.device))

    def reset_state(self, state, index: int):
        """Slot `index` starts a new episode: its history is marked invalid, and history
        columns no slot can attend to any more are dropped (the history stays bounded by the
        longest running episode instead of growing over every episode a slot has run)."""
        tokens, pos, valid = state
        valid = valid.clone()
        valid[index] = False
        keep = valid.any(0)
        if not bool(keep.all()):
            tokens, pos, valid = tokens[:, keep], pos[:, keep], valid[:, keep]
        return tokens, pos, valid

    def forward_window(self, batch: dict, state=None, aux: bool = True) -> dict:
        B, T = batch["rgb"].shape[:2]
        device = batch["rgb"].device
        mask = batch.get("mask")
        mask = torch.ones(B, T, dtype=torch.bool, device=device) if mask is None else mask.bool()
        hist_tok, hist_pos, hist_valid = self.initial_state(B) if state is None else state

        token, pose = self.encoder(batch)
        obs = token + sinusoidal_embedding(batch["step"], self.config.d_model)
        x = torch.cat([hist_tok, obs], 1)
        p = torch.cat([hist_pos, pose], 1)
        valid = torch.cat([hist_valid, mask], 1)
        n, start = x.shape[1], hist_tok.shape[1]
        causal = torch.ones(n, n, dtype=torch.bool, device=device).tril()
        allow = causal.unsqueeze(0) & valid.unsqueeze(1)                 # (B, n, n)
        allow = allow | torch.eye(n, dtype=torch.bool, device=device)   # a token always sees itself
        y = self.transformer(x, p, allow)
        out = {"logits": self.action_head(y[:, start:]), "state": (x, p, valid)}
        if aux:
            out.update(self.encoder.detection_outputs(batch))
        return out

