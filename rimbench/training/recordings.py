"""Robot recordings: demonstrations a user records on a real robot (or anywhere outside the
simulator), in a documented on-disk format, turned into a demo folder for fine-tuning.

A recording is one episode in one `.npz` file (docs/finetune.md has the full table):

    rgb       (T, H, W, 3) uint8       the camera's colour frames, at its own resolution
    depth     (T, H, W[, 1]) float     metres; 0 (or NaN) where the sensor saw nothing
    action    (T,) int                 the action taken after frame t (rimbench.tasks.actions)
    goal      str                      the goal category's name (the benchmark's categories)
  optional:
    gps       (T, 2) float, compass (T,) float   the GPS+compass sensor: position (m) and
                                       heading (rad) relative to the episode's start
    tilt      (T,) float               camera tilt (deg) per frame, for a tilting head
    semantic  (T, H, W[, 1]) int       per-pixel category index, -1 for none
    collided  (T,) bool                steps whose move was blocked (left out of training)
    success   bool                     did the episode reach the goal (only successes train)
    info_json str                      {"camera": CameraSpec fields, "scene_id", "episode_id"}

`write_recording(path, ...)` writes one (checked, atomically); `read_recording(path)` reads
and checks one: a wrong shape, dtype, unknown category or missing key is a one-line
RimbenchError naming the file and the key.

`recordings_to_demos(source, out, benchmark, encoder)` encodes every frame of a folder of
recordings with the frozen encoder a checkpoint was trained with and writes a demo folder
(rimbench.training.demos format, one shard per recording) that `DemoSet` and the trainer
read. What a recording lacks switches targets off: without `semantic` the semantic and
goal-detector targets; without a pose the map and visual-prediction targets (the map target
also needs the camera in `info_json`, to project depth). The manifest's `recordings` entry
says which targets the folder has (`available_targets`). Resumable per recording.
"""

from __future__ import annotations

import dataclasses
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from rimbench.errors import RimbenchError
from rimbench.io import atomic_write_text, check_writable, file_sha256
from rimbench.policies.base import PolicyContext
from rimbench.policies.encoders import load_encoder
from rimbench.policies.fbe import FBEPolicy
from rimbench.resources import source_revision
from rimbench.sim.camera import CameraSpec
from rimbench.tasks.actions import NUM_ACTIONS
from rimbench.tasks.benchmark import get_benchmark
from rimbench.tasks.targets import semantic_targets
from rimbench.training.demos import (FORMAT, MANIFEST, MAP_CELL_M, MAP_CELLS, DemoConfig, DemoSet,
                                     _full_config, _read_manifest, _ShardColumns, _StepRecorder,
                                     _write_npz)

RECORDING_FORMAT = "rimbench-recording-1"
REQUIRED_KEYS = ("rgb", "depth", "action", "goal")
OPTIONAL_KEYS = ("gps", "compass", "tilt", "semantic", "collided", "success", "info_json", "format")
# the targets a demo folder of simulator demos always has; recordings may lack some
TARGETS = ("pose", "segmentation", "map")


@dataclass
class Recording:
    """One checked recording (the module docstring's keys)."""

    path: Path
    rgb: np.ndarray                  # (T, H, W, 3) uint8
    depth: np.ndarray                # (T, H, W) float32 metres
    action: np.ndarray               # (T,) int64
    goal: str
    gps: np.ndarray | None           # (T, 2) float32
    compass: np.ndarray | None       # (T,) float32
    tilt: np.ndarray | None          # (T,) float32
    semantic: np.ndarray | None      # (T, H, W) int32
    collided: np.ndarray             # (T,) bool
    success: bool
    camera: dict | None
    scene_id: str
    episode_id: str

    def __len__(self) -> int:
        return len(self.action)

    @property
    def has_pose(self) -> bool:
        return self.gps is not None


# ----------------------------------------------------------------------------- checking

