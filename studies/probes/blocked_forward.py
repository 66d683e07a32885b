"""Do the frozen features tell a blocked forward move? A logistic probe over a demo folder.

    python studies/probes/blocked_forward.py DEMO_FOLDER

Takes every executed move_forward of the folder's shards, the stored RGB and depth
features of the step before it, and whether it was blocked (`collided`); fits an
L2-regularised logistic regression on a random 80% of those steps and prints the held-out
AUC and accuracy for depth, RGB and both. A DAgger folder whose learner often runs into
things (docs/finding-objects.md: round 3) gives enough blocked moves to probe.
"""

import argparse
from pathlib import Path

import numpy as np
import torch


def load(folder: Path):
    depth, rgb, blocked = [], [], []
    for shard in sorted((folder / "shards").glob("*.npz")):
        data = np.load(shard)
        forward = data["action"] == 1
        depth.append(data["depth"][forward].astype(np.float32))
        rgb.append(data["rgb"][forward].astype(np.float32))
        blocked.append(data["collided"][forward])
    return np.concatenate(depth), np.concatenate(rgb), np.concatenate(blocked).astype(np.float32)


def auc(scores: np.ndarray, positive: np.ndarray) -> float:
    ranks = np.empty(len(scores))
    ranks[np.argsort(scores)] = np.arange(len(scores))
    n_pos = positive.sum()
    return float((ranks[positive].sum() - n_pos * (n_pos - 1) / 2) / (n_pos * (~positive).sum()))


def probe(features: np.ndarray, target: np.ndarray, train: np.ndarray, test: np.ndarray) -> tuple[float, float]:
    mean, std = features[train].mean(0), features[train].std(0) + 1e-6
    x = torch.tensor((features - mean) / std)
    y = torch.tensor(target)
    w = torch.zeros(x.shape[1], requires_grad=True)
    b = torch.zeros(1, requires_grad=True)
    opt = torch.optim.LBFGS([w, b], max_iter=200)
    tr = torch.as_tensor(train)

    def closure():
        opt.zero_grad()
        loss = torch.nn.functional.binary_cross_entropy_with_logits(x[tr] @ w + b, y[tr]) + 1e-3 * (w * w).sum()
        loss.backward()
        return loss

    opt.step(closure)
    scores = (x[torch.as_tensor(test)] @ w + b).detach().numpy()
    positive = target[test] > 0.5
    return auc(scores, positive), float(((scores > 0) == positive).mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path)
    args = parser.parse_args()
    depth, rgb, blocked = load(args.folder)
    order = np.random.default_rng(0).permutation(len(blocked))
    train, test = order[: int(0.8 * len(order))], order[int(0.8 * len(order)):]
    print(f"{len(blocked)} forward moves, {blocked.mean():.3f} blocked")
    majority = max(blocked[test].mean(), 1 - blocked[test].mean())
    for name, features in (("depth", depth), ("rgb", rgb), ("both", np.concatenate([depth, rgb], 1))):
        a, acc = probe(features, blocked, train, test)
        print(f"{name:6s} held-out AUC {a:.3f}, accuracy {acc:.3f} (majority {majority:.3f})")


if __name__ == "__main__":
    main()
