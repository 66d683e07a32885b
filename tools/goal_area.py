#!/usr/bin/env python3
"""How much of the frame the goal fills where the expert stops, against where it is seen
from far away: the evidence behind `run --stop-area` (docs/finding-objects.md).

    python tools/goal_area.py demos/habitat-inside2 \
        --checkpoint studies/checkpoints/habitat-e18/gru-e18-cpu-small.safetensors

For each demo, the goal category's pixel fraction (the stored ground-truth area) at the
expert's stop, and at the steps where the goal is in view more than FAR metres (straight
line) from where the expert stops; then, per threshold, the share of stops a `stop_area`
rule would keep and of far views it would refuse. With --checkpoint the same for the
checkpoint's learned detector on the houses its training held out for the validation loss
(the last 5% by scene id), behind its presence gate (P >= --gate; stop_area 0 is the gate
alone, and a far view is one the gate passes).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from rimbench.errors import RimbenchError
from rimbench.policies.checkpoint import load_checkpoint
from rimbench.training.demos import DemoSet
from rimbench.training.trainer import split_houses

THRESHOLDS = (0.0, 0.005, 0.01, 0.02, 0.03, 0.05)


def stop_and_far(episodes, areas, far: float):
    """(areas at the expert's stops, areas of goal views more than `far` m from the stop)."""
    stops, views = [], []
    for ep, area in zip(episodes, areas):
        goal = area[:, ep.meta["objectgoal"]]
        dist = np.linalg.norm(ep.position - ep.position[-1], axis=1)
        stops.append(goal[-1])
        views.append(goal[(goal > 0) & (dist > far)])
    return np.array(stops), np.concatenate(views)


def report(name: str, stops: np.ndarray, views: np.ndarray) -> None:
    seen = stops[stops >= 0]   # -1: a stop the presence gate refuses
    print(f"{name}: {len(stops)} stops ({len(stops) - len(seen)} refused by the presence gate), "
          f"median goal area {np.median(seen):.3f} (10th percentile {np.percentile(seen, 10):.4f}); "
          f"{len(views)} far views, median {np.median(views):.4f}")
    print("| stop_area | stops kept | far views refused |\n| ---: | ---: | ---: |")
    for t in THRESHOLDS:
        print(f"| {t} | {np.mean(stops >= t):.2f} | {np.mean(views < t):.2f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("demos")
    parser.add_argument("--checkpoint", help="a --goal-detector checkpoint trained on DEMOS")
    parser.add_argument("--far", type=float, default=2.0, help="metres (default 2)")
    parser.add_argument("--gate", type=float, default=0.5, help="the presence gate (default 0.5)")
    args = parser.parse_args()
    episodes = [ep for ep in DemoSet(args.demos).episodes if ep.meta["success"]]
    report("ground truth, all demos", *stop_and_far(episodes, [ep.area.astype(np.float32)
                                                               for ep in episodes], args.far))
    if not args.checkpoint:
        return
    model = load_checkpoint(args.checkpoint).eval()
    if model.encoder.detector is None:
        raise SystemExit(f"{args.checkpoint}: no goal detector (trained without --goal-detector)")
    held = {s.scene_id for s in split_houses(_scenes(episodes), 0.05)[1]}
    episodes = [ep for ep in episodes if ep.meta["scene_id"] in held]
    areas, predicted, true = [], [], []
    with torch.no_grad():
        for ep in episodes:
            presence, area = model.encoder.detector(torch.from_numpy(ep.rgb.astype(np.float32)),
                                                    torch.from_numpy(ep.depth.astype(np.float32)))
            seen = torch.sigmoid(presence).numpy() >= args.gate
            areas.append(np.where(seen, area.numpy(), -1.0))   # refused by the presence gate
            predicted.append(area.numpy()[:, ep.meta["objectgoal"]])
            true.append(ep.area[:, ep.meta["objectgoal"]].astype(np.float32))
    corr = np.corrcoef(np.concatenate(predicted), np.concatenate(true))[0, 1]
    print(f"learned goal area against the true one, every step: correlation {corr:.2f}")
    report(f"learned detector, {len(held)} held-out houses", *stop_and_far(episodes, areas, args.far))


def _scenes(episodes):
    """split_houses takes objects with a scene_id."""
    return [argparse.Namespace(scene_id=ep.meta["scene_id"]) for ep in episodes]


if __name__ == "__main__":
    try:
        main()
    except RimbenchError as exc:   # a bad folder or checkpoint: one line, no traceback
        raise SystemExit(f"goal_area.py: error: {exc}") from None
