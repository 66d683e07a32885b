"""Running a policy over episodes: env runners (one env in this process, or an AsyncVectorEnv
of them) and the loop that steps them, seeds every episode and records each as it ends.

Determinism: every episode's env reset is seeded from (seed, episode_id), and the policy's
`reset` is given the episode's own policy seed (rimbench.policies.base.policy_seed, from the
same pair); episodes never share state through the env, so per-episode results do not depend
on the number of envs, on the order episodes run in, or on resuming.

Where the policy runs: a policy whose slots are independent and that works per slot anyway
(`parallel_slots = True` on its class: fbe, random, oracle) runs inside the workers, a copy
each, so that every worker steps its env and its policy together, its own share of the
episodes, and sends back only the finished records (`run_in_workers`): its mapping and
planning then run in parallel, and no worker waits for the others at every step. Other
policies (the learned ones, which gain from one batched forward) run in this process over an
AsyncVectorEnv of the workers, all slots stepped together. Both run the same EpisodeLoop,
so the records are the same either way.
"""

from __future__ import annotations

import functools
import hashlib
import multiprocessing
import queue as queue_module
import sys
import time
import traceback
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.vector import AsyncVectorEnv, AutoresetMode
from tqdm import tqdm

from rimbench.errors import RimbenchError
from rimbench.policies.base import policy_seed, reset_policy
from rimbench.sim.camera import CameraSpec
from rimbench.sim.views import VIDEO_ERRORS, MapFrame, VideoRecorder
from rimbench.tasks.actions import NUM_ACTIONS, Action
from rimbench.tasks.benchmark import Benchmark
from rimbench.tasks.env import make_worker_env
from rimbench.tasks.episodes import Episode, EpisodeSet
from rimbench.tasks.metrics import metric_keys
from rimbench.tasks.results import ResultWriter, safe_name


def episode_seed(seed: int, episode_id: str) -> int:
    """The env reset seed of an episode: a stable 32-bit hash of (seed, episode_id)."""
    digest = hashlib.sha256(f"{int(seed)}/{episode_id}".encode()).digest()
    return int.from_bytes(digest[:4], "little")


def share(items: list, parts: int) -> list[list]:
    """`parts` contiguous, disjoint, nearly equal pieces of items (deterministic)."""
    bounds = np.linspace(0, len(items), parts + 1).round().astype(int)
    return [items[bounds[i]:bounds[i + 1]] for i in range(parts)]


# ------------------------------------------------------------------------------------------
# Env runners: one in-process env, or an AsyncVectorEnv
# ------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class EnvSpec:
    """What every env of a run is built from; `needs` are the policy's extra observations."""

    benchmark: Benchmark
    split: str
    camera: CameraSpec
    episode_set: EpisodeSet
    episode_path: Path
    needs: frozenset[str] = frozenset()

    def _extras(self) -> tuple[bool, bool, bool]:
        return "semantic" in self.needs, "expert" in self.needs, "lidar" in self.needs

    def worker_args(self) -> tuple:
        """make_worker_env's arguments in a spawned worker: the workers load the episode set
        from its file rather than from a pickled copy (make_worker_env lives in tasks/env.py:
        a spawned env worker imports only the env's modules, not the runner's policies and
        pictures, which cost it a second at start)."""
        return (self.benchmark, self.split, self.camera, str(self.episode_path), *self._extras())

    def open(self, num_envs: int) -> SingleRunner | VectorRunner:
        """One env in this process, or `num_envs` in spawned workers."""
        if num_envs == 1:
            return SingleRunner(make_worker_env(self.benchmark, self.split, self.camera,
                                                self.episode_set, *self._extras()))
        return VectorRunner([functools.partial(make_worker_env, *self.worker_args())
                             for _ in range(num_envs)])


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


class SingleRunner:
    num_envs = 1

    def __init__(self, env):
        self.env = env

    def reset(self, slot: int, index: int, seed: int):
        return self.env.reset(seed=seed, options={"episode_index": index})

    def step(self, actions):
        obs, _, terminated, truncated, info = self.env.step(int(actions[0]))
        return [(obs, bool(terminated or truncated), info)]

    def close(self, terminate: bool = False) -> None:
        self.env.close()


