"""Frozen visual encoders: per-step RGB and depth images -> the feature vectors the learned
ObjectNav policies read (`ModelConfig.rgb_dim`, `ModelConfig.depth_dim`).

One interface, `FrozenEncoder`: `name`, `rgb_dim`, `depth_dim`, `fingerprint` (a short
sha256 of the weights and the config, the key for cached features) and
`encode(rgb (N,H,W,3) uint8, depth (N,H,W,1) float32 metres) -> ((N,rgb_dim), (N,depth_dim))`
float32, in eval mode without gradients, `batch_size` frames at a time, at any input
resolution (frames are resized to the encoder's input size).

- `SmallCNNEncoder` ("small-cnn", the `cpu-small` config's 256 + 128 features): two small
  CNN towers (a patchify stem, strided convs with BatchNorm, global average pooling) on
  120 x 160 input; RGB normalised with ImageNet's mean/std, depth divided by the far clip and
  clipped to [0, 1]. Trained by `rimbench encoders pretrain`; the shipped default is
  baselines/encoders/small-cnn.safetensors.
- `CLIPResNet50Encoder` ("clip-rn50", the `paper` config's 2048 + 2048 features): CLIP's
  ModifiedResNet-50 image tower, average-pooled, on the whole frame resized to 224 x 224, from
  a weights file the user gives (nothing is downloaded; TorchScript archives are refused with
  the conversion to run). Depth: a small-CNN depth tower widened to 2048 with GroupNorm,
  randomly initialised from `CLIP_DEPTH_SEED`, or taken from a small-CNN encoder file
  (`clip-rn50:WEIGHTS,depth=FILE|small-cnn`).

Files (small-cnn): safetensors with tensors `rgb.*` and `depth.*` and the JSON config, the
fingerprint and a free-form `provenance` dict in the metadata entry "rimbench_encoder".
Loading never unpickles; a bad file is a one-line RimbenchError naming it.

`load_encoder(spec)` builds (and caches per spec, in-process) an encoder from None or
"small-cnn" (the shipped default), a path to a small-CNN .safetensors file, or
"clip-rn50:/path/to/weights[,depth=small-cnn|/path/to/encoder.safetensors]".
"""

from __future__ import annotations

import copy
import hashlib
import io
import json
import zipfile
from collections import OrderedDict
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from rimbench.errors import RimbenchError
from rimbench.io import atomic_write_bytes
from rimbench.policies.checkpoint import (CHECKPOINT_META_KEY, count_parameters, load_safetensors,
                                          load_state_strict, looks_like_safetensors, read_bytes)

FORMAT = "rimbench-encoder-1"
META_KEY = "rimbench_encoder"
SMALL_CNN = "small-cnn"
CLIP_RN50 = "clip-rn50"
DEFAULT_SPEC = SMALL_CNN
BATCH_SIZE = 64
CLIP_DEPTH_SEED = 0
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def shipped_path() -> Path:
    """Where the shipped default small-CNN encoder lives."""
    from rimbench.resources import data_path

    return data_path("baselines", "encoders", "small-cnn.safetensors")


# ----------------------------------------------------------------------------- interface

