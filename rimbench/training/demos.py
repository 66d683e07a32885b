"""Expert demonstrations for behaviour cloning: collection, compact storage, loading.

`collect_demos(out, ...)` runs an expert (rimbench.training.experts: "shortest" or
"explore") through freshly sampled episodes of a split's houses, one house per job, and
writes one shard per house under `out/shards/` plus `out/manifest.json`. Shards are written
atomically when their house is done, so an interrupted collection resumes at the next house
and never leaves a half-written file; the manifest names the configuration, and a resumed
run with another configuration is refused.

A shard (`house_<seed>.npz`) holds every step of its episodes, concatenated, with `offsets`
(E + 1) into them. Step t pairs the observation before action t with action t:

    action (int8, executed), label (int8, the expert's choice: the training target; it
    differs from action on the steps `perturb` replaced), gps (2, f32), compass (f32,
    radians), tilt (f32, deg), collided (bool: a blocked move_forward), position (2, f32,
    world) and yaw (f32) for plots,
    rgb / depth: frozen-encoder features (float16), computed once here,
    map: the egocentric 2 x 48 x 48 obstacle / explored target after integrating o_t
         (np.packbits, 576 bytes),
    presence: per-category presence bits (np.packbits), area: pixel fractions (float16),
    with a cell head (`demos collect --cells` or `demos refeature --cells`,
    rimbench.policies.cells), x 255 as uint8:
    sem_cells (C, G) ground-truth and cells (C, G) predicted per-cell fractions, cell_depth (G),

and `episodes_json` the per-episode record (id, scene, goal, success, spl, geodesic, steps).
About 1.4 kB a step with the cpu-small encoder.

`refeature_demos(source, out, encoder)` copies a demo folder with the features of another
encoder: every step is re-rendered at its recorded pose and tilt, so a new encoder needs no
new expert runs; with `camera`, under another camera.

The manifest's config records the camera (CameraSpec.to_dict, every field) the frames were
rendered with; checkpoints carry it in their demo_config. A manifest from before cameras were
recorded is read as its benchmark's camera of that time (tasks.benchmark.recorded_camera).

`DemoSet(out)` loads a demo folder for training; `training_sequences()` drops the steps in
which the agent collided (reference card: removed from the training data), re-numbering
the remaining steps and their previous actions as the policy sees them at inference.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from rimbench.errors import RimbenchError
from rimbench.io import atomic_write_bytes, atomic_write_text, check_writable, file_sha256
from rimbench.policies.base import NEEDS, PolicyContext, make_policy
from rimbench.policies.cells import CELLS, depth_cells, load_cell_detector, semantic_cells, to_uint8
from rimbench.policies.checkpoint import read_checkpoint_meta
from rimbench.policies.encoders import load_encoder
from rimbench.policies.fbe import FBEPolicy
from rimbench.policies.learned import INFERENCE_DEFAULTS
from rimbench.policies.losses import inflection_coefficient
from rimbench.resources import source_revision
from rimbench.robots.embodiment import get_embodiment
from rimbench.scenes.house import load_house, scene_id_for_seed
from rimbench.scenes.splits import split_seeds
from rimbench.sim.camera import CameraSpec
from rimbench.sim.render import Renderer, one_render_thread
from rimbench.sim.world import World
from rimbench.tasks.benchmark import get_benchmark, recorded_camera
from rimbench.tasks.distributed import collect_on_ray, import_ray, parse_shard, shard_items
from rimbench.tasks.env import ObjectNavEnv, geom_category_map
from rimbench.tasks.episodes import generate_episode_set
from rimbench.training.experts import make_expert, run_expert_episode
from rimbench.tasks.targets import egocentric_map, semantic_targets

FORMAT = "rimbench-demos-1"
MANIFEST = "manifest.json"
MAP_CELLS, MAP_CELL_M = 48, 0.25


@dataclass(frozen=True)
class DemoConfig:
    """What a demo folder holds; a resumed collection must match it exactly."""

    benchmark: str = "objectnav-tiago"
    split: str = "train"
    expert: str = "explore"
    per_house: int = 10
    encoder: str = "small-cnn"         # load_encoder spec
    encoder_fingerprint: str = ""
    seed: int = 0
    map_cells: int = MAP_CELLS
    map_cell_m: float = MAP_CELL_M
    perturb: float = 0.0               # DART noise: P(a step runs another action than the expert's)
    face_goal: bool = False            # the expert turns to the goal before its stop (older folders: no)
    inside_steps: int = 0              # forward steps it walks on inside the success region first
    learner: str = ""                  # DAgger: the checkpoint that drives (its sha256 below)
    learner_sha256: str = ""
    # DAgger: the inference rules it drives with (LearnedPolicy keywords, e.g. the study's
    # sample and stop gate); {}: the checkpoint's own
    learner_rules: dict = dataclasses.field(default_factory=dict)
    expert_share: float = 1.0          # DAgger: P(a free step runs the expert's action)
    skip_houses: int = 0               # the collection starts at the split's house number this
    camera: dict = dataclasses.field(default_factory=dict)   # CameraSpec.to_dict of the frames'
    shard: str = ""                    # "I/N": this folder holds the I-th of N parts of the houses
    cell_head: str = ""                # goal cells (refeature --cells): the head file ...
    cell_head_fingerprint: str = ""    # ... and its fingerprint ("": no cells in the shards)


def _full_config(config: dict) -> dict:
    """A manifest's config with every DemoConfig key: keys added later at their defaults,
    and a camera unrecorded (before cameras were) as its benchmark's camera of that time."""
    full = {**dataclasses.asdict(DemoConfig()), **config}
    if not full["camera"]:
        camera = recorded_camera(None, full["benchmark"])
        full["camera"] = camera.to_dict() if camera is not None else {}
    return full


