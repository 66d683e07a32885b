"""Behaviour cloning of rim / gru / episodic on a demo folder (reference card section 2).

`train(policy, demos, out, config="cpu-small", ...)`:

- Data: the successful demonstrations of `demos` (rimbench.training.demos.DemoSet; several
  folders, e.g. demos and DAgger rounds, train as one), and every learner-driven one, collided
  steps removed; 5% of the houses (at least one) are held out for the validation loss.
- Truncated BPTT: a batch of `batch` episodes (similar lengths, to pad little) is cut into
  consecutive windows of `window` steps; each window is one optimiser step, and the memory
  (RIM's map, the GRU state, the episodic history) is carried into the next window detached.
- AdamW (lr, betas, weight decay of the card), linear warm-up then linear decay to 0,
  gradient-norm clipping.
- Loss: inflection-weighted L_AP + aux_weight * (enabled auxiliary losses); the inflection
  coefficient is the demo set's own (total actions / inflections).
- Output folder: `last.safetensors` (every epoch), `best.safetensors` (lowest val loss),
  `trainer.safetensors` (optimiser + schedule + epoch, for `resume=True`), `log.csv`,
  TensorBoard events under `tb/`, `train.json` (command, data size, git revision, config).
  One torch thread unless `threads` says otherwise (see `train`).
- Hardware (`train(device=, precision=)`, docs/scale-out.md): "cpu", "cuda" or "auto" (CUDA
  when torch sees a GPU); on CUDA the forward and losses run under torch.autocast (bf16, or
  fp16 with a GradScaler, where the GPU lacks bf16). Under torchrun (`torchrun
  --nproc-per-node K -m rimbench.training ...`) the K processes train data-parallel
  (DistributedDataParallel): each global batch of K x `batch` episodes is what one process
  would draw with that batch, each rank runs a disjoint share of it, the losses are weighted
  so that the averaged gradients are the global batch's, and only rank 0 writes.
  Checkpoints are tensors + JSON (rimbench.policies.checkpoint.save_checkpoint): loading never
  unpickles.

Configs (`TRAIN_CONFIGS`) pair a ModelConfig name with optimisation settings: "paper" (the
card's hyper-parameters, for a GPU), "cpu-small" (trains in well under an hour on 2 CPU
cores) and "tiny" (tests). Ablation switches are ModelConfig overrides (`model_overrides`).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors import safe_open
from safetensors.torch import save as st_save
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from rimbench.errors import RimbenchError
from rimbench.io import atomic_write_bytes, atomic_write_text, check_writable
from rimbench.policies.checkpoint import load_checkpoint, save_checkpoint
from rimbench.policies.config import ModelConfig, get_config
from rimbench.policies.layers import detach_state
from rimbench.policies.losses import episode_weighted_mean, inflection_weights
from rimbench.policies.registry import make_model, model_kinds
from rimbench.policies.visits import visit_features
from rimbench.resources import source_revision
from rimbench.tasks.actions import Action
from rimbench.training.demos import DemoSet

STOP = int(Action.STOP)


@dataclass(frozen=True)
class TrainConfig:
    model: str = "paper"              # ModelConfig name (rimbench.policies.config.CONFIGS)
    epochs: int = 25
    batch: int = 32                   # episodes per batch
    window: int = 200                 # TBPTT window (steps)
    lr: float = 3e-4
    betas: tuple[float, float] = (0.9, 0.98)
    weight_decay: float = 0.01
    warmup: int = 2500                # optimiser steps
    clip: float = 5.0
    val_fraction: float = 0.05
    seed: int = 0
    goal_swap: float = 0.0            # weight of the swapped-goal stop loss (0: off, the paper)
    # demos whose explore expert handed over blind (DemoSet.blind_handover): "keep" them,
    # "mask" the action loss from the handover on, or "drop" the episodes
    blind: str = "keep"
    # the previous-action input of the expert's demos: the action "executed" (the paper's),
    # or the one the expert "intended", its label, which differs only where DART perturbed
    # it; learner-driven (DAgger) episodes always feed what ran (training_sequences)
    prev_action: str = "executed"

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["betas"] = list(self.betas)
        return d


TRAIN_CONFIGS = {
    "paper": TrainConfig(),
    # 18 epochs: at 6 every model's validation loss was still falling, and the objectnav-tiago
    # GRU gained +0.09 val SR from the extra 12 (docs/finding-objects.md, "Training longer")
    "cpu-small": TrainConfig(model="cpu-small", epochs=18, batch=16, window=64, lr=1e-3, warmup=100),
    "tiny": TrainConfig(model="tiny", epochs=40, batch=4, window=16, lr=1e-2, warmup=5, val_fraction=0.0),
}


def get_train_config(name: str, **overrides) -> TrainConfig:
    if name not in TRAIN_CONFIGS:
        raise RimbenchError(f"unknown training config {name!r}; known: {', '.join(TRAIN_CONFIGS)}")
    return dataclasses.replace(TRAIN_CONFIGS[name], **overrides) if overrides else TRAIN_CONFIGS[name]


# ----------------------------------------------------------------------------- batches

@dataclass
class Sequence:
    """One training episode (collided steps removed), as model inputs."""

    goal: int
    rgb: np.ndarray
    depth: np.ndarray
    gps: np.ndarray
    compass: np.ndarray
    action: np.ndarray
    prev_action: np.ndarray
    step: np.ndarray
    weight: np.ndarray
    map_target: np.ndarray | None
    presence: np.ndarray
    area: np.ndarray
    scene_id: str
    visits: np.ndarray | None = None    # (T, 25) egocentric visit grids, for a visit_map model
    cells: np.ndarray | None = None     # (T, C, G) uint8 goal cells, for a goal_cells model
    cell_depth: np.ndarray | None = None  # (T, G) uint8

    def __len__(self) -> int:
        return len(self.action)


BLIND_MODES = ("keep", "mask", "drop")
PREV_ACTION_SOURCES = ("executed", "intended")


def training_sequences(demos, coefficient: float, num_actions: int, with_map: bool,
                       blind: str = "keep", prev_action: str = "executed",
                       visits: bool = False, cells: str | None = None) -> list[Sequence]:
    """The demos' trained episodes as Sequences; `cells` ("learned" or "ground-truth") adds
    the goal cells of that source (the demos must hold them)."""

    if blind not in BLIND_MODES:
        raise RimbenchError(f"blind={blind!r}: expected one of {', '.join(BLIND_MODES)}")
    if prev_action not in PREV_ACTION_SOURCES:
        raise RimbenchError(f"prev_action={prev_action!r}: expected one of {', '.join(PREV_ACTION_SOURCES)}")
    if cells is not None:
        demos.require_cells()
    out = []
    for ep in demos.episodes:
        if not ep.trained:
            continue
        keep = ep.keep()
        if keep.size == 0:
            continue
        handover = demos.blind_handover(ep) if blind != "keep" else None
        if handover is not None and blind == "drop":
            continue
        action = ep.label[keep]                                   # the expert's choices
        # the policy is fed what it really did last ("none" at step 0), or, with "intended",
        # what the expert meant to do: after a perturbed turn the expert's correction turns
        # back, and fed the perturbed turn a policy learns "after a turn, turn back"
        # (docs/finding-objects.md, "Turns undone"; measured, it halves SR: the model then
        # copies its last action); a learner's own actions are all intended
        intended = prev_action == "intended" and not ep.meta.get("driven")
        prev = np.concatenate([[num_actions], (ep.label if intended else ep.action)[keep][:-1]])
        weight = inflection_weights(torch.as_tensor(action), coefficient).numpy()
        if handover is not None:   # "mask": the steps still run (memory), without an action loss
            weight = np.where(keep >= handover, 0.0, weight).astype(weight.dtype)
        out.append(Sequence(
            goal=int(ep.meta["objectgoal"]), rgb=ep.rgb[keep], depth=ep.depth[keep],
            gps=ep.gps[keep], compass=ep.compass[keep], action=action, prev_action=prev,
            step=np.arange(len(keep)),
            weight=weight,
            map_target=demos.map_target(ep, keep) if with_map else None,
            presence=demos.presence(ep, keep), area=ep.area[keep].astype(np.float32),
            scene_id=ep.meta["scene_id"],
            visits=visit_features(ep.gps[keep], ep.compass[keep]) if visits else None,
            cells=None if cells is None else (ep.sem_cells if cells == "ground-truth" else ep.cells)[keep],
            cell_depth=None if cells is None else ep.cell_depth[keep]))
    return out


def make_batch(seqs: list[Sequence], start: int, length: int) -> dict[str, torch.Tensor]:
    """Steps [start, start + length) of each sequence, padded (mask False) to `length`."""
    B = len(seqs)
    f32 = torch.float32

    def pad(get, shape, dtype, fill=0):
        arr = np.full((B, length) + shape, fill, dtype=dtype)
        for b, s in enumerate(seqs):
            part = get(s)[start:start + length]
            arr[b, : len(part)] = part
        return torch.from_numpy(arr)

    r, d = seqs[0].rgb.shape[1], seqs[0].depth.shape[1]
    batch = {
        "rgb": pad(lambda s: s.rgb, (r,), np.float32), "depth": pad(lambda s: s.depth, (d,), np.float32),
        "gps": pad(lambda s: s.gps, (2,), np.float32),
        "compass": pad(lambda s: s.compass[:, None], (1,), np.float32),
        "prev_action": pad(lambda s: s.prev_action, (), np.int64),
        "step": pad(lambda s: s.step, (), np.int64),
        "action": pad(lambda s: s.action, (), np.int64),
        "weight": pad(lambda s: s.weight, (), np.float32),
        "mask": pad(lambda s: np.ones(len(s), bool), (), bool, False),
        "objectgoal": torch.tensor([s.goal for s in seqs], dtype=torch.long),
        "sem_presence": pad(lambda s: s.presence, (seqs[0].presence.shape[1],), np.float32),
        "sem_area": pad(lambda s: s.area, (seqs[0].area.shape[1],), np.float32),
    }
    if seqs[0].visits is not None:
        batch["visits"] = pad(lambda s: s.visits, (seqs[0].visits.shape[1],), np.float32)
    if seqs[0].cells is not None:   # stored x 255 (rimbench.policies.cells)
        batch["cells"] = pad(lambda s: s.cells, seqs[0].cells.shape[1:], np.float32) / 255.0
        batch["cell_depth"] = pad(lambda s: s.cell_depth, seqs[0].cell_depth.shape[1:], np.float32) / 255.0
    if seqs[0].map_target is not None:
        m = seqs[0].map_target.shape[1:]
        batch["map_target"] = pad(lambda s: s.map_target, m, np.float32)
    batch["weight"] = batch["weight"].to(f32)
    return batch


def length_batches(seqs: list[Sequence], batch: int, rng: np.random.Generator) -> list[list[Sequence]]:
    """Shuffled batches of episodes of similar length (sorted within random chunks)."""
    order = rng.permutation(len(seqs))
    chunk = batch * 8
    batches = []
    for c in range(0, len(order), chunk):
        part = sorted(order[c:c + chunk], key=lambda i: len(seqs[i]))
        batches += [[seqs[i] for i in part[k:k + batch]] for k in range(0, len(part), batch)]
    rng.shuffle(batches)
    return batches


def windows(group: list[Sequence], window: int):
    longest = max(len(s) for s in group)
    return range(0, longest, window)


# ----------------------------------------------------------------------------- hardware

DEVICES = ("auto", "cpu", "cuda")
PRECISIONS = ("auto", "fp32", "bf16", "fp16")


@dataclass
class Runtime:
    """Where a run trains: its torch device, its precision ("fp32", or "bf16" / "fp16" under
    torch.autocast on CUDA), and this process's rank in a data-parallel group of `world`
    (rank 0 of 1: one process). `ddp` is the DistributedDataParallel-wrapped window step
    (world > 1); `scaler` the fp16 GradScaler."""

    device: torch.device = torch.device("cpu")
    precision: str = "fp32"
    rank: int = 0
    world: int = 1
    scaler: torch.amp.GradScaler | None = None
    ddp: torch.nn.Module | None = None
    owns_group: bool = False        # this run initialised the process group (and ends it)

    @property
    def writer(self) -> bool:
        """Rank 0 writes the run folder; the other ranks only compute."""
        return self.rank == 0

    def autocast(self):
        if self.precision == "fp32":
            return contextlib.nullcontext()
        dtype = torch.bfloat16 if self.precision == "bf16" else torch.float16
        return torch.autocast(device_type=self.device.type, dtype=dtype)

    def generator(self, seed: int) -> torch.Generator:
        """A generator on the device (RIM draws its visual-prediction targets there); ranks
        past 0 draw other streams (rank 0 draws what one process draws)."""
        return torch.Generator(device=self.device).manual_seed(seed + 7919 * self.rank)

    def info(self) -> dict:
        return {"device": str(self.device), "precision": self.precision, "world_size": self.world}


def resolve_device(device: str = "auto", local_rank: int = 0) -> torch.device:
    """"auto": CUDA when torch.cuda.is_available(), else the CPU; "cuda" refuses a machine
    without a usable GPU. A data-parallel rank takes GPU `local_rank` (torchrun's LOCAL_RANK)."""
    kind = str(device).split(":")[0]
    if kind not in DEVICES:
        raise RimbenchError(f"device {device!r}: expected one of {', '.join(DEVICES)}")
    if kind == "auto":
        kind = "cuda" if torch.cuda.is_available() else "cpu"
    if kind == "cpu":
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise RimbenchError(f"device {device!r}: torch {torch.__version__} sees no CUDA GPU "
                            f"(built with CUDA {torch.version.cuda or 'none'}); use --device cpu")
    index = int(str(device).split(":")[1]) if ":" in str(device) else local_rank
    if index >= torch.cuda.device_count():
        raise RimbenchError(f"device cuda:{index}: only {torch.cuda.device_count()} GPU(s) here")
    torch.cuda.set_device(index)
    return torch.device("cuda", index)


def resolve_precision(precision: str, device: torch.device) -> str:
    """"auto": bf16 on a GPU that has it, fp16 on an older one, fp32 on the CPU (mixed
    precision is for CUDA here: CPU autocast would change today's CPU results)."""
    if precision not in PRECISIONS:
        raise RimbenchError(f"precision {precision!r}: expected one of {', '.join(PRECISIONS)}")
    if device.type != "cuda":
        if precision in ("bf16", "fp16"):
            raise RimbenchError(f"precision {precision}: mixed precision needs a CUDA device, "
                                f"not {device}")
        return "fp32"
    if precision == "auto":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp16"
    return precision


def _runtime(device: str, precision: str) -> Runtime:
    """The Runtime of this process; under torchrun (WORLD_SIZE > 1 in the environment, or a
    process group the caller initialised) it joins the group: NCCL on GPUs, gloo on CPUs."""
    import torch.distributed as dist

    world = int(os.environ.get("WORLD_SIZE", "1"))
    joined = dist.is_available() and dist.is_initialized()
    dev = resolve_device(device, int(os.environ.get("LOCAL_RANK", "0")) if world > 1 else 0)
    prec = resolve_precision(precision, dev)
    scaler = torch.amp.GradScaler("cuda") if prec == "fp16" else None
    if not joined and world <= 1:
        return Runtime(dev, prec, scaler=scaler)
    if not dist.is_available():
        raise RimbenchError(f"WORLD_SIZE={world}: this torch build has no torch.distributed")
    if not joined:
        dist.init_process_group("nccl" if dev.type == "cuda" else "gloo")
    return Runtime(dev, prec, rank=dist.get_rank(), world=dist.get_world_size(), scaler=scaler,
                   owns_group=not joined)


def _global_counts(group: list[Sequence], start: int, window: int) -> tuple[int, int]:
    """(valid steps, episodes with some action weight) of the whole global batch in the
    window [start, start + window): the normalisers of its step- and episode-mean losses."""
    steps = episodes = 0
    for s in group:
        w = s.weight[start:start + window]
        steps += len(w)
        episodes += int(w.sum() > 0)
    return steps, episodes


def _rank_share(group: list[Sequence], runtime: Runtime) -> tuple[list[Sequence], bool]:
    """This rank's episodes of a global batch (every world-th, from its rank); a rank left
    without one runs the first episode with every step masked (it must still take part in
    each gradient all-reduce) -> (episodes, masked)."""
    share = group[runtime.rank::runtime.world]
    return (share, False) if share else ([group[0]], True)


# ----------------------------------------------------------------------------- loops

def swapped_goals(group: list[Sequence], rng: np.random.Generator, num_categories: int) -> torch.Tensor:
    """Per episode another goal category, none of whose pixels the stop frame (the last step)
    shows: with that goal the expert would not have stopped there."""
    goals = []
    for q in group:
        absent = [c for c in range(num_categories) if c != q.goal and q.presence[-1, c] < 0.5]
        goals.append(int(rng.choice(absent)) if absent else q.goal)
    return torch.tensor(goals, dtype=torch.long)


def _swap_pass(model, batch: dict, out: dict, other: torch.Tensor, state):
    """The window again with the swapped goals `other`: (loss, stop steps still predicted
    stop, steps whose argmax changed, the carried state). The loss is -log(1 - p(stop)) at
    the demos' stop steps, weighted and normalised as L_AP, so that at goal_swap = 1 the
    swapped stop counts as much as the real one."""

    out_swap = model.forward_window(dict(batch, objectgoal=other), state, aux=False)
    at_stop = (batch["action"] == STOP) & batch["mask"]
    logp = torch.log_softmax(out_swap["logits"], -1)
    # log(1 - p(stop)) = log of the other actions' summed probabilities
    not_stop = torch.logsumexp(torch.cat([logp[..., :STOP], logp[..., STOP + 1:]], -1), -1)
    loss = episode_weighted_mean(-not_stop * at_stop, batch["weight"], batch["mask"])
    pred = out_swap["logits"].argmax(-1)
    still_stop = float(((pred == STOP) & at_stop).sum())
    changed = float(((pred != out["logits"].argmax(-1)) & batch["mask"]).sum())
    return loss, still_stop, changed, detach_state(out_swap["state"])


class _WindowStep(torch.nn.Module):
    """One TBPTT window through the model with its losses (and the swapped-goal pass when
    `other` is given): a single module call, which is what DistributedDataParallel syncs
    the gradients of. -> (outputs, losses, (still stop, changed, swap state) or None)."""

    def __init__(self, model, goal_swap: float, losses_off: tuple[str, ...] = ()):
        super().__init__()
        self.model, self.goal_swap = model, goal_swap
        self.hidden = tuple(k for name in losses_off for k in AUX_OUTPUTS[name])

    def forward(self, batch, state, swap_state, other, generator):
        model = self.model
        kwargs = {"generator": generator} if model.kind == "rim" else {}
        out = model.forward_window(batch, state, aux=True, **kwargs)
        # a loss switched off (its targets are missing: fine-tuning on real recordings) sees
        # no head output, so combine_losses leaves it at zero and its head gets no gradient
        shown = {k: v for k, v in out.items() if k not in self.hidden} if self.hidden else out
        losses = model.loss(batch, shown)
        swap = None
        if other is not None:
            swap_loss, still_stop, changed, swap_state = _swap_pass(model, batch, out, other, swap_state)
            swap = (still_stop, changed, swap_state)
            if self.goal_swap > 0:
                losses["goal_swap"] = swap_loss
                losses["total"] = losses["total"] + self.goal_swap * swap_loss
        return out, losses, swap


# the head outputs each auxiliary loss is computed from (combine_losses skips a loss whose
# outputs are absent)
AUX_OUTPUTS = {"visual": ("vp_pred", "vp_target"), "map": ("map_logits",),
               "semantic": ("sem_presence", "sem_area"), "detector": ("det_presence", "det_area")}

# the losses that average over a window's episodes (the rest average over its valid steps)
EPISODE_MEANS = ("action", "goal_swap")


def _rank_parts(losses: dict, batch: dict, group: list[Sequence], start: int, window: int,
                goal_swap: float) -> dict[str, torch.Tensor]:
    """This rank's share of each of the global batch's window losses: its episode-mean terms
    weighted by its share of the window's episodes, its step-mean terms by its share of the
    valid steps. Summed over the ranks they are the losses one process computes on the whole
    global batch; "total" is split the same way (L_AP, plus the swap loss, are the episode
    means in it)."""
    steps, episodes = _global_counts(group, start, window)
    mask = batch["mask"]
    mine_steps = float(mask.sum())
    mine_episodes = float(((batch["weight"] * mask).sum(1) > 0).sum())
    by_episode = mine_episodes / episodes if episodes else 0.0
    by_step = mine_steps / steps
    parts = {k: v * (by_episode if k in EPISODE_MEANS else by_step) for k, v in losses.items()}
    episode_terms = losses["action"] + goal_swap * losses.get("goal_swap", 0.0)
    parts["total"] = by_episode * episode_terms + by_step * (losses["total"] - episode_terms)
    return parts


def _window_counts(out: dict, batch: dict) -> dict[str, torch.Tensor]:
    pred, label, mask = out["logits"].argmax(-1), batch["action"], batch["mask"]
    return {"correct": (pred == label) & mask,
            "stop_label": (label == STOP) & mask,
            "stop_hit": (pred == STOP) & (label == STOP) & mask,
            "stop_false": (pred == STOP) & (label != STOP) & mask}


def _all_reduce_sums(parts: dict, counts: dict, swap, steps: int, device) -> dict[str, float]:
    """The global batch's window sums from every rank's parts (one all-reduce of a few
    numbers): loss means x valid steps, and the counts."""
    import torch.distributed as dist

    keys = sorted(parts)
    values = [parts[k].detach().double() for k in keys]
    values += [v.sum().double() for v in counts.values()]
    if swap is not None:
        values += [torch.tensor(swap[0], dtype=torch.float64), torch.tensor(swap[1], dtype=torch.float64)]
    flat = torch.stack([v.to(device).reshape(()) for v in values])
    dist.all_reduce(flat)
    flat = flat.tolist()
    sums = {"n": float(steps)}
    sums.update({k: flat[i] * steps for i, k in enumerate(keys)})
    sums.update({k: flat[len(keys) + i] for i, k in enumerate(counts)})
    if swap is not None:
        sums["swap_stop"], sums["swap_changed"] = flat[-2], flat[-1]
    return sums


def _optimise(loss, model, optimizer, scheduler, clip: float, scaler) -> None:
    optimizer.zero_grad(set_to_none=True)
    if scaler is None:
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), clip)
        optimizer.step()
    else:   # fp16: the scaled loss's gradients, unscaled before clipping
        scaler.scale(loss).backward()
        scaler.unscale_(optimizer)
        torch.nn.utils.clip_grad_norm_(model.parameters(), clip)
        scaler.step(optimizer)
        scaler.update()
    scheduler.step()