class VectorRunner:
    """Sub-envs reset one at a time with a reset mask (autoreset disabled), stepped together."""

    def __init__(self, env_fns):
        # spawn: the workers start clean (no GL context or threads inherited from this process)
        self.envs = AsyncVectorEnv(env_fns, context="spawn", autoreset_mode=AutoresetMode.DISABLED)
        self.num_envs = len(env_fns)

    @staticmethod
    def _info(infos: dict, i: int) -> dict:
        return {k: _plain(v[i]) for k, v in infos.items()
                if not k.startswith("_") and bool(infos.get(f"_{k}", np.ones(i + 1, bool))[i])}

    def reset(self, slot: int, index: int, seed: int):
        mask = np.zeros(self.num_envs, dtype=np.bool_)
        mask[slot] = True
        seeds = [seed if i == slot else None for i in range(self.num_envs)]
        obs, infos = self.envs.reset(seed=seeds, options={"reset_mask": mask,
                                                          "episode_index": index})
        return {k: v[slot] for k, v in obs.items()}, self._info(infos, slot)

    def step(self, actions):
        obs, _, terminated, truncated, infos = self.envs.step(np.asarray(actions, dtype=np.int64))
        return [({k: v[i] for k, v in obs.items()}, bool(terminated[i] or truncated[i]),
                 self._info(infos, i)) for i in range(self.num_envs)]

    def close(self, terminate: bool = False) -> None:
        if not terminate:
            self.envs.close()
            return
        # after an error or Ctrl-C the workers may be mid-call (or interrupted themselves):
        # stop them without talking to them
        self.envs.closed = True   # keeps AsyncVectorEnv.__del__ from waiting on the workers
        for process in self.envs.processes:
            if process.is_alive():
                process.terminate()
        for pipe in self.envs.parent_pipes:
            if pipe is not None:
                pipe.close()
        for process in self.envs.processes:
            process.join(timeout=10)


# ------------------------------------------------------------------------------------------
# The episode loop
# ------------------------------------------------------------------------------------------

class EpisodeState:
    """The bookkeeping of one running episode."""

    def __init__(self, index: int, episode: Episode, seed: int, info: dict,
                 video: VideoRecorder | None = None):
        self.index, self.episode, self.seed = index, episode, seed
        self.trajectory = [[round(float(v), 4) for v in info["position"]]]
        self.actions: list[int] = []
        self.started = time.perf_counter()
        self.video = video

    def step(self, action: int, info: dict) -> None:
        self.actions.append(int(action))
        self.trajectory.append([round(float(v), 4) for v in info["position"]])

    def record(self, info: dict) -> dict:
        """The episodes.jsonl record of the episode, ended with `info`."""
        e = self.episode
        rec = {"episode_id": e.episode_id, "episode_index": self.index, "scene_id": e.scene_id,
               "object_category": e.object_category}
        rec.update({k: float(info[k]) for k in metric_keys()})
        rec.update(geodesic_distance=float(e.info.get("geodesic_distance", float("nan"))),
                   seed=self.seed, trajectory=self.trajectory, actions=self.actions,
                   wall_time_s=round(time.perf_counter() - self.started, 4))
        return rec


class EpisodeVideos:
    """MP4s of some episodes (camera RGB beside the map with the path so far). After one fails
    to write, no more are started and the run goes on without video."""

    def __init__(self, directory: Path, episode_ids, scenes, episode_set: EpisodeSet):
        self.directory, self.episode_ids = directory, set(episode_ids)
        self.scenes, self.episode_set = scenes, episode_set   # scenes.get(id) -> (house, nav)
        self.enabled = True

    def recorder(self, episode: Episode) -> VideoRecorder | None:
        if episode.episode_id not in self.episode_ids or not self.enabled:
            return None
        house, nav = self.scenes.get(episode.scene_id)
        return VideoRecorder(self.directory / f"{safe_name(episode.episode_id)}.mp4",
                             MapFrame(house, nav, self.episode_set.goals(episode)))

    def frame(self, state: EpisodeState, obs: dict, info: dict, finished: bool) -> None:
        """Add the episode's frame after reset or a step (and close its MP4 when it ends)."""
        if state.video is None:
            return
        try:
            state.video.add(np.asarray(obs["rgb"]), state.trajectory, float(info["heading"]),
                            finished=finished)
            if finished:
                state.video.finish()
        except VIDEO_ERRORS as exc:
            state.video.abort()
            state.video = None
            self.enabled = False
            print(f"rimbench: cannot write MP4 videos ({exc}); continuing without video",
                  file=sys.stderr)


class FinishedEpisodes:
    """Where finished episodes go: episodes.jsonl, the `finished` map and the progress bar."""

    def __init__(self, results_path: Path, finished: dict, selected: list, label: str,
                 progress: bool):
        selected_ids = {e.episode_id for e in selected}
        self.finished = finished
        self.done = [finished[i] for i in finished if i in selected_ids]
        self.bar = tqdm(total=len(selected), initial=len(self.done), unit="ep",
                        disable=not progress, desc=label, dynamic_ncols=True)
        self._postfix()
        self.writer = ResultWriter(results_path)

    def _postfix(self) -> None:
        if self.done:
            self.bar.set_postfix(SR=f"{np.mean([r['success'] for r in self.done]):.3f}",
                                 SPL=f"{np.mean([r['spl'] for r in self.done]):.3f}",
                                 refresh=False)

    def add(self, record: dict) -> None:
        self.writer.write(record)
        self.finished[record["episode_id"]] = record
        self.done.append(record)
        self.bar.update(1)
        self._postfix()

    def close(self) -> None:
        self.writer.close()
        self.bar.close()


