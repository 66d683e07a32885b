"""Pretraining the small-CNN RGB-D encoder on frames rendered in train-split houses.

- `collect_frames(...)`: RGB-D and semantic frames at random navigable poses, rendered with
  the benchmark's robot and camera exactly as the environment builds them, a share of them
  in a labelled object's view region facing it (where an episode's stop is decided), with
  per-category `presence`, `area` and `near` targets.
- `pretrain_small_encoder(...)`: trains `SmallCNNEncoder` with auxiliary heads on them,
  drops the heads and saves the frozen encoder with its provenance.
- `pretrain_cell_head(...)`: trains the goal-cell head (rimbench.policies.cells) on a frozen
  encoder's final maps of such frames, against their per-cell category fractions.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm import tqdm

import rimbench
from rimbench.errors import RimbenchError
from rimbench.io import check_writable
from rimbench.policies.cells import CELLS, CellDetector, CellHead, encoder_maps, semantic_cells, to_uint8
from rimbench.policies.encoders import SmallCNN, SmallCNNConfig, SmallCNNEncoder, load_encoder
from rimbench.resources import source_revision
from rimbench.robots.embodiment import get_embodiment
from rimbench.scenes.house import load_house, view_region
from rimbench.scenes.splits import split_names, split_seeds
from rimbench.sim.camera import CameraSpec
from rimbench.sim.render import Renderer
from rimbench.sim.world import World
from rimbench.tasks.benchmark import Benchmark, get_benchmark
from rimbench.tasks.env import geom_category_map
from rimbench.tasks.targets import PRESENCE_FRACTION, semantic_targets

TILT_PROB = 1 / 3               # share of frames looking one tilt step up or down
NEAR_PROB = 0.3                 # share of frames in an object's view region, facing it
NEAR_YAW_JITTER = math.pi / 4   # rad either side of the direction to the object
DEPTH_TARGET_SIZE = (30, 40)    # H x W of the depth-reconstruction target
AREA_BETA = 0.05                # smooth-L1 beta on sqrt(area)
VAL_FRACTION = 0.1


# ----------------------------------------------------------------------------- frames

@dataclass
class FrameSet:
    """Rendered frames and their semantic targets."""

    rgb: np.ndarray          # (N, H, W, 3) uint8
    depth: np.ndarray        # (N, H, W, 1) float16 metres
    presence: np.ndarray     # (N, C) bool
    area: np.ndarray         # (N, C) float32 pixel fraction
    near: np.ndarray         # (N, C) bool: present and standing in its view region
    cells: np.ndarray        # (N, C, G) uint8: per-cell category fractions x 255 (policies.cells)
    house: np.ndarray        # (N,) int64 house seed of each frame
    pose: np.ndarray         # (N, 4) float64 x, y, yaw (rad), camera tilt (deg)
    categories: tuple[str, ...]
    depth_range: tuple[float, float]
    camera: str = ""
    benchmark: str = ""
    info: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.rgb.shape[0])

    def subset(self, index) -> "FrameSet":
        """Frames at `index` (a slice gives views, no copy)."""
        index = index if isinstance(index, slice) else np.asarray(index)
        return FrameSet(self.rgb[index], self.depth[index], self.presence[index],
                        self.area[index], self.near[index], self.cells[index], self.house[index],
                        self.pose[index],
                        self.categories, self.depth_range, self.camera, self.benchmark, dict(self.info))


def presence_min_pixels(height: int, width: int) -> int:
    """The pixel count from which a category is present in a height x width image."""
    return max(1, math.ceil(PRESENCE_FRACTION * height * width - 1e-9))


def _benchmark(benchmark):
    return benchmark if isinstance(benchmark, Benchmark) else get_benchmark(benchmark)


def _camera(bench, camera):
    if isinstance(camera, CameraSpec):
        return camera
    return bench.camera(**(camera or {}))


def train_seeds(houses=None) -> list[int]:
    """The first `houses` seeds of the train scene split (all of them for None)."""
    seeds = list(split_seeds("train"))
    if houses is None:
        return seeds
    houses = int(houses)
    if not 1 <= houses <= len(seeds):
        raise RimbenchError(f"houses={houses}: the train split has {len(seeds)} houses "
                            f"(seeds {seeds[0]}..{seeds[-1]})")
    return seeds[:houses]


def _check_train_seeds(seeds) -> list[int]:
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise RimbenchError("collect_frames: no house seeds given")
    for split in split_names():
        if split == "train":
            continue
        held_out = set(split_seeds(split))
        bad = [s for s in seeds if s in held_out]
        if bad:
            raise RimbenchError(f"house seed(s) {bad[:5]} belong to the {split} split; pretrain "
                                f"only on train houses (seeds {train_seeds()[0]}.."
                                f"{train_seeds()[-1]})")
    return seeds


@dataclass
class _ViewRegions:
    """Per category, the union of its instances' view regions on the navigation grid, and
    each instance's region cells and footprint centre (to place frames facing it)."""

    masks: np.ndarray                                   # (C, rows, cols) bool
    instances: list[tuple[int, np.ndarray, np.ndarray]]  # (category, centre xy, cells (k, 2))