def _on_device(batch: dict, device: torch.device, masked: bool) -> dict:
    if masked:   # a rank without an episode of this batch: every step padding
        batch = dict(batch, mask=torch.zeros_like(batch["mask"]),
                     weight=torch.zeros_like(batch["weight"]))
    if device.type == "cpu":
        return batch
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def run_batch(model, group: list[Sequence], window: int, optimizer=None, scheduler=None,
              clip: float = 5.0, generator: torch.Generator | None = None,
              goal_swap: float = 0.0, swap_rng: np.random.Generator | None = None,
              runtime: Runtime | None = None, losses_off: tuple[str, ...] = ()) -> dict[str, float]:
    """One batch of episodes through all its TBPTT windows; optimises when given an optimizer.

    Returns step-weighted sums: {"n": valid steps, "total", "action", ..., "correct"} and the
    counts behind the stop statistics of `_means`: "episodes", "stop_label" (steps labelled
    stop), "stop_hit" (of those, predicted stop) and "stop_false" (stop predicted elsewhere).

    With `swap_rng` the episodes also run a second time with another goal (`swapped_goals`,
    drawn from swap_rng, so `generator`'s draws stay as without it), memory carried the same
    way: "swap_stop" counts the stop steps where that pass still predicts stop (a stop that
    ignores the goal), "swap_changed" the steps where its argmax differs from the true
    goal's, and `goal_swap` > 0 weighs its loss (the "goal_swap" sum) into the total.

    With a data-parallel `runtime` (world > 1) `group` is the global batch: this rank runs
    its share (`_rank_share`) through every window of the whole batch, and the sums returned
    (the same on every rank) are the global batch's.

    `losses_off` names auxiliary losses (keys of AUX_OUTPUTS) left out: they stay at zero.
    """

    if goal_swap > 0 and swap_rng is None:
        raise RimbenchError("run_batch: goal_swap needs swap_rng to draw the swapped goals")
    runtime = runtime or Runtime()
    parallel = runtime.world > 1
    local, masked = _rank_share(group, runtime) if parallel else (group, False)
    sums: dict[str, float] = {"episodes": float(len(group))}
    state = swap_state = other = None
    if swap_rng is not None:
        other = swapped_goals(group, swap_rng, group[0].presence.shape[1])
        other = (other[:1] if masked else other[runtime.rank::runtime.world]).to(runtime.device)
        sums["swap_stop"] = sums["swap_changed"] = 0.0
    step = (runtime.ddp if optimizer is not None and runtime.ddp is not None
            else _WindowStep(model, goal_swap, losses_off))
    for start in windows(group, window):
        batch = _on_device(make_batch(local, start, window), runtime.device, masked)
        with runtime.autocast():
            out, losses, swap = step(batch, state, swap_state, other, generator)
        parts = _rank_parts(losses, batch, group, start, window, goal_swap) if parallel else losses
        if optimizer is not None:
            loss = parts["total"] * runtime.world if parallel else losses["total"]
            _optimise(loss, model, optimizer, scheduler, clip, runtime.scaler)
        state = detach_state(out["state"])
        if swap is not None:
            swap_state = swap[2]
        counts = _window_counts(out, batch)
        if parallel:
            reduced = _all_reduce_sums(parts, counts, swap, _global_counts(group, start, window)[0],
                                       runtime.device)
            for k, v in reduced.items():
                sums[k] = sums.get(k, 0.0) + v
            continue
        if swap is not None:
            sums["swap_stop"] += swap[0]
            sums["swap_changed"] += swap[1]
        n = int(batch["mask"].sum())
        sums["n"] = sums.get("n", 0) + n
        for k, v in losses.items():
            sums[k] = sums.get(k, 0.0) + float(v.detach()) * n
        for k, v in counts.items():
            sums[k] = sums.get(k, 0.0) + float(v.sum())
    return sums