def _config_camera(config: DemoConfig | dict) -> CameraSpec:
    """The camera of a (full) demo config: the recorded one, or the benchmark's own where
    none is known."""
    record = config.camera if isinstance(config, DemoConfig) else config["camera"]
    benchmark = config.benchmark if isinstance(config, DemoConfig) else config["benchmark"]
    return CameraSpec.from_dict(record) if record else get_benchmark(benchmark).camera()


# ----------------------------------------------------------------------------- one house

@dataclass(frozen=True)
class _HouseJob:
    config: DemoConfig
    seed: int
    count: int
    shard: str


class _StepRecorder:
    """run_expert_episode's on_step: keeps each step's frames and builds its targets, the
    egocentric map from FBE's depth mapping of the episode so far and the semantic ones."""

    def __init__(self, mapper: FBEPolicy, config: DemoConfig, num_categories: int,
                 far: float | None = None):
        self.mapper, self.config, self.num_categories = mapper, config, num_categories
        self.far = far   # the depth range's far end, with goal cells (None: none recorded)
        self.start()

    def start(self) -> None:
        """A new episode."""
        self.rgbs, self.depths = [], []
        self.steps: list[tuple] = []     # (gps, compass, tilt, map, presence, area)
        self.cells: list[tuple] = []     # (sem_cells, cell_depth), with goal cells

    def record(self, obs, obs_info, action, info) -> None:
        mapper, cfg = self.mapper, self.config
        if not self.steps:                     # the episode's first observation
            mapper.reset(0, int(obs["objectgoal"][0]))
        slot = mapper.slots[0]
        gps = obs["gps"].astype(np.float64)
        theta = float(obs["compass"][0])
        slot.tilt_deg = float(obs_info["tilt_deg"])
        mapper.integrate(slot, obs["depth"], None, gps, theta)
        ego = egocentric_map(slot.obstacle, slot.explored, mapper.res, mapper.half, gps, theta,
                             cfg.map_cells, cfg.map_cell_m)
        presence, area = semantic_targets(obs["semantic"], self.num_categories)
        self.rgbs.append(obs["rgb"])
        self.depths.append(obs["depth"])
        self.steps.append((gps.astype(np.float32), theta, slot.tilt_deg, ego, presence, area))
        if self.far is not None:   # as refeature_demos stores them
            self.cells.append((to_uint8(semantic_cells(obs["semantic"], self.num_categories)),
                               to_uint8(depth_cells(obs["depth"], self.far))))


CELL_COLUMNS = ("sem_cells", "cells", "cell_depth")   # with a cell head
SHARD_COLUMNS = ("action", "label", "gps", "compass", "tilt", "collided", "position", "yaw",
                 "rgb", "depth", "map", "presence", "area")


