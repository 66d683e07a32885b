"""Ray as the distributed engine of `rimbench run --backend ray` and `demos collect --backend
ray` (docs/scale-out.md), and `--shard i/n` with `rimbench merge` for schedulers such as
Slurm arrays.

Ray is optional (`pip install rimbench[ray]`): it is imported inside the functions that use
it, so the rest of rimbench never needs it.

Evaluation on Ray: the driver (the process that runs `evaluate`) stays the only writer of the
results folder, so the folder, its lock, run.json, the resume and the identity checks are the
single-machine ones. The work goes to Ray actors, one CPU each, anywhere in the cluster: each
builds its own env and its own policy at batch 1 (num_envs=1, as `--workers 1` builds it) and
runs one episode per call in the same EpisodeLoop as every other runner, so a record does not
depend on where it ran. Each actor starts on a contiguous share of the pending episodes (few
houses per actor, so few scene loads) and, once its share is done, takes the last episode of
the longest remaining share. An actor that dies (killed, out of memory, its node lost) is
replaced and its episode given to the replacement from the start; a record is written once
per episode id, the first to arrive, so an episode is never lost or duplicated.
"""

from __future__ import annotations

import json
import os
import shutil
import traceback
from collections import deque
from pathlib import Path

from rimbench.errors import RimbenchError
from rimbench.io import atomic_write_text, check_writable
from rimbench.policies.base import PolicyContext, make_policy
from rimbench.sim.render import one_render_thread
from rimbench.tasks.results import (EPISODES_FILE, RUN_FILE, SUMMARY_JSON, SUMMARY_MD,
                                    ResultWriter, jsonable, read_episode_results, read_json)
from rimbench.tasks.env import make_worker_env
from rimbench.tasks.runners import EnvSpec, EpisodeLoop, EpisodeVideos, SingleRunner, share
from rimbench.tasks.runs import IDENTITY_FIELDS, DirectoryLock, check_identity
from rimbench.tasks.summary import summarize, summary_markdown

BACKENDS = ("local", "ray")
RAY_MISSING = "--backend ray needs Ray: pip install rimbench[ray]"
MAX_ATTEMPTS = 3   # runs of one episode (or house) before a dying worker stops the run


