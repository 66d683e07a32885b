"""Goal cells (beyond the paper): where in the frame the goal is, and how far away.

The frame is cut into a `GRID` of 4 x 5 cells (the small-cnn's final feature map at its
120 x 160 input, so one feature column per cell). Per cell and category: the share of the
cell's pixels that show the category; per cell: its median depth. A pooled feature vector
says "a toilet is somewhere in view"; the cells say "in the lower left, 1.2 m away", which is
what turning to a goal and stopping within a metre of it need (docs/finding-objects.md: the
stops a policy misses are at goals it sees, small in the frame).

- `semantic_cells(semantic, C)` -> (…, C, G) ground-truth fractions (the env's semantic frame);
- `depth_cells(depth, far)` -> (…, G) median depth / far clip, in [0, 1];
- `CellHead`: a small conv on the frozen small-cnn's two final feature maps -> per cell and
  category logits of that fraction (BCE on the soft ground-truth fractions), trained by
  `rimbench encoders pretrain-cells` (rimbench.training.pretrain); the shipped one is
  baselines/encoders/small-cnn-cells.safetensors. With levels ("final", "mid") it also reads
  each tower's last map at twice the grid's resolution, moved into channels (space to
  depth), where small and far objects still cover a few pixels;
- `CellDetector`: encoder + head: frames -> the pooled features and the predicted fractions
  in one pass; `load_cell_detector(spec)`;
- `goal_cell_features(cells, depth, goal)` -> (…, 2G): the root of the goal's fraction per
  cell (it spreads the small fractions of far objects) and that times the cell's depth, so
  "how far is the goal" is one linear layer away (layers.ObservationEncoder).

Demo shards store the cells as uint8 (x 255): `sem_cells`, `cells` (the head's) and
`cell_depth` (rimbench.training.demos).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from rimbench.errors import RimbenchError
from rimbench.io import atomic_write_bytes
from rimbench.policies.checkpoint import load_safetensors, load_state_strict, read_bytes
from rimbench.policies.encoders import BATCH_SIZE, SmallCNNEncoder, check_frames, load_encoder

GRID = (4, 5)                       # rows x columns of cells
CELLS = GRID[0] * GRID[1]
FORMAT = "rimbench-cell-head-1"
META_KEY = "rimbench_cell_head"
HIDDEN = 128                        # CellHead's hidden channels
# the feature maps a head may read: the final ones, and also those at twice their size
HEAD_LEVELS = (("final",), ("final", "mid"))


# ----------------------------------------------------------------------------- targets

def _edges(n: int, parts: int) -> np.ndarray:
    return np.rint(np.linspace(0, n, parts + 1)).astype(np.int64)


def _blocks(image: np.ndarray, grid=GRID):
    """Yield each cell's pixels (…, k) of image (…, H, W), row-major over the grid."""
    rows, cols = _edges(image.shape[-2], grid[0]), _edges(image.shape[-1], grid[1])
    for r in range(grid[0]):
        for c in range(grid[1]):
            block = image[..., rows[r]:rows[r + 1], cols[c]:cols[c + 1]]
            yield block.reshape(*image.shape[:-2], -1)


def semantic_cells(semantic: np.ndarray, num_categories: int, grid=GRID) -> np.ndarray:
    """semantic (…, H, W[, 1]) int category ids (-1 = none) -> (…, C, G) float32: per cell
    the fraction of its pixels showing each category."""
    sem = np.asarray(semantic)
    if sem.shape[-1] == 1 and sem.ndim >= 3:
        sem = sem[..., 0]
    lead = sem.shape[:-2]
    n, width = int(np.prod(lead)), num_categories + 1
    out = np.zeros((n, num_categories, grid[0] * grid[1]), np.float32)
    for g, block in enumerate(_blocks(sem.reshape(n, *sem.shape[-2:]), grid)):
        ids = np.where(block >= 0, block, num_categories).astype(np.int64)
        ids += width * np.arange(n)[:, None]
        counts = np.bincount(ids.ravel(), minlength=n * width).reshape(n, width)
        out[:, :, g] = counts[:, :num_categories] / float(block.shape[-1])
    return out.reshape(*lead, num_categories, grid[0] * grid[1])


