"""Evaluate a policy on a benchmark split: `evaluate()`, the Python API behind `rimbench run`.

The pieces live beside it: results.py (the run folder's files), runs.py (run.json, the
identity a resume must match, and the folder lock), runners.py (the envs and the episode
loop), summary.py (summary.json and .md), sim/views.py (trajectory maps and videos), and
metrics.py (the measures and their registry).
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import sys
from pathlib import Path

from rimbench.errors import RimbenchError
from rimbench.io import atomic_write_text, check_writable
from rimbench.policies.base import PolicyContext, make_policy, policy_class
from rimbench.robots.embodiment import get_embodiment
from rimbench.scenes.house import house_for_scene
from rimbench.sim.camera import CameraSpec
from rimbench.sim.views import trajectory_figure, write_png
from rimbench.sim.world import World
from rimbench.tasks.benchmark import Benchmark, get_benchmark
from rimbench.tasks.distributed import (BACKENDS, import_ray, parse_shard, run_on_ray,
                                        shard_items)
from rimbench.tasks.env import load_episode_set
from rimbench.tasks.episodes import Episode, EpisodeSet
from rimbench.tasks.results import (EPISODES_FILE, SUMMARY_JSON, SUMMARY_MD, read_episode_results,
                                    safe_name)
from rimbench.tasks.runners import EnvSpec, EpisodeVideos, FinishedEpisodes, run_episodes
from rimbench.tasks.runs import (DirectoryLock, check_out, default_out, new_run_info,
                                 record_policy)
from rimbench.tasks.summary import summarize, summary_markdown

__all__ = ["evaluate"]


def evaluate(policy: str, benchmark: str | Benchmark = "objectnav-tiago", split: str = "val",
             episodes: int | None = None, workers: int | None = 1, camera: dict | None = None,
             seed: int = 0, out: str | Path | None = None, episode_file: str | Path | None = None,
             plots: int = 4, video: bool = False, progress: bool = True,
             policy_kwargs: dict | None = None, oracle_stop: bool = False,
             camera_mismatch: str = "refuse", backend: str = "local", address: str | None = None,
             shard: str | tuple[int, int] | None = None,
             policy_in_workers: bool | None = None) -> dict:
    """Run `policy` on a benchmark split and write resumable results; returns the summary.

    Arguments
        policy         a registered policy name (random, oracle, fbe, rim, gru, episodic) or
                       a 'package.module:Class' path.
        benchmark      a shipped benchmark's name, a benchmark TOML's path, or a Benchmark.
        split          the split whose episodes are run ("val", "test", ...).
        episodes       only the split's first `episodes` episodes (None: all of them).
        workers        1: one env in this process. More: a gymnasium AsyncVectorEnv of that
                       many spawned workers, each on a contiguous share of the episodes.
                       Per-episode results do not depend on it. On Ray: the actors (None:
                       one per CPU of the cluster).
        camera         Benchmark.camera's keywords: preset=NAME (any robot's preset the
                       benchmark's robot can carry) and CameraSpec field overrides
                       ({"width": 320, "tilt_deg": -30, ...}).
        seed           the run seed: each episode's env and policy seeds come from (seed,
                       episode id), so a run is reproducible episode by episode.
        out            the results folder (default results/BENCHMARK-SPLIT-POLICY-sSEED).
        episode_file   an episode set (.json.gz) to run instead of the benchmark's own.
        plots          draw trajectory maps of the first `plots` episodes.
        video          also MP4s of those episodes, camera beside the map (no encoder: a warning).
        progress       show a progress bar.
        policy_kwargs  keyword arguments for the policy (e.g. {"checkpoint": PATH}).
        oracle_stop    a diagnostic (the run is marked so): the policy's own `stop` is withheld
                       (own_stop=False) and `stop` is sent for it the first step it stands
                       within the success region, so SR and SPL measure navigation alone.
        camera_mismatch  "refuse": a policy that knows its training camera (a checkpoint's
                       demo config) evaluated under another is an error naming both; "warn":
                       run it, warn on stderr, record the differing fields in run.json.
        backend        "local", or "ray" (rimbench[ray]): episodes on the Ray cluster at
                       `address` (None: a local one; "auto": `ray start`'s), a policy at
                       batch 1 per actor; this process writes every file (distributed.py).
        shard          "i/n": only the i-th of n contiguous blocks of the selected episodes,
                       recorded in run.json; `rimbench merge` joins the shards' folders.
        policy_in_workers  True: a copy of the policy in each worker (batch 1; on a CPU the
                       faster way for learned policies too, docs/scale-out.md); False: one
                       batched policy here; None: the policy class's `parallel_slots`.

    What it writes into `out`
        run.json        before the first episode: the run's identity (benchmark and task
                        settings, split, episode-set version and content hash, policy and
                        its weights' hashes, camera, seed, rimbench version, start time).
        episodes.jsonl  one record per finished episode, appended and fsynced as it ends: ids,
                        category, every metric, the start's geodesic distance, the trajectory
                        [[x, y], ...] (start included), the actions, the seed, the wall time.
        summary.json    every metric's mean with a 95% bootstrap CI, overall and per
        summary.md      category, with counts and the run.json fields; written at the end.
        trajectories/EPISODE.png, videos/EPISODE.mp4   the pictures asked for.

    Resume: the same call into the same `out` goes on where it stopped (a killed run's
    half-written last line is redone) and summarises as an uninterrupted run. A folder of
    another run (identity, weights) or one another evaluate() is writing to is refused.

    Returns the summary (summary.json's content): the run.json fields plus "episodes",
    "counts", "overall" and "per_category" ({metric: {"mean", "ci_low", "ci_high", "n"}}).
    """
    bench = benchmark if isinstance(benchmark, Benchmark) else get_benchmark(benchmark)
    _check_counts(episodes, workers, plots, backend, video)
    camera_spec = _run_camera(bench, camera, camera_mismatch)
    episode_path, episode_set = _episode_set(bench, split, episode_file)
    chosen, shard_info = _chosen(episode_path, episode_set, episodes, parse_shard(shard))
    policy_kwargs = _policy_kwargs(policy, policy_kwargs, oracle_stop)
    out = Path(out) if out is not None else default_out(bench, split, str(policy), seed)
    run_info = new_run_info(bench, split, episode_set, episode_path, policy, policy_kwargs,
                            camera_spec, seed, oracle_stop, shard_info)
    _make_folder(out, run_info)
    with DirectoryLock(out):
        old_info = check_out(out, run_info)   # again, now that no other run can write here
        envs = EnvSpec(bench, split, camera_spec, episode_set, episode_path)
        engine = _Engine(backend, workers, address, policy_in_workers)
        return _evaluate_locked(policy, envs, chosen, engine, seed, out, plots, video, progress,
                                policy_kwargs, run_info, old_info, camera_mismatch)


def _make_folder(out: Path, run_info: dict) -> None:
    check_out(out, run_info)   # before creating anything: a foreign directory stays as it is
    check_writable(out, what="results folder")
    out.mkdir(parents=True, exist_ok=True)


def _run_camera(bench: Benchmark, camera: dict | None, camera_mismatch: str) -> CameraSpec:
    """The run's camera, refused now (before a folder is made) if the robot cannot place it."""
    if camera_mismatch not in ("refuse", "warn"):
        raise RimbenchError(f"camera_mismatch={camera_mismatch!r}: expected refuse or warn")
    spec = bench.camera(**(camera or {}))
    World(spec, embodiment=bench.embodiment)   # an unreachable height or tilt is an error here
    return spec


@dataclasses.dataclass(frozen=True)
class _Engine:
    """Where the episodes run: this machine's `workers` envs, or a Ray cluster's actors."""

    backend: str = "local"
    workers: int | None = 1
    address: str | None = None
    policy_in_workers: bool | None = None   # None: the policy class's parallel_slots


def _chosen(episode_path: Path, episode_set: EpisodeSet, episodes: int | None,
            shard: tuple[int, int] | None) -> tuple[list[tuple[int, Episode]], dict | None]:
    """The (index, episode) pairs this run is for (the first `episodes`, of them the
    shard's block), and run.json's shard field (None unsharded)."""
    selected = episode_set.episodes[:episodes] if episodes is not None else episode_set.episodes
    if not selected:
        raise RimbenchError(f"{episode_path} holds no episodes")
    chosen = shard_items(list(enumerate(selected)), shard)
    if not chosen:
        raise RimbenchError(f"shard {shard[0]}/{shard[1]} of {len(selected)} episodes is empty; "
                            f"use fewer shards")
    if shard is None:
        return chosen, None
    return chosen, {"index": shard[0], "count": shard[1], "episodes": len(selected)}


def _check_counts(episodes, workers, plots, backend: str = "local", video: bool = False) -> None:
    if backend not in BACKENDS:
        raise RimbenchError(f"backend {backend!r}: expected one of {', '.join(BACKENDS)}")
    if backend == "ray":
        import_ray()   # the one-line install hint now, before a folder is made
        if video:
            raise RimbenchError("--video runs with --backend local only (the frames are drawn "
                                "by the process that writes the folder)")
    if episodes is not None and (int(episodes) != episodes or episodes < 1):
        raise RimbenchError(f"episodes must be a positive number of episodes, got {episodes!r}")
    if (workers is not None or backend == "local") and \
            (workers is None or int(workers) != workers or workers < 1):
        raise RimbenchError(f"workers must be a positive integer, got {workers!r}")
    if plots < 0:
        raise RimbenchError(f"plots must be >= 0, got {plots!r}")


def _episode_set(bench: Benchmark, split: str, episode_file) -> tuple[Path, EpisodeSet]:
    """The episode file and set to run: the benchmark split's own, or `episode_file`."""
    episode_path = Path(episode_file) if episode_file is not None else bench.episode_file(split)
    if episode_path is None:
        load_episode_set(bench, split, None)   # raises the "ships no episodes" error
    if not episode_path.is_file():
        raise RimbenchError(f"{episode_path}: episode file not found")
    episode_set = load_episode_set(bench, split, episode_path)
    if episode_set.benchmark != bench.name:
        raise RimbenchError(f"{episode_path} holds episodes of benchmark {episode_set.benchmark}, "
                            f"not {bench.name}")
    if episode_set.split != split:
        raise RimbenchError(f"{episode_path} holds the '{episode_set.split}' split, not '{split}'")
    return episode_path, episode_set


def _policy_kwargs(policy: str, policy_kwargs: dict | None, oracle_stop: bool) -> dict:
    kwargs = dict(policy_kwargs or {})
    if oracle_stop:
        _check_own_stop(policy)
        kwargs["own_stop"] = False
    return kwargs


def _check_own_stop(policy: str) -> None:
    """The oracle stop builds the policy with own_stop=False: refuse one without the option."""
    if "own_stop" not in inspect.signature(policy_class(str(policy))).parameters:
        raise RimbenchError(f"oracle stop: policy '{policy}' cannot withhold its own stop "
                            f"(it takes no own_stop option)")


def _evaluate_locked(policy, envs: EnvSpec, chosen: list[tuple[int, Episode]], engine: _Engine,
                     seed, out: Path, plots, video, progress, policy_kwargs, run_info, old_info,
                     camera_mismatch: str = "refuse") -> dict:
    """The run inside its folder's lock; `chosen` are the (index, episode) pairs to run."""
    results_path = out / EPISODES_FILE
    finished = {r["episode_id"]: r for r in read_episode_results(results_path, repair=True)}
    pending = [(i, e) for i, e in chosen if e.episode_id not in finished]
    selected = [e for _, e in chosen]
    scenes = _Scenes(envs.benchmark)
    if pending:
        n_envs = 1 if engine.backend == "ray" else max(1, min(int(engine.workers), len(pending)))
        context = PolicyContext.from_benchmark(envs.benchmark, envs.camera, num_envs=n_envs,
                                               seed=int(seed))
        agent = make_policy(str(policy), context, **policy_kwargs)
        _check_training_camera(agent, envs.camera, camera_mismatch, run_info)
        run_info = record_policy(out, run_info, old_info, agent)
        envs = dataclasses.replace(envs, needs=frozenset(getattr(agent, "needs", frozenset())))
        video_ids = {e.episode_id for e in selected[:plots]} if video else set()
        videos = EpisodeVideos(out / "videos", video_ids, scenes, envs.episode_set)
        oracle = bool(run_info.get("oracle_stop"))
        if engine.backend == "ray":
            _run_on_ray(policy, policy_kwargs, envs, pending, finished, selected, int(seed),
                        results_path, engine, progress, run_info, oracle)
        else:
            run_episodes(agent, envs, pending, finished, selected, n_envs, int(seed),
                         results_path, videos, progress=progress, oracle_stop=oracle,
                         in_workers=engine.policy_in_workers)
    elif old_info is not None:
        run_info = {**old_info}

    records = [finished[e.episode_id] for e in selected]
    summary = summarize(records, run_info)
    atomic_write_text(out / SUMMARY_JSON, json.dumps(summary, indent=2) + "\n")
    atomic_write_text(out / SUMMARY_MD, summary_markdown(summary))
    _write_plots(records[:plots], envs.episode_set, scenes, out / "trajectories")
    return summary


def _run_on_ray(policy, policy_kwargs, envs, pending, finished, selected, seed, results_path,
                engine: _Engine, progress, run_info, oracle_stop) -> None:
    """The pending episodes on Ray actors, their records written here as they arrive (videos
    are drawn only by the local backend: their frames would have to travel)."""
    label = f"{envs.benchmark.name}/{envs.split} {run_info.get('policy', '')} (ray)".strip()
    sink = FinishedEpisodes(results_path, finished, selected, label, progress)
    try:
        run_on_ray(str(policy), policy_kwargs, envs, pending, seed, sink,
                   run_info.get("weights") or {}, actors=engine.workers,
                   address=engine.address, oracle_stop=oracle_stop)
    except KeyboardInterrupt:
        print(f"rimbench: interrupted with {len(sink.done)} of {len(selected)} episodes in "
              f"{results_path}; run the same command again to resume", file=sys.stderr)
        raise
    finally:
        sink.close()


def _check_training_camera(agent, camera: CameraSpec, mode: str, run_info: dict) -> None:
    """Refuse a policy evaluated under another camera than its training camera (the agent's
    `training_camera`, None where unknown), or with mode "warn" say so on stderr; run.json
    records the training camera and, when they differ, the differing fields."""
    trained = getattr(agent, "training_camera", None)
    if trained is None:
        return
    run_info["training_camera"] = trained.to_dict()
    differ = trained.differences(camera)
    if not differ:
        return
    what = getattr(agent, "checkpoint", None) or getattr(agent, "name", type(agent).__name__)
    message = (f"{what} was trained with camera {trained.name} ({trained.label()}) and is "
               f"evaluated with camera {camera.name} ({camera.label()}): "
               f"{', '.join(differ)} differ")
    if mode != "warn":
        raise RimbenchError(f"{message}; evaluate it under its training camera, or pass "
                            f"--camera-mismatch warn to run it anyway")
    print(f"rimbench: warning: {message}; running anyway (--camera-mismatch warn)",
          file=sys.stderr)
    run_info["camera_mismatch"] = differ


class _Scenes:
    """Houses and their navigable space for drawing, the last scene kept."""

    def __init__(self, benchmark: Benchmark):
        self.embodiment = get_embodiment(benchmark.robot)
        self._cache: dict[str, tuple] = {}

    def get(self, scene_id: str):
        if scene_id not in self._cache:
            house = house_for_scene(scene_id)
            self._cache = {scene_id: (house, house.navmesh(self.embodiment.radius,
                                                           self.embodiment.height))}
        return self._cache[scene_id]


def _write_plots(records: list[dict], episode_set: EpisodeSet, scenes: _Scenes,
                 directory: Path) -> None:
    """trajectories/EPISODE.png of each record, skipping those already drawn."""
    by_id = {e.episode_id: e for e in episode_set.episodes}
    for record in records:
        path = directory / f"{safe_name(record['episode_id'])}.png"
        if path.is_file():
            continue
        episode = by_id[record["episode_id"]]
        house, nav = scenes.get(episode.scene_id)
        write_png(path, trajectory_figure(house, nav, episode_set.goals(episode), record))