COUNTS = ("n", "correct", "episodes", "stop_label", "stop_hit", "stop_false", "swap_stop",
          "swap_changed")


def _means(sums: dict[str, float]) -> dict[str, float]:
    """Step-weighted loss means, action accuracy, and the stop statistics: `stop_recall` (the
    demonstrations' stop steps the argmax gets right) and `false_stops` (argmax stops at other
    steps, per episode). With teacher forcing every false stop would end a real episode
    early, so these say more about the learned stop than the accuracy does. With the
    swapped-goal pass, `swap_stops`: the stop steps still predicted stop under another goal
    (as high as `stop_recall` when the stop ignores the goal), and `swap_changed`: the steps
    whose argmax action changes under it (0 for a goal-blind policy)."""
    n = max(1, sums.get("n", 0))
    out = {k: v / n for k, v in sums.items() if k not in COUNTS}
    out["accuracy"] = sums.get("correct", 0.0) / n
    out["stop_recall"] = sums.get("stop_hit", 0.0) / max(1.0, sums.get("stop_label", 0.0))
    out["false_stops"] = sums.get("stop_false", 0.0) / max(1.0, sums.get("episodes", 0.0))
    if "swap_stop" in sums:
        out["swap_stops"] = sums["swap_stop"] / max(1.0, sums.get("stop_label", 0.0))
        out["swap_changed"] = sums["swap_changed"] / n
    return out