def depth_cells(depth: np.ndarray, far: float, grid=GRID) -> np.ndarray:
    """depth (…, H, W[, 1]) metres -> (…, G) float32: each cell's median depth / far, in
    [0, 1] (non-finite pixels read as far)."""
    d = np.asarray(depth, np.float32)
    if d.shape[-1] == 1 and d.ndim >= 3:
        d = d[..., 0]
    return depth_cells_torch(torch.from_numpy(np.ascontiguousarray(d)), far, grid).numpy()


def depth_cells_torch(depth: torch.Tensor, far: float, grid=GRID) -> torch.Tensor:
    """depth_cells on a tensor (…, H, W), traceable (the exported archive computes it): the
    median as numpy's, the mean of the two middle values of an even count."""
    d = torch.nan_to_num(depth.float(), nan=far, posinf=far, neginf=0.0).div(float(far)).clamp(0.0, 1.0)
    # int(): a trace freezes the image size (the archive's H x W is fixed)
    rows, cols = _edges(int(d.shape[-2]), grid[0]), _edges(int(d.shape[-1]), grid[1])
    out = []
    for r in range(grid[0]):
        for c in range(grid[1]):
            block = d[..., rows[r]:rows[r + 1], cols[c]:cols[c + 1]].flatten(-2)
            ordered, n = block.sort(dim=-1).values, block.shape[-1]
            out.append(ordered[..., n // 2] if n % 2 else (ordered[..., n // 2 - 1] + ordered[..., n // 2]) / 2)
    return torch.stack(out, dim=-1)


def to_uint8(x: np.ndarray) -> np.ndarray:
    """[0, 1] floats -> uint8 (x 255, rounded): how shards store cells."""
    return np.rint(np.clip(np.asarray(x, np.float32), 0.0, 1.0) * 255.0).astype(np.uint8)


def from_uint8(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, np.float32) / 255.0


def quantized(x: torch.Tensor) -> torch.Tensor:
    """from_uint8(to_uint8(x)) on a tensor (traceable): the values a policy reads, as stored."""
    return torch.round(x.clamp(0.0, 1.0) * 255.0) / 255.0


def goal_shares(cells: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """cells (…, C, G), goal (…) long -> (…, G): each cell's share of the goal category."""
    index = goal.reshape(*goal.shape, 1, 1).expand(*goal.shape, 1, cells.shape[-1])
    return cells.gather(-2, index).squeeze(-2)


def goal_cell_features(cells: torch.Tensor, depth: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """cells (…, C, G) fractions, depth (…, G) in [0, 1], goal (…) long -> (…, 2G):
    [sqrt(goal fraction) per cell, the same times the cell's depth]."""
    root = goal_shares(cells, goal).clamp_min(0.0).sqrt()
    return torch.cat([root, root * depth.to(root.dtype)], dim=-1)


def goal_nearest(cells: torch.Tensor, depth: torch.Tensor, goal: torch.Tensor, far: float,
                 share: float = 0.1) -> torch.Tensor:
    """cells (…, C, G), depth (…, G) in [0, 1], goal (…) long -> (…) metres: the smallest
    median depth of the cells where the goal's share is >= share (inf where none is)."""
    mine = goal_shares(cells, goal) >= share
    metres = depth.to(torch.float32) * float(far)
    return torch.where(mine, metres, torch.full_like(metres, float("inf"))).amin(-1)


# ----------------------------------------------------------------------------- the head

class CellHead(nn.Module):
    """The frozen encoder's two final maps (B, rgb_dim + depth_dim, h, w) -> per-cell
    category logits (B, C, h * w): a 3 x 3 conv (neighbouring cells see an object's edges),
    ReLU, a 1 x 1 conv."""

    def __init__(self, in_channels: int, num_categories: int, hidden: int = HIDDEN,
                 levels: tuple[str, ...] = ("final",)):
        super().__init__()
        if tuple(levels) not in HEAD_LEVELS:
            raise RimbenchError(f"cell head levels {list(levels)}: expected ['final'] or ['final', 'mid']")
        self.in_channels, self.num_categories, self.hidden = in_channels, num_categories, hidden
        self.levels = tuple(levels)
        self.net = nn.Sequential(nn.Conv2d(in_channels, hidden, 3, padding=1), nn.ReLU(),
                                 nn.Conv2d(hidden, num_categories, 1))

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        return self.net(maps).flatten(2)

    def config(self) -> dict:
        # "levels" only when not the first heads' default, so that their fingerprints stand
        extra = {"levels": list(self.levels)} if self.levels != ("final",) else {}
        return {"in_channels": self.in_channels, "num_categories": self.num_categories,
                "hidden": self.hidden, "grid": list(GRID), **extra}


def _final_and_mid(tower, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
    """A ConvTower's final map and its last activation at twice that size (None if none)."""
    activations = []
    for layer in tower.body:
        x = layer(x)
        if isinstance(layer, nn.ReLU):
            activations.append(x)
    h, w = int(x.shape[-2]), int(x.shape[-1])
    mid = [a for a in activations if (int(a.shape[-2]), int(a.shape[-1])) == (2 * h, 2 * w)]
    return x, (mid[-1] if mid else None)


def encoder_maps(encoder: SmallCNNEncoder, rgb: torch.Tensor, depth: torch.Tensor,
                 levels: tuple[str, ...] = ("final",)):
    """Raw batches (B,H,W,3) uint8 and (B,H,W) metres -> (pooled rgb, pooled depth, maps
    (B, channels, h, w)): the two final maps (rgb_dim + depth_dim channels), then with "mid"
    each tower's map at 2h x 2w in 4x its channels; the pooled features equal encoder.encode's."""
    net = encoder.net
    x_rgb, x_depth = net.preprocess_rgb(rgb), net.preprocess_depth(depth)
    if "mid" not in levels:
        r, d = net.maps(x_rgb, x_depth)
        return r.mean(dim=(2, 3)), d.mean(dim=(2, 3)), torch.cat([r, d], dim=1)
    (r, r_mid), (d, d_mid) = _final_and_mid(net.rgb, x_rgb), _final_and_mid(net.depth, x_depth)
    if r_mid is None or d_mid is None:
        raise RimbenchError(f"encoder {encoder.fingerprint}: no map at twice its final map's size "
                            f"for a 'mid' cell head")
    maps = [r, d, F.pixel_unshuffle(r_mid, 2), F.pixel_unshuffle(d_mid, 2)]
    return r.mean(dim=(2, 3)), d.mean(dim=(2, 3)), torch.cat(maps, dim=1)


class CellDetector:
    """A small-cnn encoder and a CellHead trained on its maps (see the module docstring)."""

    def __init__(self, encoder: SmallCNNEncoder, head: CellHead, provenance: dict | None = None,
                 source: str | None = None):
        if not isinstance(encoder, SmallCNNEncoder):
            raise RimbenchError(f"goal cells need a small-cnn encoder, not {encoder.name!r}")
        self.encoder, self.head = encoder, head.eval().requires_grad_(False)
        self.provenance, self.source = dict(provenance or {}), source
        h, w = encoder.input_size
        with torch.no_grad():
            *_, maps = encoder_maps(encoder, torch.zeros(1, h, w, 3, dtype=torch.uint8),
                                    torch.zeros(1, h, w), head.levels)
        if head.in_channels != maps.shape[1]:
            raise RimbenchError(f"cell head {source or '(unsaved)'}: reads {head.in_channels} "
                                f"channels, encoder {encoder.fingerprint} gives {maps.shape[1]}")
        if tuple(maps.shape[-2:]) != GRID:
            raise RimbenchError(f"encoder {encoder.fingerprint}: its final map is "
                                f"{tuple(maps.shape[-2:])}, goal cells need {GRID}")
        digest = hashlib.sha256(json.dumps({"encoder": encoder.fingerprint, **head.config()},
                                           sort_keys=True).encode())
        for key, t in sorted(head.state_dict().items()):
            digest.update(key.encode() + t.detach().float().cpu().numpy().tobytes())
        self.fingerprint = digest.hexdigest()[:16]

    @property
    def num_categories(self) -> int:
        return self.head.num_categories

    @property
    def rgb_dim(self) -> int:      # the features it gives are its encoder's
        return self.encoder.rgb_dim

    @property
    def depth_dim(self) -> int:
        return self.encoder.depth_dim

    def detect(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Frames -> (rgb features, depth features, cells (N, C, G) predicted fractions),
        float32; the features are the encoder's own."""
        rgb, depth = check_frames(rgb, depth)
        n, enc = rgb.shape[0], self.encoder
        out = (np.empty((n, enc.rgb_dim), np.float32), np.empty((n, enc.depth_dim), np.float32),
               np.empty((n, self.num_categories, CELLS), np.float32))
        enc._eval()
        with torch.no_grad():
            for start in range(0, n, BATCH_SIZE):
                stop = min(n, start + BATCH_SIZE)
                r = torch.from_numpy(np.ascontiguousarray(rgb[start:stop]))
                d = torch.from_numpy(np.ascontiguousarray(depth[start:stop], dtype=np.float32))
                fr, fd, maps = encoder_maps(enc, r, d, self.head.levels)
                out[0][start:stop], out[1][start:stop] = fr.numpy(), fd.numpy()
                out[2][start:stop] = torch.sigmoid(self.head(maps)).numpy()
        return out

    # -- files ---------------------------------------------------------------------------
    def save(self, path) -> Path:
        """The head (its weights, config, encoder fingerprint, provenance), atomically."""
        from safetensors.torch import save as st_save

        meta = {"format": FORMAT, "config": self.head.config(), "fingerprint": self.fingerprint,
                "encoder_fingerprint": self.encoder.fingerprint, "provenance": self.provenance}
        tensors = {k: v.detach().cpu().contiguous().clone() for k, v in self.head.state_dict().items()}
        return atomic_write_bytes(path, st_save(tensors, metadata={META_KEY: json.dumps(meta, sort_keys=True)}))

    @classmethod
    def load(cls, path, encoder=None) -> "CellDetector":
        """A head file on `encoder` (default: the shipped small-cnn); the file's encoder
        fingerprint must be the encoder's."""
        meta_raw, state = load_safetensors(read_bytes(path, "cell head file"), path, "cell head file")
        try:
            meta = json.loads(meta_raw[META_KEY])
            config = meta["config"]
            if meta.get("format") != FORMAT:
                raise ValueError(f"format {meta.get('format')!r}")
            head = CellHead(int(config["in_channels"]), int(config["num_categories"]), int(config["hidden"]),
                            tuple(config.get("levels", ["final"])))
        except (KeyError, ValueError, TypeError, RimbenchError) as exc:
            raise RimbenchError(f"cell head file {path}: not a {FORMAT} file ({exc})") from None
        load_state_strict(head, state, f"cell head file {path}")
        encoder = load_encoder(encoder)
        if meta.get("encoder_fingerprint") != encoder.fingerprint:
            raise RimbenchError(f"cell head file {path} was trained on encoder "
                                f"{meta.get('encoder_fingerprint')}, not {encoder.fingerprint}")
        detector = cls(encoder, head, meta.get("provenance"), source=str(path))
        if meta.get("fingerprint") not in (None, detector.fingerprint):
            raise RimbenchError(f"cell head file {path}: corrupt (weights do not match the stored "
                                f"fingerprint {meta.get('fingerprint')})")
        return detector


def shipped_cell_head() -> Path:
    from rimbench.resources import data_path

    return data_path("baselines", "encoders", "small-cnn-cells.safetensors")


def cell_head_path(spec=None) -> Path:
    """The file of head `spec` (None or "": the shipped one); a relative path missing here is
    looked up in the data root, as demos record a shipped head (baselines/encoders/...)."""
    if not spec:
        return shipped_cell_head()
    path = Path(spec)
    if not path.is_absolute() and not path.is_file():
        from rimbench.resources import data_root

        path = data_root() / path if (data_root() / path).is_file() else path
    return path


_CACHE: dict = {}


def load_cell_detector(spec=None, encoder=None, expect: tuple[str, str] | None = None) -> CellDetector:
    """The cell detector of head file `spec` (None or "": the shipped one) on `encoder`,
    cached per (file, modification time, encoder) in this process. `expect` (fingerprint,
    whose): refuse a head whose fingerprint is not that one, in one line naming `whose`."""
    path = cell_head_path(spec)
    if not path.is_file():
        hint = ("build it with `rimbench encoders pretrain-cells`" if not spec
                else "pass an existing head file")
        raise RimbenchError(f"cell head file {path}: file not found ({hint})")
    key = (str(path.resolve()), path.stat().st_mtime_ns, str(encoder))
    if key not in _CACHE:
        _CACHE[key] = CellDetector.load(path, encoder)
    detector = _CACHE[key]
    if expect and expect[0] and expect[0] != detector.fingerprint:
        raise RimbenchError(f"{expect[1]} was made with goal cells of head {expect[0]}, but "
                            f"{path} is {detector.fingerprint}")
    return detector
