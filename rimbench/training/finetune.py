"""Few-shot fine-tuning of a trained policy on a few demonstrations: the paper's real-robot
step (120 iterations of 32 episodes on 70 demos, every parameter trained except the frozen
RGB-D encoders). docs/finetune.md is the user's guide.

`finetune(checkpoint, demos, out, iterations=120, batch=32, ...)`:

- Starts from the checkpoint's weights and model config (its kind: rim, gru or episodic).
  The frozen RGB-D encoders are not in a policy checkpoint at all: the demos hold their
  features, encoded once, so they cannot change; every tensor of the checkpoint trains,
  except those under the `freeze` prefixes (e.g. "encoder.rgb", "encoder.depth": the
  linear projections of the frozen features), which the optimiser never sees.
- `demos`: a demo folder (rimbench.training.demos, e.g. collected under another camera)
  whose features come from the checkpoint's encoder, or a folder of robot recordings
  (rimbench.training.recordings), encoded here with that encoder into `out/demos`.
- One iteration is one batch of `batch` episodes (drawn like the trainer's: shuffled,
  similar lengths, a fresh shuffle each pass over the demos), run through its truncated-BPTT
  windows of the parent's `window`, one AdamW step per window; linear warm-up, then linear
  decay to 0 at the last iteration. No validation split (a few demos leave none to spare).
- Losses: the checkpoint's own (L_AP and the auxiliary heads it has); an auxiliary loss
  whose targets the demos lack is switched off (visual prediction and map without a pose,
  the map also without a recorded camera, semantic and goal-detector heads without
  segmentation). train.json records which were on and why others were off.
- Output folder as the trainer's: `last.safetensors` (every `save_every` iterations and at
  the end: the fine-tuned checkpoint, float32), `trainer.safetensors` (optimiser, schedule,
  iteration: `resume=True` continues exactly), `log.csv` (a row per iteration; the `epoch`
  column holds the iteration), `train.json`. The checkpoint keeps the parent's metadata
  (inference rules, training config, ...), records its demos' config as `demo_config` (so
  the camera `run` checks against is the fine-tuning camera) and under `extra["finetune"]`
  the parent's path, sha256 and demo config, the losses and the frozen tensors.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from rimbench.errors import RimbenchError
from rimbench.io import atomic_write_text, check_writable, file_sha256
from rimbench.policies.checkpoint import load_checkpoint, read_checkpoint_meta, save_checkpoint
from rimbench.policies.config import ModelConfig
from rimbench.resources import source_revision
from rimbench.tasks.benchmark import DEFAULT_BENCHMARK, recorded_camera
from rimbench.training.demos import DemoSet
from rimbench.training.recordings import available_targets, is_recording_folder, recordings_to_demos
from rimbench.training.trainer import (BLIND_MODES, Runtime, _check_resume, _load_trainer_state, _Logs,
                                       _means, _runtime, _save_trainer_state, _schedule,
                                       length_batches, run_batch, training_sequences, windows)

# auxiliary loss -> the demo target it needs (recordings.TARGETS)
LOSS_NEEDS = {"visual": "pose", "map": "map", "semantic": "segmentation", "detector": "segmentation"}


@dataclass(frozen=True)
class FinetuneConfig:
    iterations: int = 120            # batches of `batch` episodes (the paper: 120)
    batch: int = 32                  # episodes per iteration (the paper: 32)
    window: int = 0                  # TBPTT window; 0: the parent's (64 where unrecorded)
    lr: float = 1e-4                 # peak learning rate (a tenth of cpu-small's: not the paper's, unpublished)
    betas: tuple[float, float] = (0.9, 0.98)
    weight_decay: float = 0.01
    warmup: int = 10                 # optimiser steps
    clip: float = 5.0
    seed: int = 0
    save_every: int = 20             # iterations between checkpoints (resume points)
    goal_swap: float = 0.0           # as the trainer's (needs segmentation)
    blind: str = "keep"
    freeze: tuple[str, ...] = ()     # parameter-name prefixes left as the parent had them

    def __post_init__(self):
        for name in ("iterations", "batch", "save_every"):
            if int(getattr(self, name)) < 1:
                raise RimbenchError(f"fine-tune: {name}={getattr(self, name)} must be >= 1")
        if self.window < 0 or self.warmup < 0 or not self.lr > 0 or self.goal_swap < 0:
            raise RimbenchError(f"fine-tune: window={self.window}, warmup={self.warmup} must be "
                                f">= 0, lr={self.lr} > 0, goal_swap={self.goal_swap} >= 0")
        if self.blind not in BLIND_MODES:
            raise RimbenchError(f"fine-tune: blind={self.blind!r}: expected one of {', '.join(BLIND_MODES)}")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["betas"], d["freeze"] = list(self.betas), list(self.freeze)
        return d


# ----------------------------------------------------------------------------- preparation

@dataclass
class _Parent:
    path: Path
    sha256: str
    kind: str
    config: ModelConfig
    extra: dict

    @property
    def demo_config(self) -> dict:
        return self.extra.get("demo_config") or {}


def _read_parent(checkpoint) -> _Parent:
    meta = read_checkpoint_meta(checkpoint)
    return _Parent(Path(checkpoint), file_sha256(checkpoint), meta["kind"],
                   ModelConfig.from_dict(meta["config"]), meta.get("extra", {}))


def _load_demos(demos, out: Path, parent: _Parent, command: str | None, progress: bool) -> DemoSet:
    """The fine-tuning demos: a DemoSet, a demo folder, or recordings encoded into out/demos
    with the parent's encoder (the camera they name, else the parent's, is recorded)."""
    if isinstance(demos, DemoSet):
        return demos
    if isinstance(demos, (str, Path)) and is_recording_folder(demos):
        dc = parent.demo_config
        benchmark = dc.get("benchmark") or DEFAULT_BENCHMARK
        return recordings_to_demos(demos, out / "demos", benchmark=benchmark,
                                   encoder=dc.get("encoder") or "small-cnn",
                                   default_camera=recorded_camera(dc.get("camera"), benchmark),
                                   map_cells=parent.config.map_cells, command=command,
                                   progress=progress)
    return DemoSet(demos)


def _check_demos(demos: DemoSet, parent: _Parent) -> None:
    """The demos' features must be the parent's encoder's, for the parent's categories."""
    want = parent.demo_config.get("encoder_fingerprint")
    have = demos.config.encoder_fingerprint
    if want and have != want:
        raise RimbenchError(f"{demos.root}: features of encoder {have} ({demos.config.encoder}), but "
                            f"checkpoint {parent.path} was trained on encoder {want}: re-encode the "
                            f"demos with `rimbench demos refeature --encoder "
                            f"{parent.demo_config.get('encoder', 'small-cnn')}`")
    if not demos.episodes:
        raise RimbenchError(f"{demos.root}: no demonstrations")
    first, cfg = demos.episodes[0], parent.config
    if (first.rgb.shape[1], first.depth.shape[1]) != (cfg.rgb_dim, cfg.depth_dim):
        raise RimbenchError(f"{demos.root}: features {first.rgb.shape[1]}/{first.depth.shape[1]}, "
                            f"checkpoint {parent.path} reads {cfg.rgb_dim}/{cfg.depth_dim}")
    if demos.num_categories != cfg.num_categories:
        raise RimbenchError(f"{demos.root}: {demos.num_categories} goal categories, checkpoint "
                            f"{parent.path} knows {cfg.num_categories}")


def select_losses(kind: str, config: ModelConfig, have: dict[str, bool], goal_swap: float = 0.0,
                  where: str = "demos") -> tuple[dict[str, bool], dict[str, str]]:
    """Which losses a fine-tuning run computes -> ({loss: on}, {loss: why it is off}). An
    auxiliary loss is on where the model has its head and the demos its target (`have`:
    recordings.available_targets). Inputs the model cannot do without are refused instead."""
    if config.agent_pose and not have["pose"]:
        raise RimbenchError(f"{where}: no pose (gps/compass), but the checkpoint reads it as input "
                            f"(agent_pose); record the robot's odometry or fine-tune a checkpoint "
                            f"trained with --no-agent-pose")
    if config.goal_detector and config.detector_source == "ground-truth" and not have["segmentation"]:
        raise RimbenchError(f"{where}: no segmentation, but the checkpoint's goal detector reads "
                            f"the ground-truth semantic frame")
    if goal_swap > 0 and not have["segmentation"]:
        raise RimbenchError(f"{where}: goal_swap needs segmentation (which goals each stop frame shows)")
    heads = {"visual": kind == "rim" and config.aux_visual, "map": kind == "rim" and config.aux_map,
             "semantic": kind == "rim" and config.aux_semantic,
             "detector": config.goal_detector and config.detector_source == "learned"}
    on, off = {"action": True}, {}
    for loss, need in LOSS_NEEDS.items():
        on[loss] = heads[loss] and have[need]
        if not heads[loss]:
            off[loss] = "the checkpoint has no such head"
        elif not have[need]:
            off[loss] = f"the demos have no {need} target"
    return on, off


def freeze_parameters(model: torch.nn.Module, prefixes) -> list[str]:
    """Mark the parameters under the given name prefixes as not trained; -> their names."""
    names = [n for n, _ in model.named_parameters()]
    frozen = []
    for prefix in prefixes:
        hit = [n for n in names if n == prefix or n.startswith(prefix.rstrip(".") + ".")]
        if not hit:
            tops = sorted({n.split(".")[0] for n in names})
            raise RimbenchError(f"fine-tune: --freeze {prefix!r} names no parameter (the model's "
                                f"modules: {', '.join(tops)})")
        frozen += hit
    params = dict(model.named_parameters())
    for name in frozen:
        params[name].requires_grad_(False)
    return sorted(set(frozen))


class _Plan:
    """Iteration i's batch of episodes: passes over the demos, each shuffled from (seed, pass)
    as the trainer shuffles an epoch, so a resumed run draws what an uninterrupted one does."""

    def __init__(self, seqs, batch: int, seed: int, iterations: int):
        self.seqs, self.batch, self.seed = seqs, batch, seed
        self._passes: dict[int, list] = {}
        self.order: list[tuple[int, int]] = []
        p = 0
        while len(self.order) < iterations:
            self.order += [(p, k) for k in range(len(self._batches(p)))]
            p += 1
        self.order = self.order[:iterations]

    def _batches(self, p: int) -> list:
        if p not in self._passes:
            self._passes[p] = length_batches(self.seqs, self.batch, np.random.default_rng([self.seed, p]))
        return self._passes[p]

    def group(self, i: int) -> list:
        p, k = self.order[i]
        return self._batches(p)[k]

    def optimiser_steps(self, window: int) -> int:
        return sum(len(windows(self.group(i), window)) for i in range(len(self.order)))


# ----------------------------------------------------------------------------- the run

@dataclass
class _Run:
    """Everything the iteration loop needs."""

    parent: _Parent
    cfg: FinetuneConfig
    model: torch.nn.Module
    plan: _Plan
    losses_off: tuple[str, ...]
    info: dict
    extra: dict
    out: Path
    runtime: Runtime


def _prepare(parent: _Parent, demos, out: Path, cfg: FinetuneConfig, resume: bool,
             command: str | None, progress: bool, runtime: Runtime) -> _Run:
    """Demos, model, losses, train.json (checked against a run being resumed)."""
    check_writable(out, what="run folder")
    demos = _load_demos(demos, out, parent, command, progress)
    _check_demos(demos, parent)
    have = available_targets(demos)
    on, off = select_losses(parent.kind, parent.config, have, cfg.goal_swap, str(demos.root))
    window = cfg.window or int((parent.extra.get("train_config") or {}).get("window", 64))
    cfg = dataclasses.replace(cfg, window=window)
    model = load_checkpoint(parent.path, expected_kind=parent.kind)
    frozen = freeze_parameters(model, cfg.freeze)
    coefficient = demos.inflection_coefficient()
    if not math.isfinite(coefficient):
        raise RimbenchError(f"{demos.root}: no successful demonstrations to fine-tune on")
    seqs = training_sequences(demos, coefficient, parent.config.num_actions, with_map=on["map"],
                              blind=cfg.blind, visits=parent.config.visit_map,
                              cells=parent.config.cell_source if parent.config.goal_cells else None)
    if not seqs:
        raise RimbenchError(f"{demos.root}: no successful demonstrations to fine-tune on")
    stats = demos.manifest.get("stats") or demos.stats()
    ft = {"parent": str(parent.path), "parent_sha256": parent.sha256, "parent_demo_config":
          parent.demo_config, "losses": on, "losses_off": off, "available_targets": have,
          "frozen": frozen}
    info = {"policy": parent.kind, "train_config": cfg.to_dict(), "model_config": parent.config.to_dict(),
            "demos": str(demos.root), "demo_stats": stats, "demo_config": demos.manifest["config"],
            "inflection_coefficient": coefficient, "command": command or "",
            "git_revision": source_revision(), "hardware": runtime.info(), "finetune": ft}
    _check_resume(out, info, resume, {"train_config": FinetuneConfig, "model_config": ModelConfig})
    old = out / "train.json"
    if resume and old.exists() and (json.loads(old.read_text()).get("finetune") or {}).get(
            "parent_sha256") != parent.sha256:
        raise RimbenchError(f"{out}: cannot resume, it fine-tuned another checkpoint than {parent.path}")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "train.json", json.dumps(info, indent=1))
    extra = {k: v for k, v in parent.extra.items() if k not in ("epoch", "train", "val")}
    extra.update(command=info["command"], git_revision=info["git_revision"], demos=stats,
                 demo_config=info["demo_config"], inflection_coefficient=coefficient,
                 train_config=info["train_config"], finetune=ft)
    model.to(runtime.device).train()
    return _Run(parent, cfg, model, _Plan(seqs, cfg.batch, cfg.seed, cfg.iterations),
                tuple(k for k in LOSS_NEEDS if not on[k]), info, extra, out, runtime)


def _optimiser(run: _Run):
    cfg = run.cfg
    trainable = [p for p in run.model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(trainable, lr=cfg.lr, betas=tuple(cfg.betas),
                                  weight_decay=cfg.weight_decay)
    total = max(1, run.plan.optimiser_steps(cfg.window))
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, _schedule(min(cfg.warmup, total // 2), total))
    return optimizer, scheduler, total


def _save(run: _Run, optimizer, scheduler, iteration: int, means: dict) -> None:
    """The checkpoint after `iteration` (0-based) and the trainer state to resume from it."""
    extra = dict(run.extra, iteration=iteration + 1, train=means)
    save_checkpoint(run.out / "last.safetensors", run.model, run.parent.config, extra)
    scaler = {"grad_scaler": run.runtime.scaler.state_dict()} if run.runtime.scaler else {}
    _save_trainer_state(run.out / "trainer.safetensors", optimizer, scheduler, iteration, math.inf, scaler)


def _drop_log_rows(path: Path, start: int) -> None:
    """Remove the log rows of iterations >= start (run after the last save, redone now)."""
    if not path.exists():
        return
    lines = path.read_text().splitlines(keepends=True)
    keep = lines[:1] + [ln for ln in lines[1:] if int(ln.split(",", 1)[0]) < start]
    if len(keep) != len(lines):
        atomic_write_text(path, "".join(keep))


def _iterate(run: _Run, progress: bool, resume: bool) -> None:
    cfg, runtime, model = run.cfg, run.runtime, run.model
    optimizer, scheduler, total = _optimiser(run)
    start = 0
    if resume and (run.out / "trainer.safetensors").exists():
        load_checkpoint(run.out / "last.safetensors", expected_kind=run.parent.kind,
                        expected_config=run.parent.config, into=model)
        model.train()
        meta = _load_trainer_state(run.out / "trainer.safetensors", optimizer, scheduler)
        start = int(meta["epoch"]) + 1
        saved = model.checkpoint_extra.get("iteration")
        if saved != start:   # a stop between the two writes of one save
            raise RimbenchError(f"{run.out}: last.safetensors holds iteration {saved} but "
                                f"trainer.safetensors iteration {start}; cannot resume")
        _drop_log_rows(run.out / "log.csv", start)
        if runtime.scaler is not None and meta["extra"].get("grad_scaler"):
            runtime.scaler.load_state_dict(meta["extra"]["grad_scaler"])
    logs = _Logs(run.out)
    bar = tqdm(total=total, initial=scheduler.last_epoch, desc=f"fine-tune {run.parent.kind}",
               unit="step", disable=not progress)
    t0, means = time.time(), {}
    try:
        for i in range(start, cfg.iterations):
            # iteration i's randomness (dropout, visual-prediction targets) comes from (seed, i)
            torch.manual_seed(cfg.seed * 1000 + i)
            gen = runtime.generator(cfg.seed * 1000 + i + 1)
            swap_rng = np.random.default_rng([cfg.seed, i, 23]) if cfg.goal_swap > 0 else None
            group = run.plan.group(i)
            sums = run_batch(model, group, cfg.window, optimizer, scheduler, cfg.clip, gen,
                             goal_swap=cfg.goal_swap, swap_rng=swap_rng, runtime=runtime,
                             losses_off=run.losses_off)
            means = _means(sums)
            logs.write(i, scheduler.last_epoch, "train", means, optimizer.param_groups[0]["lr"],
                       time.time() - t0)
            bar.update(len(windows(group, cfg.window)))
            bar.set_postfix(loss=f"{means['total']:.3f}")
            if (i + 1) % cfg.save_every == 0 or i + 1 == cfg.iterations:
                _save(run, optimizer, scheduler, i, means)
    finally:
        bar.close()
        logs.close()


def finetune(checkpoint, demos, out, iterations: int = 120, batch: int = 32, resume: bool = False,
             command: str | None = None, progress: bool = True, threads: int | None = None,
             device: str = "auto", precision: str = "auto", **overrides) -> Path:
    """Fine-tune `checkpoint` on `demos` (a DemoSet, a demo folder, or a folder of robot
    recordings) into run folder `out`; -> the fine-tuned checkpoint (out/last.safetensors).

    `overrides`: FinetuneConfig fields (lr, window, warmup, seed, save_every, freeze, ...).
    One process (no torchrun: a few demos are a few batches); `device` / `precision` as the
    trainer's."""
    cfg = FinetuneConfig(iterations=int(iterations), batch=int(batch),
                         **{k: tuple(v) if k in ("freeze", "betas") else v for k, v in overrides.items()})
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        raise RimbenchError("fine-tuning runs in one process; start it without torchrun")
    parent = _read_parent(checkpoint)
    torch.set_num_threads(int(threads or 1))   # as the trainer: one thread unless told
    out = Path(out)
    run = _prepare(parent, demos, out, cfg, resume, command, progress, _runtime(device, precision))
    _iterate(run, progress, resume)
    return out / "last.safetensors"