def _view_regions(house, nav, categories) -> _ViewRegions:
    index = {c: i for i, c in enumerate(categories)}
    masks = np.zeros((len(categories), *nav.navigable.shape), dtype=bool)
    instances = []
    for obj in house.objects:
        if obj.category not in index:
            continue
        region = view_region(nav, obj.footprint)
        if not region.any():
            continue
        c = index[obj.category]
        masks[c] |= region
        centre = np.asarray(obj.footprint, dtype=float).mean(axis=0)
        instances.append((c, centre, np.argwhere(region)))
    return _ViewRegions(masks, instances)


def _face_objects(rng, nav, regions: _ViewRegions, positions: np.ndarray, yaws: np.ndarray,
                  near_prob: float) -> None:
    """Move a share near_prob of the poses (in place) into the view region of a labelled
    instance (category drawn uniformly among the house's, then one of its instances), facing
    it up to NEAR_YAW_JITTER off."""
    if near_prob <= 0:
        return                      # no draw: near_prob=0 renders the earlier recipe's poses
    chosen = rng.random(len(positions)) < near_prob
    if not regions.instances or not chosen.any():
        return
    by_category: dict[int, list[int]] = {}
    for k, (c, _, _) in enumerate(regions.instances):
        by_category.setdefault(c, []).append(k)
    cats = sorted(by_category)
    res = nav.resolution
    for i in np.nonzero(chosen)[0]:
        options = by_category[cats[rng.integers(len(cats))]]
        _, centre, cells = regions.instances[options[rng.integers(len(options))]]
        cell = cells[rng.integers(len(cells))]
        # jittered within the (navigable) cell
        xy = nav.grid.cell_to_world(cell) + rng.uniform(-0.45 * res, 0.45 * res, 2)
        positions[i, :2] = xy
        yaws[i] = math.atan2(centre[1] - xy[1], centre[0] - xy[0]) + \
            rng.uniform(-NEAR_YAW_JITTER, NEAR_YAW_JITTER)


def _in_regions(nav, regions: _ViewRegions, xy) -> np.ndarray:
    """(C,) bool: whether position xy lies in each category's view region."""
    r, c = (int(np.asarray(v).ravel()[0]) for v in nav.grid.world_to_cell(np.asarray(xy)[:2]))
    C, rows, cols = regions.masks.shape
    if not (0 <= r < rows and 0 <= c < cols):
        return np.zeros(C, dtype=bool)
    return regions.masks[:, r, c].copy()


def _frame_seeds(seeds) -> list[int]:
    """collect_frames' house seeds: an int n is the first n train houses, None the first 20."""
    if seeds is None:
        seeds = train_seeds(20)
    elif isinstance(seeds, (int, np.integer)):
        seeds = train_seeds(int(seeds))
    return _check_train_seeds(seeds)


@dataclass(frozen=True)
class _FrameRecipe:
    """How collect_frames renders a house: the benchmark's robot and camera, how many
    frames, and the share of them tilted or facing a labelled object."""

    bench: Benchmark
    spec: CameraSpec
    embodiment: object
    per_house: int
    rng_seed: int
    tilt_prob: float
    near_prob: float


def _empty_frames(recipe: _FrameRecipe, seeds: list[int]) -> FrameSet:
    """A FrameSet of every house's frames, its arrays to be filled house by house."""
    n, C = recipe.per_house * len(seeds), len(recipe.bench.categories)
    H, W = recipe.spec.height, recipe.spec.width
    return FrameSet(rgb=np.empty((n, H, W, 3), dtype=np.uint8),
                    depth=np.empty((n, H, W, 1), dtype=np.float16),
                    presence=np.zeros((n, C), dtype=bool), area=np.zeros((n, C), dtype=np.float32),
                    near=np.zeros((n, C), dtype=bool), cells=np.zeros((n, C, CELLS), dtype=np.uint8),
                    house=np.repeat(np.asarray(seeds, dtype=np.int64), recipe.per_house),
                    pose=np.zeros((n, 4), dtype=np.float64),
                    categories=tuple(recipe.bench.categories),
                    depth_range=tuple(recipe.spec.depth_range), camera=recipe.spec.name,
                    benchmark=recipe.bench.name)


def _frame_tilts(rng, world, recipe: _FrameRecipe) -> list[float]:
    """Per frame the camera tilt (deg): its own, or with probability tilt_prob one tilt step
    up or down where the tilt joint allows."""
    step = float(recipe.bench.tilt_angle_deg)
    base_tilt = world.camera_tilt_deg()
    lo, hi = world.tilt_range_deg()
    options = [t for t in (base_tilt + step, base_tilt - step) if lo - 1e-6 <= t <= hi + 1e-6]
    tilted = rng.random(recipe.per_house) < recipe.tilt_prob
    choice = rng.integers(0, max(1, len(options)), recipe.per_house)
    return [float(np.clip(options[choice[i]] if (tilted[i] and options) else base_tilt, lo, hi))
            for i in range(recipe.per_house)]