def evaluate_loss(model, seqs: list[Sequence], config: TrainConfig,
                  runtime: Runtime | None = None) -> dict[str, float]:
    runtime = runtime or Runtime()
    model.eval()
    total: dict[str, float] = {}
    gen = runtime.generator(config.seed + 17)
    swap_rng = np.random.default_rng([config.seed, 23])
    batch = config.batch * runtime.world
    with torch.no_grad():
        for k in range(0, len(seqs), batch):
            for key, v in run_batch(model, seqs[k:k + batch], config.window, generator=gen,
                                    swap_rng=swap_rng, runtime=runtime).items():
                total[key] = total.get(key, 0.0) + v
    model.train()
    return _means(total)


def _schedule(warmup: int, total: int):
    def factor(step: int) -> float:
        if step < warmup:
            return (step + 1) / max(1, warmup)
        return max(0.0, (total - step) / max(1, total - warmup))
    return factor


def _save_trainer_state(path: Path, optimizer, scheduler, epoch: int, best: float, extra: dict) -> None:
    state = optimizer.state_dict()
    tensors, meta_state = {}, {}
    for pid, s in state["state"].items():
        meta_state[str(pid)] = {}
        for k, v in s.items():
            if isinstance(v, torch.Tensor):
                tensors[f"{pid}.{k}"] = v.detach().cpu().contiguous().clone()
            else:
                meta_state[str(pid)][k] = v
    meta = {"format": "rimbench-trainer-1", "param_groups": state["param_groups"], "scalars": meta_state,
            "scheduler": scheduler.state_dict(), "epoch": epoch, "best_val": best, "extra": extra}
    atomic_write_bytes(path, st_save(tensors, metadata={"rimbench_trainer": json.dumps(meta)}))