class FrozenEncoder:
    """The interface: `name`, `rgb_dim`, `depth_dim`, `fingerprint`, `encode(rgb, depth)`.

    Subclasses implement `_encode_batch(rgb, depth)` on torch tensors (rgb (B,H,W,3) uint8,
    depth (B,H,W) float32 metres) returning two float tensors (B, rgb_dim), (B, depth_dim).
    """

    name: str = "encoder"
    rgb_dim: int
    depth_dim: int
    fingerprint: str
    batch_size: int = BATCH_SIZE
    device: torch.device = torch.device("cpu")

    def to(self, device) -> "FrozenEncoder":
        """Run on another torch device (e.g. "cuda"); inputs and outputs stay numpy."""
        self.device = torch.device(device)
        for module in self.modules():
            module.to(self.device)
        return self

    def encode(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rgb, depth = check_frames(rgb, depth)
        n = rgb.shape[0]
        out_rgb = np.empty((n, self.rgb_dim), dtype=np.float32)
        out_depth = np.empty((n, self.depth_dim), dtype=np.float32)
        self._eval()
        with torch.no_grad():
            for start in range(0, n, self.batch_size):
                stop = min(n, start + self.batch_size)
                r = torch.from_numpy(np.ascontiguousarray(rgb[start:stop])).to(self.device)
                d = torch.from_numpy(np.ascontiguousarray(depth[start:stop], dtype=np.float32))
                fr, fd = self._encode_batch(r, d.to(self.device))
                out_rgb[start:stop] = fr.float().cpu().numpy()
                out_depth[start:stop] = fd.float().cpu().numpy()
        return out_rgb, out_depth

    def _encode_batch(self, rgb: torch.Tensor, depth: torch.Tensor):  # pragma: no cover
        raise NotImplementedError

    def _eval(self) -> None:
        for module in self.modules():
            module.eval()

    def modules(self) -> list[nn.Module]:  # pragma: no cover - overridden
        return []

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(name={self.name!r}, rgb_dim={self.rgb_dim}, "
                f"depth_dim={self.depth_dim}, fingerprint={self.fingerprint!r})")


def check_frames(rgb, depth) -> tuple[np.ndarray, np.ndarray]:
    """(rgb, depth) as arrays the encoders take; a one-line RimbenchError otherwise."""
    rgb = np.asarray(rgb)
    depth = np.asarray(depth)
    if rgb.ndim != 4 or rgb.shape[-1] != 3 or rgb.dtype != np.uint8:
        raise RimbenchError(f"encode: rgb must be an (N, H, W, 3) uint8 array, got "
                            f"{rgb.shape} {rgb.dtype}")
    if depth.ndim == 4 and depth.shape[-1] == 1:
        depth = depth[..., 0]
    if depth.ndim != 3 or not np.issubdtype(depth.dtype, np.floating):
        raise RimbenchError(f"encode: depth must be an (N, H, W, 1) float array of metres, got "
                            f"{np.asarray(depth).shape} {depth.dtype}")
    if depth.shape[0] != rgb.shape[0]:
        raise RimbenchError(f"encode: {rgb.shape[0]} rgb frames but {depth.shape[0]} depth frames")
    if min(rgb.shape[1:3]) < 1 or min(depth.shape[1:3]) < 1:
        raise RimbenchError(f"encode: empty images {rgb.shape}, {depth.shape}")
    return rgb, depth


def _resize(x: torch.Tensor, size: tuple[int, int], mode: str = "bilinear") -> torch.Tensor:
    if tuple(x.shape[-2:]) == tuple(size):
        return x
    return F.interpolate(x, size=tuple(size), mode=mode, align_corners=False, antialias=True)


def _fingerprint(config: dict, state: dict[str, torch.Tensor]) -> str:
    h = hashlib.sha256()
    h.update(json.dumps(config, sort_keys=True).encode())
    for key in sorted(state):
        t = state[key].detach().cpu().contiguous()
        h.update(f"{key}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.numpy().tobytes() if t.dtype != torch.bfloat16 else t.float().numpy().tobytes())
    return h.hexdigest()[:16]


# ----------------------------------------------------------------------------- small CNN

@dataclass(frozen=True)
class SmallCNNConfig:
    """Architecture and preprocessing of a small-CNN encoder (stored in its file)."""

    rgb_channels: tuple[int, ...] = (32, 64, 128, 192, 256)
    depth_channels: tuple[int, ...] = (16, 32, 64, 128, 128)
    kernels: tuple[int, ...] = (4, 3, 3, 3, 3)
    strides: tuple[int, ...] = (4, 2, 2, 2, 1)
    rgb_dim: int = 256            # a final 1x1 conv widens the tower when != rgb_channels[-1]
    depth_dim: int = 128
    # "batch" (BatchNorm, running statistics when frozen) or "group" (GroupNorm: its pooled
    # features lost most differences between frames, and pretraining stalled)
    norm: str = "batch"
    groups: int = 8               # GroupNorm groups (norm="group")
    input_size: tuple[int, int] = (120, 160)           # H, W
    depth_range: tuple[float, float] = (0.5, 5.0)      # depth is divided by depth_range[1]
    rgb_mean: tuple[float, float, float] = IMAGENET_MEAN
    rgb_std: tuple[float, float, float] = IMAGENET_STD

    def __post_init__(self):
        n = len(self.kernels)
        if not (len(self.strides) == len(self.rgb_channels) == len(self.depth_channels) == n) or n < 1:
            raise RimbenchError("small-CNN config: kernels, strides, rgb_channels and "
                                "depth_channels need the same non-zero length")
        if self.norm not in ("batch", "group"):
            raise RimbenchError(f"small-CNN config: norm={self.norm!r}, expected 'batch' or 'group'")
        for c in (*self.rgb_channels, *self.depth_channels, self.rgb_dim, self.depth_dim):
            if int(c) < 1 or (self.norm == "group" and int(c) % self.groups):
                raise RimbenchError(f"small-CNN config: channel count {c} is not a positive "
                                    f"multiple of groups={self.groups}")
        if len(self.input_size) != 2 or min(self.input_size) < 8:
            raise RimbenchError(f"small-CNN config: input_size={self.input_size!r} needs (H, W) >= 8")
        near, far = self.depth_range
        if not 0 <= near < far:
            raise RimbenchError(f"small-CNN config: bad depth_range {self.depth_range!r}")

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict) -> "SmallCNNConfig":
        names = set(cls.__dataclass_fields__)
        unknown = sorted(set(data) - names)
        if unknown:
            raise RimbenchError(f"small-CNN config: unknown field(s) {unknown}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


def _norm(kind: str, channels: int, groups: int) -> nn.Module:
    return nn.BatchNorm2d(channels) if kind == "batch" else nn.GroupNorm(groups, channels)


class ConvTower(nn.Module):
    """Strided convs (first: conv + bias + ReLU; then conv + norm + ReLU), an optional 1x1
    widening conv to `out_dim`, global average pooling -> (B, out_dim)."""

    def __init__(self, in_channels: int, channels, kernels, strides, out_dim: int,
                 norm: str = "batch", groups: int = 8):
        super().__init__()
        layers: list[nn.Module] = []
        c_in = in_channels
        for i, (c, k, s) in enumerate(zip(channels, kernels, strides)):
            pad = (k - 1) // 2 if k % 2 else 0
            if i == 0:
                layers += [nn.Conv2d(c_in, c, k, s, padding=pad, bias=True), nn.ReLU(inplace=True)]
            else:
                layers += [nn.Conv2d(c_in, c, k, s, padding=pad, bias=False),
                           _norm(norm, c, groups), nn.ReLU(inplace=True)]
            c_in = c
        if out_dim != c_in:
            layers += [nn.Conv2d(c_in, out_dim, 1, bias=False), _norm(norm, out_dim, groups),
                       nn.ReLU(inplace=True)]
        self.body = nn.Sequential(*layers)
        self.out_dim = out_dim

    def maps(self, x: torch.Tensor) -> torch.Tensor:
        """The final feature map (B, out_dim, h, w), before pooling."""
        return self.body(x)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.maps(x).mean(dim=(2, 3))


class SmallCNN(nn.Module):
    """The two towers plus the preprocessing both encoding and training use."""

    def __init__(self, config: SmallCNNConfig = SmallCNNConfig()):
        super().__init__()
        c = self.config = config
        self.rgb = ConvTower(3, c.rgb_channels, c.kernels, c.strides, c.rgb_dim, c.norm, c.groups)
        self.depth = ConvTower(1, c.depth_channels, c.kernels, c.strides, c.depth_dim, c.norm,
                               c.groups)
        mean = torch.tensor(c.rgb_mean, dtype=torch.float32).view(1, 3, 1, 1)
        std = torch.tensor(c.rgb_std, dtype=torch.float32).view(1, 3, 1, 1)
        self.register_buffer("_scale", 1.0 / (255.0 * std), persistent=False)
        self.register_buffer("_shift", mean / std, persistent=False)

    def preprocess_rgb(self, rgb: torch.Tensor) -> torch.Tensor:
        """(B,H,W,3) uint8 -> (B,3,h,w) normalised float at the input size."""
        x = rgb.permute(0, 3, 1, 2).contiguous().float()
        if tuple(x.shape[-2:]) != tuple(self.config.input_size):
            x = _resize(x, self.config.input_size).clamp_(0.0, 255.0)
        # (x / 255 - mean) / std in one pass
        return x.mul_(self._scale).sub_(self._shift)

    def preprocess_depth(self, depth: torch.Tensor) -> torch.Tensor:
        """(B,H,W) metres -> (B,1,h,w) depth / far clip in [0, 1] at the input size."""
        d = torch.nan_to_num(depth.float(), nan=0.0, posinf=0.0, neginf=0.0)
        d = (d / float(self.config.depth_range[1])).clamp_(0.0, 1.0).unsqueeze(1)
        return _resize(d, self.config.input_size).clamp_(0.0, 1.0)

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Preprocessed inputs -> (rgb features, depth features)."""
        return self.rgb(rgb), self.depth(depth)

    def maps(self, rgb: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Preprocessed inputs -> the two towers' final feature maps (unpooled)."""
        return self.rgb.maps(rgb), self.depth.maps(depth)


def _encoder_meta(kind: str, config: dict, rgb_dim: int, depth_dim: int, provenance: dict) -> dict:
    return {"format": FORMAT, "kind": kind, "rgb_dim": rgb_dim, "depth_dim": depth_dim,
            "config": config, "provenance": provenance}


class SmallCNNEncoder(FrozenEncoder):
    """The small RGB-D CNN encoder (see the module docstring)."""

    name = SMALL_CNN

    def __init__(self, config: SmallCNNConfig | None = None, state_dict: dict | None = None,
                 provenance: dict | None = None, seed: int = 0, source: str | None = None):
        self.config = config or SmallCNNConfig()
        if state_dict is None:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)
                self.net = SmallCNN(self.config)
        else:
            self.net = SmallCNN(self.config)
            load_state_strict(self.net, state_dict, source or "small-CNN weights")
        self.net.eval().requires_grad_(False)
        self.provenance = dict(provenance or {})
        self.source = source
        self.rgb_dim, self.depth_dim = self.config.rgb_dim, self.config.depth_dim
        self.input_size = tuple(self.config.input_size)
        self.fingerprint = _fingerprint({"kind": SMALL_CNN, **self.config.to_dict()},
                                        self.net.state_dict())

    def modules(self) -> list[nn.Module]:
        return [self.net]

    def _encode_batch(self, rgb, depth):
        return self.net(self.net.preprocess_rgb(rgb), self.net.preprocess_depth(depth))

    # -- files ---------------------------------------------------------------------------
    def to_bytes(self) -> bytes:
        from safetensors.torch import save as st_save

        meta = _encoder_meta(SMALL_CNN, self.config.to_dict(), self.rgb_dim, self.depth_dim,
                             self.provenance)
        meta["fingerprint"] = self.fingerprint
        tensors = {k: v.detach().cpu().contiguous().clone() for k, v in self.net.state_dict().items()}
        return st_save(tensors, metadata={META_KEY: json.dumps(meta, sort_keys=True)})

    def save(self, path) -> Path:
        """Write the encoder (weights + config + provenance) atomically as safetensors."""
        return atomic_write_bytes(path, self.to_bytes())

    @classmethod
    def load(cls, path) -> "SmallCNNEncoder":
        meta, state = read_encoder_file(path, expected_kind=SMALL_CNN)
        try:
            config = SmallCNNConfig.from_dict(meta["config"])
        except (RimbenchError, TypeError, KeyError) as exc:
            raise RimbenchError(f"encoder file {path}: bad small-CNN config ({exc})") from None
        encoder = cls(config, state_dict=state, provenance=meta.get("provenance") or {},
                      source=str(path))
        stored = meta.get("fingerprint")
        if stored is not None and stored != encoder.fingerprint:
            raise RimbenchError(f"encoder file {path}: corrupt (weights do not match the stored "
                                f"fingerprint {stored})")
        return encoder


# ----------------------------------------------------------------------------- file reading

def read_encoder_file(path, expected_kind: str | None = None) -> tuple[dict, dict[str, torch.Tensor]]:
    """(metadata dict, tensors) of a rimbench encoder file; RimbenchError on any problem."""
    raw = read_bytes(path, "encoder file")
    file_meta, tensors = load_safetensors(raw, path, "encoder file")
    if META_KEY not in file_meta:
        other = (" (it is a rimbench policy checkpoint)" if CHECKPOINT_META_KEY in file_meta else "")
        raise RimbenchError(f"encoder file {path}: not a rimbench encoder file{other}")
    try:
        meta = json.loads(file_meta[META_KEY])
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise ValueError
    except ValueError:
        raise RimbenchError(f"encoder file {path}: unknown or damaged encoder metadata "
                            f"(expected format {FORMAT})") from None
    if expected_kind is not None and meta.get("kind") != expected_kind:
        raise RimbenchError(f"encoder file {path}: holds a {meta.get('kind')!r} encoder, "
                            f"expected {expected_kind!r}")
    return meta, tensors


def read_encoder_meta(path) -> dict:
    """The metadata (kind, dims, config, provenance) of an encoder file."""
    return read_encoder_file(path)[0]


# ----------------------------------------------------------------------------- CLIP RN50

class Bottleneck(nn.Module):
    """CLIP's Bottleneck: stride-1 convs, an avgpool after conv2 when strided, and an
    avgpool before the 1x1 projection of the shortcut (key names as in CLIP)."""

    expansion = 4

    def __init__(self, inplanes: int, planes: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.avgpool = nn.AvgPool2d(stride) if stride > 1 else nn.Identity()
        self.conv3 = nn.Conv2d(planes, planes * self.expansion, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(planes * self.expansion)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = None
        if stride > 1 or inplanes != planes * self.expansion:
            self.downsample = nn.Sequential(OrderedDict([
                ("-1", nn.AvgPool2d(stride)),
                ("0", nn.Conv2d(inplanes, planes * self.expansion, 1, stride=1, bias=False)),
                ("1", nn.BatchNorm2d(planes * self.expansion)),
            ]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(self.avgpool(out)))
        return self.relu(out + identity)


class ModifiedResNet50(nn.Module):
    """CLIP's ModifiedResNet image tower without the attention pool: (B,3,224,224) -> (B,2048)
    by global average pooling of layer4."""

    def __init__(self, layers=(3, 4, 6, 3), width: int = 64):
        super().__init__()
        self.conv1 = nn.Conv2d(3, width // 2, kernel_size=3, stride=2, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(width // 2)
        self.conv2 = nn.Conv2d(width // 2, width // 2, kernel_size=3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(width // 2)
        self.conv3 = nn.Conv2d(width // 2, width, kernel_size=3, padding=1, bias=False)
        self.bn3 = nn.BatchNorm2d(width)
        self.avgpool = nn.AvgPool2d(2)
        self.relu = nn.ReLU(inplace=True)
        self._inplanes = width
        self.layer1 = self._make_layer(width, layers[0])
        self.layer2 = self._make_layer(width * 2, layers[1], stride=2)
        self.layer3 = self._make_layer(width * 4, layers[2], stride=2)
        self.layer4 = self._make_layer(width * 8, layers[3], stride=2)
        self.out_dim = width * 32

    def _make_layer(self, planes: int, blocks: int, stride: int = 1) -> nn.Sequential:
        layers = [Bottleneck(self._inplanes, planes, stride)]
        self._inplanes = planes * Bottleneck.expansion
        layers += [Bottleneck(self._inplanes, planes) for _ in range(1, blocks)]
        return nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for conv, bn in ((self.conv1, self.bn1), (self.conv2, self.bn2), (self.conv3, self.bn3)):
            x = self.relu(bn(conv(x)))
        x = self.avgpool(x)
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return x.mean(dim=(2, 3))


# Depth tower of the CLIP encoder when no file gives one: the small CNN's, widened to 2048,
# with GroupNorm, which normalises activations at random initialisation (BatchNorm's running
# statistics would be the untrained 0 / 1).
CLIP_DEPTH_CONFIG = SmallCNNConfig(depth_dim=2048, norm="group")


def _is_torchscript(raw: bytes) -> bool:
    if not raw.startswith(b"PK"):
        return False
    try:
        with zipfile.ZipFile(io.BytesIO(raw)) as archive:
            names = archive.namelist()
    except zipfile.BadZipFile:
        return False
    return any(n.split("/", 1)[-1].startswith(("code/", "constants.pkl")) for n in names)


def read_clip_state_dict(path) -> dict[str, torch.Tensor]:
    """The CLIP RN50 image tower's tensors from a safetensors file or a plain torch.save state
    dict (weights_only), keys as in ModifiedResNet50 (prefix `visual.` stripped, `attnpool.*`
    and non-visual keys dropped, float32)."""
    what = "CLIP weights"
    raw = read_bytes(path, what)
    if looks_like_safetensors(raw):
        _, state = load_safetensors(raw, path, what)
    else:
        if _is_torchscript(raw):
            raise RimbenchError(
                f"{what} {path}: a TorchScript archive (OpenAI's released file); convert it once "
                f"with: python -c \"import torch; from safetensors.torch import save_file; "
                f"m = torch.jit.load('{path}', map_location='cpu'); save_file({{k: v.float()."
                f"contiguous() for k, v in m.state_dict().items() if k.startswith('visual.')}}, "
                f"'rn50-visual.safetensors')\" and pass that file")
        try:
            obj = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
        except Exception as exc:  # noqa: BLE001 - refused pickle, corrupt file, not torch at all
            raise RimbenchError(f"{what} {path}: not a safetensors file or a plain torch state "
                                f"dict loadable with weights_only=True ({type(exc).__name__})") from None
        if isinstance(obj, dict) and isinstance(obj.get("state_dict"), dict):
            obj = obj["state_dict"]
        if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
            raise RimbenchError(f"{what} {path}: expected a state dict of tensors")
        state = obj
    keys = list(state)
    if any(k.startswith("visual.") for k in keys):
        state = {k[len("visual."):]: v for k, v in state.items() if k.startswith("visual.")}
    state = {k: v for k, v in state.items()
             if not k.startswith("attnpool.") and not k.endswith("num_batches_tracked")}
    return {k: v.float() for k, v in state.items()}


def _load_clip_weights(net: ModifiedResNet50, state: dict, path) -> None:
    own = {k: v for k, v in net.state_dict().items() if not k.endswith("num_batches_tracked")}
    missing = [k for k in own if k not in state]
    unexpected = sorted(k for k in state if k not in own)
    where = f"CLIP weights {path}"
    if missing:
        hint = (" (ViT weights? only the ModifiedResNet-50 is supported)"
                if "class_embedding" in state or "proj" in state else "")
        raise RimbenchError(f"{where}: not a CLIP ResNet-50 image tower: {len(missing)} missing "
                            f"keys, e.g. {missing[:3]}{hint}")
    if unexpected:
        raise RimbenchError(f"{where}: not a CLIP ResNet-50 image tower: {len(unexpected)} "
                            f"unexpected keys, e.g. {unexpected[:3]} (RN101 or wider?)")
    for k, v in own.items():
        if tuple(state[k].shape) != tuple(v.shape):
            raise RimbenchError(f"{where}: tensor {k} has shape {tuple(state[k].shape)}, CLIP "
                                f"RN50 needs {tuple(v.shape)}")
    net.load_state_dict(state, strict=False)


class CLIPResNet50Encoder(FrozenEncoder):
    """CLIP RN50 (average-pooled, 2048-d) for RGB plus a depth tower (see the module docstring).

    `weights`: a file with CLIP's visual tensors. `depth`: None (the widened small-CNN depth
    tower, randomly initialised from CLIP_DEPTH_SEED), "small-cnn" (the shipped encoder's
    depth tower), a small-CNN encoder file, or a SmallCNNEncoder.
    """

    name = CLIP_RN50
    input_size = (224, 224)

    def __init__(self, weights, depth=None):
        self.weights_path = str(weights)
        self.rgb_net = ModifiedResNet50()
        _load_clip_weights(self.rgb_net, read_clip_state_dict(weights), weights)
        self.rgb_net.eval().requires_grad_(False)
        if depth is None:
            self.depth_source = f"random(seed={CLIP_DEPTH_SEED})"
            depth_encoder = SmallCNNEncoder(CLIP_DEPTH_CONFIG, seed=CLIP_DEPTH_SEED)
        else:
            if isinstance(depth, SmallCNNEncoder):
                depth_encoder = depth
            elif str(depth) == SMALL_CNN:
                depth_encoder = load_encoder(SMALL_CNN)
            else:
                depth_encoder = SmallCNNEncoder.load(depth)
            self.depth_source = depth_encoder.source or depth_encoder.fingerprint
        # a copy: moving this encoder to a device must not move a cached small-CNN encoder
        self.depth_net = copy.deepcopy(depth_encoder.net).eval().requires_grad_(False)
        self.rgb_dim = self.rgb_net.out_dim
        self.depth_dim = depth_encoder.depth_dim
        self._mean = torch.tensor(CLIP_MEAN).view(1, 3, 1, 1)
        self._std = torch.tensor(CLIP_STD).view(1, 3, 1, 1)
        state = {f"rgb.{k}": v for k, v in self.rgb_net.state_dict().items()}
        state.update({f"depth.{k}": v for k, v in self.depth_net.depth.state_dict().items()})
        config = {"kind": CLIP_RN50, "input_size": list(self.input_size), "mean": list(CLIP_MEAN),
                  "std": list(CLIP_STD), "depth": self.depth_net.config.to_dict()}
        self.fingerprint = _fingerprint(config, state)

    def modules(self) -> list[nn.Module]:
        return [self.rgb_net, self.depth_net]

    def _encode_batch(self, rgb, depth):
        x = rgb.permute(0, 3, 1, 2).float().div_(255.0)
        if tuple(x.shape[-2:]) != self.input_size:
            x = F.interpolate(x, size=self.input_size, mode="bicubic", align_corners=False,
                              antialias=True)
        x = (x.clamp_(0.0, 1.0) - self._mean.to(x.device)) / self._std.to(x.device)
        return self.rgb_net(x), self.depth_net.depth(self.depth_net.preprocess_depth(depth))


# ----------------------------------------------------------------------------- specs

_CACHE: dict[Any, FrozenEncoder] = {}


def _file_key(path: Path) -> tuple:
    try:
        st = path.stat()
        return (str(path.resolve()), st.st_mtime_ns, st.st_size)
    except OSError:
        return (str(path), None, None)


def parse_spec(spec: str | None) -> dict:
    """{"kind": "small-cnn", "path": Path} or {"kind": "clip-rn50", "weights": Path,
    "depth": None | "small-cnn" | Path}."""
    text = DEFAULT_SPEC if spec is None else str(spec).strip()
    if text == SMALL_CNN:
        return {"kind": SMALL_CNN, "path": shipped_path(), "shipped": True}
    if text.startswith(CLIP_RN50 + ":"):
        rest = text[len(CLIP_RN50) + 1:]
        depth = None
        if ",depth=" in rest:
            rest, depth = rest.rsplit(",depth=", 1)
            depth = depth.strip() or None
            if depth is not None and depth != SMALL_CNN:
                depth = Path(depth).expanduser()
        if not rest.strip():
            raise RimbenchError(f"encoder spec {text!r}: give the weights file, "
                                f"clip-rn50:/path/to/weights")
        return {"kind": CLIP_RN50, "weights": Path(rest.strip()).expanduser(), "depth": depth}
    if text == CLIP_RN50:
        raise RimbenchError("encoder spec 'clip-rn50' needs the CLIP weights file: "
                            "clip-rn50:/path/to/RN50-weights (nothing is downloaded)")
    path = Path(text).expanduser()
    if path.suffix or "/" in text or path.exists():
        return {"kind": SMALL_CNN, "path": path, "shipped": False}
    raise RimbenchError(f"unknown encoder {text!r}; expected 'small-cnn', a path to a small-CNN "
                        f".safetensors file, or 'clip-rn50:/path/to/weights'")


def load_encoder(spec: str | FrozenEncoder | None = None, device=None) -> FrozenEncoder:
    """An encoder from a spec (see the module docstring), cached per spec (and device) in
    this process (a file's cache entry is renewed when the file changes). `device`: a torch
    device to run on (default CPU)."""
    if isinstance(spec, FrozenEncoder):
        return spec if device is None else spec.to(device)
    device = torch.device(device or "cpu")
    key = (_spec_key(spec), str(device))
    if key not in _CACHE:
        _CACHE[key] = _build_encoder(spec).to(device)
    return _CACHE[key]


def _spec_key(spec) -> tuple:
    parsed = parse_spec(spec)
    if parsed["kind"] == SMALL_CNN:
        return (SMALL_CNN, _file_key(parsed["path"]))
    depth = parsed["depth"]
    depth_key = None if depth is None else (
        _file_key(shipped_path()) if depth == SMALL_CNN else _file_key(depth))
    return (CLIP_RN50, _file_key(parsed["weights"]), depth_key)


def _build_encoder(spec) -> FrozenEncoder:
    parsed = parse_spec(spec)
    if parsed["kind"] == SMALL_CNN:
        path = parsed["path"]
        if parsed["shipped"] and not path.is_file():
            raise RimbenchError(f"the shipped small-CNN encoder {path} is missing; build it with "
                                f"`rimbench encoders pretrain` (or pass another encoder)")
        return SmallCNNEncoder.load(path)
    return CLIPResNet50Encoder(parsed["weights"], depth=parsed["depth"])


def clear_cache() -> None:
    _CACHE.clear()


__all__ = ["FrozenEncoder", "SmallCNNConfig", "SmallCNN", "SmallCNNEncoder",
           "CLIPResNet50Encoder", "ModifiedResNet50", "load_encoder", "parse_spec",
           "read_encoder_file", "read_encoder_meta", "read_clip_state_dict", "shipped_path",
           "clear_cache", "count_parameters", "FORMAT", "SMALL_CNN", "CLIP_RN50",
           "CLIP_DEPTH_SEED"]