def _render_house(recipe: _FrameRecipe, seed: int, frames: FrameSet, start: int, bar) -> None:
    """Render house `seed`'s frames into frames[start:start + per_house]. Its poses depend
    only on (rng_seed, seed): uniform over the navigable area with a random yaw, a share
    near_prob moved into view regions facing an object."""
    spec, categories = recipe.spec, frames.categories
    house = load_house(seed)
    world = World(spec, embodiment=recipe.embodiment, scene=house.mjcf_model())
    renderer = Renderer(world.model, spec.width, spec.height)
    try:
        nav = house.navmesh(recipe.embodiment.radius, recipe.embodiment.height)
        geom_category = geom_category_map(house, world.model, categories)
        rng = np.random.default_rng([int(recipe.rng_seed), int(seed)])
        positions = nav.sample(rng, recipe.per_house)
        yaws = rng.uniform(-math.pi, math.pi, recipe.per_house)
        regions = _view_regions(house, nav, categories)
        _face_objects(rng, nav, regions, positions, yaws, recipe.near_prob)
        tilts = _frame_tilts(rng, world, recipe)
        for i in range(recipe.per_house):
            k = start + i
            world.set_tilt_deg(tilts[i])
            world.set_base_pose(float(positions[i, 0]), float(positions[i, 1]), float(yaws[i]))
            frame = renderer.render(world.data, world.camera_id, depth_range=spec.depth_range,
                                    noise=spec.noise_model, rng=rng, segmentation=True)
            frames.rgb[k] = frame.rgb
            frames.pose[k] = (positions[i, 0], positions[i, 1], yaws[i], world.camera_tilt_deg())
            frames.depth[k, ..., 0] = frame.depth
            seg = frame.segmentation
            semantic = np.where(seg >= 0, geom_category[np.maximum(seg, 0)], -1)
            frames.presence[k], frames.area[k] = semantic_targets(semantic, len(categories))
            frames.cells[k] = to_uint8(semantic_cells(semantic, len(categories)))
            # "a stop here for this category would be at its goal"
            frames.near[k] = frames.presence[k] & _in_regions(nav, regions, positions[i])
            bar.update(1)
    finally:
        renderer.close()


def collect_frames(benchmark="objectnav-tiago", seeds=None, frames_per_house: int = 400,
                   rng_seed: int = 0, progress: bool = True, camera=None,
                   tilt_prob: float = TILT_PROB, near_prob: float = NEAR_PROB) -> FrameSet:
    """Render RGB-D + semantic frames at random navigable poses of train-split houses.

    benchmark: a name, a TOML path or a Benchmark (robot + camera). seeds: house seeds (an
    int n: the first n train houses; None: the first 20). camera: CameraSpec field
    overrides (e.g. {"width": 80, "height": 60}) or a CameraSpec. Poses of a house depend
    only on (rng_seed, house seed). Targets per frame (rimbench.tasks.targets, shared
    with the demonstrations): `area` the pixel fraction of each category, `presence` area
    >= PRESENCE_FRACTION, and `near`: present, and the camera stands in the view region
    of one of its instances (navigable cells within 1 m of its footprint).
    """
    bench = _benchmark(benchmark)
    spec = _camera(bench, camera)
    seeds = _frame_seeds(seeds)
    per_house = int(frames_per_house)
    if per_house < 1:
        raise RimbenchError(f"frames_per_house={frames_per_house}: must be >= 1")
    if not 0.0 <= float(near_prob) <= 1.0:
        raise RimbenchError(f"near_prob={near_prob}: must be in [0, 1]")
    recipe = _FrameRecipe(bench, spec, get_embodiment(bench.robot), per_house, rng_seed,
                          tilt_prob, near_prob)
    frames = _empty_frames(recipe, seeds)
    bar = tqdm(total=len(frames), desc="frames", unit="frame", disable=not progress,
               dynamic_ncols=True)
    try:
        for h, seed in enumerate(seeds):
            bar.set_postfix_str(f"house {seed}")
            _render_house(recipe, seed, frames, h * per_house, bar)
    finally:
        bar.close()
    frames.info = {"image": [spec.height, spec.width], "rng_seed": int(rng_seed),
                   "tilt_prob": tilt_prob, "near_prob": float(near_prob),
                   "presence_min_pixels": presence_min_pixels(spec.height, spec.width),
                   "frames_per_house": per_house}
    return frames


# ----------------------------------------------------------------------------- training

def average_precision(scores: np.ndarray, labels: np.ndarray) -> float | None:
    """AP of one category (mean precision at each positive, ties broken stably); None
    when the labels are all one class."""
    labels = np.asarray(labels, dtype=bool)
    if labels.all() or not labels.any():
        return None
    order = np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable")
    hits = labels[order]
    precision = np.cumsum(hits) / np.arange(1, len(hits) + 1)
    return float(precision[hits].mean())


