"""Policies that declare `parallel_slots` run inside the evaluation workers (a copy of the
policy beside each env) and give the records of `--workers 1`; a worker's error or death
stops the run with one line."""

from __future__ import annotations

import os

import numpy as np
import pytest

from rimbench.errors import RimbenchError
from rimbench.policies.oracle import OraclePolicy
from rimbench.policies.random import RandomPolicy
from rimbench.tasks.evaluation import evaluate
from rimbench.tasks.results import read_episode_results
from tests.tasks.small_task import small_task

MAX_STEPS = 24


class WorkerRandom(RandomPolicy):
    """The random policy, run in the workers; it refuses to act in the process that made it
    (so a run that fell back to stepping it here fails), or in a worker that renders with
    Mesa's default of a thread per core (two workers would oversubscribe the cores)."""

    parallel_slots = True

    def __init__(self, context, **kwargs):
        super().__init__(context, **kwargs)
        self.made_in = os.getpid()
        self.render_threads = os.environ.get("LP_NUM_THREADS", "1")   # one unless the user chose

    def act(self, observations):
        if os.getpid() == self.made_in and self.context.num_envs > 1:
            raise RimbenchError("WorkerRandom acted in the main process")
        if os.getpid() != self.made_in and os.environ.get("LP_NUM_THREADS") != self.render_threads:
            raise RimbenchError(f"worker renders with LP_NUM_THREADS="
                                f"{os.environ.get('LP_NUM_THREADS')}")
        return super().act(observations)


class WorkerOracle(OraclePolicy):
    parallel_slots = True


class Failing(RandomPolicy):
    parallel_slots = True

    def act(self, observations):
        raise RimbenchError("failing policy: no action today")


class Dying(RandomPolicy):
    parallel_slots = True

    def act(self, observations):
        os._exit(3)


@pytest.fixture(scope="module")
def task(tmp_path_factory):
    root = tmp_path_factory.mktemp("scaling")
    bench, episodes = small_task(root, MAX_STEPS, per_house=3)
    return {"benchmark": str(bench), "episode_file": str(episodes)}


def records(task, policy, out, workers):
    evaluate(policy, benchmark=task["benchmark"], split="val", episode_file=task["episode_file"],
             workers=workers, out=out, plots=0, progress=False, seed=3)
    return {r["episode_id"]: {k: v for k, v in r.items() if k != "wall_time_s"}
            for r in read_episode_results(out / "episodes.jsonl")}


@pytest.mark.parametrize("policy", ["fbe", f"{__name__}:WorkerRandom",
                                    pytest.param(f"{__name__}:WorkerOracle", marks=pytest.mark.slow)])
def test_policies_in_workers_give_the_records_of_one_process(task, tmp_path, policy):
    one = records(task, policy, tmp_path / "one", 1)
    two = records(task, policy, tmp_path / "two", 2)
    assert len(one) == 3 and two == one
    assert any(len(r["actions"]) > 1 for r in one.values())


def test_a_worker_error_or_death_stops_the_run(task, tmp_path):
    with pytest.raises(RimbenchError, match="failing policy: no action today"):
        records(task, f"{__name__}:Failing", tmp_path / "fail", 2)
    with pytest.raises(RimbenchError, match=r"died \(exit code 3\).*resume"):
        records(task, f"{__name__}:Dying", tmp_path / "die", 2)
    assert not (tmp_path / "die" / "episodes.jsonl").exists() or \
        read_episode_results(tmp_path / "die" / "episodes.jsonl") == []


def test_only_declared_policies_run_in_workers():
    from rimbench.tasks.runners import EpisodeVideos, runs_in_workers

    none = EpisodeVideos(None, set(), scenes=None, episode_set=None)
    some = EpisodeVideos(None, {"ep"}, scenes=None, episode_set=None)
    assert runs_in_workers(WorkerRandom.__new__(WorkerRandom), 2, none)
    assert not runs_in_workers(WorkerRandom.__new__(WorkerRandom), 1, none)   # one env: here
    assert not runs_in_workers(WorkerRandom.__new__(WorkerRandom), 2, some)   # videos: here
    assert not runs_in_workers(np.random.default_rng(0), 2, none)             # undeclared
    # run --policy-in-workers / --policy-in-main over the class's choice
    assert runs_in_workers(np.random.default_rng(0), 2, none, in_workers=True)
    assert not runs_in_workers(WorkerRandom.__new__(WorkerRandom), 2, none, in_workers=False)