class _Checker:
    """Checks the arrays of one recording; each problem is a one-line error naming the file
    and the key."""

    def __init__(self, arrays: dict, where):
        self.arrays, self.where = arrays, where

    def fail(self, key: str, problem: str):
        raise RimbenchError(f"recording {self.where}: key {key!r}: {problem}")

    def get(self, key: str, ndims: tuple[int, ...], kind: str, length: int | None = None):
        """The array at `key` (None when absent and optional) with one of `ndims` dimensions,
        of numpy kind `kind` ("u" uint8, "f" float, "i" integer, "b" bool-like)."""
        if key not in self.arrays or self.arrays[key] is None:
            if key in REQUIRED_KEYS:
                self.fail(key, "missing (required: " + ", ".join(REQUIRED_KEYS) + ")")
            return None
        a = np.asarray(self.arrays[key])
        if a.ndim not in ndims:
            self.fail(key, f"expected {' or '.join(f'{n}-d' for n in ndims)}, got shape {a.shape}")
        ok = {"u": a.dtype == np.uint8, "f": a.dtype.kind in "fiu",
              "i": a.dtype.kind in "iu", "b": a.dtype.kind in "biu"}[kind]
        if not ok:
            self.fail(key, f"dtype {a.dtype} (expected {dict(u='uint8', f='float', i='integer', b='bool')[kind]})")
        if length is not None and a.shape[0] != length:
            self.fail(key, f"{a.shape[0]} steps, but rgb has {length}")
        return a

    def text(self, key: str) -> str | None:
        if key not in self.arrays or self.arrays[key] is None:
            if key in REQUIRED_KEYS:
                self.fail(key, "missing (required: " + ", ".join(REQUIRED_KEYS) + ")")
            return None
        a = np.asarray(self.arrays[key])
        if a.ndim != 0 or a.dtype.kind not in "US":
            self.fail(key, f"expected a string, got {a.dtype} of shape {a.shape}")
        return str(a.item().decode() if isinstance(a.item(), bytes) else a.item())


def _check_frames(c: _Checker) -> tuple[np.ndarray, np.ndarray]:
    rgb = c.get("rgb", (4,), "u")
    if rgb.shape[-1] != 3 or rgb.shape[0] < 1 or min(rgb.shape[1:3]) < 8:
        c.fail("rgb", f"expected (T >= 1, H >= 8, W >= 8, 3) uint8, got {rgb.shape}")
    depth = c.get("depth", (3, 4), "f", len(rgb))
    if depth.ndim == 4:
        if depth.shape[-1] != 1:
            c.fail("depth", f"expected (T, H, W) or (T, H, W, 1), got {depth.shape}")
        depth = depth[..., 0]
    if depth.shape[1:] != rgb.shape[1:3]:
        c.fail("depth", f"frames of {depth.shape[1:]} but rgb frames are {rgb.shape[1:3]}")
    depth = depth.astype(np.float32)
    if (np.nan_to_num(depth, nan=0.0) < 0).any():
        c.fail("depth", "negative values (depth is in metres, 0 where there is no return)")
    # NaN or inf: no return, as 0 (what the simulator's depth noise writes for a dropout)
    return rgb, np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)