def mean_average_precision(scores: np.ndarray, labels: np.ndarray) -> float | None:
    aps = [average_precision(scores[:, c], labels[:, c]) for c in range(labels.shape[1])]
    aps = [a for a in aps if a is not None]
    return float(np.mean(aps)) if aps else None


def _split(frames: FrameSet, seed: int) -> tuple[np.ndarray, np.ndarray, str]:
    """(train indices, val indices, how): whole houses when there are >= 10, else frames."""
    rng = np.random.default_rng([int(seed), 7])
    n = len(frames)
    houses = np.unique(frames.house)
    if len(houses) >= 10:
        n_val = max(1, round(VAL_FRACTION * len(houses)))
        val_houses = np.sort(rng.permutation(houses)[:n_val])
        is_val = np.isin(frames.house, val_houses)
        how = f"houses {val_houses.tolist()}"
    else:
        n_val = min(n - 1, max(1, round(VAL_FRACTION * n)))
        is_val = np.zeros(n, dtype=bool)
        is_val[rng.permutation(n)[:n_val]] = True
        how = "random frames"
    return np.nonzero(~is_val)[0], np.nonzero(is_val)[0], how


def _make_heads(config, categories: int, near: bool = True):
    h, w = DEPTH_TARGET_SIZE
    heads = nn.ModuleDict({
        "rgb_presence": nn.Linear(config.rgb_dim, categories),
        "rgb_area": nn.Linear(config.rgb_dim, categories),
        "depth_presence": nn.Linear(config.depth_dim, categories),
        "depth_map": nn.Sequential(nn.Linear(config.depth_dim, 256), nn.ReLU(),
                                   nn.Linear(256, h * w)),
    })
    if near:   # created last, so without it the other heads start as in the earlier recipe
        heads["near"] = nn.Linear(config.rgb_dim + config.depth_dim, categories)
    return heads


class _Batches:
    """Tensors of a FrameSet, preprocessed by the encoder's own preprocessing, in chunks."""

    def __init__(self, net, frames: FrameSet, index: np.ndarray):
        self.index = index
        self.frames = frames
        self.net = net
        self.presence = torch.from_numpy(frames.presence[index].astype(np.float32))
        self.area = torch.from_numpy(np.sqrt(frames.area[index]).astype(np.float32))
        self.near = torch.from_numpy(frames.near[index].astype(np.float32))
        # depth-map targets: depth / far at the encoder's input size, area-averaged
        targets = []
        with torch.no_grad():
            for s in range(0, len(index), 256):
                d = torch.from_numpy(frames.depth[index[s:s + 256], ..., 0].astype(np.float32))
                targets.append(F.adaptive_avg_pool2d(net.preprocess_depth(d), DEPTH_TARGET_SIZE))
        self.depth_map = torch.cat(targets) if targets else torch.zeros(0, 1, *DEPTH_TARGET_SIZE)

    def __len__(self) -> int:
        return len(self.index)

    def take(self, rows) -> "_Batches":
        """A view on some local rows (targets shared, not recomputed)."""
        rows = np.asarray(rows)
        view = object.__new__(_Batches)
        view.net, view.frames, view.index = self.net, self.frames, self.index[rows]
        view.presence, view.area, view.near = self.presence[rows], self.area[rows], self.near[rows]
        view.depth_map = self.depth_map[rows]
        return view

    def get(self, rows, flip=None):
        """Inputs and targets of local rows; `flip` (bool tensor) mirrors some left-right."""
        rows_np = np.asarray(rows)
        idx = self.index[rows_np]
        rgb = self.net.preprocess_rgb(torch.from_numpy(self.frames.rgb[idx]))
        depth = self.net.preprocess_depth(torch.from_numpy(
            self.frames.depth[idx, ..., 0].astype(np.float32)))
        target = self.depth_map[rows_np]
        if flip is not None and bool(flip.any()):
            f = flip.view(-1, 1, 1, 1)
            rgb = torch.where(f, rgb.flip(-1), rgb)
            depth = torch.where(f, depth.flip(-1), depth)
            target = torch.where(f, target.flip(-1), target)
        return rgb, depth, {"presence": self.presence[rows_np], "area": self.area[rows_np],
                            "near": self.near[rows_np], "depth_map": target}


def _losses(net, heads, rgb, depth, targets) -> dict:
    fr, fd = net(rgb, depth)
    out = {"rgb_presence": heads["rgb_presence"](fr), "rgb_area": heads["rgb_area"](fr),
           "depth_presence": heads["depth_presence"](fd),
           "depth_map": heads["depth_map"](fd).view_as(targets["depth_map"])}
    losses = {
        "rgb_presence": F.binary_cross_entropy_with_logits(out["rgb_presence"], targets["presence"]),
        "rgb_area": F.smooth_l1_loss(out["rgb_area"], targets["area"], beta=AREA_BETA),
        "depth_map": F.l1_loss(out["depth_map"], targets["depth_map"]),
        "depth_presence": F.binary_cross_entropy_with_logits(out["depth_presence"],
                                                             targets["presence"]),
    }
    if "near" in heads:
        out["near"] = heads["near"](torch.cat([fr, fd], dim=-1))
        losses["near"] = F.binary_cross_entropy_with_logits(out["near"], targets["near"])
    losses["loss"] = sum(losses.values())
    return {"losses": losses, "outputs": out}