def _load_trainer_state(path: Path, optimizer, scheduler) -> dict:
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = json.loads(f.metadata()["rimbench_trainer"])
            tensors = {k: f.get_tensor(k) for k in f.keys()}
        assert meta["format"] == "rimbench-trainer-1"
    except Exception as exc:   # noqa: BLE001
        raise RimbenchError(f"{path}: unreadable trainer state ({type(exc).__name__}); "
                            f"cannot resume") from None
    state = {"param_groups": meta["param_groups"], "state": {}}
    for pid, scalars in meta["scalars"].items():
        s = dict(scalars)
        for key in list(tensors):
            p, _, k = key.partition(".")
            if p == pid:
                s[k] = tensors[key]
        state["state"][int(pid)] = s
    optimizer.load_state_dict(state)
    scheduler.load_state_dict(meta["scheduler"])
    return meta


class _Logs:
    """CSV + TensorBoard scalars (TensorBoard only when the package imports)."""

    VALUES = ("total", "action", "visual", "map", "semantic", "accuracy", "stop_recall",
              "false_stops", "goal_swap", "swap_stops", "swap_changed", "detector")
    FIELDS = ("epoch", "opt_step", "split", *VALUES, "lr", "seconds")

    def __init__(self, out: Path):
        self.csv_path = out / "log.csv"
        self.new = not self.csv_path.exists()
        self.fields = self.FIELDS
        if not self.new:   # resuming a run logged by an older version: keep its columns
            with open(self.csv_path, newline="") as f:
                self.fields = tuple(next(csv.reader(f), None) or self.FIELDS)
        try:   # lazy and optional: tensorboard is slow to import and may be missing
            from torch.utils.tensorboard import SummaryWriter
            self.tb = SummaryWriter(str(out / "tb"))
        except Exception:   # noqa: BLE001 - tensorboard missing: CSV only
            self.tb = None

    def write(self, epoch: int, opt_step: int, split: str, values: dict, lr: float, seconds: float) -> None:
        row = {"epoch": epoch, "opt_step": opt_step, "split": split, "lr": f"{lr:.6g}",
               "seconds": f"{seconds:.1f}"}
        row.update({k: f"{values.get(k, 0.0):.5f}" for k in self.VALUES})
        with open(self.csv_path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.fields, extrasaction="ignore")
            if self.new:
                w.writeheader()
                self.new = False
            w.writerow(row)
        if self.tb is not None:
            for k in self.VALUES:
                self.tb.add_scalar(f"{split}/{k}", values.get(k, 0.0), opt_step)
            self.tb.add_scalar("lr", lr, opt_step)
            self.tb.flush()

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