@dataclass
class _Slot:
    """One env of the runner: its share of the episodes and the episode it runs now."""

    queue: deque
    episode: EpisodeState | None = None      # None once the share is done
    observation: dict | None = None          # the latest, kept when the share is done
    in_reach: bool = False                   # within the success region now (oracle stop)


class EpisodeLoop:
    """Steps a runner's envs together until every slot has run its share of the episodes.

    The policy sees the whole batch on every step; a slot whose share is done is sent `stop`
    and its results are ignored until the others finish. With oracle_stop the runner sends
    `stop` for the policy the first step a slot stands within the success region.
    """

    def __init__(self, agent, runner, shares: list[list], seed: int, finished: FinishedEpisodes,
                 videos: EpisodeVideos, oracle_stop: bool = False):
        self.agent, self.runner, self.seed = agent, runner, seed
        self.finished, self.videos, self.oracle_stop = finished, videos, oracle_stop
        self.slots = [_Slot(deque(part)) for part in shares]

    def run(self) -> None:
        for i in range(len(self.slots)):
            self._start(i)
        while any(slot.episode is not None for slot in self.slots):
            actions = self._actions()
            for i, (obs, ended, info) in enumerate(self.runner.step(actions)):
                self._advance(i, actions[i], obs, ended, info)

    def abort_videos(self) -> None:
        """Drop the MP4s of the episodes still running (an interrupted run)."""
        for slot in self.slots:
            if slot.episode is not None and slot.episode.video is not None:
                slot.episode.video.abort()

    def _start(self, i: int) -> None:
        """Reset slot i to the next episode of its share, or leave it idle when there is none."""
        slot = self.slots[i]
        slot.episode = None
        if not slot.queue:
            return
        index, episode = slot.queue.popleft()
        seed = episode_seed(self.seed, episode.episode_id)
        obs, info = self.runner.reset(i, index, seed)
        reset_policy(self.agent, i, int(np.asarray(obs["objectgoal"]).reshape(-1)[0]),
                     policy_seed(self.seed, episode.episode_id))
        slot.episode = EpisodeState(index, episode, seed, info, self.videos.recorder(episode))
        slot.observation = obs
        slot.in_reach = bool(info.get("oracle_success", 0.0))
        self.videos.frame(slot.episode, obs, info, finished=False)

    def _actions(self) -> list[int]:
        """What to send every env: the policy's action, or `stop` (idle slot; oracle stop)."""
        batch = {k: np.stack([np.asarray(slot.observation[k]) for slot in self.slots])
                 for k in self.slots[0].observation}
        actions = np.asarray(self.agent.act(batch)).reshape(-1)
        if actions.shape[0] != len(self.slots):
            raise RimbenchError(f"policy {getattr(self.agent, 'name', self.agent)} returned "
                                f"{actions.shape[0]} actions for a batch of {len(self.slots)}")
        send = []
        for slot, action in zip(self.slots, actions):
            if slot.episode is None:
                send.append(int(Action.STOP))
                continue
            a = int(action)
            if not 0 <= a < NUM_ACTIONS:
                raise RimbenchError(f"policy {getattr(self.agent, 'name', self.agent)} returned "
                                    f"action {a}; expected 0..{NUM_ACTIONS - 1}")
            send.append(int(Action.STOP) if self.oracle_stop and slot.in_reach else a)
        return send

    def _advance(self, i: int, action: int, obs: dict, ended: bool, info: dict) -> None:
        """Book slot i's step; record an ended episode and start the slot's next one."""
        slot = self.slots[i]
        state = slot.episode
        if state is None:
            return
        state.step(action, info)
        slot.observation = obs
        slot.in_reach = bool(info.get("oracle_success", 0.0))
        self.videos.frame(state, obs, info, finished=ended)
        if ended:
            self.finished.add(state.record(info))
            self._start(i)


# ------------------------------------------------------------------------------------------
# Policies that run inside the workers
# ------------------------------------------------------------------------------------------

def runs_in_workers(agent, num_envs: int, videos: EpisodeVideos,
                    in_workers: bool | None = None) -> bool:
    """Whether `run_episodes` runs `agent` inside its workers: `in_workers` when given, else a
    policy that declares `parallel_slots`; on more than one env, in a run without videos
    (their frames and maps are drawn here)."""
    wanted = getattr(agent, "parallel_slots", False) if in_workers is None else in_workers
    return num_envs > 1 and bool(wanted) and not videos.episode_ids