def _evaluate(net, heads, data: _Batches, far: float, batch: int = 256) -> dict:
    """Mean losses, presence accuracy and mAP (RGB and depth heads), depth error in metres."""
    if len(data) == 0:
        return {}
    net.eval(), heads.eval()
    sums: dict[str, float] = {}
    rgb_scores, depth_scores, near_scores = [], [], []
    with torch.no_grad():
        for s in range(0, len(data), batch):
            rows = np.arange(s, min(len(data), s + batch))
            rgb, depth, targets = data.get(rows)
            result = _losses(net, heads, rgb, depth, targets)
            for k, v in result["losses"].items():
                sums[k] = sums.get(k, 0.0) + float(v) * len(rows)
            rgb_scores.append(torch.sigmoid(result["outputs"]["rgb_presence"]).numpy())
            depth_scores.append(torch.sigmoid(result["outputs"]["depth_presence"]).numpy())
            if "near" in result["outputs"]:
                near_scores.append(torch.sigmoid(result["outputs"]["near"]).numpy())
    n = len(data)
    metrics = {k: v / n for k, v in sums.items()}
    labels = data.presence.numpy() > 0.5
    rgb_scores, depth_scores = np.concatenate(rgb_scores), np.concatenate(depth_scores)
    metrics["rgb_presence_acc"] = float(((rgb_scores > 0.5) == labels).mean())
    metrics["rgb_presence_map"] = mean_average_precision(rgb_scores, labels)
    metrics["depth_presence_acc"] = float(((depth_scores > 0.5) == labels).mean())
    metrics["depth_presence_map"] = mean_average_precision(depth_scores, labels)
    metrics["depth_map_l1_m"] = metrics["depth_map"] * far
    if near_scores:
        metrics["near_map"] = mean_average_precision(np.concatenate(near_scores),
                                                     data.near.numpy() > 0.5)
    metrics["near_rate"] = float((data.near.numpy() > 0.5).mean())
    metrics["positive_rate"] = float(labels.mean())
    return metrics


def _recalibrate_batchnorm(net, data: _Batches, max_frames: int = 2048, batch: int = 128) -> int:
    """Replace BatchNorm's running averages by exact statistics of (up to max_frames) train
    frames under the final weights; returns the frame count (0 without BatchNorm)."""
    norms = [m for m in net.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    if not norms or len(data) == 0:
        return 0
    momenta = [m.momentum for m in norms]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None          # cumulative average over the batches below
    n = min(len(data), max_frames)
    net.train()
    with torch.no_grad():
        for s in range(0, n, batch):
            rgb, depth, _ = data.get(np.arange(s, min(n, s + batch)))
            net(rgb, depth)
    for m, momentum in zip(norms, momenta):
        m.momentum = momentum
    net.eval()
    return n


def _fmt(metrics: dict) -> str:
    keys = ("loss", "rgb_presence", "rgb_area", "depth_map", "depth_presence", "near",
            "rgb_presence_acc", "rgb_presence_map", "depth_presence_map", "near_map",
            "depth_map_l1_m", "cell_map", "frame_presence_map")
    return " ".join(f"{k} {metrics[k]:.4f}" for k in keys
                    if k in metrics and metrics[k] is not None)


def _round(metrics: dict) -> dict:
    return {k: (round(v, 5) if isinstance(v, float) else v) for k, v in metrics.items()}


def _warmup_cosine(lr: float, total: int) -> Callable[[int], float]:
    """The learning rate at each step: a linear warm-up over min(200, total / 10) steps, then
    a cosine from lr down to 5% of it."""
    warmup = min(200, total // 10)

    def lr_at(step: int) -> float:
        if step < warmup:
            return lr * (step + 1) / warmup
        progress = (step - warmup) / max(1, total - warmup)
        return lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * progress)))
    return lr_at


@dataclass
class _Pretraining:
    """The encoder, its auxiliary heads, their optimiser and the frames they train on."""

    net: SmallCNN
    heads: nn.ModuleDict
    params: list
    optimizer: torch.optim.Optimizer
    train_data: _Batches
    val_data: _Batches
    val_split: str                  # how the validation frames were chosen
    far: float                      # depth far clip (m): the depth map's scale
    batch: int
    lr_at: Callable[[int], float]
    generator: torch.Generator      # batch order and flips
    step: int = 0

    @property
    def steps_per_epoch(self) -> int:
        return math.ceil(len(self.train_data) / self.batch)