def import_ray():
    """The ray module, or a one-line RimbenchError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise RimbenchError(RAY_MISSING) from None
    return ray


class RayCluster:
    """`with RayCluster(address) as ray:` joins the cluster at `address` ("auto": the one
    `ray start` began on this machine; None: RAY_ADDRESS, else a local cluster of this
    machine's CPUs), or uses the Ray this process already initialised; it shuts down only
    what it started."""

    def __init__(self, address: str | None = None):
        self.address, self._started = address, False

    def __enter__(self):
        ray = import_ray()
        if not ray.is_initialized():
            options = {"include_dashboard": False} if self.address is None and \
                not os.environ.get("RAY_ADDRESS") else {}
            try:
                ray.init(address=self.address, log_to_driver=False, **options)
            except ConnectionError as exc:
                raise RimbenchError(f"ray: cannot reach the cluster at {self.address} "
                                    f"({exc})") from None
            self._started = True
        self.ray = ray
        return ray

    def __exit__(self, *exc):
        if self._started:
            self.ray.shutdown()
        return False


def cluster_cpus(ray) -> int:
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def parse_shard(text: str | tuple | None) -> tuple[int, int] | None:
    """'i/n' (or (i, n)) as (i, n) with 0 <= i < n; None stays None."""
    if text is None:
        return None
    try:
        index, count = (int(v) for v in (text.split("/") if isinstance(text, str) else text))
    except (ValueError, TypeError):
        raise RimbenchError(f"shard {text!r}: expected I/N, e.g. 0/4") from None
    if count < 1 or not 0 <= index < count:
        raise RimbenchError(f"shard {text!r}: expected 0 <= I < N")
    return index, count


def shard_items(items: list, shard: tuple[int, int] | None) -> list:
    """Shard i of n of `items`: its i-th contiguous block (runners.share's blocks), so a
    shard runs few houses."""
    return items if shard is None else share(items, shard[1])[shard[0]]


# ------------------------------------------------------------------------------------------
# Evaluation on Ray
# ------------------------------------------------------------------------------------------

class EpisodeWorker:
    """A Ray actor's state: one env and one policy (batch 1), running an episode per call.
    Errors go back as values (("error", payload) as runners' workers send them), so only a
    dead process reaches the driver as a Ray error."""

    def __init__(self, policy: str, policy_kwargs: dict, envs: EnvSpec, seed: int,
                 oracle_stop: bool):
        one_render_thread()   # the actor holds one of the node's CPUs
        self.error = None
        self.seed, self.oracle_stop = int(seed), bool(oracle_stop)
        self.by_id = {e.episode_id: e for e in envs.episode_set.episodes}
        try:
            context = PolicyContext.from_benchmark(envs.benchmark, envs.camera, num_envs=1,
                                                   seed=self.seed)
            self.agent = make_policy(policy, context, **policy_kwargs)
            extras = frozenset(getattr(self.agent, "needs", frozenset()))
            self.env = make_worker_env(envs.benchmark, envs.split, envs.camera,
                                       envs.episode_set, "semantic" in extras,
                                       "expert" in extras, "lidar" in extras)
        except BaseException as exc:   # noqa: BLE001 - sent back with the first episode
            self.error = _error_payload("ray actor", exc)

    def weights(self) -> dict:
        identity = getattr(getattr(self, "agent", None), "identity", None)
        return jsonable(identity()) if callable(identity) else {}

    def run(self, index: int, episode_id: str):
        if self.error is not None:
            return "error", self.error
        try:
            sink = _ListSink()
            no_videos = EpisodeVideos(Path("."), (), scenes=None, episode_set=None)
            EpisodeLoop(self.agent, SingleRunner(self.env), [[(index, self.by_id[episode_id])]],
                        self.seed, sink, no_videos, self.oracle_stop).run()
            return "record", sink.records[0]
        except BaseException as exc:   # noqa: BLE001
            return "error", _error_payload(f"episode {episode_id}", exc)


class _ListSink:
    def __init__(self):
        self.records: list[dict] = []

    def add(self, record: dict) -> None:
        self.records.append(record)


def _error_payload(where: str, exc: BaseException) -> tuple:
    return where, isinstance(exc, RimbenchError), str(exc), traceback.format_exc()


def _raise_error(payload) -> None:
    """An actor's error, raised here: a RimbenchError as its one line, else with its trace."""
    where, user_error, message, trace = payload
    if user_error:
        raise RimbenchError(message)
    raise RuntimeError(f"{where} failed on a Ray worker:\n{trace}")


class _Dispatch:
    """Which pending item each actor runs next: its own contiguous share first, then the
    last item of the longest share left (work stealing keeps the blocks contiguous)."""

    def __init__(self, items: list, actors: int):
        self.shares = [deque(part) for part in share(items, actors)]

    def next(self, slot: int):
        own = self.shares[slot]
        if own:
            return own.popleft()
        longest = max(self.shares, key=len)
        return longest.pop() if longest else None

    def give_back(self, slot: int, item) -> None:
        self.shares[slot].appendleft(item)


def run_on_ray(policy: str, policy_kwargs: dict, envs: EnvSpec, pending: list, seed: int,
               sink, weights: dict, actors: int | None = None, address: str | None = None,
               oracle_stop: bool = False) -> None:
    """Run the pending (index, episode) pairs on Ray actors; every record goes to
    sink.add (the driver's writer) as it arrives, once per episode id."""
    with RayCluster(address) as ray:
        count = max(1, min(actors or cluster_cpus(ray), len(pending)))
        actor_class = ray.remote(num_cpus=1, max_restarts=0)(EpisodeWorker)
        env_ref = ray.put(envs)

        def start():
            return actor_class.remote(policy, policy_kwargs, env_ref, seed, oracle_stop)

        def check(result):
            kind, payload = result
            if kind == "error":
                _raise_error(payload)
            if payload["episode_id"] not in sink.finished:   # a rerun's twin is dropped
                sink.add(payload)

        pool = _ActorPool(ray, start, count, weights)
        pool.run(_Dispatch(pending, count), lambda a, item: a.run.remote(item[0],
                                                                         item[1].episode_id),
                 check, what=lambda item: f"episode {item[1].episode_id}")


class _ActorPool:
    """Ray actors working through a _Dispatch, one call in flight each; a dead actor is
    replaced and its item handed to the replacement (MAX_ATTEMPTS runs of an item at most)."""

    def __init__(self, ray, start, count: int, weights: dict | None):
        self.ray, self.start, self.weights = ray, start, weights
        self.actors = [start() for _ in range(count)]
        self.checked: set[int] = set()

    def _check_weights(self, slot: int) -> None:
        """A node that loads other weights (another file at the checkpoint's path) is refused."""
        if self.weights is None or slot in self.checked:
            return
        found = self.ray.get(self.actors[slot].weights.remote())
        if found and found != self.weights:
            raise RimbenchError(f"a Ray worker loads other weights than this machine ({found} vs "
                                f"{self.weights}); give every node the same checkpoint files")
        self.checked.add(slot)

    def run(self, dispatch: _Dispatch, call, check, what) -> None:
        ray = self.ray
        attempts: dict[int, int] = {}
        flight: dict = {}

        def submit(slot: int, item=None):
            item = item if item is not None else dispatch.next(slot)
            if item is not None:
                flight[call(self.actors[slot], item)] = (slot, item)

        try:
            for slot in range(len(self.actors)):
                submit(slot)
            while flight:
                (ref,), _ = ray.wait(list(flight), num_returns=1)
                slot, item = flight.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayActorError as exc:
                    tries = attempts[id(item)] = attempts.get(id(item), 1) + 1
                    if tries > MAX_ATTEMPTS:
                        raise RimbenchError(f"{what(item)}: its Ray worker died {MAX_ATTEMPTS} "
                                            f"times ({type(exc).__name__}); run the same "
                                            f"command again to resume") from None
                    ray.kill(self.actors[slot], no_restart=True)
                    self.actors[slot] = self.start()
                    self.checked.discard(slot)
                    submit(slot, item)
                    continue
                self._check_weights(slot)
                check(result)
                submit(slot)
        finally:
            for actor in self.actors:
                ray.kill(actor, no_restart=True)


# ------------------------------------------------------------------------------------------
# Demo collection on Ray
# ------------------------------------------------------------------------------------------

def collect_on_ray(worker, jobs: list, actors: int | None = None, address: str | None = None):
    """Yield worker(job) for each job, run as Ray tasks (one CPU each) and handed back as they
    finish; a task whose worker dies is retried (MAX_ATTEMPTS runs in all), and its result
    arrives once. `worker` must return its files' contents rather than write them: the
    driver writes every file."""
    with RayCluster(address) as ray:
        task = ray.remote(num_cpus=1, max_retries=MAX_ATTEMPTS - 1)(worker)
        limit = max(1, actors or cluster_cpus(ray))
        queue, flight = deque(jobs), {}
        while queue or flight:
            while queue and len(flight) < limit:
                job = queue.popleft()
                flight[task.remote(job)] = job
            (ref,), _ = ray.wait(list(flight), num_returns=1)
            job = flight.pop(ref)
            try:
                result = ray.get(ref)
            except ray.exceptions.RayTaskError as exc:
                if isinstance(getattr(exc, "cause", None), RimbenchError):
                    raise RimbenchError(str(exc.cause)) from None
                raise
            except ray.exceptions.WorkerCrashedError:
                raise RimbenchError(f"demos: the Ray worker of house {getattr(job, 'seed', job)} "
                                    f"died {MAX_ATTEMPTS} times; run the same command again "
                                    f"to resume") from None
            yield result


# ------------------------------------------------------------------------------------------
# Shards and merging them
# ------------------------------------------------------------------------------------------

def merge_shards(out: str | Path, shard_dirs: list, allow_missing: bool = False) -> dict:
    """Join the results folders of one run's shards (`rimbench run --shard i/n`) into `out`:
    one episodes.jsonl in episode order, run.json without the shard, summary.json and .md,
    and the shards' trajectory pictures and videos. Refused with one line: folders of other
    runs (any identity field, the policy or the weights differ), a folder that is not a
    shard, two folders of one shard, or an episode in two shards; unless `allow_missing`,
    also a missing shard or episode (the merged run.json then says "partial": true, and the
    leaderboard refuses it). Returns the summary."""
    out, dirs = Path(out), [Path(d) for d in shard_dirs]
    if not dirs:
        raise RimbenchError("merge: no shard folders given")
    infos = [_shard_info(d) for d in dirs]
    first_dir, first = dirs[0], infos[0]
    for directory, info in zip(dirs[1:], infos[1:]):
        check_identity(directory, first, info,
                       [f for f in IDENTITY_FIELDS if f != "shard"] + ["policy", "weights"])
        if (info["shard"]["count"], info["shard"]["episodes"]) != \
                (first["shard"]["count"], first["shard"]["episodes"]):
            raise RimbenchError(f"merge: {directory} is shard {_label(info)} of "
                                f"{info['shard']['episodes']} episodes, {first_dir} shard "
                                f"{_label(first)} of {first['shard']['episodes']}: not one run")
    records = _merged_records(dirs, infos, allow_missing)
    merged = {k: v for k, v in first.items() if k != "shard"}
    merged["started_at"] = min(str(i.get("started_at", "")) for i in infos)
    merged["merged_from"] = [{"folder": str(d), "shard": _label(i)} for d, i in zip(dirs, infos)]
    if len(records) < first["shard"]["episodes"]:
        merged["partial"] = True
    return _write_merged(out, dirs, merged, records)


def _shard_info(directory: Path) -> dict:
    if not (directory / RUN_FILE).is_file():
        raise RimbenchError(f"merge: {directory} is not a results folder (no {RUN_FILE})")
    info = read_json(directory / RUN_FILE)
    shard = info.get("shard")
    if not isinstance(shard, dict) or not {"index", "count", "episodes"} <= set(shard):
        raise RimbenchError(f"merge: {directory} is not a shard (its {RUN_FILE} has no shard; "
                            f"run with --shard I/N)")
    return info


def _label(info: dict) -> str:
    return f"{info['shard']['index']}/{info['shard']['count']}"


def _merged_records(dirs: list[Path], infos: list[dict], allow_missing: bool) -> list[dict]:
    seen_shards: dict[int, Path] = {}
    owner: dict[str, Path] = {}
    records: list[dict] = []
    count, total = infos[0]["shard"]["count"], infos[0]["shard"]["episodes"]
    for directory, info in zip(dirs, infos):
        index = info["shard"]["index"]
        if index in seen_shards:
            raise RimbenchError(f"merge: {seen_shards[index]} and {directory} are both shard "
                                f"{_label(info)}")
        seen_shards[index] = directory
        for record in read_episode_results(directory / EPISODES_FILE):
            episode = str(record["episode_id"])
            if episode in owner:
                raise RimbenchError(f"merge: episode {episode} is in {owner[episode]} and "
                                    f"{directory}; shards must not overlap")
            owner[episode] = directory
            records.append(record)
    if not allow_missing:
        missing = sorted(set(range(count)) - set(seen_shards))
        if missing:
            raise RimbenchError(f"merge: shard {missing[0]}/{count} is missing ({len(missing)} of "
                                f"{count} missing; --allow-missing merges what is there)")
        if len(records) < total:
            raise RimbenchError(f"merge: the shards hold {len(records)} of the run's {total} "
                                f"episodes; finish them (run each shard's command again) or "
                                f"pass --allow-missing")
    records.sort(key=lambda r: (r.get("episode_index", 0), str(r["episode_id"])))
    return records


def _write_merged(out: Path, dirs: list[Path], run_info: dict, records: list[dict]) -> dict:
    if out.resolve() in {d.resolve() for d in dirs}:
        raise RimbenchError(f"merge: {out} is one of the shards; merge into a new folder")
    if (out / RUN_FILE).exists() or (out / EPISODES_FILE).exists():
        raise RimbenchError(f"merge: {out} already holds results; merge into a new folder")
    if not records:
        raise RimbenchError("merge: the shards hold no finished episodes")
    check_writable(out, what="results folder")
    out.mkdir(parents=True, exist_ok=True)
    with DirectoryLock(out):
        writer = ResultWriter(out / EPISODES_FILE)
        try:
            for record in records:
                writer.write(record)
        finally:
            writer.close()
        atomic_write_text(out / RUN_FILE, json.dumps(run_info, indent=2) + "\n")
        summary = summarize(records, run_info)
        atomic_write_text(out / SUMMARY_JSON, json.dumps(summary, indent=2) + "\n")
        atomic_write_text(out / SUMMARY_MD, summary_markdown(summary))
        for directory in dirs:
            for sub in ("trajectories", "videos"):
                for picture in sorted((directory / sub).glob("*")):
                    (out / sub).mkdir(exist_ok=True)
                    shutil.copy2(picture, out / sub / picture.name)
    return summary