def split_houses(seqs: list[Sequence], fraction: float) -> tuple[list[Sequence], list[Sequence]]:
    """Hold out the last ~fraction of the houses (by scene id) for validation."""
    scenes = sorted({s.scene_id for s in seqs})
    n_val = 0 if fraction <= 0 else max(1, int(round(len(scenes) * fraction)))
    if n_val >= len(scenes):
        n_val = 0
    held = set(scenes[len(scenes) - n_val:]) if n_val else set()
    return [s for s in seqs if s.scene_id not in held], [s for s in seqs if s.scene_id in held]


def export_checkpoint(source, target) -> Path:
    """The checkpoint that ships: the inference model only (RIM's auxiliary heads are training
    losses; the 2 x 48 x 48 map head alone is most of a cpu-small RIM) in float16 (loading
    casts back). The training config stays in the metadata as extra["trained_config"]; a
    checkpoint exported before (a fine-tuned one) keeps its first training config."""

    trained = load_checkpoint(source)
    config = dataclasses.replace(trained.config, aux_visual=False, aux_map=False, aux_semantic=False)
    model = make_model(trained.kind, config)
    state = trained.state_dict()
    model.load_state_dict({k: state[k] for k in model.state_dict()}, strict=True)
    extra = dict(trained.checkpoint_extra, trained_config=trained.checkpoint_extra.get("trained_config")
                 or trained.config.to_dict())
    return save_checkpoint(target, model, config, extra, dtype=torch.float16)


def _with_defaults(fields: dict, cls) -> dict:
    """`fields` (a saved config dict) plus the dataclass defaults of the fields it lacks."""
    missing = {f.name: f.default for f in dataclasses.fields(cls) if f.name not in fields}
    return {**fields, **{k: list(v) if isinstance(v, tuple) else v for k, v in missing.items()}}


def _train_config(config: str | TrainConfig, overrides: dict) -> TrainConfig:
    """A config by name or as given, with `overrides` of its fields."""
    if isinstance(config, TrainConfig):
        return dataclasses.replace(config, **overrides) if overrides else config
    return get_train_config(config, **overrides)


def _run_info(policy: str, tcfg: TrainConfig, mcfg, demos: DemoSet, coefficient: float,
              command: str | None) -> dict:
    """What train.json records of a run."""
    return {"policy": policy, "train_config": tcfg.to_dict(), "model_config": mcfg.to_dict(),
            "demos": str(demos.root), "demo_stats": demos.manifest.get("stats") or demos.stats(),
            "demo_config": demos.manifest["config"], "inflection_coefficient": coefficient,
            "command": command or "", "git_revision": source_revision()}