def _start_pretraining(config, data: FrameSet, seed: int, lr: float, weight_decay: float,
                       batch: int, epochs: int, near_head: bool) -> _Pretraining:
    """Seeded initial weights, AdamW, and the train / validation split (whole houses when
    there are at least 10, else random frames)."""
    torch.manual_seed(int(seed))
    net = SmallCNN(config)
    heads = _make_heads(config, len(data.categories), near=near_head)
    params = list(net.parameters()) + list(heads.parameters())
    optimizer = torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay)
    train_idx, val_idx, how = _split(data, seed)
    train_data, val_data = _Batches(net, data, train_idx), _Batches(net, data, val_idx)
    total = math.ceil(len(train_data) / int(batch)) * int(epochs)
    return _Pretraining(net, heads, params, optimizer, train_data, val_data, how,
                        far=float(config.depth_range[1]), batch=int(batch),
                        lr_at=_warmup_cosine(lr, total),
                        generator=torch.Generator().manual_seed(int(seed)))


def _train_epoch(run: _Pretraining, desc: str, progress: bool) -> dict:
    """One pass over the train frames in random order, half of them mirrored; -> the mean
    train losses."""
    run.net.train(), run.heads.train()
    order = torch.randperm(len(run.train_data), generator=run.generator).numpy()
    sums: dict[str, float] = {}
    seen = 0
    bar = tqdm(range(run.steps_per_epoch), desc=desc, unit="step", disable=not progress,
               dynamic_ncols=True, leave=False)
    for b in bar:
        rows = order[b * run.batch:(b + 1) * run.batch]
        flip = torch.rand(len(rows), generator=run.generator) < 0.5
        rgb, depth, targets = run.train_data.get(rows, flip=flip)
        for group in run.optimizer.param_groups:
            group["lr"] = run.lr_at(run.step)
        losses = _losses(run.net, run.heads, rgb, depth, targets)["losses"]
        run.optimizer.zero_grad(set_to_none=True)
        losses["loss"].backward()
        torch.nn.utils.clip_grad_norm_(run.params, 5.0)
        run.optimizer.step()
        run.step += 1
        seen += len(rows)
        for k, v in losses.items():
            sums[k] = sums.get(k, 0.0) + float(v.detach()) * len(rows)
        bar.set_postfix(loss=f"{sums['loss'] / seen:.4f}")
    bar.close()
    return {k: v / seen for k, v in sums.items()}


def _train_epochs(run: _Pretraining, epochs: int, progress: bool, log) -> list[dict]:
    """Every epoch with its validation; -> the per-epoch history."""
    history = []
    for epoch in range(int(epochs)):
        t_epoch = time.perf_counter()
        train_metrics = _train_epoch(run, f"epoch {epoch + 1}/{epochs}", progress)
        val_metrics = _evaluate(run.net, run.heads, run.val_data, run.far)
        seconds = time.perf_counter() - t_epoch
        history.append({"epoch": epoch + 1, "seconds": round(seconds, 2),
                        "train": _round(train_metrics), "val": _round(val_metrics)})
        log(f"epoch {epoch + 1}/{epochs} ({seconds:.1f} s)  train: {_fmt(train_metrics)}")
        log(f"epoch {epoch + 1}/{epochs}  val: {_fmt(val_metrics)}")
    return history


def _pretrain_frames(benchmark, houses: int, frames: int, seed: int, progress: bool, camera,
                     near_prob: float) -> FrameSet:
    """`frames` frames spread evenly over the first `houses` train houses."""
    seeds = train_seeds(houses)
    data = collect_frames(benchmark, seeds=seeds, frames_per_house=math.ceil(int(frames) / len(seeds)),
                          rng_seed=seed, progress=progress, camera=camera, near_prob=near_prob)
    return data.subset(slice(0, int(frames))) if len(data) > int(frames) else data


def _check_pretrain_options(houses, frames, epochs, batch, lr) -> None:
    for name, value, low in (("houses", houses, 1), ("frames", frames, 2), ("epochs", epochs, 1),
                             ("batch", batch, 1)):
        if int(value) < low:
            raise RimbenchError(f"{name}={value}: must be >= {low}")
    if not lr > 0:
        raise RimbenchError(f"lr={lr}: must be > 0")


