"""The training losses: the inflection-weighted behaviour-cloning loss L_AP and RIM's auxiliary
losses (visual prediction, explicit map, semantics), combined by `combine_losses`."""

from __future__ import annotations

from typing import Iterable, Sequence

import torch
import torch.nn.functional as F

from rimbench.errors import RimbenchError
from rimbench.policies.config import ModelConfig
from rimbench.tasks.actions import Action


# ----------------------------------------------------------------------------- action loss

def _as_long(actions) -> torch.Tensor:
    return actions.long() if isinstance(actions, torch.Tensor) else torch.as_tensor(list(actions), dtype=torch.long)


def inflection_weights(actions, coefficient: float, previous: int | torch.Tensor = Action.STOP) -> torch.Tensor:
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


def count_inflections(actions, previous: int = Action.STOP) -> int:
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

# ----------------------------------------------------------------------------- auxiliary losses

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