def _check_resume(out: Path, info: dict, resume: bool, config_types: dict) -> None:
    """Refuse to resume a run of another policy or config, or to start over a finished one;
    a resumed run keeps its first command. config_types: the dataclass of each config key."""
    info_path = out / "train.json"
    if resume and info_path.exists():
        old = json.loads(info_path.read_text())
        # a run from before a field existed has that field at its default (new options start off)
        for key, cls in config_types.items():
            old[key] = _with_defaults(old.get(key) or {}, cls)
        for key in ("policy", "train_config", "model_config"):
            if old.get(key) != info[key]:
                raise RimbenchError(f"{out}: cannot resume, its {key} differs from this run's"
                                    f"{_differences(old.get(key), info[key])}")
        # the global batch is world x batch episodes: another world would change the run
        was, now = (old.get("hardware") or {}).get("world_size", 1), info["hardware"]["world_size"]
        if was != now:
            raise RimbenchError(f"{out}: cannot resume, it trained on {was} data-parallel "
                                f"process(es) and this run has {now} (another global batch)")
        info["command"] = old.get("command") or info["command"]
    elif not resume and (out / "last.safetensors").exists():
        raise RimbenchError(f"{out} already holds a training run; pass --resume to continue it "
                            f"or pick another --out")


def _differences(was, now) -> str:
    """' (epochs: 6 in the run, 18 now)' for two config dicts, ' ('rim' in the run, 'gru' now)'
    for other values: a run begun under an older default (cpu-small's 6 epochs) says what to pass."""
    if not (isinstance(was, dict) and isinstance(now, dict)):
        return f" ({was!r} in the run, {now!r} now)"
    fields = [f"{k}: {was.get(k)!r} in the run, {now.get(k)!r} now"
              for k in sorted(set(was) | set(now)) if was.get(k) != now.get(k)]
    return f" ({'; '.join(fields)})"


def _optimiser(model, tcfg: TrainConfig, train_seqs: list[Sequence], world: int = 1):
    """AdamW and its schedule (linear warm-up, linear decay to 0 over every epoch's
    windows); -> (optimizer, scheduler, total optimiser steps). `world` data-parallel ranks
    step once per window of a global batch of world x batch episodes."""
    # frozen parameters (requires_grad False: fine-tuning's --freeze) are not optimised at all
    trainable = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(trainable, lr=tcfg.lr, betas=tuple(tcfg.betas),
                                  weight_decay=tcfg.weight_decay)
    per_epoch = sum(len(windows(g, tcfg.window))
                    for g in length_batches(train_seqs, tcfg.batch * world, np.random.default_rng(0)))
    total_steps = max(1, per_epoch * tcfg.epochs)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, _schedule(min(tcfg.warmup, total_steps // 2),
                                                                       total_steps))
    return optimizer, scheduler, total_steps


def _train_epoch(model, train_seqs: list[Sequence], tcfg: TrainConfig, epoch: int, optimizer,
                 scheduler, bar, runtime: Runtime | None = None) -> dict[str, float]:
    """One epoch of optimiser steps; -> its step-weighted means (`_means`)."""
    runtime = runtime or Runtime()
    # every epoch's randomness (batches, dropout, visual-prediction targets) comes from
    # (seed, epoch), so a resumed run continues exactly as an uninterrupted one; every rank
    # draws the same batches, and its own dropout masks
    rng = np.random.default_rng([tcfg.seed, epoch])
    torch.manual_seed(tcfg.seed * 1000 + epoch + 7919 * runtime.rank)
    gen = runtime.generator(tcfg.seed * 1000 + epoch + 1)
    swap_rng = np.random.default_rng([tcfg.seed, epoch, 23]) if tcfg.goal_swap > 0 else None
    epoch_sums: dict[str, float] = {}
    for group in length_batches(train_seqs, tcfg.batch * runtime.world, rng):
        sums = run_batch(model, group, tcfg.window, optimizer, scheduler, tcfg.clip, gen,
                         goal_swap=tcfg.goal_swap, swap_rng=swap_rng, runtime=runtime)
        for k, v in sums.items():
            epoch_sums[k] = epoch_sums.get(k, 0.0) + v
        bar.update(len(windows(group, tcfg.window)))
        bar.set_postfix(loss=f"{sums['total'] / max(1, sums['n']):.3f}")
    return _means(epoch_sums)


def _epoch_summary(epoch: int, train_means: dict, val_means: dict) -> str:
    line = f"epoch {epoch}: train loss {train_means['total']:.4f} acc {train_means['accuracy']:.3f}"
    if val_means:
        line += (f" | val loss {val_means['total']:.4f} acc {val_means['accuracy']:.3f}"
                 f" stop recall {val_means['stop_recall']:.2f}"
                 f" false stops/episode {val_means['false_stops']:.2f}"
                 f" stops under a swapped goal {val_means['swap_stops']:.2f}")
    return line


def train(policy: str, demos, out, config: str | TrainConfig = "cpu-small", model_overrides: dict | None = None,
          resume: bool = False, command: str | None = None, progress: bool = True, threads: int | None = None,
          device: str = "auto", precision: str = "auto", **train_overrides) -> Path:
    """Train `policy` (rim, gru, episodic) on a DemoSet (or its folder); -> best checkpoint path.

    `device`: "cpu", "cuda" or "auto" (CUDA when torch.cuda.is_available()); `precision`:
    "auto" (bf16 on a GPU that has it, else fp16 with a GradScaler; fp32 on the CPU),
    "fp32", "bf16" or "fp16" (the last two on CUDA only). Started by torchrun (WORLD_SIZE >
    1), or inside a process group the caller initialised, the run is one rank of a
    data-parallel group (module docstring); the same call on every rank."""

    if policy not in model_kinds():
        raise RimbenchError(f"unknown model {policy!r}; expected one of {', '.join(model_kinds())}")
    tcfg = _train_config(config, train_overrides)
    # One thread by default: these small matrices gain little from more, and a 2-core machine
    # that also runs workers loses a lot to oversubscribed threads (20x measured here).
    torch.set_num_threads(int(threads or 1))
    runtime = _runtime(device, precision)
    try:
        return _train(policy, demos, Path(out), tcfg, model_overrides or {}, resume, command,
                      progress and runtime.writer, runtime)
    finally:
        if runtime.owns_group:
            import torch.distributed as dist

            dist.destroy_process_group()