def pretrain_small_encoder(out_path, benchmark="objectnav-tiago", houses: int = 100,
                           frames: int = 40000, epochs: int = 12, batch: int = 64,
                           lr: float = 1e-3, seed: int = 0, progress: bool = True,
                           provenance: dict | None = None, data: FrameSet | None = None,
                           camera=None, config=None, weight_decay: float = 1e-4,
                           log=None, near_prob: float = NEAR_PROB,
                           near_head: bool = True) -> Path:
    """Train the small-CNN encoder on `frames` frames of the first `houses` train houses
    (or on a given FrameSet `data`), save it to `out_path` (heads dropped) and return the path.

    Heads: RGB features -> per-category presence (BCE) and area (smooth L1 on sqrt(area),
    which spreads the many small objects); depth features -> a 30 x 40 depth map (L1 on
    depth / far clip) and presence (BCE); both towers' features -> near (BCE). AdamW,
    warm-up then cosine learning rate, grad-norm clip 5, random horizontal flips; at the end
    BatchNorm's running statistics are recomputed on up to 2,048 train frames under the
    final weights. About 10% of the frames are held out for validation. Deterministic given
    the seed (on one machine and torch version).

    camera: CameraSpec overrides for the rendered frames (the encoder's input stays
    config.input_size). config: a SmallCNNConfig (default: the standard one with the
    camera's depth range). log: a callable for the per-epoch lines (default tqdm.write).
    """
    _check_pretrain_options(houses, frames, epochs, batch, lr)
    check_writable(out_path, kind="file", what="encoder file")
    log = log or tqdm.write
    t0 = time.perf_counter()
    if data is None:
        data = _pretrain_frames(benchmark, houses, frames, seed, progress, camera, near_prob)
    if len(data) < 2:
        raise RimbenchError(f"pretraining needs at least 2 frames, got {len(data)}")
    collect_s = time.perf_counter() - t0
    config = config or SmallCNNConfig(depth_range=tuple(data.depth_range))
    run = _start_pretraining(config, data, seed, lr, weight_decay, batch, epochs, near_head)
    net, heads, far = run.net, run.heads, run.far
    # train frames to measure the loss before and after
    probe = run.train_data.take(
        torch.randperm(len(run.train_data), generator=run.generator)[:512].sort().values.numpy())
    initial = _evaluate(net, heads, probe, far)
    log(f"pretrain: {len(run.train_data)} train / {len(run.val_data)} val frames ({run.val_split}), "
        f"{run.steps_per_epoch} steps per epoch; initial train loss {initial['loss']:.4f}")

    t_train = time.perf_counter()
    history = _train_epochs(run, epochs, progress, log)
    recalibrated = _recalibrate_batchnorm(net, run.train_data)
    train_s = time.perf_counter() - t_train
    final = _evaluate(net, heads, probe, far)
    final_val = _round(_evaluate(net, heads, run.val_data, far)) if recalibrated else history[-1]["val"]
    if recalibrated:
        log(f"final (BatchNorm statistics recomputed on {recalibrated} train frames)  val: "
            f"{_fmt(final_val)}")

    command = (f"pretrain_small_encoder({str(out_path)!r}, benchmark={data.benchmark!r}, "
               f"houses={houses}, frames={frames}, epochs={epochs}, batch={batch}, lr={lr}, "
               f"seed={seed}, near_prob={near_prob}, near_head={near_head})")
    record = {
        "tool": "rimbench.training.pretrain.pretrain_small_encoder",
        "command": command,
        "benchmark": data.benchmark, "camera": data.camera,
        "image": list(data.rgb.shape[1:3]),
        "houses": sorted(int(h) for h in np.unique(data.house)),
        "frames": len(data), "train_frames": len(run.train_data), "val_frames": len(run.val_data),
        "val_split": run.val_split, "epochs": int(epochs), "batch": int(batch), "lr": float(lr),
        "weight_decay": float(weight_decay), "seed": int(seed),
        "collect": dict(data.info),
        "initial_train_loss": round(initial["loss"], 5),
        "final_train_loss": round(final["loss"], 5),
        "val_metrics": final_val, "history": history,
        "collect_seconds": round(collect_s, 1), "train_seconds": round(train_s, 1),
        "git_revision": source_revision(), "rimbench_version": rimbench.__version__,
        "torch_version": torch.__version__,
    }
    record.update(provenance or {})
    encoder = SmallCNNEncoder(config, state_dict=net.state_dict(), provenance=record)
    path = encoder.save(out_path)
    log(f"wrote {path}: encoder {encoder.fingerprint}, val "
        f"{_fmt({k: final_val.get(k) for k in ('loss', 'rgb_presence_map', 'near_map', 'depth_map_l1_m')})}")
    return path


# ----------------------------------------------------------------------------- goal cells

CELL_PRESENT = 0.01     # a category is in a cell from 1% of its pixels (~10 at 120 x 160): AP labels


def _frozen_maps(encoder: SmallCNNEncoder, frames: FrameSet, batch: int = 128,
                 levels: tuple[str, ...] = ("final",)) -> torch.Tensor:
    """The encoder's maps of every frame a head of `levels` reads (cells.encoder_maps),
    (N, channels, h, w) float16."""
    out = None
    with torch.no_grad():
        for start in range(0, len(frames), batch):
            stop = min(len(frames), start + batch)
            *_, maps = encoder_maps(encoder, torch.from_numpy(frames.rgb[start:stop]),
                                    torch.from_numpy(frames.depth[start:stop, ..., 0].astype(np.float32)),
                                    levels)
            if out is None:
                out = torch.empty((len(frames), *maps.shape[1:]), dtype=torch.float16)
            out[start:stop] = maps.half()
    return out