class _QueueSink:
    """A worker's end of `FinishedEpisodes`: each finished record goes to the main process."""

    def __init__(self, queue):
        self.queue = queue

    def add(self, record: dict) -> None:
        self.queue.put(("record", record))


def _slot_worker(slot: int, agent, env_args: tuple, share: list, seed: int, oracle_stop: bool,
                 queue) -> None:
    """A spawned worker: its own env and its own copy of the policy step its share of the
    episodes in one EpisodeLoop of one slot, as `--workers 1` steps them all; every record
    is sent back as it ends, then ("done", slot); an error is sent back as ("error", ...)."""
    env = None
    try:
        env = make_worker_env(*env_args)
        no_videos = EpisodeVideos(Path("."), (), scenes=None, episode_set=None)
        EpisodeLoop(agent, SingleRunner(env), [share], seed, _QueueSink(queue), no_videos,
                    oracle_stop).run()
        queue.put(("done", slot))
    except BaseException as exc:   # noqa: BLE001 - everything goes back to the main process
        queue.put(("error", (slot, isinstance(exc, RimbenchError), str(exc),
                             traceback.format_exc())))
    finally:
        if env is not None:
            env.close()


def _raise_worker_error(payload) -> None:
    slot, user_error, message, trace = payload
    if user_error:
        raise RimbenchError(message)
    raise RuntimeError(f"evaluation worker {slot} failed:\n{trace}")


def run_in_workers(agent, envs: EnvSpec, shares: list[list], seed: int, sink: FinishedEpisodes,
                   oracle_stop: bool = False, poll_s: float = 1.0) -> None:
    """Run each share in a spawned worker holding the env and a copy of `agent` (pickled:
    a policy that declares parallel_slots must pickle), writing the records here as they
    arrive. A worker that dies without a word (killed, out of memory) stops the run with
    an error; what finished stays on disk for the resume."""
    context = multiprocessing.get_context("spawn")   # clean workers: no GL context inherited
    queue = context.Queue()
    workers = [context.Process(target=_slot_worker, daemon=True, name=f"rimbench-slot-{i}",
                               args=(i, agent, envs.worker_args(), part, seed, oracle_stop, queue))
               for i, part in enumerate(shares) if part]
    for worker in workers:
        worker.start()
    running = len(workers)
    try:
        while running:
            try:
                kind, payload = queue.get(timeout=poll_s)
            except queue_module.Empty:
                dead = [w for w in workers if w.exitcode not in (None, 0)]
                if dead:
                    raise RimbenchError(f"evaluation worker {dead[0].name} died (exit code "
                                        f"{dead[0].exitcode}); run the same command again to "
                                        f"resume") from None
                continue
            if kind == "record":
                sink.add(payload)
            elif kind == "done":
                running -= 1
            else:
                _raise_worker_error(payload)
    finally:
        for worker in workers:
            if worker.is_alive() and running:
                worker.terminate()
            worker.join(timeout=10)
        queue.close()


def run_episodes(agent, envs: EnvSpec, pending: list[tuple[int, Episode]], finished: dict,
                 selected: list[Episode], num_envs: int, seed: int, results_path: Path,
                 videos: EpisodeVideos, progress: bool = True, oracle_stop: bool = False,
                 in_workers: bool | None = None) -> None:
    """Run the `pending` (index, episode) pairs of `selected` in `num_envs` envs, each env on
    a contiguous share (few houses each, so few scene loads). Every finished episode's record
    is appended to results_path and put into `finished` (episode id -> record) as it ends;
    after Ctrl-C or an error the workers are stopped and what finished stays on disk. A
    policy that declares parallel_slots, or any with `in_workers`, runs inside the workers
    (`run_in_workers`)."""
    label = f"{envs.benchmark.name}/{envs.split} {getattr(agent, 'name', '')}".strip()
    sink = FinishedEpisodes(results_path, finished, selected, label, progress)
    runner = loop = None
    interrupted = False
    try:
        if runs_in_workers(agent, num_envs, videos, in_workers):
            run_in_workers(agent, envs, share(pending, num_envs), seed, sink, oracle_stop)
            return
        runner = envs.open(num_envs)
        loop = EpisodeLoop(agent, runner, share(pending, num_envs), seed, sink, videos,
                           oracle_stop)
        loop.run()
    except KeyboardInterrupt:
        interrupted = True
        print(f"rimbench: interrupted with {len(sink.done)} of {len(selected)} episodes in "
              f"{results_path}; run the same command again to resume", file=sys.stderr)
        raise
    except BaseException:
        interrupted = True   # the workers may be mid-call: stop them rather than wait
        raise
    finally:
        if loop is not None:
            loop.abort_videos()
        sink.close()
        if runner is not None:
            runner.close(terminate=interrupted)