def _prepare(policy: str, demos, out: Path, tcfg: TrainConfig, model_overrides: dict, resume: bool,
             command: str | None, runtime: Runtime):
    """Load the demos, check the run folder (rank 0 writes train.json) -> (info, model
    config, training and validation sequences)."""
    if runtime.writer:
        check_writable(out, what="run folder")   # before the demos load, which takes minutes
    demos = demos if isinstance(demos, DemoSet) else DemoSet(demos)
    coefficient = demos.inflection_coefficient()
    if not math.isfinite(coefficient):
        raise RimbenchError(f"{demos.root}: no successful demonstrations to train on")
    first = demos.episodes[0]
    mcfg = get_config(tcfg.model, rgb_dim=first.rgb.shape[1], depth_dim=first.depth.shape[1],
                      num_categories=demos.num_categories, map_cells=demos.config.map_cells,
                      **model_overrides)
    info = _run_info(policy, tcfg, mcfg, demos, coefficient, command)
    info["hardware"] = runtime.info()
    _check_resume(out, info, resume, {"train_config": TrainConfig, "model_config": ModelConfig})
    if runtime.writer:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / "train.json", json.dumps(info, indent=1))
    seqs = training_sequences(demos, coefficient, mcfg.num_actions, with_map=mcfg.aux_map and policy == "rim",
                              blind=tcfg.blind, prev_action=tcfg.prev_action, visits=mcfg.visit_map,
                              cells=mcfg.cell_source if mcfg.goal_cells else None)
    train_seqs, val_seqs = split_houses(seqs, tcfg.val_fraction)
    return info, mcfg, train_seqs, val_seqs


def _train(policy: str, demos, out: Path, tcfg: TrainConfig, model_overrides: dict, resume: bool,
           command: str | None, progress: bool, runtime: Runtime) -> Path:
    info, mcfg, train_seqs, val_seqs = _prepare(policy, demos, out, tcfg, model_overrides, resume,
                                                command, runtime)
    torch.manual_seed(tcfg.seed)
    model = make_model(policy, mcfg).to(runtime.device)
    optimizer, scheduler, total_steps = _optimiser(model, tcfg, train_seqs, runtime.world)
    start_epoch, best = 0, math.inf
    if resume and (out / "trainer.safetensors").exists():
        load_checkpoint(out / "last.safetensors", expected_kind=policy, expected_config=mcfg, into=model)
        meta = _load_trainer_state(out / "trainer.safetensors", optimizer, scheduler)
        start_epoch, best = int(meta["epoch"]) + 1, float(meta["best_val"])
        if runtime.scaler is not None and meta["extra"].get("grad_scaler"):
            runtime.scaler.load_state_dict(meta["extra"]["grad_scaler"])
    if runtime.world > 1:   # after the resume: DDP starts every rank from rank 0's weights
        runtime.ddp = DistributedDataParallel(
            _WindowStep(model, tcfg.goal_swap), find_unused_parameters=True,
            device_ids=[runtime.device.index] if runtime.device.type == "cuda" else None)
    logs = _Logs(out) if runtime.writer else None
    model.train()
    extra = {"command": command or "", "git_revision": info["git_revision"],
             "demos": info["demo_stats"], "demo_config": info["demo_config"],
             "inflection_coefficient": info["inflection_coefficient"], "train_config": tcfg.to_dict()}
    t0 = time.time()
    bar = tqdm(total=total_steps, initial=scheduler.last_epoch, desc=f"train {policy}", unit="step",
               disable=not progress)
    try:
        for epoch in range(start_epoch, tcfg.epochs):
            train_means = _train_epoch(model, train_seqs, tcfg, epoch, optimizer, scheduler, bar, runtime)
            lr = optimizer.param_groups[0]["lr"]
            if logs is not None:
                logs.write(epoch, scheduler.last_epoch, "train", train_means, lr, time.time() - t0)
            val_means = evaluate_loss(model, val_seqs, tcfg, runtime) if val_seqs else {}
            score = val_means["total"] if val_seqs else train_means["total"]
            if runtime.writer:
                if val_seqs:
                    logs.write(epoch, scheduler.last_epoch, "val", val_means, lr, time.time() - t0)
                ep_extra = dict(extra, epoch=epoch, train=train_means, val=val_means)
                if score < best:
                    save_checkpoint(out / "best.safetensors", model, mcfg, ep_extra)
                save_checkpoint(out / "last.safetensors", model, mcfg, ep_extra)
                scaler = {"grad_scaler": runtime.scaler.state_dict()} if runtime.scaler else {}
                _save_trainer_state(out / "trainer.safetensors", optimizer, scheduler, epoch,
                                    min(best, score), scaler)
                tqdm.write(_epoch_summary(epoch, train_means, val_means))
            best = min(best, score)
            if runtime.world > 1:
                # no rank runs ahead of rank 0's checkpoint of this epoch: a rank stopped in the
                # next one and resumed must read it, or it would run another number of epochs
                # than rank 0 and wait for ever in a collective the others never join
                import torch.distributed as dist

                dist.barrier()
    finally:
        bar.close()
        if logs is not None:
            logs.close()
    return out / "best.safetensors"