def _cell_metrics(head: CellHead, maps: torch.Tensor, targets: torch.Tensor, frames: FrameSet) -> dict:
    """Validation: the BCE, the per-cell presence mAP (fraction >= CELL_PRESENT), and the
    frame presence mAP from the highest cell (the pooled detector's measure)."""
    head.eval()
    with torch.no_grad():
        logits = torch.cat([head(maps[i:i + 512].float()) for i in range(0, len(maps), 512)])
        loss = F.binary_cross_entropy_with_logits(logits, targets.float() / 255.0)
    prob = torch.sigmoid(logits).numpy()                         # (N, C, G)
    C = prob.shape[1]
    cell_scores = prob.transpose(0, 2, 1).reshape(-1, C)
    cell_labels = (targets.numpy().transpose(0, 2, 1).reshape(-1, C) / 255.0) >= CELL_PRESENT
    return {"loss": float(loss), "cell_map": mean_average_precision(cell_scores, cell_labels),
            "frame_presence_map": mean_average_precision(prob.max(axis=2), frames.presence)}


def pretrain_cell_head(out_path, benchmark="objectnav-habitat", houses: int = 100,
                       frames: int = 40000, epochs: int = 10, batch: int = 256, lr: float = 1e-3,
                       seed: int = 0, encoder=None, progress: bool = True,
                       data: FrameSet | None = None, log=None, provenance: dict | None = None,
                       levels: tuple[str, ...] = ("final",)) -> Path:
    """Train a CellHead on the frozen `encoder`'s (default: the shipped small-cnn) final maps
    of `frames` frames of the first `houses` train houses (or a given FrameSet), against each
    cell's category fractions (BCE on the soft fractions), and save it with its provenance.
    AdamW, warm-up then cosine learning rate; about 10% of the houses held out. `levels`
    ("final", "mid"): the head also reads the towers' maps at twice the grid's size."""
    _check_pretrain_options(houses, frames, epochs, batch, lr)
    check_writable(out_path, kind="file", what="cell head file")
    log = log or tqdm.write
    enc = load_encoder(encoder)
    if not isinstance(enc, SmallCNNEncoder):
        raise RimbenchError(f"goal cells need a small-cnn encoder, not {enc.name!r}")
    levels = tuple(levels)
    h, w = enc.input_size
    with torch.no_grad():   # a bad level list, or an encoder without a "mid" map, fails before any work
        CellHead(1, 1, levels=levels)
        encoder_maps(enc, torch.zeros(1, h, w, 3, dtype=torch.uint8), torch.zeros(1, h, w), levels)
    t0 = time.perf_counter()
    if data is None:
        data = _pretrain_frames(benchmark, houses, frames, seed, progress, None, NEAR_PROB)
    if len(data) < 2:
        raise RimbenchError(f"the cell head needs at least 2 frames, got {len(data)}")
    maps = _frozen_maps(enc, data, levels=levels)
    targets = torch.from_numpy(data.cells)
    collect_s = time.perf_counter() - t0
    torch.manual_seed(int(seed))
    head = CellHead(maps.shape[1], len(data.categories), levels=levels)
    train_idx, val_idx, how = _split(data, seed)
    optimizer = torch.optim.AdamW(head.parameters(), lr=lr, weight_decay=1e-4)
    steps = math.ceil(len(train_idx) / int(batch))
    lr_at = _warmup_cosine(lr, steps * int(epochs))
    generator = torch.Generator().manual_seed(int(seed))
    val = (maps[val_idx], targets[val_idx], data.subset(val_idx))
    log(f"cell head: {len(train_idx)} train / {len(val_idx)} val frames ({how}), {steps} steps per epoch")
    history, step, t_train = [], 0, time.perf_counter()
    for epoch in range(int(epochs)):
        head.train()
        order = train_idx[torch.randperm(len(train_idx), generator=generator).numpy()]
        total = 0.0
        for b in range(steps):
            rows = order[b * int(batch):(b + 1) * int(batch)]
            for group in optimizer.param_groups:
                group["lr"] = lr_at(step)
            loss = F.binary_cross_entropy_with_logits(head(maps[rows].float()),
                                                      targets[rows].float() / 255.0)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            step += 1
            total += float(loss.detach()) * len(rows)
        metrics = _round(_cell_metrics(head, *val))
        history.append({"epoch": epoch + 1, "train_loss": round(total / len(train_idx), 5), "val": metrics})
        log(f"epoch {epoch + 1}/{epochs}  train loss {total / len(train_idx):.4f}  val: {_fmt(metrics)}")
    record = {"tool": "rimbench.training.pretrain.pretrain_cell_head",
              "command": (f"pretrain_cell_head({str(out_path)!r}, benchmark={data.benchmark!r}, "
                          f"houses={houses}, frames={frames}, epochs={epochs}, batch={batch}, "
                          f"lr={lr}, seed={seed}, levels={list(levels)})"),
              "benchmark": data.benchmark, "camera": data.camera, "frames": len(data),
              "houses": sorted(int(h) for h in np.unique(data.house)), "val_split": how,
              "collect": dict(data.info), "val_metrics": history[-1]["val"], "history": history,
              "collect_seconds": round(collect_s, 1),
              "train_seconds": round(time.perf_counter() - t_train, 1),
              "git_revision": source_revision(), "torch_version": torch.__version__,
              **(provenance or {})}
    detector = CellDetector(enc, head, record)
    path = detector.save(out_path)
    log(f"wrote {path}: cell head {detector.fingerprint}, val {_fmt(history[-1]['val'])}")
    return path