class _ShardColumns:
    """A house's steps, episode after episode, as the shard's columns (module docstring)."""

    def __init__(self, cells: bool = False):
        self.columns: dict[str, list] = {k: [] for k in SHARD_COLUMNS + CELL_COLUMNS * cells}
        self.offsets = [0]

    def add(self, demo: dict, recorder: _StepRecorder, encoder) -> None:
        """One episode: run_expert_episode's lists, the recorded steps, their features.
        `encoder` is a CellDetector where the shard holds goal cells."""
        columns = self.columns
        frames = (np.stack(recorder.rgbs), np.stack(recorder.depths).astype(np.float32))
        if "cells" in columns:
            rgb_feat, depth_feat, predicted = encoder.detect(*frames)
            columns["cells"].append(to_uint8(predicted))
            columns["sem_cells"] += [c for c, _ in recorder.cells]
            columns["cell_depth"] += [d for _, d in recorder.cells]
        else:
            rgb_feat, depth_feat = encoder.encode(*frames)
        columns["action"] += demo["actions"]
        columns["label"] += demo["labels"]
        columns["collided"] += demo["collided"]
        columns["position"] += [np.asarray(p, np.float32) for p in demo["positions"]]
        columns["yaw"] += demo["yaws"]
        for gps, compass, tilt, ego, presence, area in recorder.steps:
            columns["gps"].append(gps)
            columns["compass"].append(compass)
            columns["tilt"].append(tilt)
            columns["map"].append(np.packbits(ego.ravel()))
            columns["presence"].append(np.packbits(presence))
            columns["area"].append(area)
        columns["rgb"].append(rgb_feat.astype(np.float16))
        columns["depth"].append(depth_feat.astype(np.float16))
        self.offsets.append(self.offsets[-1] + len(recorder.steps))

    def arrays(self, records: list[dict], encoder, map_cells: int, num_categories: int) -> dict:
        """The shard's arrays (empty ones of the right shape for a house without episodes)."""
        columns = self.columns
        return {
            "action": np.asarray(columns["action"], np.int8),
            "label": np.asarray(columns["label"], np.int8),
            "gps": np.asarray(columns["gps"], np.float32).reshape(-1, 2),
            "compass": np.asarray(columns["compass"], np.float32),
            "tilt": np.asarray(columns["tilt"], np.float32),
            "collided": np.asarray(columns["collided"], bool),
            "position": np.asarray(columns["position"], np.float32).reshape(-1, 2),
            "yaw": np.asarray(columns["yaw"], np.float32),
            "rgb": (np.concatenate(columns["rgb"]) if columns["rgb"]
                    else np.zeros((0, encoder.rgb_dim), np.float16)),
            "depth": (np.concatenate(columns["depth"]) if columns["depth"]
                      else np.zeros((0, encoder.depth_dim), np.float16)),
            "map": (np.stack(columns["map"]) if columns["map"]
                    else np.zeros((0, 2 * map_cells ** 2 // 8), np.uint8)),
            "presence": (np.stack(columns["presence"]) if columns["presence"]
                         else np.zeros((0, 3), np.uint8)),
            "area": np.asarray(columns["area"], np.float16).reshape(-1, num_categories),
            "offsets": np.asarray(self.offsets, np.int64),
            "episodes_json": np.frombuffer(json.dumps(records).encode(), np.uint8),
            **(self._cell_arrays(num_categories) if "cells" in columns else {}),
        }

    def _cell_arrays(self, num_categories: int) -> dict:
        columns, shape = self.columns, (0, num_categories, CELLS)
        return {"sem_cells": np.stack(columns["sem_cells"]) if columns["sem_cells"] else np.zeros(shape, np.uint8),
                "cells": np.concatenate(columns["cells"]) if columns["cells"] else np.zeros(shape, np.uint8),
                "cell_depth": (np.stack(columns["cell_depth"]) if columns["cell_depth"]
                               else np.zeros((0, CELLS), np.uint8))}


def _episode_record(demo: dict, categories, driven: bool) -> dict:
    """The shard's record of one episode (its `episodes_json` entry)."""
    return {"episode_id": demo["episode_id"], "scene_id": demo["scene_id"],
            "object_category": demo["object_category"],
            "objectgoal": categories.index(demo["object_category"]),
            "success": demo["success"], "spl": demo["spl"],
            "geodesic_distance": demo["geodesic_distance"], "steps": demo["steps"],
            "switch_reason": demo["switch_reason"], "switch_step": demo["switch_step"],
            **({"driven": True, "false_stops": demo["false_stops"]} if driven else {})}


def _npz_bytes(arrays: dict) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def _write_npz(path, arrays: dict) -> None:
    """A compressed .npz written atomically (a shard is whole or absent)."""
    atomic_write_bytes(path, _npz_bytes(arrays))


def _collect_house(job: _HouseJob) -> dict:
    """Run the expert through `count` new episodes of one house; write the shard. (A worker.)"""
    summary, data = _collect_house_data(job)
    atomic_write_bytes(job.shard, data)
    return summary


def _collect_house_data(job: _HouseJob) -> tuple[dict, bytes]:
    """One house's demonstrations: the manifest's entry and the shard's .npz bytes (a Ray
    task returns them and the driver writes the file, so workers need no shared disk)."""
    torch.set_num_threads(1)   # workers run side by side
    cfg = job.config
    bench = get_benchmark(cfg.benchmark)
    cells = bool(cfg.cell_head_fingerprint)
    # a head file changed since the collection began is refused: its shards would mix two heads
    encoder = (load_cell_detector(cfg.cell_head, cfg.encoder,
                                  expect=(cfg.cell_head_fingerprint, "this demo collection"))
               if cells else load_encoder(cfg.encoder))
    episode_set = generate_episode_set(bench, cfg.split, seeds=[job.seed], per_house=job.count,
                                       progress=False)
    camera = _config_camera(cfg)
    context = PolicyContext.from_benchmark(bench, camera=camera)   # FBE maps with this camera
    driver = _Learner(cfg.learner, context, cfg.learner_rules) if cfg.learner else None
    env = ObjectNavEnv(bench, split=cfg.split, camera=camera, episodes=episode_set, semantic=True,
                       expert=True, lidar=driver is not None and "lidar" in driver.policy.needs)
    # FBE's depth mapping gives the explored / obstacle map the map target is cut from.
    recorder = _StepRecorder(FBEPolicy(context), cfg, len(bench.categories),
                             far=camera.depth_range[1] if cells else None)
    expert = make_expert(cfg.expert, seed=cfg.seed * 100003 + job.seed, face_goal=cfg.face_goal,
                         inside_steps=cfg.inside_steps)
    rng = np.random.default_rng([cfg.seed, job.seed, 0xDA27])
    shard, records = _ShardColumns(cells), []
    for index in range(len(episode_set.episodes)):
        recorder.start()
        if driver is not None:
            driver.reset(seed=[cfg.seed, job.seed, index])
        demo = run_expert_episode(env, expert, index, on_step=recorder.record, perturb=cfg.perturb,
                                  rng=rng, driver=driver, expert_share=cfg.expert_share)
        records.append(_episode_record(demo, bench.categories, driven=driver is not None))
        shard.add(demo, recorder, encoder)
    env.close()
    data = _npz_bytes(shard.arrays(records, encoder, cfg.map_cells, len(bench.categories)))
    # the house's content hash: which house the demos were collected in (episode sets record
    # theirs the same way)
    return {"seed": job.seed, "requested": job.count, "episodes": len(records),
            "steps": int(shard.offsets[-1]), "success": sum(r["success"] for r in records),
            "shard": Path(job.shard).name,
            "scene_hash": episode_set.scene_hashes[scene_id_for_seed(job.seed)]}, data


class _Learner:
    """A learned policy driving one env for a DAgger collection (batch slot 0)."""

    def __init__(self, checkpoint: str, context, rules: dict | None = None):
        kind = read_checkpoint_meta(checkpoint)["kind"]
        self.policy = make_policy(kind, context.replace(num_envs=1), checkpoint=checkpoint, **(rules or {}))
        # the observations it reads: the task's, and those it needs (the TIAGo++'s lidar guard)
        self.keys = ("rgb", "depth", "gps", "compass", "objectgoal") + tuple(
            NEEDS[need] for need in sorted(self.policy.needs))

    def reset(self, seed: list[int] | None = None) -> None:
        """seed: the episode's own sampling seed, for a checkpoint that samples its moves
        (without one every episode would draw the same stream)."""
        self._started = False
        self._seed = seed

    def act(self, obs: dict) -> int:
        if not self._started:   # the goal id is the observation's (the env's task id)
            self.policy.reset(0, int(np.asarray(obs["objectgoal"]).ravel()[0]), seed=self._seed)
            self._started = True
        batch = {k: np.asarray(obs[k])[None] for k in self.keys}
        return int(self.policy.act(batch)[0])

    def executed(self, action: int) -> None:
        self.policy.executed(0, action)


# ----------------------------------------------------------------------------- collection

def _read_manifest(out: Path) -> dict | None:
    path = out / MANIFEST
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
        assert data["format"] == FORMAT
        return data
    except Exception:   # noqa: BLE001 - any unreadable manifest
        raise RimbenchError(f"{path}: not a rimbench demo manifest (delete the folder or pick another --out)") from None


def _check_collect_options(episodes: int, per_house: int, workers: int, perturb: float,
                           expert_share: float, learner, skip_houses: int, learner_rules: dict) -> None:
    if episodes < 1 or per_house < 1 or workers < 1:
        raise RimbenchError(f"demos: episodes={episodes}, per_house={per_house} and workers={workers} "
                            f"must be >= 1")
    if not 0.0 <= perturb < 1.0:
        raise RimbenchError(f"demos: perturb={perturb} must be in [0, 1)")
    if not 0.0 <= expert_share <= 1.0:
        raise RimbenchError(f"demos: expert_share={expert_share} must be in [0, 1]")
    if learner and perturb > 0:
        raise RimbenchError("demos: a learner-driven (DAgger) collection takes no --perturb")
    if skip_houses < 0:
        raise RimbenchError(f"demos: skip_houses={skip_houses} must be >= 0")
    unknown = sorted(set(learner_rules) - set(INFERENCE_DEFAULTS))
    if unknown or (learner_rules and not learner):
        raise RimbenchError(f"demos: learner_rules {sorted(learner_rules)}: "
                            + (f"unknown {unknown} (known: {', '.join(INFERENCE_DEFAULTS)})" if unknown
                               else "need a learner"))


def _done_shards(out: Path, manifest: dict | None, config: DemoConfig) -> dict[int, dict]:
    """The shards (by house seed) an earlier run of this configuration finished in `out`;
    refuses a folder of another configuration."""
    if manifest is not None:
        # keys added later (perturb, face_goal, inside_steps, camera) read as their defaults in
        # older manifests
        old = _full_config(manifest["config"])
        if old != dataclasses.asdict(config):
            diff = [k for k, v in dataclasses.asdict(config).items() if old.get(k) != v]
            raise RimbenchError(f"{out}: holds demos with another {', '.join(diff)}; pick another --out")
    return {s["seed"]: s for s in (manifest or {}).get("shards", [])
            if (out / "shards" / s["shard"]).is_file()}


def _house_jobs(out: Path, config: DemoConfig, seeds: list[int], episodes: int,
                done: dict[int, dict]) -> list[_HouseJob]:
    """The houses still to collect, `per_house` episodes each (the last one the remainder);
    drops from `done` the shards of a house whose count changed."""
    per_house = config.per_house
    houses = list(enumerate(seeds[:math.ceil(episodes / per_house)]))
    jobs = []
    for k, house_seed in shard_items(houses, parse_shard(config.shard or None)):
        count = min(per_house, episodes - k * per_house)
        # a house may hold fewer episodes than asked (few distinct goals): done is done
        if house_seed in done and done[house_seed].get("requested", done[house_seed]["episodes"]) == count:
            continue
        done.pop(house_seed, None)
        jobs.append(_HouseJob(config, house_seed, count, str(out / "shards" / f"house_{house_seed}.npz")))
    return jobs


def _collection_manifest(config: DemoConfig, command: str | None, previous: dict,
                         done: dict[int, dict]) -> dict:
    manifest = {"format": FORMAT, "config": dataclasses.asdict(config),
                "command": command or previous.get("command", ""),
                "git_revision": source_revision(), "shards": sorted(done.values(), key=lambda s: s["seed"])}
    if "refeatured_from" in previous:
        # a refeatured folder grown by a collection: its first shards still came from there
        manifest["refeatured_from"] = previous["refeatured_from"]
    return manifest


def _record_shard(out: Path, manifest: dict, summary: dict) -> None:
    """Add a finished house's shard to the manifest and write it (atomically)."""
    manifest["shards"] = sorted([s for s in manifest["shards"] if s["seed"] != summary["seed"]]
                                + [summary], key=lambda s: s["seed"])
    atomic_write_text(out / MANIFEST, json.dumps(manifest, indent=1))


def collect_demos(out, benchmark: str = "objectnav-tiago", split: str = "train", episodes: int = 100,
                  expert: str = "explore", workers: int = 1, per_house: int = 10,
                  encoder: str = "small-cnn", seed: int = 0, perturb: float = 0.0,
                  face_goal: bool = True, inside_steps: int = 0, command: str | None = None,
                  progress: bool = True, learner: str | None = None, expert_share: float = 0.0,
                  skip_houses: int = 0, camera: dict | None = None, backend: str = "local",
                  address: str | None = None, shard: str | None = None,
                  cells: str | None = None, learner_rules: dict | None = None) -> "DemoSet":
    """Collect (or resume collecting) `episodes` expert demonstrations into folder `out`.

    `camera`: Benchmark.camera's keywords (preset=NAME and CameraSpec fields) for another
    camera than the benchmark's; the camera is recorded in the manifest either way.

    With `learner` (a checkpoint), a DAgger round: the learner drives and the expert labels
    (experts.run_expert_episode's driver), with `expert_share` of the free steps run by the
    expert, under `learner_rules` (LearnedPolicy's inference keywords; none: the checkpoint's
    own). `skip_houses` starts at the split's house of that number, so a round can use
    houses no earlier demos saw.

    `backend` "ray": the houses run as Ray tasks on the cluster at `address` (None: a local
    one; "auto": the one `ray start` began), `workers` at a time (None: one per cluster CPU);
    the shards come back as bytes and this process writes every file.

    `shard` "I/N" (a Slurm array's task): only the I-th of N contiguous parts of the houses the
    whole collection would use, each house's demos the same as in one folder; train on the
    parts together (`train --demos A,B,...`).

    `cells` (a cell head file, "" the shipped one): the shards hold goal cells too, as
    `refeature_demos(..., cells=...)` writes them (for `--goal-cells` models and their DAgger
    rounds)."""
    shard_part = parse_shard(shard)   # a bad value fails before any work
    if backend not in ("local", "ray"):
        raise RimbenchError(f"demos: backend {backend!r}: expected local or ray")
    if backend == "ray":
        import_ray()   # the install hint before any work
    _check_collect_options(episodes, per_house, 1 if workers is None and backend == "ray" else workers,
                           perturb, expert_share, learner, skip_houses, learner_rules or {})
    learner_sha256 = ""
    if learner:
        read_checkpoint_meta(learner)   # a bad checkpoint fails before any work
        learner_sha256 = file_sha256(learner)
    bench = get_benchmark(benchmark)
    spec = bench.camera(**(camera or {}))
    World(spec, embodiment=bench.embodiment)   # an unreachable height or tilt fails before any work
    make_expert(expert, inside_steps=inside_steps)        # a bad name or option fails before any work
    head = None if cells is None else load_cell_detector(cells, encoder)   # a missing head file too
    check_writable(out, what="demo folder")
    seeds = list(split_seeds(split))[skip_houses:]
    houses = math.ceil(episodes / per_house)
    if houses > len(seeds):
        raise RimbenchError(f"demos: {episodes} episodes at {per_house} per house need {houses} houses; "
                            f"split '{split}' has {len(seeds)} (raise --per-house)")
    config = DemoConfig(benchmark=benchmark, split=split, expert=expert, per_house=per_house,
                        encoder=encoder, encoder_fingerprint=load_encoder(encoder).fingerprint,
                        seed=seed, perturb=perturb, face_goal=bool(face_goal),
                        inside_steps=int(inside_steps), learner=str(learner or ""),
                        learner_sha256=learner_sha256, learner_rules=dict(learner_rules or {}),
                        expert_share=float(expert_share) if learner else 1.0,
                        skip_houses=int(skip_houses), camera=spec.to_dict(),
                        shard=f"{shard_part[0]}/{shard_part[1]}" if shard_part else "",
                        **({} if head is None else {"cell_head": str(cells),
                                                    "cell_head_fingerprint": head.fingerprint}))
    out = Path(out)
    previous = _read_manifest(out)
    done = _done_shards(out, previous, config)
    jobs = _house_jobs(out, config, seeds, episodes, done)
    (out / "shards").mkdir(parents=True, exist_ok=True)
    manifest = _collection_manifest(config, command, previous or {}, done)
    initial = sum(s["episodes"] for s in done.values())
    bar = tqdm(total=initial + sum(job.count for job in jobs), initial=initial,
               desc=f"demos {expert} {benchmark}/{split}", unit="episode", disable=not progress)
    try:
        for summary in _collected(out, jobs, workers, backend, address):
            _record_shard(out, manifest, summary)
            bar.update(summary["episodes"])
    finally:
        bar.close()
    return _finish(out, manifest)


def _collected(out: Path, jobs: list, workers, backend: str, address):
    """Each house's manifest entry as it finishes, its shard written: locally by the worker,
    on Ray by this process from the bytes the task sends back."""
    if backend != "ray":
        yield from _run_house_jobs(_collect_house, jobs, workers)
        return
    for summary, data in collect_on_ray(_collect_house_data, jobs, actors=workers,
                                        address=address):
        atomic_write_bytes(out / "shards" / summary["shard"], data)
        yield summary


POOL_STARTS = 3   # a worker that dies (a rare segfault inside Mesa) is retried in a new pool


def _run_house_jobs(worker, jobs: list, workers: int):
    """Yield worker(job) for each job: in this process, or in a pool as they finish. A worker
    that dies takes only its own house: the houses it left are run again in a new pool, up
    to POOL_STARTS pools in all (a multiprocessing.Pool would wait for them forever)."""
    if workers == 1 or len(jobs) <= 1:
        for job in jobs:
            yield worker(job)
        return
    pending = list(jobs)
    for _ in range(POOL_STARTS):
        # spawn: workers start clean (no GL context or torch threads inherited)
        pool = ProcessPoolExecutor(min(workers, len(pending)), mp_context=mp.get_context("spawn"),
                                   initializer=one_render_thread)
        try:
            futures = {pool.submit(worker, job): job for job in pending}
            pending = []
            for future in as_completed(futures):
                try:
                    result = future.result()
                except BrokenProcessPool:
                    pending.append(futures[future])
                    continue
                yield result
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        if not pending:
            return
    seeds = ", ".join(str(seed) for seed in sorted(job.seed for job in pending))
    raise RimbenchError(f"demo workers died {POOL_STARTS} times on houses {seeds}; the houses "
                        f"finished are kept, run the command again to resume")


def _finish(out: Path, manifest: dict) -> "DemoSet":
    """Load the completed folder and write its statistics into the manifest."""
    demos = DemoSet(out)
    manifest["stats"] = demos.stats()
    atomic_write_text(out / MANIFEST, json.dumps(manifest, indent=1))
    return demos


# ----------------------------------------------------------------------------- re-encoding

@dataclass(frozen=True)
class _RefeatureJob:
    benchmark: str
    encoder: str
    seed: int
    source: str
    shard: str
    rng_seed: int
    camera: dict              # CameraSpec.to_dict of the new frames
    tilt_shift: float = 0.0   # deg added to each recorded tilt: new camera tilt - source's
    cell_head: str | None = None   # a head spec (policies.cells; "" the shipped one): add goal cells


REFEATURE_CHUNK = 256   # frames rendered before one encoder call (bounds memory)


def _refeature_house(job: _RefeatureJob) -> int:
    """Re-render every step of one shard at its recorded pose and camera tilt, encode the
    frames with `job.encoder` and write the shard with only `rgb` / `depth` replaced. (A worker.)"""
    torch.set_num_threads(1)   # workers run side by side
    bench = get_benchmark(job.benchmark)
    spec = CameraSpec.from_dict(job.camera)
    encoder = load_encoder(job.encoder)
    cells = None if job.cell_head is None else load_cell_detector(job.cell_head, job.encoder)
    with np.load(job.source) as z:
        data = {k: z[k] for k in z.files}
    house = load_house(job.seed)
    world = World(spec, embodiment=get_embodiment(bench.robot), scene=house.mjcf_model())
    renderer = Renderer(world.model, spec.width, spec.height)
    # the semantic targets of the new frames (presence, area): another camera sees other objects
    geom_category = geom_category_map(house, world.model, bench.categories)
    lo, hi = world.tilt_range_deg()
    # the depth noise is redrawn (the recorded draws are not stored); seeded per house
    rng = np.random.default_rng([job.rng_seed, job.seed, 0xFEA7])
    n = len(data["action"])
    rgb_out = np.zeros((n, encoder.rgb_dim), np.float16)
    depth_out = np.zeros((n, encoder.depth_dim), np.float16)
    C = len(bench.categories)
    for key in CELL_COLUMNS:
        data.pop(key, None)
    if cells is not None:
        data.update(sem_cells=np.zeros((n, C, CELLS), np.uint8), cells=np.zeros((n, C, CELLS), np.uint8),
                    cell_depth=np.zeros((n, CELLS), np.uint8))
    try:
        for start in range(0, n, REFEATURE_CHUNK):
            stop = min(n, start + REFEATURE_CHUNK)
            rgbs, depths = [], []
            for t in range(start, stop):
                # the step's tilt relative to its camera's own, on the new camera
                data["tilt"][t] = np.clip(data["tilt"][t] + job.tilt_shift, lo, hi)
                world.set_tilt_deg(float(data["tilt"][t]))
                x, y = data["position"][t]
                world.set_base_pose(float(x), float(y), float(data["yaw"][t]))
                frame = renderer.render(world.data, world.camera_id, depth_range=spec.depth_range,
                                        noise=spec.noise_model, rng=rng, segmentation=True)
                seg = frame.segmentation
                semantic = np.where(seg >= 0, geom_category[np.maximum(seg, 0)], -1)
                presence, area = semantic_targets(semantic, C)
                data["presence"][t], data["area"][t] = np.packbits(presence), area
                if cells is not None:
                    data["sem_cells"][t] = to_uint8(semantic_cells(semantic, C))
                    data["cell_depth"][t] = to_uint8(depth_cells(frame.depth, spec.depth_range[1]))
                rgbs.append(frame.rgb)
                depths.append(frame.depth[..., None])
            frames = (np.stack(rgbs), np.stack(depths).astype(np.float32))
            if cells is None:
                r, d = encoder.encode(*frames)
            else:
                r, d, predicted = cells.detect(*frames)
                data["cells"][start:stop] = to_uint8(predicted)
            rgb_out[start:stop], depth_out[start:stop] = r, d
    finally:
        renderer.close()
    data["rgb"], data["depth"] = rgb_out, depth_out
    _write_npz(job.shard, data)
    return job.seed


def refeature_demos(source, out, encoder: str = "small-cnn", workers: int = 1, seed: int = 0,
                    command: str | None = None, progress: bool = True,
                    camera: dict | None = None, cells: str | None = None) -> "DemoSet":
    """Copy demo folder `source` to `out` with the per-step features of another frozen encoder.

    Each step is re-rendered at its recorded world pose and camera tilt (the source's camera,
    robot and house), so a new encoder needs no new expert runs. `camera` (Benchmark.camera's
    keywords) changes the source's camera: its fields over the source's, or preset=NAME at
    the source's image size; each step's tilt keeps its offset from the camera's own tilt,
    and the new camera is recorded. Everything else (actions, labels, poses, map and semantic
    targets, episode records) is copied unchanged, except the semantic targets (presence and
    area), recomputed from the new frames; the map targets stay those of the source camera
    (only RIM's map head reads them). `cells` (a cell head file, "" the shipped one) adds the
    goal cells (module docstring) of the new frames. Resumable per shard like `collect_demos`;
    `out` must not hold demos of another source, encoder, camera or cell head.
    """
    source, out = Path(source), Path(out)
    if workers < 1:
        raise RimbenchError(f"demos refeature: workers={workers} must be >= 1")
    if source.resolve() == out.resolve():
        raise RimbenchError(f"demos refeature: --out {out} is the source folder; pick a new one")
    check_writable(out, what="demo folder")
    src = _read_manifest(source)
    if src is None:
        raise RimbenchError(f"{source}: no {MANIFEST} (not a demo folder)")
    enc = load_encoder(encoder)
    config = _full_config(src["config"])
    source_camera = _config_camera(config)
    bench = get_benchmark(config["benchmark"])
    new_camera = bench.camera(base=source_camera, **(camera or {}))
    World(new_camera, embodiment=bench.embodiment)   # an unreachable camera fails before any work
    config.update(encoder=encoder, encoder_fingerprint=enc.fingerprint, camera=new_camera.to_dict())
    # the source's own cells (if any) are of its frames and head: dropped unless made anew
    config.update(cell_head="", cell_head_fingerprint="")
    if cells is not None:
        head = load_cell_detector(cells, encoder)
        config.update(cell_head=str(cells), cell_head_fingerprint=head.fingerprint)
    origin = {"demos": str(source), "encoder": src["config"].get("encoder"),
              "encoder_fingerprint": src["config"].get("encoder_fingerprint"),
              "command": src.get("command", ""), "git_revision": src.get("git_revision", ""),
              "rng_seed": int(seed)}
    manifest = _read_manifest(out)
    if manifest is not None and (_full_config(manifest["config"]) != config
                                 or manifest.get("refeatured_from") != origin):
        raise RimbenchError(f"{out}: holds demos of another source, encoder, camera or cell "
                            f"head; pick another --out")
    done = {s["seed"] for s in (manifest or {}).get("shards", []) if (out / "shards" / s["shard"]).is_file()}
    shards = src["shards"]
    for s in shards:
        if not (source / "shards" / s["shard"]).is_file():
            raise RimbenchError(f"{source / 'shards' / s['shard']}: missing demo shard")
    shift = new_camera.tilt_deg - source_camera.tilt_deg
    jobs = [_RefeatureJob(config["benchmark"], encoder, s["seed"], str(source / "shards" / s["shard"]),
                          str(out / "shards" / s["shard"]), int(seed), config["camera"], shift,
                          cells)
            for s in shards if s["seed"] not in done]
    (out / "shards").mkdir(parents=True, exist_ok=True)
    manifest = {"format": FORMAT, "config": config,
                "command": command or (manifest or {}).get("command", ""),
                "git_revision": source_revision(), "refeatured_from": origin,
                "shards": [s for s in shards if s["seed"] in done]}
    by_seed = {s["seed"]: s for s in shards}

    def record(seed_done: int) -> None:
        manifest["shards"] = sorted(manifest["shards"] + [by_seed[seed_done]], key=lambda s: s["seed"])
        atomic_write_text(out / MANIFEST, json.dumps(manifest, indent=1))

    bar = tqdm(total=len(shards), initial=len(shards) - len(jobs), desc="refeature", unit="house",
               disable=not progress)
    try:
        for seed_done in _run_house_jobs(_refeature_house, jobs, workers):
            record(seed_done)
            bar.update(1)
    finally:
        bar.close()
    return _finish(out, manifest)


# ----------------------------------------------------------------------------- loading

@dataclass
class DemoEpisode:
    """One demonstration with collided steps kept (see `training_sequence`)."""

    meta: dict
    action: np.ndarray                 # executed
    label: np.ndarray                  # the expert's choice (the training target)
    gps: np.ndarray
    compass: np.ndarray
    collided: np.ndarray
    rgb: np.ndarray
    depth: np.ndarray
    map_bits: np.ndarray
    presence_bits: np.ndarray
    area: np.ndarray
    position: np.ndarray
    yaw: np.ndarray
    sem_cells: np.ndarray | None = None   # (T, C, G) uint8, with a cell head (module docstring)
    cells: np.ndarray | None = None
    cell_depth: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.action)

    def keep(self) -> np.ndarray:
        """Indices of the steps a policy trains on (collided steps removed)."""
        return np.flatnonzero(~self.collided)

    @property
    def trained(self) -> bool:
        """Trained on: a successful demo, or any learner-driven (DAgger) one, whose labels are
        the expert's at every state the learner reached, whether or not it got there."""
        return self.meta["success"] > 0 or bool(self.meta.get("driven"))


class DemoSet:
    """A demo folder loaded into memory (features stay float16 until batched).

    Several folders (a list, or "A,B" comma-separated: the expert's demos and DAgger rounds)
    load as one set; they must share benchmark, encoder and map targets. `manifest` and
    `config` are the first folder's; `manifest["sources"]` lists every folder's config."""

    def __init__(self, out):
        folders = [Path(p) for p in (out.split(",") if isinstance(out, str) else
                                     out if isinstance(out, (list, tuple)) else [out])]
        self.root = folders[0] if len(folders) == 1 else Path(",".join(map(str, folders)))
        self.folders = folders
        self.episodes: list[DemoEpisode] = []
        for k, folder in enumerate(folders):
            manifest = _read_manifest(folder)
            if manifest is None:
                raise RimbenchError(f"{folder}: no {MANIFEST} (not a demo folder; collect with "
                                    f"`rimbench demos collect --out {folder}`)")
            full = _full_config(manifest["config"])
            config = DemoConfig(**full)
            if k == 0:
                self.manifest, self.config = dict(manifest), config
                # the camera spelled out, also for a folder from before cameras were recorded:
                # checkpoints record it through this config
                self.manifest["config"] = {**manifest["config"], "camera": full["camera"]}
                self.manifest["sources"] = []
                if len(folders) > 1:
                    self.manifest.pop("stats", None)   # the first folder's: recomputed for all
            shared = ("benchmark", "encoder_fingerprint", "map_cells", "map_cell_m", "camera",
                      "cell_head_fingerprint")
            differ = [f for f in shared if getattr(config, f) != getattr(self.config, f)]
            if differ:
                raise RimbenchError(f"{folder}: demos with another {', '.join(differ)} than "
                                    f"{folders[0]}; they cannot train one model")
            self.manifest["sources"].append({"demos": str(folder), "config": manifest["config"]})
            self._load_shards(folder, manifest)

    def _load_shards(self, root: Path, manifest: dict) -> None:
        for shard in manifest["shards"]:
            path = root / "shards" / shard["shard"]
            try:
                with np.load(path) as z:
                    data = {k: z[k] for k in z.files}
            except Exception as exc:   # noqa: BLE001
                raise RimbenchError(f"{path}: unreadable demo shard ({type(exc).__name__}); "
                                    f"delete it and re-run the collection to redo that house") from None
            records = json.loads(bytes(data["episodes_json"]).decode())
            off = data["offsets"]
            for e, meta in enumerate(records):
                s = slice(int(off[e]), int(off[e + 1]))
                self.episodes.append(DemoEpisode(
                    meta=meta, action=data["action"][s].astype(np.int64),
                    label=data.get("label", data["action"])[s].astype(np.int64), gps=data["gps"][s],
                    compass=data["compass"][s], collided=data["collided"][s], rgb=data["rgb"][s],
                    depth=data["depth"][s], map_bits=data["map"][s], presence_bits=data["presence"][s],
                    area=data["area"][s], position=data["position"][s], yaw=data["yaw"][s],
                    **{k: data[k][s] for k in CELL_COLUMNS if k in data}))

    def require_cells(self) -> None:
        """Refuse demos without goal cells, in one line naming the folder and the fix."""
        if not self.config.cell_head_fingerprint or any(ep.cells is None for ep in self.episodes):
            raise RimbenchError(f"{self.root}: these demos hold no goal cells; add them with "
                                f"`rimbench demos refeature {self.root} --out NEW --cells`")

    def __len__(self) -> int:
        return len(self.episodes)

    @property
    def num_categories(self) -> int:
        return self.episodes[0].area.shape[1] if self.episodes else 21

    def training_actions(self) -> list[np.ndarray]:
        """The training targets (the expert's labels) of each demo trained on."""
        return [ep.label[ep.keep()] for ep in self.episodes if ep.trained]

    def stats(self) -> dict:
        """Counts, success, path statistics and the inflection coefficient of the set."""

        eps = self.episodes
        steps = sum(len(e) for e in eps)
        collided = sum(int(e.collided.sum()) for e in eps)
        actions = self.training_actions()
        coefficient = inflection_coefficient(actions) if actions and sum(map(len, actions)) else float("nan")
        path = [float(np.linalg.norm(np.diff(e.position, axis=0), axis=1).sum()) for e in eps]
        geo = [e.meta["geodesic_distance"] for e in eps]
        ratio = [p / g for p, g in zip(path, geo) if g > 0]
        houses = len({e.meta["scene_id"] for e in eps})
        perturbed = sum(int((e.label != e.action).sum()) for e in eps)
        driven = [e for e in eps if e.meta.get("driven")]
        return {"episodes": len(eps), "houses": houses, "steps": steps, "collided_steps": collided,
                "perturbed_steps": perturbed, "driven_episodes": len(driven),
                "false_stops": sum(int(e.meta.get("false_stops", 0)) for e in driven),
                "success": float(np.mean([e.meta["success"] for e in eps])) if eps else 0.0,
                "mean_steps": steps / max(1, len(eps)),
                "path_over_geodesic": float(np.mean(ratio)) if ratio else float("nan"),
                "inflection_coefficient": round(float(coefficient), 4),
                "size_mb": round(sum(p.stat().st_size for f in self.folders
                                     for p in (f / "shards").glob("*.npz")) / 2 ** 20, 2)}

    def inflection_coefficient(self) -> float:
        return float(self.stats()["inflection_coefficient"])

    def map_target(self, episode: DemoEpisode, index) -> np.ndarray:
        """(len(index), 2, M, M) bool maps of the given steps."""
        m = self.config.map_cells
        bits = np.unpackbits(episode.map_bits[index], axis=-1)[:, : 2 * m * m]
        return bits.reshape(-1, 2, m, m).astype(bool)

    def presence(self, episode: DemoEpisode, index) -> np.ndarray:
        c = episode.area.shape[1]
        return np.unpackbits(episode.presence_bits[index], axis=-1)[:, :c].astype(bool)

    def blind_handover(self, episode: DemoEpisode) -> int | None:
        """The step from which the explore expert walked to a goal its camera never showed:
        it handed over to the shortest-path follower (budget spent, frontiers exhausted) with
        the goal category in none of its frames up to the handover. None when the goal was
        seen first, or the expert never explored (shortest, or no handover recorded).

        Read from the stored ground-truth presence bits, not from `switch_reason`: FBE's own
        stop on a glimpse of the goal is a reason of its own."""
        step = episode.meta.get("switch_step")
        if step is None:
            return None
        seen = self.presence(episode, np.arange(min(int(step) + 1, len(episode))))
        return None if seen[:, int(episode.meta["objectgoal"])].any() else int(step)


def demo_summary(demos: DemoSet) -> str:
    s = demos.stats()
    # steps run off the expert's label: DART's noise, or (DAgger) the learner's own moves
    off = "run by the learner off the label" if s["driven_episodes"] else "perturbed"
    stops = f", {s['false_stops']} false stops not run" if s["driven_episodes"] else ""
    return (f"{s['episodes']} demos in {s['houses']} houses, {s['steps']} steps "
            f"({s['collided_steps']} collided, {s['perturbed_steps']} {off}{stops}), success {s['success']:.3f}, "
            f"{s['mean_steps']:.1f} steps per episode, path/geodesic {s['path_over_geodesic']:.2f}, "
            f"inflection coefficient {s['inflection_coefficient']:.2f}, {s['size_mb']} MB")