def _check_pose(c: _Checker, n: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    gps = c.get("gps", (2,), "f", n)
    compass = c.get("compass", (1, 2), "f", n)
    if (gps is None) != (compass is None):
        c.fail("gps" if gps is None else "compass", "gps and compass go together (give both or neither)")
    if gps is None:
        return None, None
    if gps.shape[1] != 2:
        c.fail("gps", f"expected (T, 2) metres, got {gps.shape}")
    if compass.ndim == 2 and compass.shape[1] != 1:
        c.fail("compass", f"expected (T,) radians, got {compass.shape}")
    gps, compass = gps.astype(np.float32), compass.reshape(n).astype(np.float32)
    for key, a in (("gps", gps), ("compass", compass)):
        if not np.isfinite(a).all():
            c.fail(key, "non-finite values")
    return gps, compass


def _check_semantic(c: _Checker, shape: tuple, num_categories: int | None) -> np.ndarray | None:
    sem = c.get("semantic", (3, 4), "i", shape[0])
    if sem is None:
        return None
    if sem.ndim == 4:
        sem = sem[..., 0]
    if sem.shape[1:] != shape[1:]:
        c.fail("semantic", f"frames of {sem.shape[1:]} but rgb frames are {shape[1:]}")
    top = num_categories - 1 if num_categories else np.iinfo(np.int32).max
    if sem.size and (sem.min() < -1 or sem.max() > top):
        c.fail("semantic", f"category indices in [{sem.min()}, {sem.max()}], expected -1..{top}")
    return sem.astype(np.int32)


def _check_info(c: _Checker, width: int, height: int) -> tuple[dict | None, str, str]:
    text = c.text("info_json")
    if text is None:
        return None, "", ""
    try:
        info = json.loads(text)
        assert isinstance(info, dict)
    except (ValueError, AssertionError):
        c.fail("info_json", "not a JSON object")
    camera = info.get("camera")
    if camera is not None:
        try:
            spec = CameraSpec.from_dict(camera)
        except RimbenchError as exc:
            c.fail("info_json", f"camera: {exc}")
        if (spec.width, spec.height) != (width, height):
            c.fail("info_json", f"camera is {spec.width}x{spec.height} but the frames are "
                                f"{width}x{height}")
        camera = spec.to_dict()
    return camera, str(info.get("scene_id", "")), str(info.get("episode_id", ""))


def check_recording(arrays: dict, where, categories: tuple[str, ...] | None = None) -> Recording:
    """A Recording from a recording's arrays (a dict of the module docstring's keys), checked;
    `categories`: the benchmark's, to check the goal and the semantic indices against."""
    c = _Checker(arrays, where)
    unknown = sorted(set(arrays) - set(REQUIRED_KEYS) - set(OPTIONAL_KEYS))
    if unknown:
        c.fail(unknown[0], f"unknown key (known: {', '.join(REQUIRED_KEYS + OPTIONAL_KEYS)})")
    fmt = c.text("format")
    if fmt is not None and fmt != RECORDING_FORMAT:
        c.fail("format", f"{fmt!r}, expected {RECORDING_FORMAT!r}")
    rgb, depth = _check_frames(c)
    n = len(rgb)
    action = c.get("action", (1,), "i", n).astype(np.int64)
    if action.min() < 0 or action.max() >= NUM_ACTIONS:
        c.fail("action", f"values in [{action.min()}, {action.max()}], expected 0..{NUM_ACTIONS - 1}")
    goal = c.text("goal")
    if categories is not None and goal not in categories:
        c.fail("goal", f"unknown category {goal!r} (the benchmark's: {', '.join(categories)})")
    gps, compass = _check_pose(c, n)
    tilt = c.get("tilt", (1,), "f", n)
    collided = c.get("collided", (1,), "b", n)
    success = c.get("success", (0,), "b")
    camera, scene_id, episode_id = _check_info(c, rgb.shape[2], rgb.shape[1])
    return Recording(Path(str(where)), rgb, depth, action, goal, gps, compass,
                     None if tilt is None else tilt.astype(np.float32),
                     _check_semantic(c, rgb.shape[:3], len(categories) if categories else None),
                     np.zeros(n, bool) if collided is None else collided.astype(bool),
                     True if success is None else bool(success), camera, scene_id, episode_id)


def read_recording(path, categories: tuple[str, ...] | None = None) -> Recording:
    """Read and check one recording file (one-line errors naming the file and key)."""
    path = Path(path)
    if not path.is_file():
        raise RimbenchError(f"recording {path}: file not found")
    if not zipfile.is_zipfile(path):   # np.load would take it for a pickle
        raise RimbenchError(f"recording {path}: not a readable .npz file (not a zip archive)")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except ValueError:   # an object array (pickles are never loaded)
        raise RimbenchError(f"recording {path}: holds an object array; store plain arrays and "
                            f"strings") from None
    except Exception as exc:   # noqa: BLE001 - not an npz at all, or a damaged one
        raise RimbenchError(f"recording {path}: not a readable .npz file ({type(exc).__name__})") from None
    return check_recording(arrays, path, categories)


def write_recording(path, rgb, depth, action, goal: str, *, gps=None, compass=None, tilt=None,
                    semantic=None, collided=None, success: bool = True, camera: dict | CameraSpec | None = None,
                    scene_id: str = "", episode_id: str = "",
                    categories: tuple[str, ...] | None = None) -> Path:
    """Write one episode as a recording file (checked first, written atomically); -> path.

    `camera` (a CameraSpec or its to_dict) describes the frames; the map target needs it.
    `categories`, if given, checks `goal` and `semantic` against them now rather than at
    fine-tune time."""
    camera = camera.to_dict() if isinstance(camera, CameraSpec) else camera
    info = {k: v for k, v in (("camera", camera), ("scene_id", scene_id), ("episode_id", episode_id)) if v}
    arrays = {"format": np.array(RECORDING_FORMAT), "rgb": rgb, "depth": depth, "action": action,
              "goal": np.array(str(goal)), "gps": gps, "compass": compass, "tilt": tilt,
              "semantic": semantic, "collided": collided, "success": np.array(bool(success)),
              "info_json": np.array(json.dumps(info))}
    rec = check_recording(arrays, path, categories)
    out = {"format": arrays["format"], "rgb": rec.rgb, "depth": rec.depth,
           "action": rec.action.astype(np.int8), "goal": arrays["goal"],
           "collided": rec.collided, "success": arrays["success"], "info_json": arrays["info_json"]}
    optional = {"gps": rec.gps, "compass": rec.compass, "tilt": rec.tilt, "semantic": rec.semantic}
    out.update({k: v for k, v in optional.items() if v is not None})
    path = Path(path)
    _write_npz(path, out)
    return path


# ----------------------------------------------------------------------------- conversion

def recording_files(source) -> list[Path]:
    """The recordings (*.npz) of a folder, sorted by name."""
    source = Path(source)
    if not source.is_dir():
        raise RimbenchError(f"recordings {source}: not a folder")
    files = sorted(source.glob("*.npz"))
    if not files:
        raise RimbenchError(f"recordings {source}: no recording files (*.npz); write them with "
                            f"rimbench.training.recordings.write_recording")
    return files


def is_recording_folder(path) -> bool:
    """A folder of recordings (not a demo folder: no manifest.json, some *.npz)."""
    path = Path(path)
    return path.is_dir() and not (path / MANIFEST).exists() and any(path.glob("*.npz"))


class _Steps:
    """What _ShardColumns.add reads of a recorder: the frames and per-step targets."""

    def __init__(self, rgbs, depths, steps):
        self.rgbs, self.depths, self.steps = rgbs, depths, steps


def _recording_steps(rec: Recording, context: PolicyContext | None, config: DemoConfig,
                     goal: int, num_categories: int) -> _Steps:
    """The frames and targets of a recording: with a mapping context (pose and camera known)
    the egocentric map as a simulator demo's, else an empty one; semantic targets from the
    segmentation, else zeros."""
    n, cells = len(rec), config.map_cells
    gps = rec.gps if rec.has_pose else np.zeros((n, 2), np.float32)
    compass = rec.compass if rec.has_pose else np.zeros(n, np.float32)
    base_tilt = float(CameraSpec.from_dict(config.camera).tilt_deg) if config.camera else 0.0
    tilt = rec.tilt if rec.tilt is not None else np.full(n, base_tilt, np.float32)
    semantic = rec.semantic if rec.semantic is not None else np.full(rec.depth.shape, -1, np.int32)
    if context is not None:   # the demos' own recorder: FBE's depth mapping, the same targets
        recorder = _StepRecorder(FBEPolicy(context), config, num_categories)
        for t in range(n):
            obs = {"objectgoal": np.array([goal]), "gps": gps[t], "compass": compass[t:t + 1],
                   "depth": rec.depth[t][..., None], "semantic": semantic[t], "rgb": rec.rgb[t]}
            recorder.record(obs, {"tilt_deg": float(tilt[t])}, None, None)
        return _Steps(list(rec.rgb), list(rec.depth[..., None]), recorder.steps)
    presence, area = semantic_targets(semantic, num_categories)
    empty = np.zeros((2, cells, cells), bool)
    steps = [(gps[t], float(compass[t]), float(tilt[t]), empty, presence[t], area[t]) for t in range(n)]
    return _Steps(list(rec.rgb), list(rec.depth[..., None]), steps)


def _episode(rec: Recording, goal: int) -> tuple[dict, dict]:
    """(what _ShardColumns.add reads of an episode, the shard's episode record)."""
    n = len(rec)
    positions = rec.gps if rec.has_pose else np.zeros((n, 2), np.float32)
    demo = {"actions": rec.action.tolist(), "labels": rec.action.tolist(),
            "collided": rec.collided.tolist(), "positions": list(positions),
            "yaws": (rec.compass if rec.has_pose else np.zeros(n)).tolist()}
    record = {"episode_id": rec.episode_id or rec.path.stem, "scene_id": rec.scene_id or rec.path.stem,
              "object_category": rec.goal, "objectgoal": goal, "success": float(rec.success),
              "spl": float("nan"), "geodesic_distance": 0.0, "steps": n, "switch_reason": None,
              "switch_step": None, "recording": rec.path.name}
    return demo, record


def _set_camera(recs: list[Recording], default_camera: CameraSpec | None) -> tuple[dict, bool]:
    """The one camera of a set of recordings (theirs, or `default_camera` at their frame size
    where none records one) -> (CameraSpec.to_dict, whether it was assumed)."""
    cameras = {json.dumps(r.camera, sort_keys=True) for r in recs}
    if len(cameras) > 1:
        raise RimbenchError(f"recordings {recs[0].path.parent}: recorded under {len(cameras)} "
                            f"different cameras (or some without a camera); one folder, one camera")
    if recs[0].camera is not None:
        return recs[0].camera, False
    sizes = {r.rgb.shape[1:3] for r in recs}
    if len(sizes) > 1:
        raise RimbenchError(f"recordings {recs[0].path.parent}: frames of several sizes {sorted(sizes)}")
    (h, w), = sizes
    base = default_camera or CameraSpec()
    return base.replace(width=int(w), height=int(h)).to_dict(), True


def _conversion_plan(source: Path, benchmark: str, encoder: str, default_camera, map_cells: int):
    """Read and check every recording of `source` -> (recordings, DemoConfig, recordings entry
    of the manifest)."""
    bench = get_benchmark(benchmark)
    files = recording_files(source)
    recs = [read_recording(f, tuple(bench.categories)) for f in files]
    camera, assumed = _set_camera(recs, default_camera)
    config = DemoConfig(benchmark=benchmark, split="recordings", expert="recorded", per_house=1,
                        encoder=encoder, encoder_fingerprint=load_encoder(encoder).fingerprint,
                        map_cells=int(map_cells), map_cell_m=MAP_CELL_M, camera=camera)
    pose = all(r.has_pose for r in recs)
    targets = {"pose": pose, "segmentation": all(r.semantic is not None for r in recs),
               "map": pose and not assumed}
    entry = {"source": str(source), "files": {f.name: file_sha256(f) for f in files},
             "camera_assumed": assumed, "available_targets": targets}
    return recs, config, entry


def recordings_to_demos(source, out, benchmark: str, encoder: str = "small-cnn",
                        default_camera: CameraSpec | None = None, map_cells: int = MAP_CELLS,
                        command: str | None = None, progress: bool = True) -> DemoSet:
    """Encode a folder of recordings with frozen encoder `encoder` into demo folder `out`.

    `benchmark` names the category set the goals belong to (and the robot the map target's
    mapping assumes); `default_camera` is recorded for recordings that name no camera (at
    their frame size; the manifest says it was assumed, and no map target is built).
    Resumable: a recording already encoded is skipped; `out` must not hold another folder's."""
    source, out = Path(source), Path(out)
    check_writable(out, what="demo folder")
    recs, config, entry = _conversion_plan(source, benchmark, encoder, default_camera, map_cells)
    manifest = _read_manifest(out)
    if manifest is not None and (manifest.get("recordings", {}).get("files") != entry["files"]
                                 or _full_config(manifest["config"]) != dataclasses.asdict(config)):
        raise RimbenchError(f"{out}: holds demos of other recordings or another encoder; pick "
                            f"another folder")
    enc = load_encoder(encoder)
    bench = get_benchmark(benchmark)
    context = (PolicyContext.from_benchmark(bench, camera=CameraSpec.from_dict(config.camera))
               if entry["available_targets"]["map"] else None)
    manifest = {"format": FORMAT, "config": dataclasses.asdict(config), "command": command or "",
                "git_revision": source_revision(), "recordings": entry,
                "shards": (manifest or {}).get("shards", [])}
    done = {s["shard"] for s in manifest["shards"] if (out / "shards" / s["shard"]).is_file()}
    (out / "shards").mkdir(parents=True, exist_ok=True)
    for k, rec in enumerate(tqdm(recs, desc="encode recordings", unit="recording", disable=not progress)):
        name = f"recording_{k:05d}.npz"
        if name in done:
            continue
        goal = bench.categories.index(rec.goal)
        shard = _ShardColumns()
        demo, record = _episode(rec, goal)
        shard.add(demo, _recording_steps(rec, context, config, goal, len(bench.categories)), enc)
        _write_npz(out / "shards" / name, shard.arrays([record], enc, config.map_cells, len(bench.categories)))
        manifest["shards"].append({"seed": k, "shard": name, "episodes": 1, "steps": len(rec),
                                   "success": int(rec.success), "recording": rec.path.name})
        atomic_write_text(out / MANIFEST, json.dumps(manifest, indent=1))
    demos = DemoSet(out)
    manifest["stats"] = demos.stats()
    atomic_write_text(out / MANIFEST, json.dumps(manifest, indent=1))
    return demos


def available_targets(demos: DemoSet) -> dict[str, bool]:
    """Which training targets every folder of a demo set has: simulator demos all of them,
    recordings what their manifest says ({"pose", "segmentation", "map"})."""
    have = dict.fromkeys(TARGETS, True)
    for folder in demos.folders:
        entry = (_read_manifest(folder) or {}).get("recordings")
        if entry:
            for key in TARGETS:
                have[key] = have[key] and bool(entry["available_targets"].get(key))
    return have
